"""Policy export and loading: a trained actor as a small file, and a callable to fly with it.

Export format (``policy.pt``, written by :func:`export_policy`, read with
``torch.load(weights_only=True)``; about 45 kB for the paper's sizes)::

    {"format": "uavmj-policy", "version": 1,
     "side": "attacker" | "defender",      # which UAV it flies
     "stage": "stage1" | "stage2" | "stage3" | "duel",
     "algo": "ddpg" | "maddpg",
     "obs_dim": 11, "act_dim": 2, "hidden": [128, 64],
     "actor": {"net.0.weight": Tensor, ...},   # state_dict of uavmj.agents.networks.Actor
     "episodes": int,                      # episodes trained
     "config": {...},                      # uavmj.sim.config.config_to_dict of the training config
     "git": "<revision>" | None}

The file ends in the SHA-256 of its bytes (:func:`uavmj.agents.files.write_checked`). Loading
rejects, with a :class:`PolicyError` naming the file and what is wrong, a file whose bytes
changed, non-finite weights, and header fields of the wrong type or out of range, before the
network is built (:mod:`uavmj.agents.headers`; docs/design.md §9).

:func:`load_policy` takes a path to such a file, a run directory (its ``policy_best.pt`` if it
kept one, else its ``policy.pt``: :func:`run_policy`),
``shipped:NAME`` (``uavmj.assets.path("policies") / "NAME.pt"``), a training
``checkpoint.pt`` (its current actor; MADDPG needs ``side``) or ``heuristic:attacker`` /
``heuristic:defender`` (the scripted pilots of :mod:`uavmj.tasks.heuristics`), ``scripted:guard``,
``scripted:pn`` or ``scripted:pn:N`` (the radar defenders of :mod:`uavmj.tasks.guidance`,
docs/design.md §3.11), and returns a
:class:`Policy`: a frozen callable ``(11,) or (n, 11) -> (2,) or (n, 2)`` in [-1, 1]
(heuristics come back as the pilot object, also such a callable).

:func:`resolve_policy` is the one resolver of a command-line policy SPEC for a side and a run's
config: it adds ``heuristic`` / ``scripted`` (this side's scripted pilot, built from the run's
config) and checks that a trained policy flies this side and takes this run's observations.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from uavmj.agents.checkpoint import CheckpointError, load_checkpoint
from uavmj.agents.files import read_versioned, write_checked
from uavmj.agents.headers import build_actor, check_policy_header
from uavmj.agents.networks import Actor, param_hash
from uavmj.assets import path as asset_path
from uavmj.sim.config import Config
from uavmj.tasks.guidance import scripted_defender
from uavmj.tasks.heuristics import HEURISTICS
from uavmj.tasks.rules import RADAR_FIELDS, has_radar, history_size, observation_size

__all__ = [
    "POLICY_FORMAT",
    "Policy",
    "PolicyError",
    "TeamPolicy",
    "export_policy",
    "load_policy",
    "read_policy_file",
    "resolve_policy",
]

POLICY_FORMAT = "uavmj-policy"
POLICY_VERSION = 1
_REQUIRED = ("side", "stage", "algo", "obs_dim", "act_dim", "hidden", "actor")


class PolicyError(ValueError):
    """A policy spec or file cannot be used; the message names the file and what is wrong."""


class Policy:
    """A frozen actor: ``policy(obs)`` maps ``(obs_dim,)`` or ``(n, obs_dim)`` to actions.

    Attributes:
        actor: the :class:`~uavmj.agents.networks.Actor` (eval mode, no gradients).
        side, stage, algo: where it was trained (see the module docstring).
        meta: the rest of the exported dict (config, episodes, git), without the weights.
        source: the file or spec it came from.
    """

    #: may be called from several threads at once (numpy on frozen weights, torch inference):
    #: :func:`uavmj.batch.run_episodes` gives it several workers
    thread_safe = True

    def __init__(self, actor: Actor, meta: dict[str, Any], source: str = "") -> None:
        self.actor = actor.eval().requires_grad_(False)
        self.meta = meta
        self.side: str = meta.get("side", "")
        self.stage: str = meta.get("stage", "")
        self.algo: str = meta.get("algo", "")
        self.obs_dim = actor.obs_dim
        self.act_dim = actor.act_dim
        self.source = source
        # NumPy views of the weights (no copies) for fast single-observation calls
        linears = [m for m in self.actor.net if isinstance(m, torch.nn.Linear)]
        self._layers = [(m.weight.detach().numpy(), m.bias.detach().numpy()) for m in linears]

    @property
    def config(self) -> dict:
        """The training config as nested dicts (``uavmj.sim.config.config_from_dict`` rebuilds
        it)."""
        return self.meta.get("config", {})

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Actions (float64) for ``(obs_dim,)`` or ``(n, obs_dim)`` observations.

        A single observation takes a NumPy forward pass (about 6x faster than torch for one
        row; equal to the torch actor up to float32 rounding); batches go through torch.
        """
        obs = np.asarray(obs, dtype=np.float32)
        if obs.shape[-1] != self.obs_dim:
            raise PolicyError(
                f"policy {self.source or self.side} takes observations of length {self.obs_dim}, "
                f"got shape {obs.shape}"
            )
        if obs.ndim == 1:
            x = obs
            last = len(self._layers) - 1
            for i, (w, b) in enumerate(self._layers):
                x = w @ x + b
                if i < last:
                    x = np.maximum(x, 0.0)
            return np.tanh(x).astype(np.float64)
        with torch.inference_mode():
            return self.actor(torch.from_numpy(obs)).numpy().astype(np.float64)

    def param_hash(self) -> str:
        """SHA-256 of the actor's weights."""
        return param_hash(self.actor)

    def __repr__(self) -> str:
        return (
            f"Policy(side={self.side!r}, stage={self.stage!r}, algo={self.algo!r}, "
            f"obs_dim={self.obs_dim}, act_dim={self.act_dim}, source={self.source!r})"
        )


class TeamPolicy(dict):
    """A defender team trained with MADDPG: ``{uav: Policy}``, one actor per defender.

    A MADDPG team's run directory holds ``policy_defender_<i>.pt``; :func:`load_policy` of the
    directory gives this mapping. Given as the defenders' opponent (stage 3), each defender
    flies its own member (:func:`uavmj.tasks.make_task` takes a mapping by UAV name).
    """

    side = "defender"
    thread_safe = True  # its members are (Policy.thread_safe)

    def __init__(self, members: Mapping[str, Policy], source: str = "") -> None:
        super().__init__(members)
        self.source = source
        self.obs_dim = next(iter(self.values())).obs_dim

    def param_hash(self) -> str:
        """SHA-256 over the members' names and weight hashes, in order."""
        h = hashlib.sha256()
        for uav, p in self.items():
            h.update(f"{uav}:{p.param_hash()};".encode())
        return h.hexdigest()

    def __repr__(self) -> str:
        return f"TeamPolicy({list(self)}, obs_dim={self.obs_dim}, source={self.source!r})"


def _team_files(path: Path) -> list[Path]:
    """A MADDPG team run directory's member files ``policy_defender_<i>.pt``, in order."""
    files = []
    while (path / f"policy_defender_{len(files)}.pt").is_file():
        files.append(path / f"policy_defender_{len(files)}.pt")
    return files


def load_team(path: str | Path) -> TeamPolicy:
    """The defender team of a MADDPG team run directory (:class:`TeamPolicy`)."""
    path = Path(path)
    files = _team_files(path)
    if not files:
        raise PolicyError(f"{path} holds no team policies (policy_defender_0.pt, ...)")
    members = {}
    for i, f in enumerate(files):
        p = load_policy(f, side="defender")
        members[f"defender_{i}"] = p
    return TeamPolicy(members, source=str(path))


def export_policy(
    path: str | Path,
    actor: Actor,
    *,
    side: str,
    stage: str,
    algo: str,
    config: dict,
    episodes: int,
    git: str | None = None,
    extra: dict | None = None,
) -> Path:
    """Write ``actor`` and what is needed to fly it to ``path`` atomically (format above);
    ``extra`` adds keys of plain values (e.g. ``{"eval": {...}}``)."""
    payload = {
        "format": POLICY_FORMAT,
        "version": POLICY_VERSION,
        "side": side,
        "stage": stage,
        "algo": algo,
        "obs_dim": actor.obs_dim,
        "act_dim": actor.act_dim,
        "hidden": list(actor.hidden),
        "actor": {k: v.detach().clone() for k, v in actor.state_dict().items()},
        "episodes": int(episodes),
        "config": config,
        "git": git,
    }
    for key, value in (extra or {}).items():
        if key in payload:
            raise ValueError(f"extra key {key!r} would overwrite the policy's own {key!r}")
        payload[key] = value
    return write_checked(path, payload)


def read_policy_file(path: str | Path) -> dict:
    """The exported dict of a policy file, checked for format and keys (:class:`PolicyError`)."""
    return read_versioned(
        path,
        what="policy file",
        fmt=POLICY_FORMAT,
        version=POLICY_VERSION,
        required=_REQUIRED,
        error=PolicyError,
        unreadable_hint="; expected a policy.pt written by uavmj train (export_policy)",
        format_hints={
            "uavmj-checkpoint": " (a training checkpoint? export one with its run's policy.pt)"
        },
        damaged_hint=": it changed after it was written; export or copy it again",
        check=lambda p, d: check_policy_header(p, d, PolicyError),
    )


#: SPEC words that name the scripted pilot (``heuristic:SIDE`` names one side's)
HEURISTIC_WORDS = ("heuristic", "scripted")


def is_heuristic_spec(spec: Any) -> bool:
    """Whether ``spec`` names a scripted pilot (``heuristic``, ``scripted``, ``heuristic:SIDE``)."""
    if not isinstance(spec, str):
        return False
    word = spec.strip().partition(":")[0]
    return word in HEURISTIC_WORDS


def _obs_size(config) -> int:
    return 4 + int(config.lidar.n_rays)


def _own_sizes(side: str, config) -> set[int]:
    """The lengths of ``side``'s state and radar numbers in a run with ``config`` (§3.10): what
    precedes its action history (§3.12). The attacker's both with and without the radar, as
    the resolver knows no stage and stages 1 and 2 give the attacker none."""
    uav = "defender_0" if side == "defender" else "attacker"
    state = _obs_size(config)
    return {state + RADAR_FIELDS * has_radar(uav, config)} | ({state} if uav == side else set())


def _obs_sizes(side: str, config) -> list[int]:
    """The input lengths a trained policy of ``side`` may have in a run with ``config``: the
    prefixes of its observation that end after the state, after the radar numbers (where the
    side has them, docs/design.md §3.10), after its action history (§3.12) and after a
    defender's team part (§12)."""
    uav = "defender_0" if side == "defender" else "attacker"
    own, h = _own_sizes(side, config), history_size(config)
    sizes = {_obs_size(config), *own, *(n + h for n in own), observation_size(uav, config)}
    return sorted(sizes)


def _trained_memory(policy) -> int | None:
    """``observation.previous_actions`` of a trained policy's training config (0 where the
    config predates the option), None for a policy that carries no config."""
    trained = getattr(policy, "config", None)
    if not isinstance(trained, Mapping) or not trained:
        return None
    return int(trained.get("observation", {}).get("previous_actions", 0))


def _fits(policy, obs_dim: int, side: str, config) -> bool:
    """Whether a policy of ``obs_dim`` inputs reads a leading part of this run's observations
    that means what it meant in training: its length ends a part (:func:`_obs_sizes`), and one
    that reads past the radar numbers was trained with this run's number of previous actions
    (a team policy trained without memory would read the history as its team-mates)."""
    if obs_dim not in _obs_sizes(side, config):
        return False
    k = _trained_memory(policy)
    past = obs_dim > max(_own_sizes(side, config))
    return k is None or not past or k == config.observation.previous_actions


def _scripted(text: str, word: str, name: str, side: str, config, flag: str):
    """The scripted pilot ``name`` of a SPEC for ``side`` (:class:`PolicyError` otherwise):
    a side's own (``attacker``, ``defender``) or a radar defender (``guard``, ``pn[:N]``)."""
    known = ", ".join(f"{word}:{k}" for k in (*HEURISTICS, "guard", "pn", "pn:N"))
    if not name.strip():  # "heuristic:": a ':' with nothing after it is a SPEC cut short
        raise PolicyError(f"{flag} {text}: no pilot named after ':'; one of {word}, {known}")
    if name in HEURISTICS:
        if name != side:
            raise PolicyError(
                f"{flag} {text}: that pilot flies the {name}, but a policy for the {side} is "
                f"needed here (use {word} or {word}:{side})"
            )
        return HEURISTICS[side](config)
    try:
        pilot = scripted_defender(name, config)
    except ValueError as e:
        reason = str(e) if name.startswith("pn:") else "no such scripted pilot"
        raise PolicyError(f"{flag} {text}: {reason}; one of {word}, {known}") from None
    if side != "defender":
        raise PolicyError(
            f"{flag} {text}: that pilot flies the defender, but a policy for the {side} is "
            f"needed here (use {word} or {word}:{side})"
        )
    return pilot


def resolve_policy(
    spec: str | Path | Policy | Callable | None,
    side: str,
    config=None,
    *,
    flag: str | None = None,
) -> Policy | Callable[[np.ndarray], np.ndarray]:
    """A frozen policy for ``side`` from a SPEC, for a run with ``config``.

    Args:
        spec: ``heuristic`` / ``scripted`` / None (this side's scripted pilot),
            ``heuristic:SIDE``, a ``policy.pt`` or ``checkpoint.pt`` path, a run directory,
            ``shipped:NAME``, or an already loaded policy / callable (passed through).
        side: ``"attacker"`` or ``"defender"``: the UAV it must fly.
        config: the run's :class:`~uavmj.sim.config.Config` (default: the paper's). Scripted
            pilots are built from it (its lidar fan, turn rates, control step); a trained
            policy must take its observation size (``4 + lidar.n_rays``).
        flag: how messages name the option (default ``--<side>``).

    Raises:
        PolicyError: naming the option, the file and what was expected.
    """
    config = config if config is not None else Config()
    flag = flag or f"--{side}"
    if spec is None:
        spec = "heuristic"
    if isinstance(spec, Mapping):
        _check_team(spec, side, config, f"{flag} {getattr(spec, 'source', '') or 'team'}")
        return spec
    if callable(spec) and not isinstance(spec, (str, Path)):
        return spec
    text = str(spec).strip()
    if is_heuristic_spec(text):
        word, colon, name = text.partition(":")
        return _scripted(text, word, name if colon else side, side, config, flag)
    if not text:
        raise PolicyError(
            f"{flag}: empty policy SPEC (a policy.pt, run dir, shipped:NAME or heuristic)"
        )
    try:
        policy = load_policy(text, side=side, config=config)
    except PolicyError as e:
        raise PolicyError(f"{flag}: {e}" if text in str(e) else f"{flag} {text}: {e}") from None
    want = _obs_size(config)
    obs_dim = getattr(policy, "obs_dim", want)
    if isinstance(policy, Mapping):
        _check_team(policy, side, config, f"{flag} {text}")
    # a policy reads a prefix of its observation: the state, then the radar numbers
    # (docs/design.md §3.10), its last actions (§3.12), then a defender's team-mates' numbers
    # (§12)
    if not _fits(policy, obs_dim, side, config):
        trained = policy.config if hasattr(policy, "config") else {}
        how = [f"lidar.n_rays = {n}" for n in [trained.get("lidar", {}).get("n_rays")] if n]
        radar = trained.get("observation", {}).get("radar")
        if radar and radar != config.observation.radar:
            how.append(f"observation.radar = {radar!r}")
        k = _trained_memory(policy)
        if k is not None and k != config.observation.previous_actions:
            how.append(f"observation.previous_actions = {k}")
        how_text = f" (trained with {', '.join(how)})" if how else ""
        obs = config.observation
        raise PolicyError(
            f"{flag} {text}: the policy takes observations of length {obs_dim}{how_text}, but "
            f"this run's are of length {' or '.join(map(str, _obs_sizes(side, config)))} "
            f"(lidar.n_rays = {config.lidar.n_rays}, observation.radar = {obs.radar!r}, "
            f"observation.previous_actions = {obs.previous_actions}, defender.count = "
            f"{config.defender.count})"
        )
    return policy


def _check_team(team: Mapping, side: str, config, where: str) -> None:
    """A team of defenders must fly the defenders of this run's world, one member each."""
    n = config.defender.count
    if side != "defender" or len(team) != n:
        raise PolicyError(
            f"{where}: a team of {len(team)} defenders, but this run needs "
            + (f"a policy for the {side}" if side != "defender" else f"{n} (defender.count)")
        )


def _from_checkpoint(path: Path, data: dict, side: str | None) -> Policy:
    """The current actor of a training checkpoint (MADDPG: of ``side``)."""
    nets = data["agent"].get("nets", {})
    sides = data.get("learner", "").split("+")
    if len(sides) > 1:
        if side is None:
            raise PolicyError(f"{path} holds both sides' actors: say which side to load")
        if side not in sides:
            raise PolicyError(f"{path} has no {side} actor (it trained {', '.join(sides)})")
        key = f"{side}_actor"
    else:
        if side is not None and sides[0] != side:
            raise PolicyError(
                f"checkpoint {path} trained the {sides[0]} ({data.get('stage')}), "
                f"but a policy for the {side} is needed here"
            )
        key, side = "actor", sides[0]
    ddpg = data.get("config", {}).get("ddpg", {})
    if not isinstance(ddpg, dict):
        raise PolicyError(f"checkpoint {path}: config.ddpg = {ddpg!r:.40} must be a dict")
    hidden = ddpg.get("actor_hidden", (128, 64))
    if key not in nets:
        raise PolicyError(f"checkpoint {path} holds no {key} (agent.nets has {list(nets)[:4]})")
    actor = build_actor(
        f"checkpoint {path} {key}", data.get("obs_dim"), data.get("act_dim"), hidden,
        nets[key], PolicyError, "ddpg.actor_hidden",
    )  # fmt: skip
    meta = {
        "side": side,
        "stage": data.get("stage"),
        "algo": data.get("algo"),
        "episodes": data.get("episode"),
        "config": data.get("config", {}),
        "from_checkpoint": True,
    }
    return Policy(actor, meta, source=str(path))


def resolve_policy_path(spec: str | Path) -> Path:
    """The file a path, run directory or ``shipped:NAME`` spec points at."""
    text = str(spec)
    if text.startswith("shipped:"):
        name = text[len("shipped:") :]
        root = asset_path("policies")
        # a name, not a path: shipped:../x or shipped:/etc/passwd must not leave the folder
        plain = name not in ("", ".", "..") and Path(name).name == name and "\\" not in name
        candidates = [root / name, root / f"{name}.pt", root / name / "policy.pt"] if plain else []
        for c in candidates:
            if c.is_file():
                return c
        shipped = sorted(p.stem for p in root.glob("*.pt")) if root.is_dir() else []
        raise PolicyError(
            f"no shipped policy {name!r} in {root}"
            + ("" if plain or not name else " (a name of that folder, not a path)")
            + ": shipped are "
            + (", ".join(shipped) if shipped else "none")
        )
    path = Path(text)
    if path.is_dir():
        path = run_policy(path)
    return path


def run_policy(run_dir: str | Path, fname: str = "policy.pt") -> Path:
    """The policy file a run directory stands for: ``policy_best.pt`` (the best noise-free
    evaluation during training, :mod:`uavmj.agents.monitor`) if the run kept one and
    ``fname`` is the single learner's ``policy.pt``, else ``fname``."""
    best = Path(run_dir) / "policy_best.pt"
    return best if fname == "policy.pt" and best.is_file() else Path(run_dir) / fname


def load_policy(
    spec: str | Path | Policy | Callable, *, side: str | None = None, config=None
) -> Policy | Callable[[np.ndarray], np.ndarray]:
    """A frozen policy from a spec (see the module docstring); callables pass through.

    Args:
        spec: ``path/to/policy.pt``, a run directory, ``shipped:NAME``, ``heuristic:SIDE``,
            a training ``checkpoint.pt`` (its current actor), or an already loaded policy /
            callable.
        side: if given, the policy must fly this UAV (``"attacker"`` or ``"defender"``).
        config: the :class:`~uavmj.sim.config.Config` a ``heuristic:`` pilot is built for.

    Raises:
        PolicyError: unknown spec, missing, truncated or foreign file, wrong side, or weights
            that do not fit the stated sizes.
    """
    if isinstance(spec, Mapping) or (callable(spec) and not isinstance(spec, (str, Path))):
        return spec
    text = str(spec)
    if Path(text).is_dir() and not (Path(text) / "policy.pt").is_file() and _team_files(Path(text)):
        if side not in (None, "defender"):
            raise PolicyError(
                f"{text} holds a defender team, but a policy for the {side} is needed"
            )
        return load_team(text)
    if text.startswith(("heuristic:", "scripted:")):
        word, _, name = text.partition(":")
        flies = name if name in HEURISTICS else "defender"
        if side is not None and flies != side and name.strip():
            raise PolicyError(
                f"{text} flies the {flies}, but a policy for the {side} is needed here"
            )
        return _scripted(text, word, name, flies, config, "policy")
    path = resolve_policy_path(spec)
    if path.name == "checkpoint.pt" and path.is_file():
        try:
            return _from_checkpoint(path, load_checkpoint(path), side)
        except CheckpointError as e:
            raise PolicyError(str(e)) from None
    data = read_policy_file(path)
    if side is not None and data["side"] != side:
        raise PolicyError(
            f"policy {path} flies the {data['side']} (trained in {data['stage']}), "
            f"but a policy for the {side} is needed here"
        )
    actor = build_actor(
        f"policy file {path}", data["obs_dim"], data["act_dim"], data["hidden"], data["actor"],
        PolicyError, "hidden",
    )  # fmt: skip
    meta = {k: v for k, v in data.items() if k != "actor"}
    return Policy(actor, meta, source=str(path))

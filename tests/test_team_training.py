"""Training a defender team (issue 17, part 5; docs/design.md §12): shared-parameter DDPG and
MADDPG on the multi-seed trainer.

The stored transitions are checked against what the batch did, recorded independently at
every step (a wrapper of :meth:`BatchEnv.step_compact`): each flying defender's own
observation, action, reward, next observation and discount, 0 at its crash and nothing of it
after (shared DDPG); the joint transition with a per-defender discount and a crashed
defender's action stored as 0 (MADDPG). Also: the team starts from a one-defender policy
(zero weights on the team-mates' numbers), a stopped team run resumes bit for bit, MADDPG
teams load and fly as :class:`TeamPolicy`, per-seed team opponents fly each seed's own actor.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from uavmj.agents.networks import Actor, ShapeMismatchError, widen_inputs
from uavmj.agents.opponents import _SeedRows
from uavmj.agents.policy import PolicyError, TeamPolicy, load_policy, resolve_policy
from uavmj.agents.trainer import Trainer
from uavmj.agents.training import RunSpec
from uavmj.batch import BatchEnv, run_episodes
from uavmj.sim.config import Config, replace
from uavmj.sim.outcomes import OUTCOMES, RUNNING
from uavmj.tasks import make_task, rules

N = 3
TIMEOUT = OUTCOMES.index("timeout")


def pose(x, y, heading, speed):
    return {"x": x, "y": y, "heading": heading, "speed": speed}


#: defender_1 starts 2 km above an obstacle heading into it at full speed: it crashes within a
#: few steps whatever it does, while the others fly on
CRASH = {
    "obstacles": [[50.0, 40.0, 4.0]],
    "attacker": pose(10.0, 10.0, 0.0, 0.2),
    "defenders": [
        pose(90.0, 70.0, math.pi, 0.1),
        pose(50.0, 46.0, -math.pi / 2, 0.3),
        pose(80.0, 20.0, math.pi, 0.1),
    ],
}


def team_cfg(n: int = N, **ddpg) -> Config:
    d = {"buffer_size": 2000, "learning_starts": 50, "batch_size": 8, "episodes": 4}
    d["checkpoint_every"] = 2
    return replace(Config(), defender={"count": n}, sim={"max_steps": 25}, ddpg={**d, **ddpg})


def record_steps(monkeypatch) -> list[dict]:
    """Every ``step_compact`` of the batch: the states, flying defenders and actions before,
    then the rewards, outcomes, flying defenders and states after (final ones for worlds
    that ended)."""
    log: list[dict] = []
    real = BatchEnv.step_compact

    def step(self, actions):
        before = {u: np.array(v) for u, v in self.states().items()}
        fly = self.flying()
        ids = self.active_ids.copy()
        acts = {u: np.array(a) for u, a in actions.items()}
        cs = real(self, actions)
        after = {u: np.zeros_like(v) for u, v in before.items()}
        run = cs.outcome == RUNNING
        for u, v in self.states().items():
            after[u][run] = v
        full = self.observation()
        for u in after:
            after[u][~run] = full[u][ids[~run]]
        log.append(
            dict(
                ids=ids,
                before=before,
                fly=fly,
                acts=acts,
                reward=cs.reward,
                code=cs.outcome,
                after=after,
                fly_after=cs.flying,
            )
        )
        return cs

    monkeypatch.setattr(BatchEnv, "step_compact", step)
    return log


def run_team(tmp_path, algo, monkeypatch=None, **kw):
    spec = RunSpec(
        stage="stage2",
        out=tmp_path,
        config=kw.pop("config", team_cfg()),
        algo=algo,
        seeds=(0, 1),
        progress=False,
        scenario=CRASH,
        **kw,
    )
    log = record_steps(monkeypatch) if monkeypatch is not None else None
    tr = Trainer(spec)
    tr.run()
    return tr, log


def stored(tr: Trainer, k: int) -> dict[str, torch.Tensor]:
    """Seed row ``k``'s stored transitions in insertion order (the buffer never wrapped)."""
    b = tr.buffer
    size = int(b.sizes[k])
    assert size < b.capacity
    batch = b.gather(torch.arange(size).unsqueeze(0).expand(b.k, size))
    return {name: getattr(batch, name)[k] for name in batch._fields}


def test_shared_ddpg_stores_one_transition_per_flying_defender(tmp_path, monkeypatch):
    tr, log = run_team(tmp_path, "ddpg", monkeypatch)
    uavs = [f"defender_{j}" for j in range(N)]
    assert tr.uavs == tuple(uavs) and tr.sides == ("defender",) and tr.team
    assert tr.agent.obs_dim == rules.observation_size("defender_0", tr.cfg) == 17
    crashes = 0
    for k in range(2):
        rows = stored(tr, k)
        want = []
        for st in log:
            (at,) = np.flatnonzero(st["ids"] == k) if k in st["ids"] else (None,)
            if at is None:
                continue
            ended = st["code"][at] != RUNNING
            terminal = ended and st["code"][at] != TIMEOUT
            for u in uavs:
                if not st["fly"][u][at]:
                    continue  # a crashed defender stores nothing more
                crashed = not st["fly_after"][u][at]
                crashes += crashed
                want.append(
                    (
                        st["before"][u][at],
                        st["acts"][u][at],
                        st["reward"][u][at],
                        0.0 if terminal or crashed else 1.0,
                        st["after"][u][at],
                    )
                )
        assert len(want) == len(rows["obs"])
        for i, (o, a, r, d, nx) in enumerate(want):
            np.testing.assert_allclose(rows["obs"][i].numpy(), o, rtol=0, atol=1e-6)
            np.testing.assert_allclose(rows["action"][i].numpy(), a, rtol=0, atol=1e-6)
            assert float(rows["reward"][i]) == pytest.approx(r, abs=1e-5)
            assert float(rows["discount"][i]) == d
            np.testing.assert_allclose(rows["next_obs"][i].numpy(), nx, rtol=0, atol=1e-6)
    assert crashes >= 8  # defender_1 crashed in each of the 2 x 4 episodes
    # the crash step's reward holds the collision penalty
    rew = stored(tr, 0)
    crash_rows = (rew["discount"] == 0) & (rew["reward"] < -5)
    assert int(crash_rows.sum()) >= 4


def test_maddpg_team_stores_joint_transitions_with_own_discounts(tmp_path, monkeypatch):
    tr, log = run_team(tmp_path, "maddpg", monkeypatch)
    uavs = [f"defender_{j}" for j in range(N)]
    assert tr.sides == tuple(uavs) and tr.own_discount
    rows = stored(tr, 1)
    assert tuple(rows["discount"].shape[1:]) == (N,)
    i = 0
    saw_crashed_rows = False
    for st in log:
        if 1 not in st["ids"]:
            continue
        (at,) = np.flatnonzero(st["ids"] == 1)
        ended = st["code"][at] != RUNNING
        terminal = ended and st["code"][at] != TIMEOUT
        for j, u in enumerate(uavs):
            flying = st["fly"][u][at]
            crashed = flying and not st["fly_after"][u][at]
            want_a = st["acts"][u][at] if flying else np.zeros(2)
            np.testing.assert_allclose(rows["action"][i, j].numpy(), want_a, atol=1e-6)
            np.testing.assert_allclose(rows["obs"][i, j].numpy(), st["before"][u][at], atol=1e-6)
            np.testing.assert_allclose(
                rows["next_obs"][i, j].numpy(), st["after"][u][at], atol=1e-6
            )
            assert float(rows["reward"][i, j]) == pytest.approx(st["reward"][u][at], abs=1e-5)
            if not flying:
                saw_crashed_rows = True
                assert float(rows["reward"][i, j]) == 0.0
            # absorbing once crashed: discount 0 from the crash step on
            want_d = 0.0 if terminal or crashed or not flying else 1.0
            assert float(rows["discount"][i, j]) == want_d
        i += 1
    assert i == len(rows["obs"]) and saw_crashed_rows
    # the team's policies: one file per defender, loaded as a TeamPolicy
    team = load_policy(tmp_path / "seed_1")
    assert isinstance(team, TeamPolicy) and list(team) == uavs
    assert all(p.side == "defender" and p.meta["uav"] == u for u, p in team.items())
    assert len({p.param_hash() for p in team.values()}) == N  # three different actors


def test_a_team_starts_as_the_one_defender_policy_flies(tmp_path):
    one = Actor(11, 2, (128, 64))
    torch.nn.init.normal_(one.net[0].weight)
    wide = widen_inputs(one, 17)
    x = torch.randn(64, 17)
    torch.testing.assert_close(wide(x), one(x[:, :11]), rtol=0, atol=0)
    with pytest.raises(ShapeMismatchError, match="fewer inputs"):
        widen_inputs(wide, 11)
    # through the trainer: a stage-2 policy of one defender starts the team, no update yet
    from uavmj.agents.policy import export_policy
    from uavmj.sim.config import config_to_dict

    src = export_policy(
        tmp_path / "one.pt",
        one,
        side="defender",
        stage="stage2",
        algo="ddpg",
        config=config_to_dict(Config()),
        episodes=0,
    )
    for algo in ("ddpg", "maddpg"):
        cfg = team_cfg(learning_starts=10**6, buffer_size=10**6 + 1, episodes=1)
        run_team(tmp_path / algo, algo, config=cfg, init_actor=str(src))
        files = ["policy.pt"] if algo == "ddpg" else [f"policy_defender_{j}.pt" for j in range(N)]
        for f in files:
            p = load_policy(tmp_path / algo / "seed_0" / f)
            obs = np.random.default_rng(0).normal(size=(32, 17)).astype(np.float32)
            np.testing.assert_allclose(
                p(obs), one(torch.from_numpy(obs[:, :11])).detach().numpy(), atol=1e-6
            )


def test_a_stopped_team_run_resumes_bit_for_bit(tmp_path):
    for algo in ("ddpg", "maddpg"):
        run_team(tmp_path / algo / "whole", algo)
        run_team(tmp_path / algo / "parts", algo, stop_after=2)
        run_team(tmp_path / algo / "parts", algo, resume=True)
        for k in (0, 1):
            a = (tmp_path / algo / "whole" / f"seed_{k}" / "episodes.csv").read_text()
            b = (tmp_path / algo / "parts" / f"seed_{k}" / "episodes.csv").read_text()
            strip = lambda t: [r.rsplit(",", 1)[0] for r in t.splitlines()]  # noqa: E731 wall_s
            assert strip(a) == strip(b)


def test_team_algorithms_are_validated():
    one = Config()
    with pytest.raises(ValueError, match="maddpg trains the duel"):
        RunSpec(stage="stage2", out="x", config=one, algo="maddpg").validate()
    with pytest.raises(ValueError, match="maddpg trains the duel"):
        RunSpec(stage="stage3", out="x", config=team_cfg(), algo="maddpg").validate()
    RunSpec(stage="stage4", out="x", config=team_cfg(), algo="maddpg").validate()
    no_team = replace(team_cfg(), defender={"team_obs": False})
    RunSpec(stage="stage2", out="x", config=no_team, algo="maddpg").validate()


class _Fixed:
    """A frozen 'policy' returning a constant action, with the length it reads."""

    def __init__(self, value, obs_dim=17):
        self.value, self.obs_dim, self.calls = float(value), obs_dim, []

    def __call__(self, obs):
        self.calls.append(np.array(obs))
        return np.full((len(obs), 2), self.value)


def test_a_team_mapping_flies_each_defender_with_its_member():
    cfg = team_cfg()
    members = {f"defender_{j}": _Fixed(0.1 * j) for j in range(N)}
    task = make_task("stage3", config=cfg, opponent=members)
    assert task.opponents == members
    with pytest.raises(ValueError, match=r"defender\.count = 3"):
        make_task("stage3", config=cfg, opponent={"defender_0": members["defender_0"]})
    env = BatchEnv("stage3", 4, config=cfg, opponent=members)
    env.reset()
    env.step_compact(np.zeros((4, 2)))
    for m in members.values():
        assert len(m.calls) == 1 and m.calls[0].shape == (4, 17)  # its own rows, all 17 numbers
    # a one-defender policy keeps flying a team, a team of the wrong size is refused
    with pytest.raises(PolicyError, match="a team of 2 defenders"):
        resolve_policy(TeamPolicy(dict(list(members.items())[:2])), "defender", cfg)


def test_per_seed_opponents_fly_each_seed_own_actor_on_every_defender():
    actors = [Actor(17, 2, (8,)) for _ in range(3)]
    from uavmj.agents.stacked import StackedPolicy

    class _T:  # the trainer's part _SeedRows reads
        class env:
            active_ids = np.array([2, 0])

    call = _SeedRows(StackedPolicy(actors), _T)
    assert call.obs_dim == 17
    obs = np.random.default_rng(1).normal(size=(3 * 2, 17)).astype(np.float32)  # 3 defenders
    got = call(obs)
    for b in range(3):
        for r, seed_row in enumerate((2, 0)):
            want = actors[seed_row](torch.from_numpy(obs[2 * b + r])).detach().numpy()
            np.testing.assert_allclose(got[2 * b + r], want, atol=1e-6)


def test_evaluating_a_team_run_uses_its_selection_layouts(tmp_path):
    """The trainer's noise-free evaluations of a team: the defender's win rate of its actor
    on the selection layouts, as run_episodes computes it from the exported policy."""
    from uavmj.sim.layouts import selection_scenario

    cfg = team_cfg(episodes=2)
    tr, _ = run_team(tmp_path, "ddpg", config=cfg, eval_every=2, eval_episodes=12)
    pol = load_policy(tmp_path / "seed_0" / "policy.pt")
    res = run_episodes(
        "stage2",
        {"defender": pol},
        12,
        model=None,
        config=cfg,
        progress=False,
        scenarios=[selection_scenario(cfg, tr.spec.eval_seed, e) for e in range(12)],
    )
    import csv

    row = list(csv.DictReader(open(tmp_path / "seed_0" / "evals.csv")))[-1]
    wins = sum(res["outcomes"][o] for o in tr.stage.wins)
    assert float(row["win_rate"]) == pytest.approx(wins / 12)
    assert int(row["intercepted"]) == res["outcomes"]["intercepted"]

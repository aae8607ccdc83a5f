"""K independent DDPG / MADDPG learners as one set of stacked weights, for K-seed training.

Every network, optimiser state and replay buffer of ``K`` seeds lives in one tensor with a leading
*member* axis: ``M = K`` members for DDPG (one learner per seed) and ``M = n K`` for MADDPG with
``n`` agents (one learner per seed and agent, member ``m = n k + i`` for agent ``i`` of seed ``k``;
the duel has ``n = 2``, attacker and defender). A linear layer is ``torch.baddbmm(b, x, W)``
with ``W (M, in, out)``, ``b (M, 1, out)``, ``x (M, B, in)``, so one update of all members costs
a handful of batched matrix products instead of ``K`` Python updates
(``benchmarks/bench_train.py`` measures it against :class:`uavmj.agents.ddpg.DDPG`).

The members never mix:

- initialisation: seed ``k``'s networks are those of the eager :class:`DDPG` / :class:`MADDPG`
  built right after ``torch.manual_seed(k)`` (as ``training.py`` builds them), copied in, so a
  seed's start does not depend on which other seeds share the stack;
- losses are per member, ``(M,)``, and their *sum* is differentiated: member ``m``'s gradient is
  exactly its own loss's gradient;
- :class:`SeedAdam` keeps Adam's moments per element (as any Adam) and its step count per member,
  so a seed whose buffer fills later starts with a fresh bias correction, exactly as an eager
  learner would; a member that has not started gets a zero gradient and, with zero moments,
  Adam moves it by exactly 0;
- an update of only some ready seeds (the others idle or not started) runs on their members
  gathered into a sub-stack (padded to 2 seeds) and scatters the gradients back: bit for bit
  the whole-stack update (``tests/test_stacked.py``), at a cost that follows the ready seeds;
- :class:`StackedReplay` draws seed ``k``'s minibatch indices from a counter-based generator keyed
  by ``SeedSequence([k, 2])`` and by how many indices seed ``k`` itself has drawn.

The agents of one seed (MADDPG) do not mix either, within an update: agent ``i``'s losses read
its own networks, the batch and the target actions of all agents (computed before any step), as
in the eager :class:`MADDPG`.

Numerics (``tests/test_stacked.py``, ``tests/test_team_learners.py``, torch 2.13 CPU with MKL):
a 1-seed stack with the fused Adam reproduces the eager :class:`DDPG` updates bit for bit, and
the eager :class:`MADDPG` ones (the duel or a team) to float32 rounding, not bit for bit on an
AVX-512 machine (about 1e-7 after a few updates): a MADDPG stack has ``n >= 2`` members, and the
critic's 64 -> 1 layer as a ``bmm`` of several members rounds differently from the eager
``addmm``, which the 1-member ``bmm`` matches. A seed's trajectory is bitwise the same in any
stack of the same size, whatever the other seeds and its position (teams included).
Across stack sizes it may differ in the last bits: torch's fused CPU Adam treats a tensor's
elements in blocks whose rounding depends on the tensor's length, and the output biases hold
only ``act_dim`` and 1 numbers per member (2 groups of 8 equal 1 stack of 16 bitwise; 2 x 2 and
1 x 4 do not, docs/design.md §10); a 1-member stack also differs in the last bit of the critic's
64 -> 1 layer from a member of a larger one (the same ``bmm`` paths).

:class:`StackedDDPG` and :class:`StackedMADDPG` share everything in :class:`_StackedLearner` and
differ only in ``_critic_loss`` / ``_actor_loss`` (own obs and action vs. every agent's), as
``ddpg.py`` and ``maddpg.py`` do. Hyperparameters come from :class:`DDPGConfig`; the episode loop
that fills :class:`StackedReplay` and calls :meth:`~_StackedLearner.update` every env step (and
:meth:`~_StackedLearner.update_targets` every ``cfg.target_update_every``) lives elsewhere.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence

import numpy as np
import torch
from torch import nn

from uavmj.agents.buffer import Batch
from uavmj.agents.ddpg import DDPG
from uavmj.agents.maddpg import MADDPG, SIDES, check_sides
from uavmj.agents.networks import Actor, Critic
from uavmj.sim.config import DDPGConfig

__all__ = [
    "OPTIMIZERS",
    "SeedAdam",
    "StackedActor",
    "StackedCritic",
    "StackedDDPG",
    "StackedMADDPG",
    "StackedMLP",
    "StackedPolicy",
    "StackedReplay",
]

#: :class:`SeedAdam` implementations: torch's fused CPU kernel, or ``torch._foreach_*`` ops
OPTIMIZERS = ("fused", "foreach")


# ------------------------------------------------------------------------------------ networks
class StackedMLP(nn.Module):
    """``n`` independent MLPs ``sizes[0] -> ... -> sizes[-1]`` (ReLU between layers).

    Weights are ``(n, in, out)``, biases ``(n, 1, out)``;
    ``forward``: ``(n, B, in) -> (n, B, out)``.
    """

    def __init__(self, n: int, sizes: Sequence[int]) -> None:
        super().__init__()
        self.n, self.sizes = int(n), tuple(int(s) for s in sizes)
        pairs = list(zip(self.sizes[:-1], self.sizes[1:], strict=True))
        self.weights = nn.ParameterList(nn.Parameter(torch.zeros(n, i, o)) for i, o in pairs)
        self.biases = nn.ParameterList(nn.Parameter(torch.zeros(n, 1, o)) for _, o in pairs)
        self._layers = tuple(zip(self.weights, self.biases, strict=True))  # no module lookups
        #: member indices ``(n',)`` the forward pass runs on (a gathered sub-stack), or None
        self.select: torch.Tensor | None = None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        last = len(self._layers) - 1
        sel = self.select
        for i, (w, b) in enumerate(self._layers):
            if sel is not None:
                w, b = w.index_select(0, sel), b.index_select(0, sel)
            x = torch.baddbmm(b, x, w)
            if i < last:
                x = torch.relu(x)
        return x

    @torch.no_grad()
    def load_member(self, m: int, net: nn.Sequential) -> None:
        """Copy the eager ``net`` (``mlp(sizes)``: ``nn.Linear`` layers) into member ``m``."""
        linears = [layer for layer in net if isinstance(layer, nn.Linear)]
        for (w, b), lin in zip(self._layers, linears, strict=True):
            w[m].copy_(lin.weight.T)
            b[m, 0].copy_(lin.bias)

    @torch.no_grad()
    def store_member(self, m: int, net: nn.Sequential) -> None:
        """Copy member ``m`` into the eager ``net`` (the inverse of :meth:`load_member`)."""
        linears = [layer for layer in net if isinstance(layer, nn.Linear)]
        for (w, b), lin in zip(self._layers, linears, strict=True):
            lin.weight.copy_(w[m].T)
            lin.bias.copy_(b[m, 0])


class StackedActor(StackedMLP):
    """``n`` actors ``mu(s)``: ``(n, B, obs_dim) -> (n, B, act_dim)`` in [-1, 1] (tanh)."""

    def __init__(self, n: int, obs_dim: int, act_dim: int, hidden: Sequence[int]) -> None:
        super().__init__(n, [obs_dim, *hidden, act_dim])
        self.obs_dim, self.act_dim, self.hidden = int(obs_dim), int(act_dim), tuple(hidden)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(super().forward(obs))


class StackedCritic(StackedMLP):
    """``n`` critics ``Q(s, a)``: ``(n, B, obs_dim), (n, B, act_dim) -> (n, B)``."""

    def __init__(self, n: int, obs_dim: int, act_dim: int, hidden: Sequence[int]) -> None:
        super().__init__(n, [obs_dim + act_dim, *hidden, 1])
        self.obs_dim, self.act_dim, self.hidden = int(obs_dim), int(act_dim), tuple(hidden)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return super().forward(torch.cat([obs, action], dim=-1)).squeeze(-1)


# ----------------------------------------------------------------------------------- optimiser
class SeedAdam:
    """Adam (no weight decay) over stacked parameters ``(M, ...)`` with one step count per member.

    ``step(grads, active)`` moves only the ``active`` members, each with the bias corrections of
    its *own* step count ``t`` (``bc_i = 1 - b_i^t``): a seed that starts learning later starts
    like a fresh eager Adam. The step counts live on the host (``(M,)`` NumPy), so nothing syncs.

    - ``fused=True``: torch's fused CPU Adam kernel (``torch._fused_adam_``, what
      ``torch.optim.Adam(fused=True)`` calls), on runs of consecutive active members with equal
      step counts. In lockstep training that is one run (the whole tensors, no slicing); while
      seeds are staggered it is a few ``[lo:hi]`` views per tensor (worst case, every member at
      its own count: ``benchmarks/bench_train.py`` measured K=16 about 7% slower).
    - ``fused=False``: the same arithmetic in ``torch._foreach_*`` ops with ``(M, 1, 1)`` factors:
      ``m <- lerp(m, g, a (1 - b1))``, ``v <- (1 - a (1 - b2)) v + (1 - b2) g^2``,
      ``p <- p - a (lr / bc1) m / (sqrt(v) / sqrt(bc2) + eps)`` with ``a`` the 0/1 mask (an
      inactive member's gradient is 0 here, as the learners mask its loss).
    """

    def __init__(
        self,
        params: Sequence[torch.Tensor],
        lr: float,
        members: int,
        *,
        fused: bool = True,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
    ) -> None:
        self.params = list(params)
        if any(p.shape[0] != members for p in self.params):
            raise ValueError(f"every parameter needs a leading member axis of {members}")
        self.lr, self.betas, self.eps, self.members = float(lr), betas, float(eps), int(members)
        self.fused = bool(fused)
        self.exp_avg = [torch.zeros_like(p) for p in self.params]
        self.exp_avg_sq = [torch.zeros_like(p) for p in self.params]
        self.steps = np.zeros(members, np.int64)  # Adam steps taken, per member
        self._shape = (members,) + (1,) * (self.params[0].dim() - 1)
        self._views_runs: list[tuple[int, int]] = []  # the runs ``_views`` were sliced for
        self._views: tuple[list[torch.Tensor], ...] = ()

    def _runs(self, active: np.ndarray) -> list[tuple[int, int]]:
        """``[lo, hi)`` runs of consecutive active members sharing one step count."""
        key = np.where(active, self.steps, -1)
        cuts = np.flatnonzero(np.diff(key)) + 1
        bounds = [0, *cuts.tolist(), self.members]
        return [(lo, hi) for lo, hi in zip(bounds[:-1], bounds[1:], strict=True) if key[lo] >= 0]

    @torch.no_grad()
    def step(self, grads: Sequence[torch.Tensor], active: np.ndarray) -> None:
        """One Adam step of the ``active (M,)`` (bool) members; ``grads`` match ``params``."""
        active = np.asarray(active, bool)
        self.steps += active
        if self.fused:
            self._fused_step(grads, active)
        else:
            self._foreach_step(grads, active)

    def _fused_step(self, grads: Sequence[torch.Tensor], active: np.ndarray) -> None:
        b1, b2 = self.betas
        grads = [g if g.is_contiguous() else g.contiguous() for g in grads]  # the kernel needs it
        runs = self._runs(active)
        n = len(self.params)
        if runs == [(0, self.members)]:  # lockstep: the whole tensors
            params, exp_avg, exp_avg_sq = self.params, self.exp_avg, self.exp_avg_sq
            steps = [torch.tensor(float(self.steps[0]))] * n
        else:  # views per run; the state's views are kept while the runs stay the same
            if runs != self._views_runs:
                own = (self.params, self.exp_avg, self.exp_avg_sq)
                self._views = tuple([x[lo:hi] for lo, hi in runs for x in xs] for xs in own)
                self._views_runs = runs
            params, exp_avg, exp_avg_sq = self._views
            grads = [g[lo:hi] for lo, hi in runs for g in grads]
            steps = [t for lo, _ in runs for t in [torch.tensor(float(self.steps[lo]))] * n]
        if not steps:
            return
        torch._fused_adam_(
            params,
            grads,
            exp_avg,
            exp_avg_sq,
            [],
            steps,
            lr=self.lr,
            beta1=b1,
            beta2=b2,
            weight_decay=0.0,
            eps=self.eps,
            amsgrad=False,
            maximize=False,
        )

    def _foreach_step(self, grads: Sequence[torch.Tensor], active: np.ndarray) -> None:
        b1, b2 = self.betas
        a = active.astype(np.float64)
        t = np.maximum(self.steps, 1)  # a member that never stepped has m = v = 0 anyway

        def factor(x: np.ndarray) -> list[torch.Tensor]:
            f = torch.from_numpy(x.astype(np.float32)).view(self._shape)
            return [f] * len(self.params)

        torch._foreach_lerp_(self.exp_avg, grads, factor(a * (1.0 - b1)))
        torch._foreach_mul_(self.exp_avg_sq, factor(1.0 - a * (1.0 - b2)))
        torch._foreach_addcmul_(self.exp_avg_sq, grads, grads, 1.0 - b2)
        denom = torch._foreach_sqrt(self.exp_avg_sq)
        torch._foreach_div_(denom, factor(np.sqrt(1.0 - b2**t)))
        torch._foreach_add_(denom, self.eps)
        delta = torch._foreach_mul(self.exp_avg, factor(a * self.lr / (1.0 - b1**t)))
        torch._foreach_div_(delta, denom)
        torch._foreach_sub_(self.params, delta)

    def state_dict(self) -> dict:
        return {
            "exp_avg": self.exp_avg,
            "exp_avg_sq": self.exp_avg_sq,
            "steps": torch.from_numpy(self.steps.copy()),
        }

    def load_state_dict(self, state: dict) -> None:
        saved = state["exp_avg"] + state["exp_avg_sq"]
        with torch.no_grad():
            for dst, src in zip(self.exp_avg + self.exp_avg_sq, saved, strict=True):
                dst.copy_(src)
        self.steps = state["steps"].numpy().copy()


# -------------------------------------------------------------------------------------- replay
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1, _MIX2 = np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB)


def splitmix64(key: np.ndarray, counter: np.ndarray) -> np.ndarray:
    """Output ``counter + 1`` of SplitMix64 started at state ``key`` (uint64, broadcast)."""
    z = key + (counter + np.uint64(1)) * _GOLDEN
    z = (z ^ (z >> np.uint64(30))) * _MIX1
    z = (z ^ (z >> np.uint64(27))) * _MIX2
    return z ^ (z >> np.uint64(31))


class StackedReplay:
    """``K`` ring buffers of ``capacity`` transitions in one ``(K, capacity, F)`` float32 tensor.

    Each row packs ``obs, action, reward, discount, next_obs`` (flattened, in that order), so one
    ``index_select`` gathers a whole ``(K, B)`` minibatch. Sizes and insert positions are per seed
    (``(K,)`` NumPy arrays); seed ``k``'s indices are SplitMix64 outputs keyed by
    ``SeedSequence([seeds[k], 2])`` at seed ``k``'s own draw counter, which advances only when
    seed ``k`` is active, so its samples never depend on the other seeds.

    Args:
        seeds: one per buffer.
        capacity: transitions kept per seed (``cfg.buffer_size``).
        obs_shape, action_shape, reward_shape: one transition's shapes, as in
            :class:`uavmj.agents.buffer.ReplayBuffer` (MADDPG with ``n`` agents:
            ``(n, obs_dim)``, ``(n, act_dim)``, ``(n,)``).
        discount_shape: ``()`` (default): one discount per transition, shared by its agents;
            ``(n,)``: one per agent (an agent out of the episode has 0 while the others go on).
        learning_starts: a seed is :attr:`ready` once it holds this many transitions (clamped to
            ``[1, capacity]``, as in ``training.py``: the paper's "buffer full" by default).
    """

    def __init__(
        self,
        seeds: Sequence[int],
        capacity: int,
        obs_shape: tuple[int, ...],
        action_shape: tuple[int, ...],
        *,
        reward_shape: tuple[int, ...] = (),
        discount_shape: tuple[int, ...] = (),
        learning_starts: int | None = None,
    ) -> None:
        if capacity < 1:
            raise ValueError(f"capacity = {capacity} must be at least 1")
        self.seeds = tuple(int(s) for s in seeds)
        self.k, self.capacity = len(self.seeds), int(capacity)
        self.shapes = {
            "obs": tuple(obs_shape),
            "action": tuple(action_shape),
            "reward": tuple(reward_shape),
            "discount": tuple(discount_shape),
            "next_obs": tuple(obs_shape),
        }
        widths = [int(np.prod(s, dtype=np.int64)) for s in self.shapes.values()]
        self._slices = dict(zip(self.shapes, np.cumsum([0, *widths]).tolist(), strict=False))
        self.width = sum(widths)
        self._width = dict(zip(self.shapes, widths, strict=True))
        self._data = torch.zeros(self.k, self.capacity, self.width)
        self._next = np.zeros(self.k, np.int64)
        self._size = np.zeros(self.k, np.int64)
        starts = self.capacity if learning_starts is None else learning_starts
        self.learning_starts = max(min(int(starts), self.capacity), 1)
        self._key = np.array(
            [np.random.SeedSequence([s, 2]).generate_state(1, np.uint64)[0] for s in self.seeds],
            dtype=np.uint64,
        )
        self._drawn = np.zeros(self.k, np.uint64)  # indices drawn so far, per seed
        self._row_base = torch.arange(self.k).unsqueeze(1) * self.capacity  # (K, 1)

    @property
    def sizes(self) -> np.ndarray:
        """``(K,)`` transitions stored per seed."""
        return self._size.copy()

    @property
    def ready(self) -> np.ndarray:
        """``(K,)`` bool: seeds holding at least ``learning_starts`` transitions (learning)."""
        return self._size >= self.learning_starts

    def add(self, obs, action, reward, discount, next_obs, mask: np.ndarray | None = None) -> None:
        """Store one transition per seed: arrays ``(K, *shape)``, the discount
        ``(K, *discount_shape)``; ``mask (K,)`` picks seeds."""
        k = self.k
        row = np.concatenate(
            [np.reshape(np.asarray(x, np.float32), (k, -1)) for x in (obs, action, reward)]
            + [np.reshape(np.asarray(discount, np.float32), (k, self._width["discount"]))]
            + [np.reshape(np.asarray(next_obs, np.float32), (k, -1))],
            axis=1,
        )
        if row.shape[1] != self.width:
            raise ValueError(f"a transition has {row.shape[1]} numbers, this buffer {self.width}")
        ks = np.arange(k) if mask is None else np.flatnonzero(mask)
        pos = self._next[ks]
        self._data[torch.from_numpy(ks), torch.from_numpy(pos)] = torch.from_numpy(row[ks])
        self._next[ks] = (pos + 1) % self.capacity
        self._size[ks] = np.minimum(self._size[ks] + 1, self.capacity)

    def indices(self, batch_size: int, active: np.ndarray | None = None) -> np.ndarray:
        """``(K, batch_size)`` int64 row indices, uniform over each seed's stored transitions.

        Only ``active`` seeds (default: :attr:`ready`) advance their draw counter; inactive
        seeds get indices too (into whatever they hold), for a loss that is masked anyway.
        """
        active = self.ready if active is None else np.asarray(active, bool)
        counter = self._drawn[:, None] + np.arange(batch_size, dtype=np.uint64)
        z = splitmix64(self._key[:, None], counter)
        idx = z % np.maximum(self._size, 1).astype(np.uint64)[:, None]
        self._drawn += active.astype(np.uint64) * np.uint64(batch_size)
        return idx.astype(np.int64)

    def gather(self, idx: np.ndarray | torch.Tensor) -> Batch:
        """The transitions at ``idx (K, B)`` as a :class:`Batch` of ``(K, B, *shape)`` tensors."""
        idx = torch.as_tensor(idx, dtype=torch.int64)
        k, b = idx.shape
        rows = self._data.view(-1, self.width).index_select(0, (idx + self._row_base).view(-1))
        rows = rows.view(k, b, self.width)
        out = {}
        for name, shape in self.shapes.items():
            lo = self._slices[name]
            out[name] = rows[..., lo : lo + self._width[name]].reshape(k, b, *shape)
        return Batch(**out)

    def sample(self, batch_size: int, active: np.ndarray | None = None) -> Batch:
        """``batch_size`` transitions per seed, ``(K, batch_size, *shape)``; see :meth:`indices`."""
        return self.gather(self.indices(batch_size, active))

    def state_dict(self) -> dict:
        """Contents ``(K, capacity, F)``, write positions, sizes and draw counters (checkpoints)."""
        return {
            "seeds": list(self.seeds),
            "data": self._data,
            "next": torch.from_numpy(self._next.copy()),
            "size": torch.from_numpy(self._size.copy()),
            "drawn": torch.from_numpy(self._drawn.astype(np.int64)),
        }

    def load_state_dict(
        self, state: dict, rows: Sequence[int] | None = None, *, draws: bool = True
    ) -> None:
        """Restore :meth:`state_dict`; ``rows[k]`` picks the saved seed row of buffer ``k``
        (default: the same seeds in the same order); ``draws=False`` keeps this buffer's own
        draw counters (fine-tuning continues the transitions, not the sampling stream)."""
        if rows is None:
            if list(state["seeds"]) != list(self.seeds):
                raise ValueError(f"replay of seeds {state['seeds']}, this one {list(self.seeds)}")
            rows = list(range(self.k))
        data = state["data"]
        if tuple(data.shape[1:]) != (self.capacity, self.width):
            raise ValueError(
                f"replay of {data.shape[1]} x {data.shape[2]} (capacity x numbers), this one "
                f"{self.capacity} x {self.width}"
            )
        idx = torch.as_tensor(list(rows), dtype=torch.int64)
        self._data.copy_(data.index_select(0, idx))
        self._next = state["next"].numpy()[list(rows)].copy()
        self._size = state["size"].numpy()[list(rows)].copy()
        if draws:
            self._drawn = state["drawn"].numpy()[list(rows)].astype(np.uint64)


# ------------------------------------------------------------------------------------ learners
class _StackedLearner:
    """What :class:`StackedDDPG` and :class:`StackedMADDPG` share: all but the two losses.

    ``n = len(sides)`` learners per seed (1 for DDPG, ``n`` agents for MADDPG: 2 in the duel)
    make ``M = K n`` members. A subclass sets ``sides`` (class or instance attribute) before
    calling ``__init__``.
    """

    algo = ""
    sides: tuple[str, ...] = ("",)

    def __init__(
        self,
        seeds: Sequence[int],
        eager: list,
        actor_nets: Callable[[object], list[Actor]],
        critic_nets: Callable[[object], list[Critic]],
        cfg: DDPGConfig,
        optimizer: str,
    ) -> None:
        self.cfg = cfg
        self.seeds = tuple(int(s) for s in seeds)
        self.k = len(self.seeds)
        self.members = self.k * len(self.sides)
        a0, c0 = actor_nets(eager[0])[0], critic_nets(eager[0])[0]
        self.obs_dim, self.act_dim = a0.obs_dim, a0.act_dim
        self.actor = StackedActor(self.members, a0.obs_dim, a0.act_dim, a0.hidden)
        self.critic = StackedCritic(self.members, c0.obs_dim, c0.act_dim, c0.hidden)
        for k, agent in enumerate(eager):
            for i, (a, c) in enumerate(zip(actor_nets(agent), critic_nets(agent), strict=True)):
                self.actor.load_member(k * len(self.sides) + i, a.net)
                self.critic.load_member(k * len(self.sides) + i, c.net)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.actor_params = list(self.actor.parameters())
        self.critic_params = list(self.critic.parameters())
        self._online = self.actor_params + self.critic_params
        self._targets = list(self.actor_target.parameters()) + list(self.critic_target.parameters())
        if optimizer not in OPTIMIZERS:
            raise ValueError(f"optimizer = {optimizer!r}: one of {OPTIMIZERS}")
        fused = optimizer == "fused"
        self.optimizer = optimizer
        self.actor_opt = SeedAdam(self.actor_params, cfg.actor_lr, self.members, fused=fused)
        self.critic_opt = SeedAdam(self.critic_params, cfg.critic_lr, self.members, fused=fused)
        self.updates = np.zeros(self.k, np.int64)  # (K,) updates each seed has taken
        n = len(self.sides)
        self._act_shape = (self.k, n, self.act_dim) if n > 1 else (self.k, self.act_dim)

    # the two methods each algorithm defines: per-member losses (M,) on a (K, B, ...) batch
    def _critic_loss(self, batch: Batch) -> torch.Tensor:
        raise NotImplementedError

    def _actor_loss(self, batch: Batch) -> torch.Tensor:
        raise NotImplementedError

    def _member_mask(self, ready: np.ndarray | None) -> np.ndarray:
        """``(K,)`` bool per seed -> ``(M,)`` bool per member (all ``True`` for ``None``)."""
        if ready is None:
            return np.ones(self.members, bool)
        ready = np.asarray(ready, bool)
        if ready.shape != (self.k,):
            raise ValueError(f"ready mask of shape {ready.shape}, need ({self.k},)")
        return np.repeat(ready, len(self.sides))

    def update(self, batch: Batch, ready: np.ndarray | None = None) -> dict[str, torch.Tensor]:
        """One critic and one actor step for every ready seed (default: all) on ``batch``.

        Seeds not ``ready`` contribute nothing and stay exactly as they are. Returns the
        per-seed losses, ``(K,)`` for DDPG and ``(K, n)`` for MADDPG, as tensors (no sync: check
        them with ``torch.isfinite`` when logging).
        """
        active = self._member_mask(ready)
        seeds = self._sub_stack(ready)
        nets = (self.actor, self.critic, self.actor_target, self.critic_target)
        if seeds is not None:  # compute on the ready seeds' members only (a gathered sub-stack)
            n = len(self.sides)
            members = (seeds[:, None] * n + np.arange(n)).reshape(-1)
            sel = torch.from_numpy(members)
            for net in nets:
                net.select = sel
            rows = torch.from_numpy(seeds)
            batch = Batch(*(t.index_select(0, rows) for t in batch))
            weight = torch.from_numpy(active[members].astype(np.float32))
        else:
            weight = torch.from_numpy(active.astype(np.float32))  # (M,) 0/1 on each loss
        try:
            critic_loss = self._critic_loss(batch)
            grads = torch.autograd.grad((critic_loss * weight).sum(), self.critic_params)
            self.critic_opt.step(grads, active)

            actor_loss = self._actor_loss(batch)
            grads = torch.autograd.grad((actor_loss * weight).sum(), self.actor_params)
            self.actor_opt.step(grads, active)
        finally:
            for net in nets:
                net.select = None

        self.updates += 1 if ready is None else np.asarray(ready, np.int64)
        shape = (self.k,) if len(self.sides) == 1 else (self.k, len(self.sides))
        losses = {"critic_loss": critic_loss.detach(), "actor_loss": actor_loss.detach()}
        if seeds is not None:  # back to every seed's row (0 for the seeds not updated)
            for key, v in losses.items():
                full = torch.zeros(self.members)
                full[torch.from_numpy(members)] = v
                losses[key] = full
        return {key: v.view(shape) for key, v in losses.items()}

    def _sub_stack(self, ready: np.ndarray | None) -> np.ndarray | None:
        """The seed rows an update computes on when only some seeds are ready: the ready ones,
        padded to 2 (a 1-member stack rounds differently, see the module docstring); None:
        the whole stack (every seed ready, or too few seeds to gain)."""
        if ready is None:
            return None
        on = np.flatnonzero(np.asarray(ready, bool))
        if len(on) == 0 or len(on) >= self.k - 1 or self.k < 3:
            return None
        if len(on) == 1:  # pad with another seed, whose loss weight is 0
            other = 0 if on[0] != 0 else 1
            on = np.sort(np.array([on[0], other]))
        return on.astype(np.int64)

    @torch.no_grad()
    def update_targets(self, ready: np.ndarray | None = None) -> None:
        """Soft update (eq. 18) with ``cfg.tau`` of the ``ready`` seeds' targets (default: all).

        A seed that has not started learning has ``target == online``, which a soft update
        leaves bit for bit, so the mask only matters when seeds count env steps differently.
        """
        tau = self.cfg.tau
        if ready is None:
            torch._foreach_lerp_(self._targets, self._online, tau)
        else:
            w = torch.from_numpy(self._member_mask(ready) * np.float32(tau)).view(-1, 1, 1)
            torch._foreach_lerp_(self._targets, self._online, [w] * len(self._online))

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        """Every seed's deterministic actions, float32.

        DDPG: ``(K, obs_dim) -> (K, act_dim)``, or ``(K, N, obs_dim) -> (K, N, act_dim)``: seed
        ``k``'s one actor on each of ``N`` rows (shared parameters, e.g. N defenders flown by one
        policy). MADDPG: ``(K, n, obs_dim) -> (K, n, act_dim)``, agent ``i``'s own actor on
        row ``i``.
        """
        x = torch.as_tensor(obs, dtype=torch.float32)
        if x.dim() == 3 and self.members == self.k:  # DDPG, N rows per seed
            if x.shape[0] != self.k or x.shape[2] != self.obs_dim:
                need = f"({self.k}, {self.obs_dim}) or ({self.k}, N, {self.obs_dim})"
                raise ValueError(f"act on observations of shape {tuple(x.shape)}, need {need}")
            return self.actor(x).numpy()
        mu = self.actor(x.reshape(self.members, 1, self.obs_dim))
        return mu.reshape(self._act_shape).numpy()

    def export_actor(self, k: int, side: str = "") -> Actor:
        """An eager :class:`Actor` holding seed index ``k``'s (and ``side``'s) actor weights."""
        m = k * len(self.sides) + self.sides.index(side)
        actor = Actor(self.obs_dim, self.act_dim, self.actor.hidden)
        self.actor.store_member(m, actor.net)
        return actor

    def exported_actors(self, k: int) -> dict[str, Actor]:
        """Seed index ``k``'s actor(s) keyed by side, as ``DDPG.exported_actors`` gives them."""
        return {s: self.export_actor(k, s) for s in self.sides}

    def modules(self) -> dict[str, nn.Module]:
        return {
            "actor": self.actor,
            "critic": self.critic,
            "actor_target": self.actor_target,
            "critic_target": self.critic_target,
        }

    def state_dict(self) -> dict:
        """Networks, optimisers and the per-seed update counters."""
        return {
            "seeds": list(self.seeds),
            "nets": {k: m.state_dict() for k, m in self.modules().items()},
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "updates": torch.from_numpy(self.updates.copy()),
        }

    def load_state_dict(self, state: dict, rows: Sequence[int] | None = None) -> None:
        """Restore :meth:`state_dict`; ``rows[k]`` picks the saved seed row of seed ``k``
        (default: the same seeds in the same order), e.g. one seed of a larger group."""
        if rows is None:
            if list(state["seeds"]) != list(self.seeds):
                raise ValueError(f"checkpoint seeds {state['seeds']}, this stack {self.seeds}")
        else:
            state = _select_rows(state, list(rows), len(state["seeds"]), len(self.sides))
        for k, m in self.modules().items():
            m.load_state_dict(state["nets"][k])
        self.actor_opt.load_state_dict(state["actor_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        self.updates = state["updates"].numpy().copy()

    @torch.no_grad()
    def init_actor(self, k: int, net: nn.Sequential, side: str = "") -> None:
        """Transfer: seed index ``k``'s ``side`` actor and its target from an eager actor net."""
        m = k * len(self.sides) + self.sides.index(side)
        self.actor.load_member(m, net)
        self.actor_target.load_member(m, net)


def _select_rows(state: dict, rows: list[int], k_src: int, sides: int) -> dict:
    """The saved learner state of the seed rows ``rows`` (member axes ``k_src * sides``,
    per-seed axes ``k_src``)."""
    members = torch.as_tensor([r * sides + i for r in rows for i in range(sides)])
    per_seed = torch.as_tensor(rows)

    def take(x):
        if isinstance(x, dict):
            return {key: take(v) for key, v in x.items()}
        if isinstance(x, list):
            return [take(v) for v in x]
        if isinstance(x, torch.Tensor) and x.dim() > 0:
            if x.shape[0] == k_src * sides:
                return x.index_select(0, members)
            if x.shape[0] == k_src:
                return x.index_select(0, per_seed)
        return x

    out = take({key: v for key, v in state.items() if key not in ("seeds", "updates")})
    out["updates"] = state["updates"].index_select(0, per_seed)
    out["seeds"] = [state["seeds"][r] for r in rows]
    return out


class StackedPolicy:
    """K frozen actors (one per seed) called as one stacked batch.

    ``policy(obs, rows)``: ``obs (B, obs_dim)`` states of the worlds whose seed indices are
    ``rows (B,)`` (distinct) -> ``(B, act_dim)`` float64 actions of each row's own actor.
    """

    def __init__(self, actors: Sequence[nn.Module]) -> None:
        a0 = actors[0]
        self.k, self.obs_dim = len(actors), a0.obs_dim
        self.actor = StackedActor(self.k, a0.obs_dim, a0.act_dim, a0.hidden).requires_grad_(False)
        for k, a in enumerate(actors):
            self.actor.load_member(k, a.net)
        self._x = torch.zeros(self.k, 1, a0.obs_dim)

    @torch.no_grad()
    def __call__(self, obs: np.ndarray, rows: np.ndarray) -> np.ndarray:
        idx = torch.from_numpy(np.asarray(rows, np.int64))
        self._x[idx, 0] = torch.from_numpy(np.asarray(obs, np.float32))
        return self.actor(self._x)[idx, 0].numpy().astype(np.float64)


def _eager(seed: int, build: Callable[[], object]) -> object:
    """``build()`` right after ``torch.manual_seed(seed)``, leaving the global RNG untouched."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return build()


class StackedDDPG(_StackedLearner):
    """``K`` :class:`DDPG` learners, one per seed; batches ``(K, B, ...)`` from
    :class:`StackedReplay` with ``obs_shape = (obs_dim,)``.

    Args:
        seeds: seed ``k`` starts from ``DDPG`` built after ``torch.manual_seed(seeds[k])``.
        obs_dim, act_dim, cfg, prior: as for :class:`DDPG` (``prior``: ``(n, obs_dim) ->
            (n, act_dim)``, used when ``cfg.prior_weight > 0``).
        optimizer: one of :data:`OPTIMIZERS`.
    """

    algo = "ddpg"
    sides = ("",)

    def __init__(
        self,
        seeds: Sequence[int],
        obs_dim: int,
        act_dim: int,
        cfg: DDPGConfig,
        prior: Callable[[np.ndarray], np.ndarray] | None = None,
        *,
        optimizer: str = "fused",
    ) -> None:
        eager = [_eager(s, lambda: DDPG(obs_dim, act_dim, cfg, prior=prior)) for s in seeds]
        super().__init__(seeds, eager, lambda a: [a.actor], lambda a: [a.critic], cfg, optimizer)
        self.prior = prior

    def _critic_loss(self, batch: Batch) -> torch.Tensor:
        """``(K,)``: ``mean_B (y - Q(s, a))^2`` with ``y = r + gamma d Q'(s', mu'(s'))``."""
        with torch.no_grad():
            next_q = self.critic_target(batch.next_obs, self.actor_target(batch.next_obs))
            y = batch.reward + self.cfg.gamma * batch.discount * next_q
        q = self.critic(batch.obs, batch.action)
        return (q - y).square().mean(1)

    def _actor_loss(self, batch: Batch) -> torch.Tensor:
        """``(K,)``: ``-mean_B Q(s, mu(s))``, or the TD3+BC form with ``prior_weight > 0``."""
        mu = self.actor(batch.obs)
        q_mu = self.critic(batch.obs, mu)
        w = self.cfg.prior_weight
        if w <= 0:
            return -q_mu.mean(1)
        obs = batch.obs.reshape(-1, self.obs_dim).numpy()
        target = torch.as_tensor(self.prior(obs), dtype=mu.dtype).reshape(mu.shape)
        scale = q_mu.abs().mean(1).detach().clamp_min(1e-6)
        return -q_mu.mean(1) / scale + w * (mu - target).square().mean((1, 2))


class StackedMADDPG(_StackedLearner):
    """``K`` :class:`MADDPG` teams of ``n = len(sides)`` agents, one per seed: ``M = n K``
    members, ``m = n k + i`` for agent ``i`` of seed ``k`` (the duel: ``n = 2``, attacker and
    defender).

    Batches come from :class:`StackedReplay` with ``obs_shape = (n, obs_dim)``,
    ``action_shape = (n, act_dim)``, ``reward_shape = (n,)`` and ``discount_shape`` ``()``
    (shared, discount ``(K, B)``) or ``(n,)`` (per agent, ``(K, B, n)``). Each member's critic
    sees every agent's observation and action (``[n obs + n act, 128, 64, 1]``).

    Args:
        seeds: seed ``k`` starts from ``MADDPG(..., sides=sides)`` built after
            ``torch.manual_seed(seeds[k])``.
        obs_dim, act_dim, cfg, sides: as for :class:`MADDPG` (default: the duel's :data:`SIDES`).
        optimizer: one of :data:`OPTIMIZERS`.
    """

    algo = "maddpg"
    sides = SIDES  # the default; each instance holds its own

    def __init__(
        self,
        seeds: Sequence[int],
        obs_dim: int,
        act_dim: int,
        cfg: DDPGConfig,
        *,
        sides: Sequence[str] = SIDES,
        optimizer: str = "fused",
    ) -> None:
        self.sides = check_sides(sides)  # read by the base class
        eager = [_eager(s, lambda: MADDPG(obs_dim, act_dim, cfg, sides=self.sides)) for s in seeds]
        super().__init__(seeds, eager, lambda a: a.actors, lambda a: a.critics, cfg, optimizer)
        n = len(self.sides)
        # (1, n, 1, n, 1): agent i's actor action replaces slot i of the joint action
        self._own = torch.eye(n, dtype=torch.bool).view(1, n, 1, n, 1)

    def _per_side(self, x: torch.Tensor) -> torch.Tensor:
        """``(K, B, n, d) -> (n K, B, d)``: each member's own slice (member ``n k + i``)."""
        k, b, n, d = x.shape
        return x.transpose(1, 2).reshape(k * n, b, d)

    def _joint(self, x: torch.Tensor) -> torch.Tensor:
        """``(K, B, n, d) -> (n K, B, n d)``: every agent's slice, the same for the n members."""
        k, b, n, d = x.shape
        return x.reshape(k, 1, b, n * d).expand(k, n, b, n * d).reshape(k * n, b, n * d)

    def _critic_loss(self, batch: Batch) -> torch.Tensor:
        """``(n K,)``: ``mean_B (y_i - Q_i(s, a))^2``, ``y_i = r_i + gamma d_i Q_i'(s', mu'(s'))``
        with ``d_i`` the shared discount ``(K, B)`` or agent ``i``'s of ``(K, B, n)``."""
        k, b, n, _ = batch.obs.shape
        with torch.no_grad():
            next_act = self.actor_target(self._per_side(batch.next_obs))  # (nK, B, act)
            next_act = next_act.view(k, n, b, -1).transpose(1, 2)  # (K, B, n, act)
            next_q = self.critic_target(self._joint(batch.next_obs), self._joint(next_act))
            reward = batch.reward.transpose(1, 2).reshape(k * n, b)
            if batch.discount.dim() == 3:  # per agent, (K, B, n): member order, as the reward
                discount = batch.discount.transpose(1, 2).reshape(k * n, b)
            else:  # shared, (K, B)
                discount = batch.discount.repeat_interleave(n, dim=0)
            y = reward + self.cfg.gamma * discount * next_q
        q = self.critic(self._joint(batch.obs), self._joint(batch.action))
        return (q - y).square().mean(1)

    def _actor_loss(self, batch: Batch) -> torch.Tensor:
        """``(n K,)``: ``-mean_B Q_i(s, a with a_i replaced by mu_i(s_i))``."""
        k, b, n, _ = batch.obs.shape
        mu = self.actor(self._per_side(batch.obs)).view(k, n, b, 1, -1)  # agent i's own action
        stored = batch.action.unsqueeze(1)  # (K, 1, B, n, act)
        joint = torch.where(self._own, mu, stored).reshape(k * n, b, -1)  # (nK, B, n act)
        return -self.critic(self._joint(batch.obs), joint).mean(1)

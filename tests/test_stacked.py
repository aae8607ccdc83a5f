"""The K-seed stacked learners (agents/stacked.py) against the eager DDPG / MADDPG they stack.

Tolerances: "exact" means ``torch.equal`` (bit for bit); the eager comparisons use 1e-6 absolute
(with the fused Adam they are in fact bit-equal on this torch build; the foreach Adam rounds
differently, around 2e-9). Seed independence is bitwise between stacks of 2 or more members; a
1-member stack is not bit-equal to a member of a bigger one, because MKL takes another path for a
batch-1 ``bmm`` with one output column (the critic's last layer): 1 ulp after the first update.
All tests run on one torch thread (fast and deterministic on a loaded machine).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from stacked_helpers import max_diff, member_net, member_params, one_thread  # noqa: F401

from uavmj.agents.buffer import Batch
from uavmj.agents.ddpg import DDPG
from uavmj.agents.maddpg import MADDPG
from uavmj.agents.stacked import (
    SeedAdam,
    StackedDDPG,
    StackedMADDPG,
    StackedReplay,
)
from uavmj.sim.config import DDPGConfig

OBS, ACT, B = 11, 2, 64
CFG = DDPGConfig()


def random_batch(g: torch.Generator, k: int, side: tuple[int, ...] = ()) -> Batch:
    """A ``(k, B, *side, ...)`` batch of Gaussian observations and in-range actions."""
    return Batch(
        obs=torch.randn(k, B, *side, OBS, generator=g),
        action=torch.rand(k, B, *side, ACT, generator=g) * 2 - 1,
        reward=torch.randn(k, B, *side, generator=g),
        discount=(torch.rand(k, B, generator=g) > 0.1).float(),
        next_obs=torch.randn(k, B, *side, OBS, generator=g),
    )


# ----------------------------------------------------------------------- K=1 equals eager
def toy_prior(obs: np.ndarray) -> np.ndarray:
    return np.tanh(obs[:, :ACT]).astype(np.float32)


@pytest.mark.parametrize(
    "optimizer, prior_weight", [("fused", 0.0), ("foreach", 0.0), ("fused", 0.5)]
)
def test_k1_matches_eager_ddpg(optimizer: str, prior_weight: float) -> None:
    cfg = DDPGConfig(prior_weight=prior_weight)
    prior = toy_prior if prior_weight > 0 else None
    torch.manual_seed(7)
    eager = DDPG(OBS, ACT, cfg, prior=prior)
    stack = StackedDDPG([7], OBS, ACT, cfg, prior=prior, optimizer=optimizer)
    # the same start: seed 7's eager networks copied in
    assert max_diff(stack.export_actor(0), eager.actor) == 0.0
    assert max_diff(member_net(stack.critic, eager.critic, 0), eager.critic) == 0.0
    g = torch.Generator().manual_seed(0)
    for i in range(30):
        b = random_batch(g, 1)
        losses = eager.update(Batch(*(x[0] for x in b)))
        out = stack.update(b)
        assert out["critic_loss"].shape == (1,)
        assert abs(out["critic_loss"][0].item() - losses["critic_loss"]) <= 1e-6
        assert abs(out["actor_loss"][0].item() - losses["actor_loss"]) <= 1e-6
        if i % 10 == 9:  # the soft update, every c = 10 env steps
            eager.update_targets()
            stack.update_targets()
    assert max_diff(stack.export_actor(0), eager.actor) <= 1e-6
    assert max_diff(member_net(stack.critic, eager.critic, 0), eager.critic) <= 1e-6
    assert max_diff(member_net(stack.actor_target, eager.actor, 0), eager.actor_target) <= 1e-6
    assert max_diff(member_net(stack.critic_target, eager.critic, 0), eager.critic_target) <= 1e-6
    assert stack.updates.tolist() == [30]


def test_k1_matches_eager_maddpg() -> None:
    torch.manual_seed(5)
    eager = MADDPG(OBS, ACT, CFG)
    stack = StackedMADDPG([5], OBS, ACT, CFG)
    g = torch.Generator().manual_seed(1)
    for i in range(30):
        b = random_batch(g, 1, side=(2,))
        losses = eager.update(Batch(*(x[0] for x in b)))
        out = stack.update(b)
        assert out["critic_loss"].shape == (1, 2)
        for j, side in enumerate(("attacker", "defender")):
            assert abs(out["critic_loss"][0, j].item() - losses[f"{side}_critic_loss"]) <= 1e-6
            assert abs(out["actor_loss"][0, j].item() - losses[f"{side}_actor_loss"]) <= 1e-6
        if i % 10 == 9:
            eager.update_targets()
            stack.update_targets()
    for j, side in enumerate(("attacker", "defender")):
        assert max_diff(stack.export_actor(0, side), eager.actors[j]) <= 1e-6
        critic = member_net(stack.critic, eager.critics[j], j)
        assert max_diff(critic, eager.critics[j]) <= 1e-6
        target = member_net(stack.critic_target, eager.critics[j], j)
        assert max_diff(target, eager.critic_targets[j]) <= 1e-6
    assert set(stack.exported_actors(0)) == {"attacker", "defender"}


# ---------------------------------------------------------------------- seed independence
def seed_transitions(seed: int, n: int) -> tuple[np.ndarray, ...]:
    """``n`` synthetic transitions that depend on ``seed`` only."""
    rng = np.random.default_rng(1000 + seed)
    obs = rng.normal(size=(n, OBS)).astype(np.float32)
    act = rng.uniform(-1, 1, size=(n, ACT)).astype(np.float32)
    rew = (-np.abs(act - 0.3 * seed / 5).sum(1)).astype(np.float32)
    disc = (rng.uniform(size=n) > 0.05).astype(np.float32)
    return obs, act, rew, disc, rng.normal(size=(n, OBS)).astype(np.float32)


def train_stack(seeds: list[int], updates: int, capacity: int = 256, **kw) -> StackedDDPG:
    agent = StackedDDPG(seeds, OBS, ACT, CFG, **kw)
    buf = StackedReplay(seeds, capacity, (OBS,), (ACT,))
    data = [seed_transitions(s, capacity) for s in seeds]
    for t in range(capacity):
        buf.add(*(np.stack([d[f][t] for d in data]) for f in range(5)))
    assert buf.ready.all()
    for i in range(updates):
        agent.update(buf.sample(CFG.batch_size), buf.ready)
        if i % CFG.target_update_every == 0:
            agent.update_targets()
    return agent


@pytest.mark.parametrize("optimizer", ["fused", "foreach"])
def test_seed_independence_bitwise(optimizer: str) -> None:
    a = train_stack([0, 1, 2, 3], 200, optimizer=optimizer)
    b = train_stack([2, 3, 4, 5], 200, optimizer=optimizer)
    for seed in (2, 3):
        pa, pb = member_params(a, a.seeds.index(seed)), member_params(b, b.seeds.index(seed))
        assert all(torch.equal(x, y) for x, y in zip(pa, pb, strict=True)), f"seed {seed} differs"
    # the seeds did learn something different from each other
    assert not torch.equal(a.actor.weights[0][2], a.actor.weights[0][3])


def test_replay_samples_depend_on_own_seed_only() -> None:
    a = StackedReplay([0, 1, 2], 100, (OBS,), (ACT,), learning_starts=1)
    b = StackedReplay([2, 9], 100, (OBS,), (ACT,), learning_starts=1)
    for buf in (a, b):
        for t in range(50):
            buf.add(*(np.full((buf.k, *s), t, np.float32) for s in buf.shapes.values()))
    ia, ib = a.indices(64), b.indices(64)
    assert ia.shape == (3, 64) and np.array_equal(ia[2], ib[0])
    assert not np.array_equal(ia[0], ia[1])
    assert ia.min() >= 0 and ia.max() < 50
    batch = a.gather(ia)
    assert batch.obs.shape == (3, 64, OBS) and batch.reward.shape == (3, 64)
    assert torch.equal(batch.obs[:, :, 0], torch.from_numpy(ia).float())  # row t holds t
    # roughly uniform: every stored row of seed 0 drawn within 20 batches
    seen = np.unique(np.concatenate([a.indices(64)[0] for _ in range(20)]))
    assert len(seen) == 50


# -------------------------------------------------------------------------------- masking
def test_not_ready_seed_keeps_weights_and_starts_fresh() -> None:
    """Seeds 2 and 5 fill their buffers 7 env steps after seeds 0 and 1 (their episodes waited):
    until then they do not move at all; from then on they train exactly (bitwise) as a stack of
    seeds 2 and 5 alone that starts then, with fresh Adam bias corrections."""
    cap, late = 128, 7
    seeds, pair = [0, 1, 2, 5], [2, 5]
    data = {s: seed_transitions(s, cap) for s in seeds}
    stack = StackedDDPG(seeds, OBS, ACT, CFG)
    alone = StackedDDPG(pair, OBS, ACT, CFG)
    start = [member_params(stack, m) for m in (2, 3)]
    buf = StackedReplay(seeds, cap, (OBS,), (ACT,))
    buf2 = StackedReplay(pair, cap, (OBS,), (ACT,))
    count = dict.fromkeys(seeds, 0)

    def rows(which: list[int]) -> list[np.ndarray]:
        return [np.stack([data[s][f][count[s] % cap] for s in which]) for f in range(5)]

    for step in range(cap + late + 40):
        mask = np.array([True, True, step >= late, step >= late])
        buf.add(*rows(seeds), mask=mask)
        if step >= late:
            buf2.add(*rows(pair))
        for s, m in zip(seeds, mask, strict=True):
            count[s] += bool(m)
        ready = buf.ready
        if ready.any():
            stack.update(buf.sample(CFG.batch_size, ready), ready)
            stack.update_targets(ready)
        if buf2.ready.all():
            alone.update(buf2.sample(CFG.batch_size))
            alone.update_targets()
        if step == cap + late - 2:  # seeds 0, 1 have learnt for a while, seeds 2, 5 not yet
            assert ready.tolist() == [True, True, False, False]
            for m in (2, 3):
                now = member_params(stack, m)
                assert all(torch.equal(x, y) for x, y in zip(start[m - 2], now, strict=True))
            assert stack.critic_opt.steps.tolist() == [late, late, 0, 0]
    assert stack.updates.tolist() == [late + 41, late + 41, 41, 41]
    for m in (2, 3):
        assert not torch.equal(start[m - 2][0], member_params(stack, m)[0])
        ours, theirs = member_params(stack, m), member_params(alone, m - 2)
        assert all(torch.equal(x, y) for x, y in zip(ours, theirs, strict=True))


def test_seed_adam_runs_equal_foreach() -> None:
    """The fused kernel on staggered runs of members matches the foreach arithmetic."""
    g = torch.Generator().manual_seed(3)
    p0 = [torch.randn(5, 4, 3, generator=g), torch.randn(5, 1, 3, generator=g)]
    fused = SeedAdam([p.clone() for p in p0], 1e-2, 5, fused=True)
    each = SeedAdam([p.clone() for p in p0], 1e-2, 5, fused=False)
    for t in range(12):
        active = np.array([True, t >= 2, t >= 2, t >= 5, False])
        grads = [torch.randn(p.shape, generator=g) * torch.from_numpy(active).view(-1, 1, 1)
                 for p in p0]  # fmt: skip
        fused.step(grads, active)
        each.step(grads, active)
    assert fused.steps.tolist() == [12, 10, 10, 7, 0]
    for a, b, p in zip(fused.params, each.params, p0, strict=True):
        assert (a - b).abs().max().item() <= 1e-6
        assert torch.equal(a[4], p[4]) and torch.equal(b[4], p[4])


# ------------------------------------------------------------------------- learning smoke
def test_stacked_ddpg_learns_a_bandit() -> None:
    """One-step bandit, reward ``-|a - target_k|^2``: every seed's actor nears its own target."""
    seeds = [0, 1, 2, 3]
    targets = np.array([[0.4, -0.3], [-0.4, 0.2], [0.1, 0.4], [-0.2, -0.4]], np.float32)
    cfg = DDPGConfig(actor_lr=1e-3, critic_lr=1e-2, actor_hidden=(64,), critic_hidden=(64,))
    obs_dim, cap = 3, 2000
    agent = StackedDDPG(seeds, obs_dim, ACT, cfg)
    buf = StackedReplay(seeds, cap, (obs_dim,), (ACT,))
    rng = np.random.default_rng(0)
    obs = np.ones((4, obs_dim), np.float32)
    for _ in range(cap):
        act = rng.uniform(-1, 1, size=(4, ACT)).astype(np.float32)
        buf.add(obs, act, -np.square(act - targets).sum(1), np.zeros(4), obs)  # terminal
    error = lambda: (agent.act(obs) - targets).__abs__().max(1)  # noqa: E731
    before, first = error(), None
    for _ in range(600):
        out = agent.update(buf.sample(128))
        first = out["critic_loss"] if first is None else first
    after = error()
    assert (after < 0.2).all() and (after < before).all(), (before, after)
    assert (out["critic_loss"] < 0.2 * first).all(), (first, out["critic_loss"])


@pytest.mark.parametrize("algo", ["ddpg", "maddpg"])
def test_sub_stack_updates_of_some_ready_seeds_are_bitwise_the_full_ones(algo: str) -> None:
    """When only some seeds are ready the update runs on their gathered members (padded to 2
    seeds); every member ends bit for bit as with the update on the whole stack."""
    side = () if algo == "ddpg" else (2,)
    seeds = [2, 0, 1, 3, 4]

    def build():
        if algo == "ddpg":
            return StackedDDPG(seeds, OBS, ACT, CFG)
        return StackedMADDPG(seeds, OBS, ACT, CFG)

    sub, whole = build(), build()
    whole._sub_stack = lambda ready: None  # always the whole stack
    g = torch.Generator().manual_seed(0)
    for t in range(30):
        batch = random_batch(g, 5, side)
        ready = np.zeros(5, bool)
        ready[0] = True
        ready[1 + t % 4] = t % 3 == 0  # alone (padded to 2) or with one other seed
        la, lb = sub.update(batch, ready), whole.update(batch, ready)
        mask = torch.from_numpy(ready).view(5, *([1] * (la["critic_loss"].dim() - 1)))
        for key in la:
            assert torch.equal(la[key] * mask, lb[key] * mask)
        sub.update_targets(ready)
        whole.update_targets(ready)
    for m in range(sub.members):
        pa, pb = member_params(sub, m), member_params(whole, m)
        assert all(torch.equal(x, y) for x, y in zip(pa, pb, strict=True)), m
    assert sub.updates[0] == 30 and sub.updates[1:].sum() < 30

"""MADDPG for a team of n agents (agents/maddpg.py, agents/stacked.py): n = 3 against the eager
learner, per-agent discounts, shared-parameter DDPG on N rows, the per-agent discount replay.

Tolerances: "exact" is ``torch.equal`` / ``np.array_equal``. Two comparisons are not exact on
this build (torch 2.13 CPU, MKL, AVX-512) and use 1e-6: a 1-seed :class:`StackedMADDPG` against
the eager :class:`MADDPG` (the duel too, ``tests/test_stacked.py``): a stack of n >= 2 members
runs the critic's 64 -> 1 layer as a multi-matrix ``bmm`` that rounds differently from the eager
``addmm`` (about 1e-7 after a few updates); and actions of one observation computed in batches
of different sizes (:meth:`StackedDDPG.act` on ``(K, N, obs)`` rows against one ``(K, obs)``
slice at a time, or against the eager actor on one row: about 6e-8). Same-size stacks,
sub-stacks and everything computed by the same kernels are compared exactly.
All tests run on one torch thread.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from stacked_helpers import max_diff, member_net, member_params, one_thread  # noqa: F401

from uavmj.agents.buffer import Batch
from uavmj.agents.maddpg import MADDPG, SIDES
from uavmj.agents.stacked import StackedDDPG, StackedMADDPG, StackedReplay
from uavmj.sim.config import DDPGConfig

OBS, ACT, B = 11, 2, 64
CFG = DDPGConfig()
TEAM = ("defender_0", "defender_1", "defender_2")
TOL = 1e-6


def team_batch(g: torch.Generator, k: int, n: int = 3, per_agent: bool = True) -> Batch:
    """A ``(k, B, n, ...)`` batch; discount ``(k, B, n)`` per agent or ``(k, B)`` shared."""
    disc = (k, B, n) if per_agent else (k, B)
    return Batch(
        obs=torch.randn(k, B, n, OBS, generator=g),
        action=torch.rand(k, B, n, ACT, generator=g) * 2 - 1,
        reward=torch.randn(k, B, n, generator=g),
        discount=(torch.rand(*disc, generator=g) > 0.2).float(),
        next_obs=torch.randn(k, B, n, OBS, generator=g),
    )


def same(xs: list[torch.Tensor], ys: list[torch.Tensor]) -> bool:
    return all(torch.equal(x, y) for x, y in zip(xs, ys, strict=True))


# ------------------------------------------------------------------ 1 seed against eager
@pytest.mark.parametrize("per_agent", [False, True])
def test_k1_team_of_3_matches_eager_maddpg(per_agent: bool) -> None:
    torch.manual_seed(5)
    eager = MADDPG(OBS, ACT, CFG, sides=TEAM)
    stack = StackedMADDPG([5], OBS, ACT, CFG, sides=TEAM)
    assert eager.sides == stack.sides == TEAM and stack.members == 3
    # the critics see all three agents: [3 obs + 3 act, 128, 64, 1]
    assert eager.critics[0].net[0].in_features == 3 * OBS + 3 * ACT
    assert stack.critic.sizes == (3 * OBS + 3 * ACT, *CFG.critic_hidden, 1)
    # the same start, bit for bit: seed 5's eager networks copied in, member j = agent j
    for j, side in enumerate(TEAM):
        assert max_diff(stack.export_actor(0, side), eager.actors[j]) == 0.0
        assert max_diff(member_net(stack.critic, eager.critics[j], j), eager.critics[j]) == 0.0
    start = stack.export_actor(0, TEAM[2])
    g = torch.Generator().manual_seed(1)
    for i in range(6):
        b = team_batch(g, 1, per_agent=per_agent)
        losses = eager.update(Batch(*(x[0] for x in b)))
        out = stack.update(b)
        assert out["critic_loss"].shape == out["actor_loss"].shape == (1, 3)
        for j, side in enumerate(TEAM):
            assert abs(out["critic_loss"][0, j].item() - losses[f"{side}_critic_loss"]) <= TOL
            assert abs(out["actor_loss"][0, j].item() - losses[f"{side}_actor_loss"]) <= TOL
        if i % 2 == 1:
            eager.update_targets()
            stack.update_targets()
    for j, side in enumerate(TEAM):
        assert max_diff(stack.export_actor(0, side), eager.actors[j]) <= TOL
        assert max_diff(member_net(stack.critic, eager.critics[j], j), eager.critics[j]) <= TOL
        target = member_net(stack.actor_target, eager.actors[j], j)
        assert max_diff(target, eager.actor_targets[j]) <= TOL
        target = member_net(stack.critic_target, eager.critics[j], j)
        assert max_diff(target, eager.critic_targets[j]) <= TOL
    assert max_diff(start, eager.actors[2]) > 20 * TOL  # it did learn (actor_lr 1e-5)
    assert stack.updates.tolist() == [6] and eager.updates == 6
    assert list(stack.exported_actors(0)) == list(TEAM) == list(eager.exported_actors())


def train_team(seeds: list[int], batches: dict[int, list[Batch]]) -> StackedMADDPG:
    """A team stack of ``seeds`` trained on each seed's own batches (targets every 2 updates)."""
    agent = StackedMADDPG(seeds, OBS, ACT, CFG, sides=TEAM)
    for t in range(len(batches[seeds[0]])):
        agent.update(Batch(*(torch.cat([batches[s][t][f] for s in seeds]) for f in range(5))))
        if t % 2 == 1:
            agent.update_targets()
    return agent


def test_team_seed_is_bitwise_the_same_in_any_stack_of_the_same_size() -> None:
    own = {s: torch.Generator().manual_seed(100 + s) for s in range(1, 6)}
    batches = {s: [team_batch(own[s], 1) for _ in range(8)] for s in own}
    a = train_team([1, 2, 3], batches)
    for seeds in ([4, 2, 5], [2, 5, 4]):  # other team-mates, another position
        b = train_team(seeds, batches)
        ka, kb = a.seeds.index(2), b.seeds.index(2)
        for i in range(3):  # member n k + i
            assert same(member_params(a, 3 * ka + i), member_params(b, 3 * kb + i)), (seeds, i)
    assert not torch.equal(a.actor.weights[0][3], a.actor.weights[0][4])  # agents differ


def test_team_sub_stack_updates_are_bitwise_the_whole_stack_ones() -> None:
    """Only some seeds ready: the update on their gathered members (n per seed, padded to 2
    seeds) leaves every member bit for bit as the update on the whole stack."""
    seeds = [2, 0, 1, 3, 4]
    sub = StackedMADDPG(seeds, OBS, ACT, CFG, sides=TEAM)
    whole = StackedMADDPG(seeds, OBS, ACT, CFG, sides=TEAM)
    whole._sub_stack = lambda ready: None  # always the whole stack
    g = torch.Generator().manual_seed(0)
    for t in range(8):
        batch = team_batch(g, 5)
        ready = np.zeros(5, bool)
        ready[0] = True
        ready[1 + t % 4] = t % 3 == 0
        la, lb = sub.update(batch, ready), whole.update(batch, ready)
        mask = torch.from_numpy(ready).view(5, 1)
        for key in la:
            assert la[key].shape == (5, 3)
            assert torch.equal(la[key] * mask, lb[key] * mask)
        sub.update_targets(ready)
        whole.update_targets(ready)
    for m in range(sub.members):
        assert same(member_params(sub, m), member_params(whole, m)), m
    assert sub.updates.tolist() == [8, 1, 0, 1, 1]


# --------------------------------------------------------------------- per-agent discount
def hand_targets(stack: StackedMADDPG, batch: Batch, k: int) -> torch.Tensor:
    """``(n, B)``: ``y_i = r_i + gamma d_i Q_i'(s', mu_1'(s_1'), ..., mu_n'(s_n'))`` of seed
    index ``k``, from eager copies of the stack's target networks."""
    n = len(stack.sides)
    eager = MADDPG(OBS, ACT, CFG, sides=stack.sides)
    for i in range(n):
        stack.actor_target.store_member(n * k + i, eager.actors[i].net)
        stack.critic_target.store_member(n * k + i, eager.critics[i].net)
    nxt = batch.next_obs[k]
    with torch.no_grad():
        next_act = torch.cat([eager.actors[i](nxt[:, i]) for i in range(n)], dim=-1)
        next_q = [eager.critics[i](nxt.reshape(B, -1), next_act) for i in range(n)]
    disc = batch.discount[k]
    return torch.stack(
        [batch.reward[k, :, i] + CFG.gamma * disc[:, i] * next_q[i] for i in range(n)]
    )


def test_per_agent_discount_target() -> None:
    """Agent 1 out of the episode (discount 0) in every transition: its critic target is exactly
    ``r_1`` (no bootstrap, whatever the target networks), its team-mates bootstrap."""
    stack = StackedMADDPG([3, 8], OBS, ACT, CFG, sides=TEAM)
    g = torch.Generator().manual_seed(4)
    for _ in range(3):  # move the networks off their start, targets included
        stack.update(team_batch(g, 2))
        stack.update_targets()
    batch = team_batch(g, 2)
    batch.discount[:, :, 1] = 0.0
    assert batch.discount[:, :, [0, 2]].mean() > 0.5
    with torch.no_grad():
        loss = stack._critic_loss(batch).view(2, 3)
        q = stack.critic(stack._joint(batch.obs), stack._joint(batch.action)).view(2, 3, B)
    for k in range(2):
        y = hand_targets(stack, batch, k)
        assert torch.equal(y[1], batch.reward[k, :, 1])
        # agent 1's loss is exactly mean_B (Q_1(s, a) - r_1)^2
        assert torch.equal(loss[k, 1], (q[k, 1] - batch.reward[k, :, 1]).square().mean())
        for i in range(3):
            assert abs(loss[k, i].item() - (q[k, i] - y[i]).square().mean().item()) <= TOL
        bootstrap = (y[[0, 2]] - batch.reward[k].T[[0, 2]]).abs().max()
        assert bootstrap > 0.1  # gamma Q' does enter agents 0 and 2
    # targets moved: agent 1's loss is bit for bit unchanged, the team-mates' are not
    with torch.no_grad():
        for p in stack.critic_target.parameters():
            p.add_(0.5)
        moved = stack._critic_loss(batch).view(2, 3)
    assert torch.equal(moved[:, 1], loss[:, 1])
    assert (moved[:, [0, 2]] - loss[:, [0, 2]]).abs().min() > 1e-3
    # the per-agent form with every column equal to a shared discount is the shared form
    shared = batch._replace(discount=batch.discount[:, :, 0])
    tiled = batch._replace(discount=shared.discount.unsqueeze(-1).expand(2, B, 3).contiguous())
    with torch.no_grad():
        assert torch.equal(stack._critic_loss(shared), stack._critic_loss(tiled))


def test_eager_per_agent_discount_target_is_the_reward() -> None:
    torch.manual_seed(2)
    eager = MADDPG(OBS, ACT, CFG, sides=TEAM)
    g = torch.Generator().manual_seed(6)
    b = Batch(*(x[0] for x in team_batch(g, 1)))
    b.discount[:, 1] = 0.0
    with torch.no_grad():
        q1 = eager.critics[1](b.obs.reshape(B, -1), b.action.reshape(B, -1))
        q0 = eager.critics[0](b.obs.reshape(B, -1), b.action.reshape(B, -1))
    no_bootstrap = torch.nn.functional.mse_loss(q1, b.reward[:, 1]).item()
    losses = eager.update(b)  # the losses before the steps
    assert losses["defender_1_critic_loss"] == no_bootstrap
    assert losses["defender_0_critic_loss"] != torch.nn.functional.mse_loss(q0, b.reward[:, 0])
    with pytest.raises(ValueError, match="discount of shape"):
        eager.update(b._replace(discount=torch.ones(B, 2)))


# ---------------------------------------------------------------------------------- act
def test_ddpg_act_on_n_rows_per_seed() -> None:
    """Shared-parameter DDPG: seed k's one actor flies N rows; each row as one (K, obs) call."""
    k, n = 3, 4
    agent = StackedDDPG([0, 1, 2], OBS, ACT, CFG)
    obs = np.random.default_rng(0).normal(size=(k, n, OBS)).astype(np.float32)
    rows = agent.act(obs)
    assert rows.shape == (k, n, ACT) and rows.dtype == np.float32
    for j in range(n):
        assert np.abs(rows[:, j] - agent.act(obs[:, j])).max() <= TOL
        with torch.no_grad():
            for s in range(k):
                eager = agent.export_actor(s)(torch.from_numpy(obs[s, j])).numpy()
                assert np.abs(rows[s, j] - eager).max() <= TOL
    assert np.abs(rows[:, 0] - rows[:, 1]).max() > 1e-3
    assert np.abs(rows[0] - rows[1]).max() > 1e-3  # seeds differ
    # one row per seed (N = 1) is the (K, obs) path bit for bit
    assert np.array_equal(agent.act(obs[:, :1])[:, 0], agent.act(obs[:, 0]))
    assert agent.act(obs[:, 0]).shape == (k, ACT)
    with pytest.raises(ValueError, match="act on observations"):
        agent.act(obs[:2])


def test_team_act_is_each_agents_own_actor() -> None:
    agent = StackedMADDPG([0, 1], OBS, ACT, CFG, sides=TEAM)
    obs = np.random.default_rng(1).normal(size=(2, 3, OBS)).astype(np.float32)
    out = agent.act(obs)
    assert out.shape == (2, 3, ACT)
    with torch.no_grad():
        for k in range(2):
            for i, side in enumerate(TEAM):
                eager = agent.export_actor(k, side)(torch.from_numpy(obs[k, i])).numpy()
                assert np.abs(out[k, i] - eager).max() <= TOL
    assert np.abs(out[:, 0] - out[:, 1]).max() > 1e-3  # a wrong member would show
    with pytest.raises(RuntimeError):
        agent.act(obs[:, :2])  # two agents' observations for a team of three


# ------------------------------------------------------------------------------- replay
def test_replay_with_per_agent_discount_round_trip() -> None:
    seeds, cap = [0, 1, 2], 16
    shapes = dict(reward_shape=(3,), discount_shape=(3,), learning_starts=1)
    buf = StackedReplay(seeds, cap, (3, OBS), (3, ACT), **shapes)
    assert buf.shapes["discount"] == (3,) and buf.width == 2 * 3 * OBS + 3 * ACT + 3 + 3
    for t in range(10):
        obs = np.full((3, 3, OBS), t, np.float32) + np.arange(3).reshape(3, 1, 1) * 100
        disc = np.ones((3, 3), np.float32)
        disc[:, 1] = t % 2  # agent 1 out on even steps
        disc[2, :] = 0.5  # seed 2: recognisable
        mask = np.array([True, t < 5, True])  # seed 1 stops after 5 transitions
        buf.add(obs, -obs[..., :ACT], obs[..., 0] * 2, disc, obs + 1, mask=mask)
    assert buf.sizes.tolist() == [10, 5, 10]
    idx = buf.indices(32)
    batch = buf.gather(idx)
    assert batch.discount.shape == (3, 32, 3) and batch.reward.shape == (3, 32, 3)
    t = torch.from_numpy(idx).float()  # row t holds step t (seed 1: steps 0..4)
    assert torch.equal(batch.obs[:, :, 0, 0] - torch.tensor([0.0, 100, 200]).view(3, 1), t)
    assert torch.equal(batch.discount[:2, :, 1], (t[:2] % 2))
    assert torch.equal(batch.discount[:2, :, [0, 2]], torch.ones(2, 32, 2))
    assert torch.equal(batch.discount[2], torch.full((32, 3), 0.5))
    assert torch.equal(batch.next_obs, batch.obs + 1)
    assert torch.equal(batch.reward, batch.obs[..., 0] * 2)
    # a state_dict round trip reproduces contents, sizes and the sampling stream
    copy_ = StackedReplay(seeds, cap, (3, OBS), (3, ACT), **shapes)
    copy_.load_state_dict(buf.state_dict())
    assert copy_.sizes.tolist() == [10, 5, 10]
    x, y = buf.sample(32), copy_.sample(32)
    assert all(torch.equal(a, b) for a, b in zip(x, y, strict=True))
    # a shared-discount buffer's rows have another width: not loadable here
    shared = StackedReplay(seeds, cap, (3, OBS), (3, ACT), reward_shape=(3,))
    with pytest.raises(ValueError, match="capacity x numbers"):
        copy_.load_state_dict(shared.state_dict())
    with pytest.raises(ValueError):
        buf.add(obs, -obs[..., :ACT], obs[..., 0], np.ones(3), obs + 1)  # (K,) for (K, 3)


# --------------------------------------------------------------------------------- duel
def test_the_duel_keeps_its_shapes_and_member_order() -> None:
    assert SIDES == ("attacker", "defender")
    seeds = [4, 9]
    duel = StackedMADDPG(seeds, OBS, ACT, CFG)
    team = StackedMADDPG(seeds, OBS, ACT, CFG, sides=TEAM)
    assert duel.sides == SIDES and StackedMADDPG.sides == SIDES  # the class default untouched
    assert team.sides == TEAM and duel.members == 4 and team.members == 6
    assert duel.critic.sizes == (2 * OBS + 2 * ACT, *CFG.critic_hidden, 1)
    assert duel._own.shape == (1, 2, 1, 2, 1) and team._own.shape == (1, 3, 1, 3, 1)
    for k, seed in enumerate(seeds):  # member 2 k + i is seed k's eager MADDPG side i
        torch.manual_seed(seed)
        eager = MADDPG(OBS, ACT, CFG)
        assert eager.sides == SIDES
        for i, side in enumerate(SIDES):
            assert max_diff(duel.export_actor(k, side), eager.actors[i]) == 0.0
            critic = member_net(duel.critic, eager.critics[i], 2 * k + i)
            assert max_diff(critic, eager.critics[i]) == 0.0
    g = torch.Generator().manual_seed(0)
    out = duel.update(team_batch(g, 2, n=2, per_agent=False))
    assert out["critic_loss"].shape == (2, 2)
    assert duel.act(np.zeros((2, 2, OBS), np.float32)).shape == (2, 2, ACT)
    # the duel's replay row: obs, action, reward, one discount, next_obs (checkpoint layout)
    buf = StackedReplay(seeds, 8, (2, OBS), (2, ACT), reward_shape=(2,))
    assert buf.width == 2 * 2 * OBS + 2 * ACT + 2 + 1
    assert buf._slices["discount"] == 2 * OBS + 2 * ACT + 2 and buf._width["discount"] == 1
    with pytest.raises(ValueError, match="two distinct"):
        MADDPG(OBS, ACT, CFG, sides=("a", "a"))
    with pytest.raises(ValueError, match="two distinct"):
        StackedMADDPG(seeds, OBS, ACT, CFG, sides=("defender",))


def test_team_checkpoint_rows_pick_one_seeds_agents() -> None:
    """``load_state_dict(rows=...)`` of a team stack takes the n members of the chosen seed."""
    three = StackedMADDPG([0, 1, 2], OBS, ACT, CFG, sides=TEAM)
    g = torch.Generator().manual_seed(9)
    three.update(team_batch(g, 3))
    one = StackedMADDPG([1], OBS, ACT, CFG, sides=TEAM)
    one.load_state_dict(three.state_dict(), rows=[1])
    for i in range(3):
        assert same(member_params(one, i), member_params(three, 3 + i))
    assert one.updates.tolist() == [1] and one.critic_opt.steps.tolist() == [1, 1, 1]

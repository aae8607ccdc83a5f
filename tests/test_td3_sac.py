"""TD3 and SAC stacked learners against plain single-seed eager implementations written here.

Each seed's losses and gradients of a stack equal those of the eager formulas on the seed's own
networks (copied out of the stack), to 1e-6, on random batches; the eager formulas use
``torch.distributions`` for SAC's squashed log-probability, an independent derivation of the
stack's closed form.
"""

from __future__ import annotations

import copy
import csv
import json
import math

import numpy as np
import pytest
import torch
from stacked_helpers import one_thread  # noqa: F401  (autouse fixture)
from torch import nn
from torch.distributions import Normal, TransformedDistribution
from torch.distributions.transforms import TanhTransform

from uavmj.agents.buffer import Batch
from uavmj.agents.networks import Actor, Critic, mlp
from uavmj.agents.stacked.learner import update_normals
from uavmj.agents.stacked.sac import StackedSAC, squashed_log_prob
from uavmj.agents.stacked.td3 import StackedTD3
from uavmj.sim.config import Config, replace

OBS, ACT, B = 11, 2, 32
SEEDS = (3, 7, 11)


def batch_of(k: int, seed: int = 0) -> Batch:
    g = torch.Generator().manual_seed(seed)
    return Batch(
        obs=torch.randn(k, B, OBS, generator=g),
        action=torch.rand(k, B, ACT, generator=g) * 2 - 1,
        reward=torch.randn(k, B, generator=g),
        discount=(torch.rand(k, B, generator=g) > 0.1).float(),
        next_obs=torch.randn(k, B, OBS, generator=g),
    )


def eager_actor(stack, m: int) -> Actor:
    a = Actor(OBS, ACT, stack.actor.hidden)
    stack.actor.store_member(m, a.net)
    return a


def eager_twins(critic_stack, m: int) -> list[Critic]:
    out = []
    for j in range(2):
        c = Critic(OBS, ACT, critic_stack.hidden)
        critic_stack.store_member(j * critic_stack.pairs + m, c.net)
        out.append(c)
    return out


def eager_gaussian(stack, m: int) -> nn.Sequential:
    net = mlp([OBS, *stack.actor.hidden, 2 * ACT])
    stack.actor.store_member(m, net)
    return net


def grads_of(loss: torch.Tensor, params) -> list[torch.Tensor]:
    return list(torch.autograd.grad(loss, list(params)))


def stacked_grads(net, loss: torch.Tensor, members: list[int]) -> list[torch.Tensor]:
    """The gradients of ``loss`` for the stack members ``members`` of ``net``, in the order
    and layout of the eager networks' parameters (per layer: weight ``(out, in)``, bias)."""
    params = [p for layer in net._layers for p in layer]
    grads = torch.autograd.grad(loss, params, retain_graph=True, allow_unused=True)
    grads = {
        id(p): torch.zeros_like(p) if g is None else g for p, g in zip(params, grads, strict=True)
    }
    out = []
    for m in members:
        for w, b in net._layers:
            out += [grads[id(w)][m].T, grads[id(b)][m, 0]]
    return out


def close(a, b, tol=1e-6) -> bool:
    assert len(a) == len(b)
    return all(torch.allclose(x, y, atol=tol, rtol=1e-5) for x, y in zip(a, b, strict=True))


# ---------------------------------------------------------------------------------------- TD3
def td3_config(**td3) -> Config:
    return replace(Config(), td3=td3) if td3 else Config()


def test_td3_critic_loss_and_gradients_equal_the_eager_formula():
    cfg = td3_config()
    stack = StackedTD3(SEEDS, OBS, ACT, cfg)
    stack.updates[:] = [0, 5, 9]  # each seed's own smoothing-noise draw
    batch = batch_of(len(SEEDS))
    stack._rows = None
    loss = stack._critic_loss(batch)
    for m in range(len(SEEDS)):
        actor_t = eager_actor(stack, m)
        stack.actor_target.store_member(m, actor_t.net)
        q1, q2 = eager_twins(stack.critic, m)
        q1t, q2t = eager_twins(stack.critic_target, m)
        o, a, r, d, o2 = (x[m] for x in batch)
        eps = update_normals(stack._keys[[m]], stack.updates[[m]], (B, ACT))[0]
        eps = (eps * cfg.td3.target_noise).clamp(
            -cfg.td3.target_noise_clip, cfg.td3.target_noise_clip
        )
        with torch.no_grad():
            a2 = (actor_t(o2) + eps).clamp(-1, 1)
            y = r + cfg.ddpg.gamma * d * torch.minimum(q1t(o2, a2), q2t(o2, a2))
        eager = ((q1(o, a) - y) ** 2).mean() + ((q2(o, a) - y) ** 2).mean()
        assert abs(eager.item() - loss[m].item()) < 1e-6
        ref = grads_of(eager, [*q1.parameters(), *q2.parameters()])
        got = stacked_grads(stack.critic, loss[m], [m, stack.critic.pairs + m])
        assert close(got, ref)


def test_td3_actor_loss_and_gradient_equal_the_eager_formula():
    stack = StackedTD3(SEEDS, OBS, ACT, td3_config())
    batch = batch_of(len(SEEDS), 1)
    loss = stack._actor_loss(batch)
    for m in range(len(SEEDS)):
        actor = eager_actor(stack, m)
        q1, _ = eager_twins(stack.critic, m)
        eager = -q1(batch.obs[m], actor(batch.obs[m])).mean()
        assert abs(eager.item() - loss[m].item()) < 1e-6
        assert close(stacked_grads(stack.actor, loss[m], [m]), grads_of(eager, actor.parameters()))


def test_td3_delays_the_actor_and_targets_per_seed():
    stack = StackedTD3(SEEDS, OBS, ACT, td3_config(policy_delay=3))
    stack.updates[:] = [0, 1, 2]  # seed 2's next update is its 3rd: only it moves its actor
    actor0 = copy.deepcopy(stack.actor.state_dict())
    target0 = copy.deepcopy(stack.critic_target.state_dict())
    stack.update(batch_of(3, 2))
    for name, before in actor0.items():
        after = stack.actor.state_dict()[name]
        assert torch.equal(after[:2], before[:2])
        assert not torch.equal(after[2], before[2])
    for name, before in target0.items():  # twins j n + m: seed 2 is members 2 and 5
        after = stack.critic_target.state_dict()[name]
        moved = [not torch.equal(after[i], before[i]) for i in range(6)]
        assert moved == [False, False, True, False, False, True]
    # exploration: mu + N(0, 0.1^2) noise, clipped
    obs = np.random.default_rng(0).normal(size=(3, 1, OBS)).astype(np.float32)
    a = stack.explore(obs, np.arange(3), np.zeros(3, np.int64), np.arange(3))
    mu = stack.act(obs[:, 0])
    assert a.shape == (3, 1, ACT) and 0 < np.abs(a[:, 0] - mu).max() < 0.6


@pytest.mark.parametrize("algo", ["td3", "sac"])
def test_target_updates_record_no_autograd_graph(algo):
    """The soft updates (TD3's from inside its update, with a per-seed mask) leave every target
    parameter a plain tensor: no autograd node chained on at each step, a graph that grew for
    the whole of a run and held its memory."""
    stack = (StackedTD3 if algo == "td3" else StackedSAC)(SEEDS, OBS, ACT, td3_config())
    stack.updates[:] = [0, 1, 1]  # TD3 (delay 2): seeds 1 and 2 step their actor and targets
    targets = [p for net in stack._target_modules() for p in net.parameters()]
    before = [t.detach().clone() for t in targets]
    for step in range(3):
        stack.update(batch_of(3, step))
        stack.update_targets(np.array([True, False, True]))
    assert any(not torch.equal(a, t) for a, t in zip(before, targets, strict=True))
    assert all(t.grad_fn is None and not t.requires_grad for t in targets)


# ---------------------------------------------------------------------------------------- SAC
def test_squashed_log_prob_equals_torch_distributions():
    g = torch.Generator().manual_seed(0)
    mean, log_std = torch.randn(5, 7, 2, generator=g), torch.randn(5, 7, 2, generator=g) - 1
    u = mean + log_std.exp() * torch.randn(5, 7, 2, generator=g) * 3
    dist = TransformedDistribution(Normal(mean, log_std.exp()), [TanhTransform(cache_size=1)])
    ref = dist.log_prob(torch.tanh(u).clamp(-1 + 1e-7, 1 - 1e-7)).sum(-1)
    ours = squashed_log_prob(u, mean, log_std)
    small = u.abs() < 4  # where tanh(u) is representable away from +-1 in float32
    assert torch.allclose(ours[small.all(-1)], ref[small.all(-1)], atol=1e-4)


def eager_sac_losses(stack, m: int, batch: Batch, updates: int, alpha: float):
    """The three SAC losses of member ``m``, written out with torch.distributions."""
    cfg = stack.config
    net = eager_gaussian(stack, m)
    q1, q2 = eager_twins(stack.critic, m)
    q1t, q2t = eager_twins(stack.critic_target, m)
    lo, hi = cfg.sac.log_std_min, cfg.sac.log_std_max
    log_alpha = torch.tensor(math.log(alpha), requires_grad=True)

    def policy(obs, eps):
        out = net(obs)
        mean, raw = out[:, :ACT], out[:, ACT:]
        std = (lo + 0.5 * (hi - lo) * (torch.tanh(raw) + 1)).exp()
        u = mean + std * eps
        dist = TransformedDistribution(Normal(mean, std), [TanhTransform(cache_size=1)])
        a = dist.transforms[0](u)  # cached: the log-prob uses u itself
        return a, dist.log_prob(a).sum(-1)

    keys, ups = stack._keys[[m]], np.array([updates])
    eps0 = update_normals(keys, ups, (B, ACT), draw=0, draws=2)[0]
    eps1 = update_normals(keys, ups, (B, ACT), draw=1, draws=2)[0]
    o, a, r, d, o2 = (x[m] for x in batch)
    with torch.no_grad():
        a2, logp2 = policy(o2, eps0)
        y = r + cfg.ddpg.gamma * d * (torch.minimum(q1t(o2, a2), q2t(o2, a2)) - alpha * logp2)
    critic = ((q1(o, a) - y) ** 2).mean() + ((q2(o, a) - y) ** 2).mean()
    act, logp = policy(o, eps1)
    actor = (alpha * logp - torch.minimum(q1(o, act), q2(o, act))).mean()
    temperature = -(log_alpha * (logp.detach() + stack.target_entropy)).mean()
    return (critic, actor, temperature), (net, q1, q2, log_alpha)


def test_sac_losses_and_gradients_equal_the_eager_formulas():
    cfg = replace(Config(), sac={"init_temperature": 0.3})
    stack = StackedSAC(SEEDS, OBS, ACT, cfg)
    stack.updates[:] = [0, 4, 2]
    batch = batch_of(len(SEEDS), 3)
    stack._rows = None
    alpha = stack._alpha()
    critic = stack._critic_loss(batch, alpha)
    act, logp = stack._sample(batch.obs, stack._noise(batch, 1))
    actor = (alpha * logp - stack.critic(batch.obs, act).min(0).values).mean(1)
    temp = -(stack.log_alpha.view(-1) * (logp.detach() + stack.target_entropy).mean(1))
    tgrad = grads_of(temp.sum(), [stack.log_alpha])[0]
    for m in range(len(SEEDS)):
        (c, a, t), (net, q1, q2, log_alpha) = eager_sac_losses(
            stack, m, batch, int(stack.updates[m]), 0.3
        )
        assert abs(c.item() - critic[m].item()) < 1e-5 * max(1, abs(c.item()))
        assert abs(a.item() - actor[m].item()) < 1e-5 * max(1, abs(a.item()))
        assert abs(t.item() - temp[m].item()) < 1e-6
        ref = grads_of(c, [*q1.parameters(), *q2.parameters()])
        got = stacked_grads(stack.critic, critic[m], [m, stack.critic.pairs + m])
        assert close(got, ref)
        assert close(stacked_grads(stack.actor, actor[m], [m]), grads_of(a, net.parameters()))
        assert abs(grads_of(t, [log_alpha])[0].item() - tgrad[m].item()) < 1e-6


def test_sac_temperature_falls_when_the_entropy_is_above_target_and_mean_is_deterministic():
    stack = StackedSAC(SEEDS, OBS, ACT, replace(Config(), sac={"temperature_lr": 0.01}))
    before = stack.log_alpha.detach().clone()
    for i in range(5):
        stack.update(batch_of(3, 10 + i))
    # the initial policy is far wider than the target entropy -2: alpha must fall
    assert (stack.log_alpha.detach() < before).all()
    obs = np.random.default_rng(1).normal(size=(3, OBS)).astype(np.float32)
    exported = stack.exported_actors(1)[""]
    mean = stack.actor.distribution(torch.from_numpy(obs).view(3, 1, OBS))[0][1, 0]
    assert torch.allclose(exported(torch.from_numpy(obs[1:2]))[0], torch.tanh(mean), atol=1e-7)
    assert np.allclose(stack.act(obs)[1], torch.tanh(mean).detach().numpy(), atol=1e-7)


@pytest.mark.parametrize("cls", [StackedTD3, StackedSAC])
def test_a_seed_is_bitwise_the_same_in_any_stack_of_one_size(cls):
    """Seed 7 at position 1 of (3, 7, 11) and position 2 of (5, 9, 7): the same weights after
    updates where only some seeds are ready (a sub-stack)."""
    cfg = Config()
    first, second = cls((3, 7, 11), OBS, ACT, cfg), cls((5, 9, 7), OBS, ACT, cfg)
    g = torch.Generator().manual_seed(4)
    for i in range(6):
        b = batch_of(3, 20 + i)
        b2 = Batch(
            *(
                torch.stack(
                    [
                        torch.randn(x.shape[1:], generator=g),
                        torch.randn(x.shape[1:], generator=g),
                        x[1],
                    ]
                )
                for x in b
            )
        )
        first.update(b, np.array([i % 2 == 0, True, i % 3 == 0]))
        second.update(b2, np.array([i % 3 == 1, i % 2 == 1, True]))
        first.update_targets(np.ones(3, bool), np.full(3, 10 * (i + 1)))
        second.update_targets(np.ones(3, bool), np.full(3, 10 * (i + 1)))
    for name, p in first.state_dict()["nets"]["actor"].items():
        assert torch.equal(p[1], second.state_dict()["nets"]["actor"][name][2])
    for name, p in first.state_dict()["nets"]["critic"].items():
        n = 3
        assert torch.equal(p[1], second.state_dict()["nets"]["critic"][name][2])
        assert torch.equal(p[n + 1], second.state_dict()["nets"]["critic"][name][n + 2])


def test_td3_and_sac_policies_fly_as_opponents_transfer_starts_and_teams(tmp_path):
    """A TD3 stage-1 attacker is stage 2's frozen opponent and the start of a SAC defender
    (transfer); a SAC team of two shared-parameter defenders trains through the same seam."""
    from helpers import SMALL

    from uavmj.agents.policy import load_policy
    from uavmj.agents.training import RunSpec, train
    from uavmj.sim.config import apply_overrides

    small = [*SMALL, "ddpg.episodes=3", "td3.learning_starts=30", "sac.learning_starts=30"]
    cfg = apply_overrides(Config(), small)
    s1 = tmp_path / "s1"
    train(RunSpec(stage="stage1", out=s1, config=cfg, algo="td3", seeds=(0, 1), progress=False))
    attacker = str(s1 / "seed_{seed}" / "policy.pt")
    s2 = tmp_path / "s2"
    spec = RunSpec(stage="stage2", out=s2, config=cfg, algo="sac", seeds=(0, 1), progress=False,
                   opponent=attacker, init_actor=attacker)  # fmt: skip
    assert train(spec).done
    for seed in (0, 1):
        d = load_policy(s2 / f"seed_{seed}")
        a = load_policy(s1 / f"seed_{seed}")
        assert (d.algo, d.side, a.algo, a.side) == ("sac", "defender", "td3", "attacker")
        info = json.loads((s2 / f"seed_{seed}" / "run.json").read_text())
        assert info["init_actor_hash"] == a.param_hash()
        assert info["opponent_hash"] == [load_policy(s1 / "seed_0").param_hash(),
                                         load_policy(s1 / "seed_1").param_hash()]  # fmt: skip
    team = apply_overrides(cfg, ["defender.count=2"])
    spec = RunSpec(stage="stage2", out=tmp_path / "team", config=team, algo="sac", seeds=(0,),
                   progress=False)  # fmt: skip
    r = train(spec)
    assert r.done and r.updates > 0
    assert load_policy(tmp_path / "team" / "seed_0").obs_dim > 11  # the team-mate's numbers


def episode_rows(path) -> list[dict]:
    with open(path) as f:
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(f)]


@pytest.mark.parametrize("algo", ["td3", "sac"])
def test_kill_9_and_resume_k4_ends_with_the_same_weights(tmp_path, algo):
    """K = 4 through the real command line: killed after a checkpoint, resumed, every seed's
    log, policy and stacked state (networks, optimisers, SAC's temperature) equal to an
    uninterrupted run's."""
    from helpers import SMALL, kill_9_when, set_flags, start_uavmj

    from uavmj.agents.checkpoint import load_checkpoint
    from uavmj.agents.policy import load_policy
    from uavmj.cli import main

    def cli(out):
        return ["train", "--stage", "stage1", "--algo", algo, "--seeds", "0-3", "--procs", "1",
                "--episodes", "10", "--out", str(out), "--no-progress", *set_flags(SMALL),
                "--set", f"{algo}.learning_starts=60"]  # fmt: skip

    assert main(cli(tmp_path / "full")) == 0
    out = tmp_path / "killed"
    proc = start_uavmj(*cli(out))
    log = out / "seed_3" / "episodes.csv"
    kill_9_when(proc, lambda: log.exists() and len(log.read_text().splitlines()) - 1 >= 5, 120)
    assert load_checkpoint(out / "checkpoint.pt")["episode"] < 10
    assert main([*cli(out), "--resume"]) == 0
    for seed in range(4):
        a, b = tmp_path / "full" / f"seed_{seed}", out / f"seed_{seed}"
        ra, rb = (episode_rows(p / "episodes.csv") for p in (a, b))
        assert ra == rb
        assert load_policy(a).param_hash() == load_policy(b).param_hash()
    full = load_checkpoint(tmp_path / "full" / "checkpoint.pt")["agent"]["stacked"]
    killed = load_checkpoint(out / "checkpoint.pt")["agent"]["stacked"]

    def tensors(x, prefix=""):
        if isinstance(x, torch.Tensor):
            yield prefix, x
        elif isinstance(x, dict):
            for k, v in x.items():
                yield from tensors(v, f"{prefix}.{k}")
        elif isinstance(x, list):
            for i, v in enumerate(x):
                yield from tensors(v, f"{prefix}[{i}]")

    fa, ka = dict(tensors(full)), dict(tensors(killed))
    assert fa.keys() == ka.keys() and all(torch.equal(fa[k], ka[k]) for k in fa)
    if algo == "sac":
        assert "log_alpha" in full and not torch.equal(
            full["log_alpha"], torch.zeros_like(full["log_alpha"])
        )

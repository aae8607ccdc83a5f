"""Policies from other libraries (issue 29 class 7): :func:`uavmj.batch.run_episodes` calls a
policy from several worker threads only when it declares itself thread-safe; any other callable
(a Stable-Baselines3 model's ``predict``) is never entered by two threads at once."""

from __future__ import annotations

import threading
import time

import numpy as np

from uavmj.batch import run_episodes
from uavmj.batch.driver import thread_safe
from uavmj.sim.config import load_config
from uavmj.tasks.heuristics import optimal_heading_attacker, pure_pursuit_defender

CONFIG = load_config(None, ["sim.max_steps=4"])


class Guarded:
    """A pilot that counts the threads inside it at once and the threads that called it, and
    holds each call a moment (the GIL released) so that a second thread would get in."""

    def __init__(self, pilot) -> None:
        self.pilot, self.obs_dim = pilot, pilot.obs_dim
        self.lock = threading.Lock()
        self.inside = self.most = 0
        self.threads: set[int] = set()

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        with self.lock:
            self.inside += 1
            self.most = max(self.most, self.inside)
            self.threads.add(threading.get_ident())
        try:
            time.sleep(0.002)
            return self.pilot(obs)
        finally:
            with self.lock:
                self.inside -= 1


def test_an_undeclared_policy_is_never_entered_concurrently():
    ref = run_episodes("stage1", optimal_heading_attacker(CONFIG), 40, config=CONFIG,
                       batch_size=20, workers=2, progress=False)  # fmt: skip
    assert ref["workers"] == 2  # uavmj's pilot gets the two workers asked for
    user = Guarded(optimal_heading_attacker(CONFIG))
    res = run_episodes("stage1", user, 40, config=CONFIG, batch_size=20, workers=2, progress=False)
    assert res["workers"] == 1 and user.most == 1 and len(user.threads) == 1
    np.testing.assert_array_equal(res["outcome_codes"], ref["outcome_codes"])  # same episodes
    declared = Guarded(optimal_heading_attacker(CONFIG))
    declared.thread_safe = True
    res = run_episodes("stage1", declared, 40, config=CONFIG, batch_size=20, workers=2,
                       progress=False)  # fmt: skip
    assert res["workers"] == 2 and len(declared.threads) == 2  # both workers called it


def test_an_undeclared_opponent_or_team_member_takes_one_worker():
    opponent = Guarded(optimal_heading_attacker(CONFIG))
    res = run_episodes("stage2", pure_pursuit_defender(CONFIG), 40, config=CONFIG,
                       opponent=opponent, batch_size=20, workers=2, progress=False)  # fmt: skip
    assert res["workers"] == 1 and opponent.most == 1 and len(opponent.threads) == 1
    team = {"attacker": optimal_heading_attacker(CONFIG), "defender": lambda obs: obs[:, :2] * 0}
    assert not thread_safe(team) and thread_safe({"attacker": team["attacker"]})
    assert thread_safe(None)  # the task's own pilots


def test_uavmj_policies_get_the_default_workers():
    from uavmj.agents.monitor import actor_policy
    from uavmj.agents.networks import Actor
    from uavmj.agents.policy import Policy, TeamPolicy

    policy = Policy(Actor(11, 2, (8,)), {"side": "attacker"})
    assert thread_safe(policy) and thread_safe(TeamPolicy({"defender_0": policy}))
    assert thread_safe(actor_policy(Actor(11, 2, (8,))))
    pilot = optimal_heading_attacker(CONFIG)
    # 2000 worlds on 2 threads: the default takes two workers for uavmj's pilot, one otherwise
    res = run_episodes("stage1", pilot, 2000, config=CONFIG, nthread=2, progress=False)
    assert res["workers"] == 2
    res = run_episodes("stage1", lambda s: pilot(s), 2000, config=CONFIG, nthread=2,
                       progress=False)  # fmt: skip
    assert res["workers"] == 1

"""Adam over stacked parameters with one step count per member (:class:`SeedAdam`)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

__all__ = ["OPTIMIZERS", "SeedAdam"]

#: :class:`SeedAdam` implementations: torch's fused CPU kernel, or ``torch._foreach_*`` ops
OPTIMIZERS = ("fused", "foreach")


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

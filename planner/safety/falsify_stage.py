"""Stage 1 of the certifier: falsification at fixed points of every set (Warp).

q or P2 violated at a point of a check's set => ``unsafe`` with margin min q < 0 (or min P2 <= 0
when that is what failed). A check whose P2 sign at the centre is not proved positive (beyond the
rounding allowance ``p2_tolerance``) leaves undecided: the later stages bound q only, and
q >= LB > 0 on the connected set proves P2 has no zero there, so its sign at the centre must be
known. The stage interface is planner/safety/checks.py's.
"""

from __future__ import annotations

import math

import numpy as np

from kernels.falsify import Falsifier
from planner.safety.checks import Checks, ObstacleModel, StageOutcome, p2_tolerance

__all__ = ["FalsifyStage"]


class FalsifyStage:
    """falsifier: ``kernels.falsify.Falsifier`` over the obstacles of ``models`` (same order);
    delta: the risk tolerance Delta."""

    name = "falsify"

    def __init__(self, falsifier: Falsifier, models: list[ObstacleModel], delta: float):
        self.falsifier, self.models, self.delta = falsifier, models, float(delta)

    def prepare(self, checks: Checks):
        """Submit the launches for every falsified ellipsoid (asynchronous on CUDA)."""
        return self.falsifier.submit(checks.falsify_centres, checks.falsify_shapes, self.delta)

    def decide(self, checks: Checks, prepared, todo: np.ndarray) -> StageOutcome:
        """The worst point of the ellipsoids each check owns decides it (module docstring)."""
        f = self.falsifier.collect(prepared)
        count, k_obs = todo.shape
        unsafe = np.zeros((count, k_obs), bool)
        min_q = np.full((count, k_obs), math.inf)
        min_p2 = np.full((count, k_obs), math.inf)
        np.logical_or.at(unsafe, checks.falsify_owner, f["violated"])
        np.minimum.at(min_q, checks.falsify_owner, f["min_q"])
        np.minimum.at(min_p2, checks.falsify_owner, f["min_p2"])
        unsafe &= todo
        margin = np.where(unsafe, np.where(min_q < 0, min_q, min_p2), -math.inf)
        sign_ok = f["centre_p2"][checks.sign_index] > p2_tolerance(self.models, checks.centres)
        return StageOutcome(
            tried=todo.copy(), certified=np.zeros_like(unsafe), unsafe=unsafe, margin=margin,
            dropped=todo & ~unsafe & ~sign_ok,
        )  # fmt: skip

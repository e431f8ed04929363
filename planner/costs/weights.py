"""The weights of MPPI's cost (planner/costs/terms.py), apart from the optimiser's settings."""

from __future__ import annotations

import math
from dataclasses import dataclass

from planner.errors import InputError

__all__ = ["CostWeights"]


@dataclass
class CostWeights:
    """Weights of the terms of ``PlannerCost``; defaults reproduce the paper where it gives them."""

    alpha_p: float = 10.0
    """Weight of the end-effector distance to the goal [1/m] (paper: 10)."""
    alpha_o: float = 0.1
    """Weight of the end-effector orientation error (paper: 0.1)."""
    alpha_c: float = 10.0
    """Weight of the collision term (the contact force against the risk-contour meshes [1/N],
    paper: 10; the risk term is weighed the same)."""
    alpha_limits: float = 100.0
    """Weight of joint position and velocity limit violations [1/rad, s/rad]."""
    alpha_rejection: float = 1000.0
    """Penalty for sequences whose first command is near a command the certifier rejected."""
    rejection_radius: float = 0.05
    """Length scale s [rad/s] of that penalty around each rejected command."""
    velocity_limit_scale: float = 1.0
    """The velocity-limit cost penalises commands above this fraction of the robot's velocity
    limits; the closed loop clamps the sampled commands there too (once: MPPI clamps at the limit
    it is given)."""

    def __post_init__(self):
        for name in ("alpha_p", "alpha_o", "alpha_c", "alpha_limits", "alpha_rejection"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise InputError(f"CostWeights.{name} = {value!r}: expected a finite weight >= 0")
        for name in ("rejection_radius", "velocity_limit_scale"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InputError(f"CostWeights.{name} = {value!r}: expected a finite value > 0")

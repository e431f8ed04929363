"""The penalty on commands the gate rejected this step (Algorithm 1, line 11): after a rejection
of u*, sequences that start near u* cost more, so re-optimisation moves away from it::

    cost_n = alpha_rejection sum_m exp(-|u_n0 - r_m|^2 / (2 s^2))
"""

from __future__ import annotations

import torch

__all__ = ["RejectionPenalty"]


class RejectionPenalty:
    """Commands the safety gate rejected in this control step, and their cost (see module doc).

    capacity: how many rejections are remembered (oldest overwritten). radius: s [rad/s].
    """

    def __init__(
        self,
        dof: int,
        *,
        capacity: int = 8,
        weight: float = 1000.0,
        radius: float = 0.05,
        device: str = "cpu",
        dtype: torch.dtype = torch.float32,
    ):
        self.weight = float(weight)
        self._two_s2 = torch.ones((), dtype=dtype, device=device)  # 2 s^2, read by the penalty
        self.radius = radius
        self.commands = torch.zeros(capacity, dof, dtype=dtype, device=device)
        self.active = torch.zeros(capacity, dtype=dtype, device=device)  # 1 where a rejection is stored
        self._next = 0

    def reject(self, command: torch.Tensor) -> None:
        """Remember a rejected first command u* (nq,) [rad/s]."""
        slot = self._next % len(self.active)
        self.commands[slot].copy_(command)
        self.active[slot] = 1.0
        self._next += 1

    def state_dict(self) -> dict:
        """The remembered rejections and the radius (planner/loop/checkpoint.py)."""
        return {"commands": self.commands.detach().cpu().clone(), "active": self.active.detach().cpu().clone(),
                "next": self._next, "radius": self._radius}  # fmt: skip

    def load_state_dict(self, state: dict) -> None:
        self.commands.copy_(state["commands"])
        self.active.copy_(state["active"])
        self._next, self.radius = int(state["next"]), float(state["radius"])

    def clear(self) -> None:
        """Forget every rejection (a new control step starts from a new state)."""
        self.active.zero_()
        self._next = 0

    @property
    def radius(self) -> float:
        """s [rad/s] (a tensor too, so that a captured CUDA graph reads the current one)."""
        return self._radius

    @radius.setter
    def radius(self, value: float) -> None:
        self._radius = float(value)
        self._two_s2.fill_(2.0 * self._radius**2)

    @property
    def count(self) -> int:
        return min(self._next, len(self.active))

    def __call__(self, controls: torch.Tensor) -> torch.Tensor:
        """Penalty of each sequence's first command, (N,), from U (N, H, nq)."""
        first = controls[:, 0, :]  # (N, nq)
        distance_sq = torch.cdist(first, self.commands).square()  # (N, M)
        kernel = torch.exp(-distance_sq / self._two_s2) * self.active
        return self.weight * kernel.sum(dim=1)

"""The ``newton`` rollout: N copies of the arm simulated by Newton under velocity control.

The paper's baseline (MPPI with IsaacGym rollouts): nominal physics, no knowledge of the motion
noise. Every call resets the N worlds to x_t and steps them H times with U[:, h]; X[:, h] is the
state after step h (planner/dynamics/rollout.py's convention). See planner/dynamics/newton_arm.py for the servo.
"""

from __future__ import annotations

import torch

from planner.dynamics.newton_arm import NewtonArm
from planner.errors import InputError

__all__ = ["NewtonRollout"]


class NewtonRollout:
    """robot: RobotDescription. dt [s]. sample_count N, horizon H. substeps per step."""

    def __init__(
        self, robot, dt: float, *, sample_count: int, horizon: int, device: str = "cpu", substeps: int = 10
    ):
        if robot is None:
            raise InputError("the newton rollout needs a robot description")
        self.dof, self.dt, self.device = robot.nq, float(dt), torch.device(device)
        self.spread = None
        self.arm = NewtonArm(robot, sample_count, dt, substeps=substeps, device=device)
        self.single = NewtonArm(robot, 1, dt, substeps=substeps, device=device)
        self.states = torch.zeros(sample_count, horizon, 2 * robot.nq, device=self.device)

    def __call__(self, state: torch.Tensor, controls: torch.Tensor) -> torch.Tensor:
        nq = self.dof
        if controls.shape[:2] != self.states.shape[:2]:
            raise ValueError(
                f"newton rollout: controls must be {tuple(self.states.shape[:2])} x nq, got {tuple(controls.shape)}"
            )
        self.arm.reset(state[:nq].reshape(1, nq), state[nq:].reshape(1, nq))
        for h in range(controls.shape[1]):
            q, qd = self.arm.step(controls[:, h].contiguous())
            self.states[:, h, :nq].copy_(q)
            self.states[:, h, nq:].copy_(qd)
        return self.states

    def predict(self, state: torch.Tensor, command: torch.Tensor) -> tuple[torch.Tensor, None]:
        nq = self.dof
        self.single.reset(state[:nq].reshape(1, nq), state[nq:].reshape(1, nq))
        q, qd = self.single.step(command.reshape(1, nq))
        return torch.cat([q[0], qd[0]]), None

"""Rollout backends behind one interface: predicted states of N control sequences over H steps.

State convention (every backend): x = (q, qd), (2 nq,), q [rad], qd [rad/s]. For controls
U (N, H, nq) of joint-velocity commands [rad/s], X[n, h] is the state *after* applying U[n, h]
for one step dt, i.e. the prediction of x_{t+h+1} from x_t.

A backend may also predict a spread: the per-joint standard deviation [rad] of q around X's
mean, (N, H, nq), which the safety gate uses to inflate link ellipsoids (learned stochastic
models have one; nominal ones report None).

Backends:
- ``integrator``: q_{h+1} = q_h + dt u_h, qd_{h+1} = u_h (STORM's integral model; exact for
  the integrator simulator without noise).
- ``newton``: the arm simulated by Newton under velocity control, nominal and without the
  motion noise (the paper's baseline); lives in ``planner/dynamics/newton.py``.
- learned (``rmdesko``, ``lstm``, ``transformer``, ...): planner/dynamics/learned.py.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch

from planner.dynamics.learned import LEARNED_MODELS, make_learned_rollout
from planner.dynamics.newton import NewtonRollout
from planner.errors import InputError

__all__ = ["Rollout", "IntegratorRollout", "make_rollout"]


@runtime_checkable
class Rollout(Protocol):
    """What MPPI and the safety gate need from a dynamics model.

    dof: nq. dt: step [s]. device: torch device of every returned tensor.
    spread: (N, H, nq) [rad] std of q from the last ``__call__``, or None when deterministic.
    """

    dof: int
    dt: float
    device: torch.device
    spread: torch.Tensor | None

    def __call__(self, state: torch.Tensor, controls: torch.Tensor) -> torch.Tensor:
        """Predicted states X (N, H, 2 nq) from x_t (2 nq,) under U (N, H, nq) [rad/s]."""
        ...

    def predict(self, state: torch.Tensor, command: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """One step: x_{t+1} (2 nq,) under u (nq,) [rad/s], and its q spread (nq,) [rad] or None."""
        ...


class IntegratorRollout:
    """Nominal kinematic integrator, q_{h+1} = q_h + dt u_h, qd_{h+1} = u_h.

    X[:, h, :nq] = q_t + dt * sum_{k<=h} U[:, k]      X[:, h, nq:] = U[:, h]
    Preallocates X for (sample_count, horizon); other shapes allocate (tests, one-off calls).
    """

    def __init__(
        self,
        dof: int,
        dt: float,
        *,
        sample_count: int,
        horizon: int,
        device: str = "cpu",
        dtype: torch.dtype = torch.float32,
    ):
        if dt <= 0:
            raise ValueError(f"dt must be > 0 [s], got {dt}")
        self.dof, self.dt, self.device = dof, float(dt), torch.device(device)
        self.spread = None
        self.states = torch.zeros(sample_count, horizon, 2 * dof, dtype=dtype, device=self.device)

    def __call__(self, state: torch.Tensor, controls: torch.Tensor) -> torch.Tensor:
        nq = self.dof
        out = self.states if controls.shape[:2] == self.states.shape[:2] else None
        if out is None:
            out = torch.empty(*controls.shape[:2], 2 * nq, dtype=controls.dtype, device=controls.device)
        positions = out[..., :nq]
        torch.cumsum(controls, dim=1, out=positions)
        positions.mul_(self.dt).add_(state[:nq])
        out[..., nq:].copy_(controls)
        return out

    def predict(self, state: torch.Tensor, command: torch.Tensor) -> tuple[torch.Tensor, None]:
        nq = self.dof
        return torch.cat([state[:nq] + self.dt * command, command]), None


def make_rollout(
    name: str,
    *,
    dof: int,
    dt: float,
    sample_count: int,
    horizon: int,
    device: str = "cpu",
    robot=None,
    weights=None,
) -> Rollout:
    """Backend by name: ``integrator`` | ``newton`` | a learned model (planner/dynamics/learned.py,
    ``weights`` file or the shipped one). ``robot`` (RobotDescription) is needed by all but the
    integrator."""
    if name in LEARNED_MODELS:
        return make_learned_rollout(name, dof=dof, dt=dt, sample_count=sample_count, horizon=horizon,
                                    device=device, robot=robot, weights=weights)  # fmt: skip
    if name == "integrator":
        return IntegratorRollout(dof, dt, sample_count=sample_count, horizon=horizon, device=device)
    if name == "newton":
        return NewtonRollout(robot, dt, sample_count=sample_count, horizon=horizon, device=device)
    raise InputError(f"--dynamics {name!r}: expected one of integrator, newton, {', '.join(LEARNED_MODELS)}")

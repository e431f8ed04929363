"""The ``newton`` rollout: N copies of the arm simulated by Newton under velocity control.

The paper's baseline (MPPI with IsaacGym rollouts): nominal physics, no knowledge of the motion
noise. Every call resets the N worlds to x_t and steps them H times with U[:, h]; X[:, h] is the
state after step h (planner/dynamics/rollout.py's convention). See planner/dynamics/newton_arm.py for the servo.

One call is H x substeps Featherstone steps, 15 Warp launches each (Newton's solver, the servo's
targets) and 7 more per control step (the mass matrix): 1,007 launches at H = 15 and the default
4 substeps (h = 5 ms at dt = 0.02 s, the ``newton`` simulator's own substeps:
planner/dynamics/simulation.py), 2,357 at 10, 3,167 exact at 10. On CUDA
the call is captured once as a CUDA graph (``graph=True``) and replayed: x_t and U are copied into
fixed buffers first, and the graph reads those (the third call captures, the first two run
directly, loading the kernels). A capture that fails falls back to direct launches for good.

Exact Featherstone forms the joint-space mass matrix (``eval_dense_gemm_batched``, one thread per
world) at every substep, 78 % of a call on the CPU; on an H100 at N = 1000, H = 15 and 10 substeps
a call took 1,942 ms exact and 269 ms with the matrix formed once per control step, which the
rollout does (``mass_matrix_interval = substeps``; Newton's ``update_mass_matrix_interval``;
``mass_matrix_interval=1`` is exact Featherstone; the update falls on every step's first substep,
also in the captured graph). Every remaining kernel runs once per substep, so a call's time, on
either device, is proportional to the substeps: the rollout takes the simulator's 4, not 10
(docs/benchmarks.md). Against exact Featherstone at 10 substeps, on N(0, 0.5) commands over 15
steps, the joints differ by 1.5e-4 rad (10 substeps, matrix once per step) and 4.5e-3 rad (4
substeps), against 0.05 rad between exact Featherstone and the commanded motion (the servo's lag,
the model error a Newton rollout is there to show); tests/test_rollout.py pins both.
"""

from __future__ import annotations

import torch

from planner.dynamics.newton_arm import NewtonArm
from planner.errors import InputError
from planner.warp_bridge import CapturedCall

__all__ = ["NewtonRollout"]


class NewtonRollout:
    """robot: RobotDescription. dt [s]. sample_count N, horizon H. substeps per step. graph: on
    CUDA, replay one captured CUDA graph per call (module docstring; a capture that fails falls
    back to direct launches for good). mass_matrix_interval: substeps between the mass matrix's
    updates (default ``substeps``: once per control step; 1: exact Featherstone). tile_gemm: form
    it with Warp's tile API (NewtonArm)."""

    def __init__(
        self,
        robot,
        dt: float,
        *,
        sample_count: int,
        horizon: int,
        device: str = "cpu",
        substeps: int = 4,
        graph: bool = True,
        mass_matrix_interval: int | None = None,
        tile_gemm: bool = False,
    ):
        if robot is None:
            raise InputError("the newton rollout needs a robot description")
        self.dof, self.dt, self.device = robot.nq, float(dt), torch.device(device)
        self.spread = None
        interval = substeps if mass_matrix_interval is None else mass_matrix_interval
        if not isinstance(interval, int) or interval < 1 or substeps % interval:
            raise InputError(
                f"newton rollout: mass_matrix_interval must divide substeps ({substeps}), got {mass_matrix_interval}"
            )
        options = dict(substeps=substeps, device=device, mass_matrix_interval=interval, tile_gemm=tile_gemm)
        self.arm = NewtonArm(robot, sample_count, dt, **options)
        self.single = NewtonArm(robot, 1, dt, **options)
        self.states = torch.zeros(sample_count, horizon, 2 * robot.nq, device=self.device)
        self.graph_enabled = bool(graph) and self.device.type == "cuda"
        if self.graph_enabled:  # the graph's inputs: x_t (2 nq,) and U as (H, N, nq), step-major
            self._state = torch.zeros(2 * robot.nq, device=self.device)
            self._controls = torch.zeros(horizon, sample_count, robot.nq, device=self.device)
        self._captured = CapturedCall(lambda: self._roll(self._state, self._controls), enabled=self.graph_enabled,
                                      name="newton rollout")  # fmt: skip

    @property
    def graph(self):
        """The captured CUDA graph of one call, None until captured (or on the CPU)."""
        return self._captured.graph

    def __call__(self, state: torch.Tensor, controls: torch.Tensor) -> torch.Tensor:
        if controls.shape[:2] != self.states.shape[:2]:
            raise ValueError(
                f"newton rollout: controls must be {tuple(self.states.shape[:2])} x nq, got {tuple(controls.shape)}"
            )
        if not self.graph_enabled or torch.cuda.is_current_stream_capturing():  # (inside MPPI's own graph)
            return self._roll(state, [controls[:, h].contiguous() for h in range(controls.shape[1])])
        self._state.copy_(state.reshape(-1))
        self._controls.copy_(controls.transpose(0, 1))
        self._captured()
        return self.states

    def _roll(self, state: torch.Tensor, controls_by_step) -> torch.Tensor:
        """Reset to state (2 nq,), step with controls_by_step[h] (N, nq) contiguous; into ``states``."""
        nq = self.dof
        self.arm.reset(state[:nq].reshape(1, nq), state[nq:].reshape(1, nq))
        for h in range(self.states.shape[1]):
            q, qd = self.arm.step(controls_by_step[h])
            self.states[:, h, :nq].copy_(q)
            self.states[:, h, nq:].copy_(qd)
        return self.states

    def predict(self, state: torch.Tensor, command: torch.Tensor) -> tuple[torch.Tensor, None]:
        nq = self.dof
        self.single.reset(state[:nq].reshape(1, nq), state[nq:].reshape(1, nq))
        q, qd = self.single.step(command.reshape(1, nq))
        return torch.cat([q[0], qd[0]]), None

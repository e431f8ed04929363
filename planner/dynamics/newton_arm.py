"""B copies of a robot arm simulated by Newton under joint-velocity control (no obstacles).

The arm is gravity-compensated (gravity 0: a torque-controlled arm such as the Panda compensates
it internally) and each joint is a stiff servo on an integrated velocity target
(kernels/velocity_drive.py)::

    tau = ke (target_q - q) + kd (target_qd - qd),   target_q += h u,  target_qd = u

with substeps of h = dt / substeps, Featherstone's articulated-body solver (pure Warp, works on
Warp's CPU and CUDA devices; its tracking error is in docs/benchmarks.md). ``mass_matrix_interval``
k: the joint-space mass matrix and its Cholesky factor are formed every k-th substep (Newton's
``update_mass_matrix_interval``; 1, every substep, is exact Featherstone; the rollout forms it once
per control step, where it is most of the solver's work: planner/dynamics/newton.py); ``tile_gemm``:
form it with Warp's tile API, one block per world (Newton's ``use_tile_gemm``). Newton's
own joint limits apply. Used by the ``newton`` rollout (planner/dynamics/newton.py, N worlds) and
the ``newton`` simulator (planner/dynamics/simulation.py, B worlds).

All buffers are made in ``__init__``; ``reset``/``step`` launch kernels only.
"""

from __future__ import annotations

import numpy as np
import torch
import warp as wp

from kernels.velocity_drive import drive_targets, follow_mimics, load_state, read_state
from planner.errors import InputError
from planner.warp_bridge import to_warp, torch_stream

__all__ = ["NewtonArm"]


class NewtonArm:
    """robot: scenes.robots.RobotDescription. world_count: B. dt: control period [s].

    ``q``, ``qd`` (B, nq) float32 torch tensors on ``device``: the planned joints after the last
    reset/step (views shared with Warp; copy them to keep a value).
    """

    def __init__(
        self,
        robot,
        world_count: int,
        dt: float,
        *,
        substeps: int = 4,
        device: str = "cpu",
        stiffness: float = 100.0,
        damping: float = 10.0,
        armature: float = 0.1,
        mass_matrix_interval: int = 1,
        tile_gemm: bool = False,
    ):
        import newton

        self.robot, self.world_count, self.dt, self.substeps = (
            robot,
            int(world_count),
            float(dt),
            int(substeps),
        )
        self.device = device
        arm = newton.ModelBuilder(gravity=(0.0, 0.0, 0.0))
        arm.add_urdf(**robot.newton_urdf_arguments(collisions=False))  # no contacts here
        source, scale, offset = robot.newton_coordinates(arm)
        self.dof_count = arm.joint_dof_count

        if len(source) != self.dof_count:
            raise InputError(
                f"robot {robot.name}: Newton has {self.dof_count} joint dofs, the URDF {len(source)} movable joints"
            )
        for k in range(self.dof_count):
            arm.joint_target_ke[k] = stiffness
            arm.joint_target_kd[k] = damping
            arm.joint_armature[k] = armature
            arm.joint_target_mode[k] = int(newton.JointTargetMode.POSITION_VELOCITY)
        builder = newton.ModelBuilder(gravity=(0.0, 0.0, 0.0))
        builder.replicate(arm, self.world_count)
        self.model = builder.finalize(device=device)
        if not isinstance(mass_matrix_interval, int) or mass_matrix_interval < 1:
            raise InputError(f"mass_matrix_interval must be a positive integer, got {mass_matrix_interval!r}")
        self.mass_matrix_interval = mass_matrix_interval
        self.solver = newton.solvers.SolverFeatherstone(
            self.model, update_mass_matrix_interval=self.mass_matrix_interval, use_tile_gemm=bool(tile_gemm)
        )
        self.state_a, self.state_b = self.model.state(), self.model.state()
        self.control = self.model.control()
        names = robot.newton_joint_names(arm)
        dof = [names.index(name) for name in robot.joint_names]
        locked = [(int(k), float(offset[k])) for k in np.flatnonzero(source < 0)]
        # Featherstone does not couple mimic joints: each gets its own servo on the target of the
        # planned joint it follows (kernels.velocity_drive.follow_mimics).
        mimic = [k for k in np.flatnonzero(source >= 0) if k not in dof]
        self.mimic_count = len(mimic)
        self.mimic_dof = wp.array(np.array(mimic, dtype=np.int32), dtype=wp.int32, device=device)
        self.mimic_source = wp.array(
            np.array([dof[source[k]] for k in mimic], dtype=np.int32), dtype=wp.int32, device=device
        )
        self.mimic_scale = wp.array(np.array(scale[mimic], dtype=np.float32), dtype=wp.float32, device=device)
        self.mimic_offset = wp.array(
            np.array(offset[mimic], dtype=np.float32), dtype=wp.float32, device=device
        )
        self.dof_of_joint = wp.array(np.array(dof, dtype=np.int32), dtype=wp.int32, device=device)
        self.locked_index = wp.array(
            np.array([k for k, _ in locked], dtype=np.int32), dtype=wp.int32, device=device
        )
        self.locked_value = wp.array(
            np.array([v for _, v in locked], dtype=np.float32), dtype=wp.float32, device=device
        )
        nq = robot.nq
        self.q = torch.zeros(self.world_count, nq, device=device)
        self.qd = torch.zeros(self.world_count, nq, device=device)
        self._q_wp, self._qd_wp = to_warp(self.q, wp.float32, "q"), to_warp(self.qd, wp.float32, "qd")
        self._eval_fk = newton.eval_fk

    def reset(self, q: torch.Tensor, qd: torch.Tensor | None = None) -> None:
        """Every world to q, qd: (1 or B, nq) or (nq,) [rad], [rad/s] float32 on ``device``."""
        q = q.reshape(-1, self.robot.nq).to(torch.float32).contiguous()
        qd = (
            torch.zeros_like(q)
            if qd is None
            else qd.reshape(-1, self.robot.nq).to(torch.float32).contiguous()
        )
        with torch_stream(self.device):
            load_state(
                self.dof_of_joint,
                self.locked_index,
                self.locked_value,
                self.dof_count,
                self.world_count,
                to_warp(q, wp.float32, "q"),
                to_warp(qd, wp.float32, "qd"),
                self.state_a.joint_q,
                self.state_a.joint_qd,
                self.control.joint_target_q,
                self.control.joint_target_qd,
                self.device,
            )
            if self.mimic_count:
                self._follow_mimics(True)
            self._eval_fk(self.model, self.state_a.joint_q, self.state_a.joint_qd, self.state_a)
        self.q.copy_(q.expand_as(self.q))
        self.qd.copy_(qd.expand_as(self.qd))

    def state_dict(self) -> dict:
        """Every world's joint state and drive targets (all dofs, mimic and locked ones too) as
        CPU tensors: the drive targets integrate the commands and lag q, so ``reset(q, qd)``
        alone would not go on where a run stopped (planner/loop/checkpoint.py). The solver's
        cached mass matrix is not saved: it is recomputed."""
        arrays = {
            "joint_q": self.state_a.joint_q, "joint_qd": self.state_a.joint_qd,
            "target_q": self.control.joint_target_q, "target_qd": self.control.joint_target_qd,
        }  # fmt: skip
        # torch views read on torch's stream, the one the steps ran on (``wp.array.numpy`` copies
        # on the CUDA null stream, outside that order)
        return {k: wp.to_torch(v).detach().to("cpu", copy=True) for k, v in arrays.items()}

    def load_state_dict(self, state: dict) -> None:
        """Set the state ``state_dict`` gave (this arm's model); body poses follow by FK."""
        arrays = {
            "joint_q": self.state_a.joint_q, "joint_qd": self.state_a.joint_qd,
            "target_q": self.control.joint_target_q, "target_qd": self.control.joint_target_qd,
        }  # fmt: skip
        for name, array in arrays.items():
            values = state[name]
            if tuple(values.shape) != tuple(array.shape):
                raise ValueError(
                    f"Newton {name}: saved shape {tuple(values.shape)}, this arm has {tuple(array.shape)}"
                )
            wp.to_torch(array).copy_(values)  # on torch's stream, like the steps
        with torch_stream(self.device):
            self._eval_fk(self.model, self.state_a.joint_q, self.state_a.joint_qd, self.state_a)

    def _follow_mimics(self, with_state: bool) -> None:
        follow_mimics(
            self.mimic_dof,
            self.mimic_source,
            self.mimic_scale,
            self.mimic_offset,
            self.dof_count,
            self.world_count,
            with_state,
            self.state_a.joint_q,
            self.state_a.joint_qd,
            self.control.joint_target_q,
            self.control.joint_target_qd,
            self.device,
        )

    def step(self, velocity: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Drive every world with velocity (B, nq) [rad/s] for dt; returns (q, qd) (B, nq)."""
        velocity = velocity.to(torch.float32).contiguous()
        velocity_wp = to_warp(velocity, wp.float32, "velocity")
        h = self.dt / self.substeps
        with torch_stream(self.device):
            for _ in range(self.substeps):
                drive_targets(
                    self.dof_of_joint,
                    self.dof_count,
                    h,
                    velocity_wp,
                    self.control.joint_target_q,
                    self.control.joint_target_qd,
                    self.device,
                )
                if self.mimic_count:
                    self._follow_mimics(False)
                self.state_a.clear_forces()
                self.solver.step(self.state_a, self.state_b, self.control, None, h)
                self.state_a, self.state_b = self.state_b, self.state_a
            read_state(
                self.dof_of_joint,
                self.dof_count,
                self.state_a.joint_q,
                self.state_a.joint_qd,
                self._q_wp,
                self._qd_wp,
                self.device,
            )
        return self.q, self.qd

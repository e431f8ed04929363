"""MPPI's per-step costs c(x_h, u_h), (N, H); MPPI discounts them by gamma^h (planner/mpc/mppi.py).

With p_ee, R_ee the end-effector position [m] and rotation of the predicted state x = (q, qd)::

    c = alpha_p |p_ee - p_goal|                                      goal position  [m]
      + alpha_o (3 - trace(R_goal^T R_ee)) / 2                       orientation = 1 - cos(angle)
      + alpha_limits sum_j [relu(q_j - hi_j) + relu(lo_j - q_j)]     joint limits (inside a margin)
      + alpha_limits sum_j relu(|u_j| - v_j)                         velocity limits
      + alpha_c F_contact(x)                                         collision term (see below)
      + alpha_rejection [h = 0] sum_m exp(-|u_0 - r_m|^2 / (2 s^2))   certifier-rejected commands
      + w_j |q - q_goal|                                               joint target [rad], only while set

hi/lo are the position limits shrunk by ``limit_margin``. The collision term is injected as a
callable ``contact(states (N, H, 2 nq)) -> (N, H)``; without one it is absent. Three are here:
``NewtonContactCost`` (the paper's: Newton's penalty contact force [N] of the robot's collision
shapes against the obstacle meshes, planner/costs/contact.py), ``RiskContourCost`` (the Cantelli
risk of the inflated link ellipsoids, what the gate certifies) and ``CollisionSum`` (both added). The rejection term makes
Algorithm 1's line 11 concrete: after the gate rejects u*, sequences that start near u* cost more,
so re-optimisation moves away from it. The joint target is the ``configuration`` recovery's
(planner/loop/select.py, planner/loop/ik_goal.py): absent unless ``joint_goal`` is set.

Forward kinematics is injected: ``kinematics(q (M, nq)) -> (p (M, 3) [m], R (M, 3, 3))`` for
the end effector, on the planner's device.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from planner.costs.rejection import RejectionPenalty
from planner.costs.weights import CostWeights

__all__ = [
    "PlannerCost",
    "orientation_error",
    "quaternion_to_matrix",
    "Kinematics",
    "ContactCost",
    "WarpEndEffector",
]

#: q (M, nq) [rad] -> end-effector position (M, 3) [m] and rotation (M, 3, 3)
Kinematics = Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]]
#: states (N, H, 2 nq) -> contact force magnitude (N, H) [N]
ContactCost = Callable[[torch.Tensor], torch.Tensor]


def orientation_error(rotation: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """1 - cos(angle between R and R_target) = (3 - trace(R_target^T R)) / 2, in [0, 2].

    rotation: (..., 3, 3); target: (3, 3). Returns (...,).
    """
    trace = (rotation * target).sum(dim=(-2, -1))  # trace(T^T R) = sum_ij T_ij R_ij
    return 0.5 * (3.0 - trace)


def end_effector_position(kinematics, q: torch.Tensor) -> torch.Tensor:
    """p (M, 3) [m] of q (M, nq) from any ``Kinematics``: its ``position`` if it has one (no
    rotation computed), else the first output of a call."""
    position = getattr(kinematics, "position", None)
    return position(q) if position is not None else kinematics(q)[0]


def quaternion_to_matrix(quaternion: torch.Tensor) -> torch.Tensor:
    """Unit quaternions (..., 4) in Warp's (x, y, z, w) order -> rotation matrices (..., 3, 3)."""
    x, y, z, w = quaternion.unbind(-1)
    rows = [
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
    ]  # fmt: skip
    return torch.stack(rows, dim=-1).reshape(*quaternion.shape[:-1], 3, 3)


class WarpEndEffector:
    """``Kinematics`` backed by the Warp FK kernel (kernels/kinematics.py), zero-copy with torch.

    robot: scenes.robots.RobotDescription. base: (4, 4) world pose of the robot base (None: I).
    One BatchedKinematics (its outputs allocated once) is kept per batch size M, so the hot loop
    (always M = N H) launches one kernel and allocates nothing on the Warp side.
    """

    def __init__(self, robot, *, device: str = "cpu", base=None):
        self.chain = robot.kinematic_chain()
        self.ee_link = self.chain.link_index(robot.end_effector_link)
        self.device, self.base = device, base
        self._by_size: dict[int, object] = {}

    def kinematics_for(self, count: int):
        """The BatchedKinematics of batch (count, 1), made on first use."""
        from kernels.kinematics import BatchedKinematics

        fk = self._by_size.get(count)
        if fk is None:
            fk = BatchedKinematics(self.chain, (count, 1), self.device, self.ee_link, self.base)
            self._by_size[count] = fk
        return fk

    def __call__(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """q (M, nq) [rad] -> p (M, 3) [m], R (M, 3, 3)."""
        import warp as wp

        from planner.warp_bridge import to_torch, to_warp, torch_stream

        count = q.shape[0]
        fk = self.kinematics_for(count)
        q = q.to(torch.float32).contiguous().view(count, 1, -1)
        with torch_stream(self.device):
            _, position, quaternion = fk.forward(to_warp(q, wp.float32, "q"))
        position = to_torch(position).view(count, 3)
        return position, quaternion_to_matrix(to_torch(quaternion).view(count, 4))

    def position(self, q: torch.Tensor) -> torch.Tensor:
        """q (M, nq) [rad] -> p (M, 3) [m] only: no rotation matrices (the loop's per-step checks
        need the position; the rotation is ~30 small tensor ops, each a kernel launch on CUDA)."""
        import warp as wp

        from planner.warp_bridge import to_torch, to_warp, torch_stream

        count = q.shape[0]
        fk = self.kinematics_for(count)
        q = q.to(torch.float32).contiguous().view(count, 1, -1)
        with torch_stream(self.device):
            _, position, _ = fk.forward(to_warp(q, wp.float32, "q"))
        return to_torch(position).view(count, 3)

    def link_poses(self, q: torch.Tensor) -> torch.Tensor:
        """World poses of every link for q (M, nq): (M, L, 7) [px, py, pz, qx, qy, qz, qw] (a copy)."""
        import warp as wp

        from planner.warp_bridge import to_torch, to_warp, torch_stream

        count = q.shape[0]
        fk = self.kinematics_for(count)
        q = q.to(torch.float32).contiguous().view(count, 1, -1)
        with torch_stream(self.device):
            poses, _, _ = fk.forward(to_warp(q, wp.float32, "q"))
        return to_torch(poses).view(count, -1, 7).clone()


class PlannerCost:
    """The composite per-step cost, a ``CostFunction`` for planner.mpc.mppi.MPPI.

    config: CostWeights (alpha_p, alpha_o, alpha_limits, alpha_c, alpha_rejection, rejection_radius).
    kinematics: end-effector FK (see module doc). goal_position: (3,) [m]. dof: nq.
    goal_rotation: (3, 3) target orientation (None: no orientation term; the closed loop passes
    the start pose's orientation). lower, upper: (nq,) [rad]; velocity_limit: (nq,) [rad/s].
    contact: optional ContactCost. limit_margin: [rad] kept from the position limits.
    """

    def __init__(
        self,
        config: CostWeights,
        kinematics: Kinematics,
        goal_position,
        *,
        dof: int,
        goal_rotation=None,
        lower=None,
        upper=None,
        velocity_limit=None,
        contact: ContactCost | None = None,
        limit_margin: float = 0.05,
        device: str = "cpu",
        dtype: torch.dtype = torch.float32,
    ):
        self.config, self.kinematics, self.contact = config, kinematics, contact
        as_tensor = lambda v: None if v is None else torch.as_tensor(v, dtype=dtype, device=device)  # noqa: E731
        self.goal_position = as_tensor(goal_position).reshape(3)
        self.goal_rotation = as_tensor(goal_rotation)
        self.lower = None if lower is None else as_tensor(lower) + limit_margin
        self.upper = None if upper is None else as_tensor(upper) - limit_margin
        self.velocity_limit = as_tensor(velocity_limit)
        self.rejection = RejectionPenalty(
            dof,
            weight=config.alpha_rejection,
            radius=config.rejection_radius,
            device=device,
            dtype=dtype,
        )
        self.terms: dict[str, torch.Tensor] = {}  # the last call's weighted terms, (N, H) each
        # the settings the command choice changes between calls, kept in tensors too so that a
        # captured CUDA graph of a call reads their current values (``capturable``)
        self._contact_weight = torch.zeros((), dtype=dtype, device=device)  # alpha_c collision_scale
        self._joint_goal = torch.zeros(dof, dtype=dtype, device=device)
        self._joint_weight = torch.zeros((), dtype=dtype, device=device)
        self._joint_goal_set = False
        self.collision_scale = 1.0  # multiplies alpha_c (the command choice relaxes it on a stall)
        self.joint_goal = None  # (nq,) [rad]: the ``configuration`` recovery's target
        self.joint_weight = 0.0  # w_j: weight of |q - joint_goal| [rad] while joint_goal is set
        #: every term computed on every call with tensor weights (no branch on the settings above),
        #: so that one CUDA graph of a call serves all of them (``MPPIConfig.graph``); the sums are
        #: the same (an unset term adds exact zeros)
        self.capturable = False

    @property
    def collision_scale(self) -> float:
        return self._collision_scale

    @collision_scale.setter
    def collision_scale(self, value: float) -> None:
        self._collision_scale = float(value)
        self._contact_weight.fill_(self.config.alpha_c * self._collision_scale)

    @property
    def joint_goal(self) -> torch.Tensor | None:
        return self._joint_goal if self._joint_goal_set else None

    @joint_goal.setter
    def joint_goal(self, value) -> None:
        self._joint_goal_set = value is not None
        if value is None:
            self._joint_goal.zero_()
        else:
            self._joint_goal.copy_(torch.as_tensor(value, dtype=self._joint_goal.dtype).reshape(-1))
        self._joint_weight.fill_(self._joint_weight_value if self._joint_goal_set else 0.0)

    @property
    def joint_weight(self) -> float:
        return self._joint_weight_value

    @joint_weight.setter
    def joint_weight(self, value: float) -> None:
        self._joint_weight_value = float(value)
        self._joint_weight.fill_(self._joint_weight_value if self._joint_goal_set else 0.0)

    def state_dict(self) -> dict:
        """The settings the command choice changes during a run (planner/loop/checkpoint.py)."""
        goal = self.joint_goal
        return {
            "goal_position": self.goal_position.detach().cpu().clone(),
            "collision_scale": self.collision_scale,
            "joint_weight": self.joint_weight,
            "joint_goal": None if goal is None else goal.detach().cpu().clone(),
            "rejection": self.rejection.state_dict(),
        }

    def load_state_dict(self, state: dict) -> None:
        """Set them back, in place (a captured graph reads the tensors)."""
        self.goal_position.copy_(state["goal_position"])
        self.collision_scale = state["collision_scale"]
        self.joint_weight = state["joint_weight"]
        self.joint_goal = state["joint_goal"]
        self.rejection.load_state_dict(state["rejection"])

    def end_effector(self, states: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """FK of every predicted state: (..., 2 nq) -> p (..., 3) [m], R (..., 3, 3)."""
        nq = states.shape[-1] // 2
        batch = states.shape[:-1]
        position, rotation = self.kinematics(states[..., :nq].reshape(-1, nq))
        return position.reshape(*batch, 3), rotation.reshape(*batch, 3, 3)

    def __call__(self, states: torch.Tensor, controls: torch.Tensor) -> torch.Tensor:
        """Per-step cost c (N, H) of predicted states X (N, H, 2 nq) under U (N, H, nq)."""
        cfg = self.config
        nq = controls.shape[-1]
        q = states[..., :nq]
        position, rotation = self.end_effector(states)
        terms = {"goal": cfg.alpha_p * (position - self.goal_position).norm(dim=-1)}
        if self.goal_rotation is not None and cfg.alpha_o > 0:
            terms["orientation"] = cfg.alpha_o * orientation_error(rotation, self.goal_rotation)
        if self.lower is not None:
            excess = torch.relu(q - self.upper) + torch.relu(self.lower - q)
            terms["joint_limits"] = cfg.alpha_limits * excess.sum(dim=-1)
        if self.velocity_limit is not None:
            terms["velocity_limits"] = cfg.alpha_limits * torch.relu(
                controls.abs() - self.velocity_limit
            ).sum(-1)
        if self.contact is not None and cfg.alpha_c > 0:
            terms["contact"] = self._contact_weight.to(q.dtype) * self.contact(states)
        if self.capturable:
            terms["joint_goal"] = self._joint_weight.to(q.dtype) * (q - self._joint_goal.to(q.dtype)).norm(
                dim=-1
            )
        elif self.joint_goal is not None and self.joint_weight > 0:
            terms["joint_goal"] = self.joint_weight * (q - self.joint_goal.to(q.dtype)).norm(dim=-1)
        if self.capturable or self.rejection.count:
            penalty = torch.zeros_like(terms["goal"])
            penalty[:, 0] = self.rejection(controls)
            terms["rejection"] = penalty
        self.terms = terms
        total = terms["goal"].clone()
        for name, value in terms.items():
            if name != "goal":
                total.add_(value)
        return total

    def goal_distance(self, q: torch.Tensor) -> torch.Tensor:
        """|p_ee(q) - p_goal| [m] for q (..., nq)."""
        position = end_effector_position(self.kinematics, q.reshape(-1, q.shape[-1]))
        return (position - self.goal_position).norm(dim=-1).reshape(q.shape[:-1])

    def end_effector_position(self, states: torch.Tensor) -> torch.Tensor:
        """``end_effector``'s p (..., 3) [m] alone, for (..., 2 nq) states."""
        nq = states.shape[-1] // 2
        position = end_effector_position(self.kinematics, states[..., :nq].reshape(-1, nq))
        return position.reshape(*states.shape[:-1], 3)

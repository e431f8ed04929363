"""MPPI's per-step costs c(x_h, u_h), (N, H); MPPI discounts them by gamma^h (planner/mppi.py).

With p_ee, R_ee the end-effector position [m] and rotation of the predicted state x = (q, qd)::

    c = alpha_p |p_ee - p_goal|                                      goal position  [m]
      + alpha_o (3 - trace(R_goal^T R_ee)) / 2                       orientation = 1 - cos(angle)
      + alpha_limits sum_j [relu(q_j - hi_j) + relu(lo_j - q_j)]     joint limits (inside a margin)
      + alpha_limits sum_j relu(|u_j| - v_j)                         velocity limits
      + alpha_c F_contact(x)                                         collision term (see below)
      + alpha_rejection [h = 0] sum_m exp(-|u_0 - r_m|^2 / (2 s^2))   certifier-rejected commands

hi/lo are the position limits shrunk by ``limit_margin``. The collision term is injected as a
callable ``contact(states (N, H, 2 nq)) -> (N, H)``; without one it is absent. Three are here:
``NewtonContactCost`` (the paper's: Newton's penalty contact force [N] of the robot's collision
shapes against the obstacle meshes, kernels/contact_cost.py), ``RiskContourCost`` (the Cantelli
risk of the inflated link ellipsoids, what the gate certifies) and ``CollisionSum`` (both added). The rejection term makes
Algorithm 1's line 11 concrete: after the gate rejects u*, sequences that start near u* cost more,
so re-optimisation moves away from it.

Forward kinematics is injected: ``kinematics(q (M, nq)) -> (p (M, 3) [m], R (M, 3, 3))`` for
the end effector, on the planner's device.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from kernels.falsify import fibonacci_sphere

from .mppi import MPPIConfig

__all__ = [
    "PlannerCost",
    "RejectionPenalty",
    "orientation_error",
    "quaternion_to_matrix",
    "Kinematics",
    "ContactCost",
    "WarpEndEffector",
    "RiskContourCost",
    "NewtonContactCost",
    "CollisionSum",
    "obstacle_contact_meshes",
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

        from .warp_bridge import to_torch, to_warp, torch_stream

        count = q.shape[0]
        fk = self.kinematics_for(count)
        q = q.to(torch.float32).contiguous().view(count, 1, -1)
        with torch_stream(self.device):
            _, position, quaternion = fk.forward(to_warp(q, wp.float32, "q"))
        position = to_torch(position).view(count, 3)
        return position, quaternion_to_matrix(to_torch(quaternion).view(count, 4))

    def link_poses(self, q: torch.Tensor) -> torch.Tensor:
        """World poses of every link for q (M, nq): (M, L, 7) [px, py, pz, qx, qy, qz, qw] (a copy)."""
        import warp as wp

        from .warp_bridge import to_torch, to_warp, torch_stream

        count = q.shape[0]
        fk = self.kinematics_for(count)
        q = q.to(torch.float32).contiguous().view(count, 1, -1)
        with torch_stream(self.device):
            poses, _, _ = fk.forward(to_warp(q, wp.float32, "q"))
        return to_torch(poses).view(count, -1, 7).clone()


class RiskContourCost:
    """A ``ContactCost`` that sees what the gate sees: the Cantelli risk of the inflated link
    ellipsoids of every predicted state against the obstacles, at the gate's Delta_o.

    For state (n, h) the ellipsoids are posed at q + (h + 1) dt E[w] and inflated for a joint std
    of ``inflation``: ``"step"`` dt std(w) at every h, the one-step noise the gate inflates by when
    the closed loop, re-observing the state every step, certifies the move into state h;
    ``"accumulated"`` sqrt(h + 1) dt std(w), the open-loop spread after h + 1 steps (equal for
    h = 0; planner/gate.py). The accumulated rule grows the Panda's forearm ellipsoid past the
    ~0.23 m gap between franka_hearts' Delta_o contours by h ~ 5, so every plan through the gap
    looks like a collision and MPPI stays put. The ellipsoids are probed at P points (``probe_count`` = 7: the centre and the ends
    of L's columns; more: the centre and a Fibonacci sphere of P - 1 surface points)::

        cost[n, h] = sum_{e, p, i} relu(risk_i(x_{e,p}) - margin * Delta_o) / Delta_o

    risk_i is obstacle i's Cantelli bound (1 inside the mean obstacle; kernels/risk_field.py).
    So the cost is 0 while every probe point is well inside the Delta_o-safe set and grows to
    ~1/Delta_o per point inside an obstacle. It is the planner's stand-in for the paper's contact
    force against the risk-contour meshes (kernels/contact_cost.py, pass it as ``contact``
    instead); unlike the mesh force it also covers the inflation the gate adds.

    ``field`` picks how risk_i is evaluated: ``"grid"`` (default) samples the precomputed margin
    grid of kernels/risk_grid.py (float32, trilinear, built once per scene in float64 from the exact
    P1/P2, ``grid_cells`` cells along each obstacle box's longest side); ``"exact"`` evaluates the
    moment polynomials in float64 at every probe point (kernels/risk_field.py). The cost only steers
    MPPI; the gate certifies against the exact polynomials either way (docs/benchmarks.md compares
    the two: error near the contours, time per iteration, planning outcomes). A scene with an
    obstacle no finite grid holds (a floor plane, an endless pole) gets the exact field
    (``field_mode`` says which is used).

    robot; obstacles (scenes' UncertainObstacle list); delta_o; motion (gate.MotionUncertainty);
    dt [s]; delta_ell for the inflation scale; sample_count N, horizon H; device.
    """

    name = "risk"  # the closed loop's ``collision`` label of this term

    def __init__(
        self,
        robot,
        obstacles,
        delta_o: float,
        motion,
        dt: float,
        delta_ell: float,
        *,
        sample_count: int,
        horizon: int,
        device: str = "cpu",
        margin: float = 0.5,
        probe_count: int = 7,
        inflation: str = "accumulated",
        field: str = "grid",
        grid_cells: int = 96,
    ):
        import warp as wp

        from kernels.risk_field import RiskField, risk_polynomials
        from kernels.risk_grid import RiskGrid, UnboundedRiskError, build_risk_grid

        from .link_ellipsoids import LinkEllipsoids, inflation_scale
        from .warp_bridge import to_torch, to_warp

        n, h, nq = int(sample_count), int(horizon), robot.nq
        if inflation not in ("step", "accumulated"):
            raise ValueError(f"inflation must be 'step' or 'accumulated', got {inflation!r}")
        if field not in ("grid", "exact"):
            raise ValueError(f"field must be 'grid' or 'exact', got {field!r}")
        self.inflation, self.field_mode = inflation, field
        self.delta_o, self.margin, self.device = float(delta_o), float(margin), device
        self.links = LinkEllipsoids(robot, (n, h), device)
        self.scale = inflation_scale(delta_ell, nq, motion.distribution)
        steps = torch.arange(1, h + 1, dtype=torch.float32, device=device).view(1, h, 1)
        self.offset = (dt * motion.mean * steps).expand(1, h, nq).contiguous()  # (1, H, nq) [rad]
        growth = steps.sqrt() if inflation == "accumulated" else torch.ones_like(steps)
        self.joint_std = (dt * motion.std * growth).expand(n, h, nq).contiguous()  # (N, H, nq) [rad]
        self.q = torch.zeros(n, h, nq, dtype=torch.float32, device=device)
        self._q_wp, self._std_wp = (
            to_warp(self.q, wp.float32, "q"),
            to_warp(self.joint_std, wp.float32, "joint_std"),
        )
        self.centres = to_torch(self.links.centres)  # (N, H, E, 3)
        self.axes = to_torch(self.links.axes)  # (N, H, E, 3, 3)
        if probe_count <= 7:  # centre and the six ends of L's columns
            probe = torch.cat([torch.zeros(1, 3), torch.eye(3), -torch.eye(3)])
        else:  # centre and a Fibonacci sphere: c + L u is on the surface for every unit u
            sphere = torch.as_tensor(fibonacci_sphere(probe_count - 1))
            probe = torch.cat([torch.zeros(1, 3, dtype=torch.float64), sphere]).float()
        self.probe = probe.to(device)  # (P, 3) in the unit ball
        probe = self.probe
        self.obstacle_count = len(obstacles)
        model = None
        if field == "grid":
            # the grid's box holds every risk above floor; below the cost's threshold nothing is lost
            floor = min(0.01, 0.5 * self.margin * self.delta_o) if self.margin > 0 else 0.01
            moments = [(o.mean_polynomial.to_arrays(), o.variance_polynomial.to_arrays()) for o in obstacles]
            transforms = np.array([o.world_to_local for o in obstacles]).reshape(-1, 4, 4)
            try:
                model = build_risk_grid(moments, transforms, floor=floor, cells=grid_cells,
                                        bounds=[o.bounds for o in obstacles])  # fmt: skip
            except UnboundedRiskError:  # a floor plane or an endless pole: no box holds it
                self.field_mode = "exact"
        if model is not None:
            self.grid = RiskGrid(model, device)
            self._probe_wp = to_warp(probe.float().contiguous(), wp.vec3, "probes")
            self.ellipsoid_costs = torch.zeros(n, h, self.centres.shape[2], dtype=torch.float32, device=device)
            self._ellipsoid_costs_wp = to_warp(self.ellipsoid_costs, wp.float32, "ellipsoid_costs")
            self.total = torch.zeros(n, h, dtype=torch.float32, device=device)  # (N, H), the result buffer
            return
        edge = self.centres.shape[2] * probe.shape[0]
        self.points = torch.zeros(n, h, edge, 3, dtype=torch.float64, device=device)
        self._points_wp = to_warp(self.points.view(-1, 3), wp.vec3d, "points")
        moments = [risk_polynomials(o) for o in obstacles]
        transforms = np.array([o.world_to_local for o in obstacles]).reshape(-1, 4, 4)
        self.field = RiskField(moments, transforms, n * h * edge, device)  # eps 0: a cost, not a proof
        self.risk = to_torch(self.field.risk)  # (N H E P, K)
        self.obstacle_count = len(obstacles)

    def __call__(self, states: torch.Tensor) -> torch.Tensor:
        """Risk cost (N, H) of predicted states X (N, H, 2 nq).

        With the grid field the result is the cost's own buffer: the next call overwrites it.
        """
        from .warp_bridge import torch_stream

        nq = self.q.shape[-1]
        n, h = self.q.shape[:2]
        torch.add(states[..., :nq], self.offset, out=self.q)
        if self.field_mode == "grid":
            with torch_stream(self.device):
                self.links.pose(self._q_wp, self._std_wp, self.scale)
                self.grid.ellipsoid_cost(self.links.centres, self.links.axes, self._probe_wp,
                                         self.margin * self.delta_o, self.delta_o, self._ellipsoid_costs_wp)  # fmt: skip
            torch.sum(self.ellipsoid_costs, dim=-1, out=self.total)
            return self.total if states.dtype == torch.float32 else self.total.to(states.dtype)
        with torch_stream(self.device):
            self.links.pose(self._q_wp, self._std_wp, self.scale)
        # points = c + L u for the probe directions u: (N, H, E, P, 3)
        points = self.centres.unsqueeze(3) + torch.einsum("nheij,pj->nhepi", self.axes, self.probe)
        self.points.view(n, h, -1, 3).copy_(points.reshape(n, h, -1, 3))
        if self.obstacle_count == 0:
            return torch.zeros(n, h, dtype=states.dtype, device=states.device)
        with torch_stream(self.device):
            self.field.launch(self._points_wp, self.points.shape[0] * self.points.shape[1] * self.points.shape[2],
                              self.delta_o)  # fmt: skip
        excess = torch.relu(self.risk - self.margin * self.delta_o) / self.delta_o  # (N H E P, K)
        return excess.view(n, h, -1).sum(dim=-1).to(states.dtype)


def obstacle_contact_meshes(
    obstacles, delta_o: float, resolution: int | None = None
) -> list[tuple[np.ndarray, np.ndarray]]:
    """The meshes the contact cost collides with, one per obstacle: its scanned mesh where the scene
    gives one (``UncertainObstacle.mesh``), else the boundary of its risk contour
    { p : risk(p) = Delta_o } by marching cubes (``scenes.meshing.risk_contour_mesh``, ``resolution``
    cells along the longest side; None: ``scenes.meshing.CONTACT_MESH_RESOLUTION``).
    Returns (vertices (V, 3) world [m], faces (F, 3)); obstacles whose unsafe region is empty give
    no mesh."""
    from scenes.meshing import CONTACT_MESH_RESOLUTION, risk_contour_mesh

    resolution = CONTACT_MESH_RESOLUTION if resolution is None else int(resolution)
    meshes = []
    for obstacle in obstacles:
        mesh = (
            obstacle.mesh if obstacle.mesh is not None else risk_contour_mesh(obstacle, delta_o, resolution)
        )
        if len(mesh[1]):
            meshes.append(mesh)
    return meshes


class NewtonContactCost:
    """A ``ContactCost`` from Newton's contact forces (kernels/contact_cost.ContactForceCost)::

        F(x_nh) = sum_c k max(0, -d_c) + sum_p k depth_p      [N]

    the penalty force of every contact c (signed distance d_c) between the robot's collision shapes
    at q_nh and the obstacle meshes, plus the interior-point term for shapes deep inside a mesh.
    PlannerCost multiplies it by alpha_c (paper: 10 [1/N]). Exactly 0 while no link touches a mesh.

    robot: scenes.robots.RobotDescription. meshes: list of (vertices (V, 3) world [m], faces (F, 3))
    (``obstacle_contact_meshes``, or ``from_scene``). sample_count N, horizon H: the batch of every
    call. base: (4, 4) world pose of the robot's root link (None: identity; scenes do not place the
    base today, and the planner's FK assumes the same). ``options`` go to ContactForceCost
    (contact_stiffness, contacts_per_state, ...).

    Unlike RiskContourCost the links are not inflated for the motion noise: the mesh is the risk
    contour itself, so plans may graze what the gate (inflated ellipsoids) then rejects.
    """

    name = "contact"  # the closed loop's ``collision`` label of this term

    def __init__(
        self,
        robot,
        meshes,
        *,
        sample_count: int,
        horizon: int,
        device: str = "cpu",
        base=None,
        **options,
    ):
        import warp as wp

        from kernels.contact_cost import ContactForceCost

        from .warp_bridge import to_torch, to_warp, torch_device

        n, h, nq = int(sample_count), int(horizon), robot.nq
        self.device = device
        self.contact = ContactForceCost(robot, meshes, n, h, device, alpha_c=1.0, base=base, **options)
        # states (N, H, 2 nq) hold q in a strided slice; one persistent contiguous float32 copy of
        # it is what Warp reads (copy_ allocates nothing, so a CUDA graph can capture the call).
        self.q = torch.zeros(n, h, nq, dtype=torch.float32, device=torch_device(device))
        self._q_wp = to_warp(self.q, wp.float32, "q")
        self.force = to_torch(self.contact.force)  # (N, H) [N], shares memory with Warp's buffer

    @classmethod
    def from_scene(
        cls,
        robot,
        obstacles,
        delta_o: float,
        *,
        sample_count: int,
        horizon: int,
        device: str = "cpu",
        mesh_resolution: int | None = None,
        base=None,
        **options,
    ) -> NewtonContactCost:
        """Against ``obstacle_contact_meshes(obstacles, delta_o, mesh_resolution)`` (a scene's obstacles)."""
        meshes = obstacle_contact_meshes(obstacles, delta_o, mesh_resolution)
        return cls(
            robot, meshes, sample_count=sample_count, horizon=horizon, device=device, base=base, **options
        )

    def __call__(self, states: torch.Tensor) -> torch.Tensor:
        """Contact force (N, H) [N] of predicted states X (N, H, 2 nq) (q = X[..., :nq] [rad]).

        The result is a view of the cost's buffer: the next call overwrites it.
        """
        from .warp_bridge import torch_stream

        nq = self.q.shape[-1]
        if states.shape[:2] != self.q.shape[:2] or states.shape[-1] < nq:
            raise ValueError(
                f"states: expected ({self.q.shape[0]}, {self.q.shape[1]}, >= {nq}), got {tuple(states.shape)}"
            )
        self.q.copy_(states[..., :nq])
        with torch_stream(self.device):
            self.contact.evaluate(self._q_wp)
        return self.force if states.dtype == torch.float32 else self.force.to(states.dtype)


class CollisionSum:
    """The sum of collision terms (e.g. RiskContourCost + NewtonContactCost), a ``ContactCost``;
    each term keeps its own units, so PlannerCost's alpha_c weighs both as it weighs either alone."""

    name = "both"

    def __init__(self, *terms: ContactCost):
        if not terms:
            raise ValueError("CollisionSum needs at least one term")
        self.terms = terms

    def __call__(self, states: torch.Tensor) -> torch.Tensor:
        """Sum over the terms of term(states), (N, H)."""
        total = self.terms[0](states)
        for term in self.terms[1:]:
            total = total + term(states)
        return total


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
        self.weight, self.radius = float(weight), float(radius)
        self.commands = torch.zeros(capacity, dof, dtype=dtype, device=device)
        self.active = torch.zeros(capacity, dtype=dtype, device=device)  # 1 where a rejection is stored
        self._next = 0

    def reject(self, command: torch.Tensor) -> None:
        """Remember a rejected first command u* (nq,) [rad/s]."""
        slot = self._next % len(self.active)
        self.commands[slot].copy_(command)
        self.active[slot] = 1.0
        self._next += 1

    def clear(self) -> None:
        """Forget every rejection (a new control step starts from a new state)."""
        self.active.zero_()
        self._next = 0

    @property
    def count(self) -> int:
        return min(self._next, len(self.active))

    def __call__(self, controls: torch.Tensor) -> torch.Tensor:
        """Penalty of each sequence's first command, (N,), from U (N, H, nq)."""
        first = controls[:, 0, :]  # (N, nq)
        distance_sq = torch.cdist(first, self.commands).square()  # (N, M)
        kernel = torch.exp(-distance_sq / (2.0 * self.radius**2)) * self.active
        return self.weight * kernel.sum(dim=1)


class PlannerCost:
    """The composite per-step cost, a ``CostFunction`` for planner.mppi.MPPI.

    config: weights (alpha_p, alpha_o, alpha_limits, alpha_c, alpha_rejection, rejection_radius).
    kinematics: end-effector FK (see module doc). goal_position: (3,) [m]. dof: nq.
    goal_rotation: (3, 3) target orientation (None: no orientation term; the closed loop passes
    the start pose's orientation). lower, upper: (nq,) [rad]; velocity_limit: (nq,) [rad/s].
    contact: optional ContactCost. limit_margin: [rad] kept from the position limits.
    """

    def __init__(
        self,
        config: MPPIConfig,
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
            terms["contact"] = cfg.alpha_c * self.contact(states)
        if self.rejection.count:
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
        position, _ = self.kinematics(q.reshape(-1, q.shape[-1]))
        return (position - self.goal_position).norm(dim=-1).reshape(q.shape[:-1])

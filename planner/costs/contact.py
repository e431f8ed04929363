"""The Newton contact-force collision term (the paper's) and the obstacle meshes it collides with."""


from __future__ import annotations

import numpy as np
import torch

__all__ = ["obstacle_contact_meshes", "NewtonContactCost"]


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
        from planner.warp_bridge import to_torch, to_warp, torch_device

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
        from planner.warp_bridge import torch_stream

        nq = self.q.shape[-1]
        if states.shape[:2] != self.q.shape[:2] or states.shape[-1] < nq:
            raise ValueError(
                f"states: expected ({self.q.shape[0]}, {self.q.shape[1]}, >= {nq}), got {tuple(states.shape)}"
            )
        self.q.copy_(states[..., :nq])
        with torch_stream(self.device):
            self.contact.evaluate(self._q_wp)
        return self.force if states.dtype == torch.float32 else self.force.to(states.dtype)

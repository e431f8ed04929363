"""The Newton contact-force collision term (the paper's) and the obstacle meshes it collides with.

``ContactForceCost`` builds the Newton model (the robot's collision shapes in one world per
predicted state, the obstacles as global static meshes) and its buffers once and then only
launches (kernels/contact_cost.py: the force kernels and their launchers);
``NewtonContactCost`` is the ``ContactCost`` MPPI calls on torch states.
"""

from __future__ import annotations

import numpy as np
import torch
import trimesh
import warp as wp

from kernels.contact_cost import launch_contact_forces, launch_interior_forces, launch_joint_q
from kernels.falsify import fibonacci_sphere
from kernels.kinematics import BatchedKinematics, matrix_to_transform
from planner.errors import InputError
from planner.warp_bridge import to_torch, to_warp, torch_device, torch_stream
from scenes.meshing import CONTACT_MESH_RESOLUTION, risk_contour_mesh

__all__ = ["ContactForceCost", "LINK_SHAPES", "NewtonContactCost", "obstacle_contact_meshes"]

#: what of each link Newton collides (``ContactForceCost(link_shape=...)``)
LINK_SHAPES = ("convex_hull", "mesh", "sphere", "ellipsoid")


def _check_ellipsoids(robot, link_ellipsoids) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    links = set(robot.kinematic_chain().link_names)
    checked = {}
    for name, value in link_ellipsoids.items():
        if name not in links:
            raise InputError(f"link_ellipsoids: {name!r} is not a link of {robot.name}")
        centre, axes = (np.asarray(v, dtype=np.float64) for v in value)
        if (
            centre.shape != (3,)
            or axes.shape != (3, 3)
            or not (np.all(np.isfinite(centre)) and np.all(np.isfinite(axes)))
        ):
            raise InputError(f"link_ellipsoids[{name!r}]: expected finite centre (3,) and axes (3, 3)")
        if np.linalg.svd(axes, compute_uv=False)[-1] <= 1e-6:
            raise InputError(f"link_ellipsoids[{name!r}]: axes must be non-singular")
        checked[name] = (centre, axes)
    return checked


def _ellipsoid_polytope(
    centre: np.ndarray, axes: np.ndarray, subdivisions: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """A convex polytope (vertices (V, 3), faces (F, 3)) that contains {c + A u : |u| <= 1}: an
    icosphere scaled by 1 / (its inradius), so that it contains the unit ball, mapped by c + A u
    (an affine map keeps the containment). 42 vertices, semi-axes at most 7 % longer."""
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    inradius = float(np.min(np.einsum("fi,fi->f", sphere.face_normals, sphere.vertices[sphere.faces[:, 0]])))
    vertices = centre + (np.asarray(sphere.vertices) / inradius) @ axes.T
    return vertices.astype(np.float32), np.asarray(sphere.faces, dtype=np.int32)


def _replace_by_ellipsoids(builder, link_ellipsoids) -> None:
    """Turn off the collisions of the builder's (one robot's) shapes and add, per given link, a
    convex polytope containing its ellipsoid (``_ellipsoid_polytope``). Newton's smooth ellipsoid
    shape needs many GJK iterations per triangle: far slower against the 24-cell contours than
    polytopes of this size (docs/benchmarks.md, "GPU session of 2026-12-13")."""
    import newton
    from newton import ShapeFlags

    for i in range(builder.shape_count):
        builder.shape_flags[i] &= ~int(ShapeFlags.COLLIDE_SHAPES)
    bodies = {label.rsplit("/", 1)[-1]: b for b, label in enumerate(builder.body_label)}
    for name, (centre, axes) in link_ellipsoids.items():
        if name not in bodies:
            raise InputError(
                f"link_ellipsoids: Newton has no body for link {name!r} (fixed joints collapsed?)"
            )
        vertices, faces = _ellipsoid_polytope(centre, axes)
        builder.add_shape_convex_hull(body=bodies[name], mesh=newton.Mesh(vertices, faces.reshape(-1)))


def _farthest_points(points: np.ndarray, count: int) -> np.ndarray:
    """Deterministic farthest-point subsample of (V, 3) points (all of them when V <= count)."""
    if len(points) <= count:
        return points
    chosen = [int(np.argmax(np.linalg.norm(points - points.mean(0), axis=1)))]
    distance = np.linalg.norm(points - points[chosen[0]], axis=1)
    while len(chosen) < count:
        chosen.append(int(np.argmax(distance)))
        distance = np.minimum(distance, np.linalg.norm(points - points[chosen[-1]], axis=1))
    return points[chosen]


def _is_convex(vertices: np.ndarray, faces: np.ndarray, tolerance: float = 1e-3) -> bool:
    """A closed mesh is convex when its volume equals its convex hull's (relative tolerance)."""
    mesh = trimesh.Trimesh(vertices, faces, process=True)
    if not mesh.is_watertight or mesh.volume <= 0:
        return False
    return bool(mesh.volume >= (1.0 - tolerance) * mesh.convex_hull.volume)


def _check_meshes(obstacle_meshes) -> list[tuple[np.ndarray, np.ndarray]]:
    checked = []
    for i, mesh in enumerate(obstacle_meshes):
        try:
            vertices, faces = mesh
        except (TypeError, ValueError):
            raise InputError(f"obstacle_meshes[{i}]: expected (vertices (V, 3), faces (F, 3))") from None
        vertices = np.asarray(vertices, dtype=np.float64)
        faces = np.asarray(faces)
        if vertices.size == 0 and faces.size == 0:
            continue  # an empty risk contour (no unsafe region): nothing to collide with
        if (
            vertices.ndim != 2
            or vertices.shape[1] != 3
            or len(vertices) < 3
            or not np.all(np.isfinite(vertices))
        ):
            raise InputError(
                f"obstacle_meshes[{i}]: vertices must be finite (V >= 3, 3), got {vertices.shape}"
            )
        if (
            faces.ndim != 2
            or faces.shape[1] != 3
            or len(faces) == 0
            or not np.issubdtype(faces.dtype, np.integer)
        ):
            raise InputError(
                f"obstacle_meshes[{i}]: faces must be integer (F >= 1, 3), got {faces.shape} {faces.dtype}"
            )
        if faces.min() < 0 or faces.max() >= len(vertices):
            raise InputError(f"obstacle_meshes[{i}]: face indices must lie in [0, {len(vertices)})")
        checked.append((vertices, faces.astype(np.int32)))
    return checked


class ContactForceCost:
    """alpha_c * sum |F_contact| for every predicted state of an (N, H, nq) rollout, on Warp arrays.

    One Newton model holds the robot (its URDF collision shapes) replicated into W = N * H worlds,
    one world per predicted state (n, h), and the obstacles as global static meshes shared by all
    worlds. Only robot-vs-obstacle shape pairs reach Newton's collision pipeline (explicit broad
    phase). ``evaluate`` launches: the joint coordinates and Newton's FK, Newton's collide, the
    penalty forces of the contacts and of the interior points (kernels/contact_cost.py has the
    math). Solver-based contact forces (SolverMuJoCo + SensorContact) are the alternative the
    design notes describe; they need a solver step per batch (docs/benchmarks.md); the penalty
    force needs none.

    Args:
        robot: ``scenes.robots.RobotDescription``.
        obstacle_meshes: list of (vertices (V, 3) world [m], faces (F, 3) int): static obstacles
            (closed, outward-wound meshes; empty ones are skipped).
        sample_count, horizon: N, H; ``evaluate`` takes q of shape (N, H, nq).
        device: Warp device string.
        alpha_c: cost weight [1/N].
        contact_stiffness: k of the penalty contact force F = k * depth [N/m].
        base: (4, 4) world pose of the robot's root link (identity when None).
        contacts_per_state: contact buffer size per world; contacts beyond
            contacts_per_state * N * H in one evaluation are dropped (see ``overflowed``;
            ``grow_if_overflowed`` doubles the buffer for the next evaluations).
        interior_points_per_link: hull points per link tested for being inside an obstacle
            (0 disables the interior term). max_depth: deepest interior point counted [m].
        link_shape: what of each link Newton collides: ``convex_hull`` (default; volumetric
            convex-vs-mesh depths), ``mesh`` (the link's triangle mesh) or ``sphere`` (its bounding
            sphere: the cheapest narrow phase, and a superset of the link) or ``ellipsoid``: the
            given ``link_ellipsoids`` in place of the link geometry (e.g. the inflated ellipsoids
            the safety gate certifies, so that the cost is zero exactly where they clear the
            obstacles).
        link_ellipsoids: {link name: (centre (3,), axes (3, 3))} in the link frames [m], the
            ellipsoid {c + A u : |u| <= 1}; required by and only used with ``link_shape="ellipsoid"``.
        obstacle_sdf: attach a sparse signed-distance field to each non-convex obstacle mesh
            (Newton's ``Mesh.build_sdf``, CUDA only): mesh-vs-mesh pairs then take Newton's SDF
            route instead of triangle-vs-triangle tests. ``sdf_voxel`` [m] is its voxel size.
        reduce_contacts: Newton's contact reduction for mesh pairs (fewer, representative
            contacts per pair; the cost then sums the kept contacts' forces).
        triangle_pairs_per_state: Newton's mesh triangle-pair buffer per world (its automatic
            estimate needs ~0.3 GB per 1000 worlds); pairs beyond it are dropped with a warning
            (``triangle_buffer_overflowed``; ``grow_if_overflowed`` doubles it).

    Outputs (allocated once): cost (N, H) float32; force (N, H) float32 sum |F| [N].
    """

    def __init__(
        self,
        robot,
        obstacle_meshes,
        sample_count: int,
        horizon: int,
        device: str,
        alpha_c: float = 1.0,
        contact_stiffness: float = 1.0e4,
        base: np.ndarray | None = None,
        contacts_per_state: int = 32,
        interior_points_per_link: int = 24,
        max_depth: float = 1.0,
        link_shape: str = "convex_hull",
        triangle_pairs_per_state: int = 256,
        obstacle_sdf: bool = False,
        sdf_voxel: float = 0.005,
        reduce_contacts: bool = True,
        link_ellipsoids: dict | None = None,
    ):
        import newton

        self.sample_count, self.horizon = int(sample_count), int(horizon)
        if self.sample_count < 1 or self.horizon < 1:
            raise InputError(f"sample_count and horizon must be >= 1, got {sample_count}, {horizon}")
        if not (
            np.isfinite(alpha_c) and alpha_c >= 0 and np.isfinite(contact_stiffness) and contact_stiffness > 0
        ):
            raise InputError(
                f"alpha_c must be >= 0 and contact_stiffness > 0, got {alpha_c}, {contact_stiffness}"
            )
        if link_shape not in LINK_SHAPES:
            raise InputError(f"link_shape {link_shape!r}: expected one of {', '.join(LINK_SHAPES)}")
        if (link_shape == "ellipsoid") != (link_ellipsoids is not None):
            raise InputError('link_ellipsoids must be given exactly when link_shape="ellipsoid"')
        self.link_ellipsoids = _check_ellipsoids(robot, link_ellipsoids) if link_ellipsoids else None
        if obstacle_sdf and not str(device).startswith("cuda"):
            raise InputError("obstacle_sdf needs a CUDA device (Newton builds its SDFs on the GPU)")
        meshes = _check_meshes(obstacle_meshes)
        self.robot = robot
        self.device = device
        self.alpha_c, self.contact_stiffness = float(alpha_c), float(contact_stiffness)
        worlds = self.sample_count * self.horizon

        single = newton.ModelBuilder()
        # No speculative gap: a contact exists only where shapes overlap, so far means exactly 0.
        single.default_shape_cfg.gap = 0.0
        arguments = robot.newton_urdf_arguments()
        arguments.update(source=robot.collision_urdf_text(), enable_self_collisions=False)
        if base is not None:
            arguments["xform"] = wp.transform(*matrix_to_transform(base).tolist())
        single.add_urdf(**arguments)
        if link_shape == "convex_hull":
            # Convex hulls of the link meshes: convex-vs-convex contacts have volumetric depths
            # (a triangle mesh is only a surface) and are cheaper; the hull only adds volume.
            single.approximate_meshes(method="convex_hull")
        elif link_shape == "sphere":
            single.approximate_meshes(method="bounding_sphere")
        elif link_shape == "ellipsoid":
            _replace_by_ellipsoids(single, self.link_ellipsoids)
        self.robot_shape_count = single.shape_count
        builder = newton.ModelBuilder()
        builder.default_shape_cfg.gap = 0.0
        builder.replicate(single, worlds)
        self.obstacle_convex = []
        for vertices, faces in meshes:  # global shapes (world -1), shared by every world
            mesh = newton.Mesh(vertices.astype(np.float32), faces.reshape(-1))
            convex = _is_convex(vertices, faces)
            self.obstacle_convex.append(convex)
            if convex:  # exact volumetric contact depth
                builder.add_shape_convex_hull(body=-1, mesh=mesh)
            else:
                if obstacle_sdf:
                    mesh.build_sdf(device=device, target_voxel_size=float(sdf_voxel))
                builder.add_shape_mesh(body=-1, mesh=mesh)
        self.model = builder.finalize(device=device)
        # finalize may reorder shapes: the obstacles are the shapes of no world.
        self.obstacle_shapes = np.flatnonzero(self.model.shape_world.numpy() == -1)
        self.state = self.model.state()

        source, scale, offset = robot.newton_coordinates(single)
        coords = self.model.joint_coord_count // worlds
        if coords != len(source) or self.model.joint_coord_count != coords * worlds:
            raise RuntimeError(
                f"Newton laid out {self.model.joint_coord_count} joint coordinates for {worlds} "
                f"worlds; expected {len(source)} per world"
            )
        self.source = wp.array(source, dtype=wp.int32, device=device)
        self.coordinate_scale = wp.array(scale, dtype=wp.float32, device=device)
        self.coordinate_offset = wp.array(offset, dtype=wp.float32, device=device)
        self.coords = coords

        # Robot-vs-obstacle pairs only.
        pairs = (
            self.model.shape_contact_pairs.numpy()
            if self.model.shape_contact_pairs is not None
            else np.zeros((0, 2))
        )
        is_obstacle = self.model.shape_world.numpy() == -1
        keep = is_obstacle[pairs[:, 0]] ^ is_obstacle[pairs[:, 1]] if len(pairs) else np.zeros(0, bool)
        self.pair_count = int(keep.sum())
        self.worlds = worlds
        self.pipeline = None
        self._pipeline_options = dict(
            reduce_contacts=bool(reduce_contacts), max_triangle_pairs=int(triangle_pairs_per_state) * worlds
        )
        if self.pair_count:
            self.pairs = wp.array(pairs[keep].astype(np.int32), dtype=wp.vec2i, device=device)
        self._build_pipeline(int(contacts_per_state))
        self.cost = wp.zeros((self.sample_count, self.horizon), dtype=float, device=device)
        self.force = wp.zeros((self.sample_count, self.horizon), dtype=float, device=device)
        self._setup_interior(meshes, int(interior_points_per_link), float(max_depth), base)

    def _build_pipeline(self, contacts_per_state: int) -> None:
        """Newton's collision pipeline and contact buffers for ``contacts_per_state`` per world."""
        import newton

        self.rigid_contact_max = int(contacts_per_state) * self.worlds
        if not self.pair_count:
            return
        self.pipeline = newton.CollisionPipeline(
            self.model,
            broad_phase="explicit",
            shape_pairs_filtered=self.pairs,
            rigid_contact_max=self.rigid_contact_max,
            **self._pipeline_options,
        )
        self.contacts = self.pipeline.contacts()
        self.distance = wp.zeros(self.contacts.rigid_contact_max, dtype=float, device=self.device)

    @property
    def contacts_per_state(self) -> int:
        return self.rigid_contact_max // self.worlds

    @property
    def triangle_pairs_per_state(self) -> int:
        """Newton's mesh triangle-pair buffer per world (``triangle_pairs_per_state`` grown)."""
        return self._pipeline_options["max_triangle_pairs"] // self.worlds

    def grow_if_overflowed(self, limit: int = 256, triangle_limit: int = 2048) -> bool:
        """After an ``evaluate``: where it dropped contacts (see ``overflowed``), double the buffer
        that overflowed for the next evaluations: the contact buffer per world up to ``limit``,
        the triangle-pair buffer per world (non-convex obstacle meshes) up to ``triangle_limit``
        (12 bytes a pair: 2048 per world for N * H = 15,000 worlds is ~0.4 GB). A few host
        reads. Returns whether it grew. New buffers: a CUDA graph captured over ``evaluate``
        before must be captured again."""
        if self.pipeline is None:
            return False
        contacts, triangles = self.contact_buffer_full(), self.triangle_buffer_overflowed()
        grow_contacts = contacts and self.contacts_per_state < int(limit)
        grow_triangles = triangles and self.triangle_pairs_per_state < int(triangle_limit)
        if not (grow_contacts or grow_triangles):
            return False
        # the old buffers are freed below: no work in flight on any stream (a CUDA graph of the
        # cost, a speculating optimiser) may still read them
        wp.synchronize_device(self.device)
        if grow_triangles:
            per_state = min(int(triangle_limit), 2 * self.triangle_pairs_per_state)
            self._pipeline_options["max_triangle_pairs"] = per_state * self.worlds
        per_state = min(int(limit), 2 * self.contacts_per_state) if grow_contacts else self.contacts_per_state
        self._build_pipeline(per_state)
        return True

    def _setup_interior(self, meshes, points_per_link: int, max_depth: float, base) -> None:
        chain = self.robot.kinematic_chain()
        links, local = [], []
        if points_per_link > 0 and meshes:
            for l, name in enumerate(chain.link_names):
                if self.link_ellipsoids is not None:
                    if name not in self.link_ellipsoids:
                        continue
                    centre, axes = self.link_ellipsoids[name]
                    points = centre + fibonacci_sphere(points_per_link) @ axes.T
                else:
                    shapes = self.robot.collision_shapes(name)
                    if not shapes:
                        continue
                    points = _farthest_points(
                        np.concatenate([s.hull_vertices() for s in shapes]), points_per_link
                    )
                links.extend([l] * len(points))
                local.append(points)
        self.interior_point_count = len(links)
        if not self.interior_point_count:
            return
        self.kinematics = BatchedKinematics(chain, (self.sample_count, self.horizon), self.device, base=base)
        self.point_link = wp.array(links, dtype=wp.int32, device=self.device)
        self.point_local = wp.array(np.concatenate(local), dtype=wp.vec3, device=self.device)
        self.meshes = [
            wp.Mesh(
                points=wp.array(v, dtype=wp.vec3, device=self.device),
                indices=wp.array(f.reshape(-1), dtype=wp.int32, device=self.device),
            )
            for v, f in meshes
        ]
        self.mesh_ids = wp.array([m.id for m in self.meshes], dtype=wp.uint64, device=self.device)
        self.mesh_lower = wp.array(np.array([v.min(0) for v, _ in meshes]), dtype=wp.vec3, device=self.device)
        self.mesh_upper = wp.array(np.array([v.max(0) for v, _ in meshes]), dtype=wp.vec3, device=self.device)
        self.max_depth = max_depth

    def evaluate(self, q: wp.array) -> wp.array:
        """q (N, H, nq) float32 [rad | m] -> cost (N, H) float32 (the ``cost`` buffer). Launches only."""
        self.cost.zero_()
        self.force.zero_()
        for _, launch in self.stages(q):
            launch()
        return self.cost

    def stages(self, q: wp.array) -> list[tuple[str, object]]:
        """The launches of ``evaluate`` after zeroing, as (name, callable) in order (for profiling):
        ``pose`` (joint_q + Newton FK), ``collide`` (Newton's pipeline), ``forces`` (contact
        distances and penalty forces), ``interior`` (FK of the sample points and mesh queries)."""
        import newton

        stages = []
        if self.pipeline is not None:

            def pose() -> None:
                launch_joint_q(
                    self.source,
                    self.coordinate_scale,
                    self.coordinate_offset,
                    q,
                    self.state.joint_q,
                    self.device,
                )
                newton.eval_fk(self.model, self.state.joint_q, self.state.joint_qd, self.state)

            def forces() -> None:
                newton.eval_rigid_contact_kinematics(
                    self.model, self.state, self.contacts, out_distance=self.distance
                )
                launch_contact_forces(
                    self.model.shape_world,
                    self.contact_stiffness,
                    self.alpha_c,
                    self.contacts.rigid_contact_count,
                    self.contacts.rigid_contact_shape0,
                    self.contacts.rigid_contact_shape1,
                    self.distance,
                    self.force,
                    self.cost,
                    self.device,
                )

            stages += [
                ("pose", pose),
                ("collide", lambda: self.pipeline.collide(self.state, self.contacts)),
                ("forces", forces),
            ]
        if self.interior_point_count:

            def interior() -> None:
                link_poses, _, _ = self.kinematics.forward(q)
                launch_interior_forces(
                    self.point_link,
                    self.point_local,
                    self.mesh_ids,
                    self.mesh_lower,
                    self.mesh_upper,
                    self.max_depth,
                    self.contact_stiffness,
                    self.alpha_c,
                    link_poses,
                    self.force,
                    self.cost,
                    self.device,
                )

            stages.append(("interior", interior))
        return stages

    def contact_count(self) -> int:
        """Contacts found by the last ``evaluate`` (host read: diagnostics only, not in the hot loop)."""
        return 0 if self.pipeline is None else int(self.contacts.rigid_contact_count.numpy()[0])

    def overflowed(self) -> bool:
        """True when the last ``evaluate`` may have dropped contacts from the cost (host reads):
        its contact buffer is full (``contact_buffer_full``) or Newton's narrow phase found more
        mesh triangle pairs than its buffer holds, or its contact reduction dropped candidates
        (``triangle_buffer_overflowed``)."""
        return self.contact_buffer_full() or self.triangle_buffer_overflowed()

    def contact_buffer_full(self) -> bool:
        """True when the last ``evaluate`` filled the contact buffer, so that contacts beyond it may
        have been dropped (host read). Newton's count stops at the buffer's size on some paths
        (1 contact per world, the hand 3-4 cm into a box: count 3 of 3 while 26 exist), so a full
        buffer counts: one that is exactly full by chance only costs a needless growth."""
        return self.pipeline is not None and self.contact_count() >= self.rigid_contact_max

    def triangle_buffer_overflowed(self) -> bool:
        """True when the last ``evaluate``'s narrow phase found more triangle pairs (link shape vs a
        non-convex obstacle mesh) than ``triangle_pairs_per_state * worlds``, or its contact
        reduction dropped candidates: Newton only prints a warning and goes on without them
        (host reads of its narrow phase's counters; False where it has none, e.g. convex
        obstacles only)."""
        narrow = getattr(self.pipeline, "narrow_phase", None)
        if narrow is None:
            return False
        found, pairs = getattr(narrow, "triangle_pairs_count", None), getattr(narrow, "triangle_pairs", None)
        if found is not None and pairs is not None and int(found.numpy()[0]) > pairs.shape[0]:
            return True
        reducer = getattr(narrow, "global_contact_reducer", None)
        dropped = getattr(reducer, "buffer_overflows", None)
        return dropped is not None and int(dropped.numpy()[0]) > 0


def obstacle_contact_meshes(
    obstacles, delta_o: float, resolution: int | None = None
) -> list[tuple[np.ndarray, np.ndarray]]:
    """The meshes the contact cost collides with, one per obstacle: its scanned mesh where the scene
    gives one (``UncertainObstacle.mesh``), else the boundary of its risk contour
    { p : risk(p) = Delta_o } by marching cubes (``scenes.meshing.risk_contour_mesh``, ``resolution``
    cells along the longest side; None: ``scenes.meshing.CONTACT_MESH_RESOLUTION``).
    Returns (vertices (V, 3) world [m], faces (F, 3)); obstacles whose unsafe region is empty give
    no mesh."""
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
    """A ``ContactCost`` from Newton's contact forces (``ContactForceCost``)::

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
        nq = self.q.shape[-1]
        if states.shape[:2] != self.q.shape[:2] or states.shape[-1] < nq:
            raise InputError(
                f"states: expected ({self.q.shape[0]}, {self.q.shape[1]}, >= {nq}), got {tuple(states.shape)}"
            )
        self.q.copy_(states[..., :nq])
        with torch_stream(self.device):
            self.contact.evaluate(self._q_wp)
        return self.force if states.dtype == torch.float32 else self.force.to(states.dtype)

    def grow_if_overflowed(self, limit: int = 256) -> bool:
        """``ContactForceCost.grow_if_overflowed`` of the last call (a few host reads)."""
        return self.contact.grow_if_overflowed(limit)

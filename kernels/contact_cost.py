"""Contact-force collision cost of predicted robot states against obstacle meshes (Newton + Warp).

One Newton model holds the robot (its URDF collision shapes) replicated into W = N * H worlds, one
world per predicted state (n, h), and the obstacles as global static triangle meshes shared by all
worlds (the scanned mesh of a scene, else the risk-contour boundary at Delta_o from
``scenes.meshing.risk_contour_mesh``). Only robot-vs-obstacle shape pairs are handed to Newton's
collision pipeline (explicit broad phase): link-link and obstacle-obstacle pairs never reach the
narrow phase.

Per step, kernels only:
    1. joint_q[w] <- q[n, h] (planned joints; locked joints at their value)
    2. newton.eval_fk: body poses of every world
    3. CollisionPipeline.collide: contacts with signed distances d_c (< 0 = penetration)
    4. the force of each contact in the penalty (spring) contact model that Newton's
       ``ShapeConfig.ke`` describes, F_c = k * max(0, -d_c) [N], summed per world:
           cost[n, h] = alpha_c * sum_{c in world(n, h)} |F_c|

    5. interior points: a triangle mesh is a surface to Newton's narrow phase, so a robot shape
       more than half-way through a face loses its contact. Sample points of each link's
       collision hull (at most ``interior_points_per_link``) are posed by FK and tested against
       every obstacle with Warp's signed mesh query (watertight meshes); a point at depth
       s inside adds the spring force k * s:
           cost[n, h] = alpha_c * (sum_contacts k * max(0, -d_c) + sum_points k * depth_p)

So the cost is exactly 0 while no robot shape touches an obstacle, positive on contact and
non-decreasing in every contact's and point's penetration depth. Solver-based contact forces (SolverMuJoCo +
SensorContact) are the alternative the design notes describe; they need a solver step per batch
and measured 21-29 ms for 15,000 worlds on an H100 before pair filtering; the penalty force needs
no solver and is what this module computes.

Public: ``ContactForceCost`` (allocates everything in ``__init__``; ``evaluate`` launches only).
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .falsify import fibonacci_sphere

__all__ = ["ContactForceCost", "LINK_SHAPES", "contact_force_kernel", "joint_q_from_rollout_kernel"]

#: what of each link Newton collides (``ContactForceCost(link_shape=...)``)
LINK_SHAPES = ("convex_hull", "mesh", "sphere", "ellipsoid")


@wp.kernel
def joint_q_from_rollout_kernel(
    # model
    source: wp.array(dtype=wp.int32),
    scale: wp.array(dtype=wp.float32),
    offset: wp.array(dtype=wp.float32),
    horizon: int,
    # inputs
    q_in: wp.array3d(dtype=wp.float32),
    # outputs
    joint_q_out: wp.array(dtype=wp.float32),
):
    w, k = wp.tid()
    n = w // horizon
    h = w - n * horizon
    coords = source.shape[0]
    # coordinate k = scale_k q[source_k] + offset_k (a locked joint: source -1, its value as offset)
    value = offset[k]
    if source[k] >= 0:
        value = scale[k] * q_in[n, h, source[k]] + offset[k]
    joint_q_out[w * coords + k] = value


@wp.kernel
def contact_force_kernel(
    # model
    shape_world: wp.array(dtype=wp.int32),
    stiffness: float,
    alpha_c: float,
    horizon: int,
    # inputs
    contact_count: wp.array(dtype=wp.int32),
    contact_shape0: wp.array(dtype=wp.int32),
    contact_shape1: wp.array(dtype=wp.int32),
    contact_distance: wp.array(dtype=float),
    # outputs
    force_out: wp.array2d(dtype=float),
    cost_out: wp.array2d(dtype=float),
):
    c = wp.tid()
    if c >= wp.min(contact_count[0], contact_distance.shape[0]):
        return
    depth = -contact_distance[c]
    if depth <= 0.0:
        return
    # The robot shape carries the world index; the obstacle is global (world -1).
    w = wp.max(shape_world[contact_shape0[c]], shape_world[contact_shape1[c]])
    if w < 0:
        return
    n = w // horizon
    h = w - n * horizon
    force = stiffness * depth
    wp.atomic_add(force_out, n, h, force)
    wp.atomic_add(cost_out, n, h, alpha_c * force)


@wp.kernel
def interior_force_kernel(
    # model
    point_link: wp.array(dtype=wp.int32),
    point_local: wp.array(dtype=wp.vec3),
    mesh_ids: wp.array(dtype=wp.uint64),
    mesh_lower: wp.array(dtype=wp.vec3),
    mesh_upper: wp.array(dtype=wp.vec3),
    max_depth: float,
    stiffness: float,
    alpha_c: float,
    # inputs
    link_poses_in: wp.array3d(dtype=wp.transform),
    # outputs
    force_out: wp.array2d(dtype=float),
    cost_out: wp.array2d(dtype=float),
):
    n, h, i = wp.tid()
    p = wp.transform_point(link_poses_in[n, h, point_link[i]], point_local[i])
    for m in range(mesh_ids.shape[0]):
        lo = mesh_lower[m]
        hi = mesh_upper[m]
        # Outside the bounding box means outside the obstacle: skip the BVH query.
        if p[0] < lo[0] or p[1] < lo[1] or p[2] < lo[2] or p[0] > hi[0] or p[1] > hi[1] or p[2] > hi[2]:
            continue
        query = wp.mesh_query_point_sign_normal(mesh_ids[m], p, max_depth)
        if query.result and query.sign < 0.0:
            closest = wp.mesh_eval_position(mesh_ids[m], query.face, query.u, query.v)
            force = stiffness * wp.length(p - closest)
            wp.atomic_add(force_out, n, h, force)
            wp.atomic_add(cost_out, n, h, alpha_c * force)


def _check_ellipsoids(robot, link_ellipsoids) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    links = set(robot.kinematic_chain().link_names)
    checked = {}
    for name, value in link_ellipsoids.items():
        if name not in links:
            raise ValueError(f"link_ellipsoids: {name!r} is not a link of {robot.name}")
        centre, axes = (np.asarray(v, dtype=np.float64) for v in value)
        if (
            centre.shape != (3,)
            or axes.shape != (3, 3)
            or not (np.all(np.isfinite(centre)) and np.all(np.isfinite(axes)))
        ):
            raise ValueError(f"link_ellipsoids[{name!r}]: expected finite centre (3,) and axes (3, 3)")
        if np.linalg.svd(axes, compute_uv=False)[-1] <= 1e-6:
            raise ValueError(f"link_ellipsoids[{name!r}]: axes must be non-singular")
        checked[name] = (centre, axes)
    return checked


def _ellipsoid_polytope(
    centre: np.ndarray, axes: np.ndarray, subdivisions: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """A convex polytope (vertices (V, 3), faces (F, 3)) that contains {c + A u : |u| <= 1}: an
    icosphere scaled by 1 / (its inradius), so that it contains the unit ball, mapped by c + A u
    (an affine map keeps the containment). 42 vertices, semi-axes at most 7 % longer."""
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    inradius = float(np.min(np.einsum("fi,fi->f", sphere.face_normals, sphere.vertices[sphere.faces[:, 0]])))
    vertices = centre + (np.asarray(sphere.vertices) / inradius) @ axes.T
    return vertices.astype(np.float32), np.asarray(sphere.faces, dtype=np.int32)


def _replace_by_ellipsoids(builder, link_ellipsoids) -> None:
    """Turn off the collisions of the builder's (one robot's) shapes and add, per given link, a
    convex polytope containing its ellipsoid (``_ellipsoid_polytope``). Newton's smooth ellipsoid
    shape needs many GJK iterations per triangle: 100x slower against the 24-cell contours on an
    H100 (391 ms for 15,000 planner states) than polytopes of this size."""
    import newton
    from newton import ShapeFlags

    for i in range(builder.shape_count):
        builder.shape_flags[i] &= ~int(ShapeFlags.COLLIDE_SHAPES)
    bodies = {label.rsplit("/", 1)[-1]: b for b, label in enumerate(builder.body_label)}
    for name, (centre, axes) in link_ellipsoids.items():
        if name not in bodies:
            raise ValueError(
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
    import trimesh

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
            raise ValueError(f"obstacle_meshes[{i}]: expected (vertices (V, 3), faces (F, 3))") from None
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
            raise ValueError(
                f"obstacle_meshes[{i}]: vertices must be finite (V >= 3, 3), got {vertices.shape}"
            )
        if (
            faces.ndim != 2
            or faces.shape[1] != 3
            or len(faces) == 0
            or not np.issubdtype(faces.dtype, np.integer)
        ):
            raise ValueError(
                f"obstacle_meshes[{i}]: faces must be integer (F >= 1, 3), got {faces.shape} {faces.dtype}"
            )
        if faces.min() < 0 or faces.max() >= len(vertices):
            raise ValueError(f"obstacle_meshes[{i}]: face indices must lie in [0, {len(vertices)})")
        checked.append((vertices, faces.astype(np.int32)))
    return checked


class ContactForceCost:
    """alpha_c * sum |F_contact| for every predicted state of an (N, H, nq) rollout.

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
            contacts_per_state * N * H in one evaluation are dropped (see ``overflowed``).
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
            estimate needs ~0.3 GB per 1000 worlds); pairs beyond it are dropped with a warning.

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

        from .kinematics import matrix_to_transform

        self.sample_count, self.horizon = int(sample_count), int(horizon)
        if self.sample_count < 1 or self.horizon < 1:
            raise ValueError(f"sample_count and horizon must be >= 1, got {sample_count}, {horizon}")
        if not (
            np.isfinite(alpha_c) and alpha_c >= 0 and np.isfinite(contact_stiffness) and contact_stiffness > 0
        ):
            raise ValueError(
                f"alpha_c must be >= 0 and contact_stiffness > 0, got {alpha_c}, {contact_stiffness}"
            )
        if link_shape not in LINK_SHAPES:
            raise ValueError(f"link_shape {link_shape!r}: expected one of {', '.join(LINK_SHAPES)}")
        if (link_shape == "ellipsoid") != (link_ellipsoids is not None):
            raise ValueError('link_ellipsoids must be given exactly when link_shape="ellipsoid"')
        self.link_ellipsoids = _check_ellipsoids(robot, link_ellipsoids) if link_ellipsoids else None
        if obstacle_sdf and not str(device).startswith("cuda"):
            raise ValueError("obstacle_sdf needs a CUDA device (Newton builds its SDFs on the GPU)")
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
        self.rigid_contact_max = int(contacts_per_state) * worlds
        self.pipeline = None
        if self.pair_count:
            self.pairs = wp.array(pairs[keep].astype(np.int32), dtype=wp.vec2i, device=device)
            self.pipeline = newton.CollisionPipeline(
                self.model,
                broad_phase="explicit",
                reduce_contacts=bool(reduce_contacts),
                shape_pairs_filtered=self.pairs,
                rigid_contact_max=self.rigid_contact_max,
                max_triangle_pairs=int(triangle_pairs_per_state) * worlds,
            )
            self.contacts = self.pipeline.contacts()
            self.distance = wp.zeros(self.contacts.rigid_contact_max, dtype=float, device=device)
        self.cost = wp.zeros((self.sample_count, self.horizon), dtype=float, device=device)
        self.force = wp.zeros((self.sample_count, self.horizon), dtype=float, device=device)
        self._setup_interior(meshes, int(interior_points_per_link), float(max_depth), base)

    def _setup_interior(self, meshes, points_per_link: int, max_depth: float, base) -> None:
        from .kinematics import BatchedKinematics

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

        worlds = self.sample_count * self.horizon
        stages = []
        if self.pipeline is not None:

            def pose() -> None:
                wp.launch(
                    joint_q_from_rollout_kernel,
                    dim=(worlds, self.coords),
                    inputs=[self.source, self.coordinate_scale, self.coordinate_offset, self.horizon, q],
                    outputs=[self.state.joint_q],
                    device=self.device,
                )
                newton.eval_fk(self.model, self.state.joint_q, self.state.joint_qd, self.state)

            def forces() -> None:
                newton.eval_rigid_contact_kinematics(
                    self.model, self.state, self.contacts, out_distance=self.distance
                )
                wp.launch(
                    contact_force_kernel,
                    dim=self.contacts.rigid_contact_max,
                    inputs=[
                        self.model.shape_world,
                        self.contact_stiffness,
                        self.alpha_c,
                        self.horizon,
                        self.contacts.rigid_contact_count,
                        self.contacts.rigid_contact_shape0,
                        self.contacts.rigid_contact_shape1,
                        self.distance,
                    ],
                    outputs=[self.force, self.cost],
                    device=self.device,
                )

            stages += [
                ("pose", pose),
                ("collide", lambda: self.pipeline.collide(self.state, self.contacts)),
                ("forces", forces),
            ]
        if self.interior_point_count:

            def interior() -> None:
                link_poses, _, _ = self.kinematics.forward(q)
                wp.launch(
                    interior_force_kernel,
                    dim=(self.sample_count, self.horizon, self.interior_point_count),
                    inputs=[
                        self.point_link,
                        self.point_local,
                        self.mesh_ids,
                        self.mesh_lower,
                        self.mesh_upper,
                        self.max_depth,
                        self.contact_stiffness,
                        self.alpha_c,
                        link_poses,
                    ],
                    outputs=[self.force, self.cost],
                    device=self.device,
                )

            stages.append(("interior", interior))
        return stages

    def contact_count(self) -> int:
        """Contacts found by the last ``evaluate`` (host read: diagnostics only, not in the hot loop)."""
        return 0 if self.pipeline is None else int(self.contacts.rigid_contact_count.numpy()[0])

    def overflowed(self) -> bool:
        """True when the last ``evaluate`` found more contacts than the buffer holds (host read)."""
        return self.contact_count() > self.rigid_contact_max

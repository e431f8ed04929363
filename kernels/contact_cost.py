"""Kernels of the contact-force collision cost (planner/costs/contact.py builds the Newton model).

The robot's collision shapes are replicated into W = N * H Newton worlds, one per predicted state
(n, h); the obstacles are global static meshes. Per evaluation, these kernels:

    1. ``joint_q_from_rollout_kernel``: joint_q[w] <- q[n, h] (coordinate k of world w is
       scale_k q[n, h, source_k] + offset_k; a locked joint has source -1 and its value as offset)
    2. ``contact_force_kernel``: the penalty (spring) force of each contact Newton's collision
       pipeline found, F_c = k max(0, -d_c) [N] (signed distance d_c < 0: penetration), summed per
       world: cost[n, h] += alpha_c sum_c F_c
    3. ``interior_force_kernel``: a triangle mesh is a surface to Newton's narrow phase, so a
       shape more than half-way through a face loses its contact. Sample points of each link
       posed by FK and found inside an obstacle (Warp's signed mesh query, watertight meshes) at
       depth s add k s: cost[n, h] += alpha_c sum_p k depth_p

So the cost is exactly 0 while no robot shape touches an obstacle and non-decreasing in every
contact's and point's penetration depth. Each kernel has one launcher below (the buffers are the
caller's, allocated once; the launchers allocate nothing).
"""

from __future__ import annotations

import warp as wp

__all__ = [
    "contact_force_kernel",
    "interior_force_kernel",
    "joint_q_from_rollout_kernel",
    "launch_contact_forces",
    "launch_interior_forces",
    "launch_joint_q",
]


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


def launch_joint_q(
    source: wp.array,
    scale: wp.array,
    offset: wp.array,
    q: wp.array,
    joint_q_out: wp.array,
    device: str,
) -> None:
    """joint_q_out (W * C,) <- the Newton coordinates of q (N, H, nq) [rad | m], W = N * H worlds
    of C coordinates each (source, scale, offset: (C,) from ``RobotDescription.newton_coordinates``)."""
    sample_count, horizon = q.shape[0], q.shape[1]
    wp.launch(
        joint_q_from_rollout_kernel,
        dim=(sample_count * horizon, source.shape[0]),
        inputs=[source, scale, offset, horizon, q],
        outputs=[joint_q_out],
        device=device,
    )


def launch_contact_forces(
    shape_world: wp.array,
    stiffness: float,
    alpha_c: float,
    contact_count: wp.array,
    contact_shape0: wp.array,
    contact_shape1: wp.array,
    contact_distance: wp.array,
    force_out: wp.array,
    cost_out: wp.array,
    device: str,
) -> None:
    """Add the penalty force k max(0, -d_c) [N] of every contact (its signed distance d_c [m],
    shapes shape0/1 with ``shape_world`` -1 for the obstacles) to force_out (N, H) and alpha_c
    times it to cost_out (N, H). stiffness k [N/m]; contact_count (1,) int32."""
    wp.launch(
        contact_force_kernel,
        dim=contact_distance.shape[0],
        inputs=[
            shape_world, float(stiffness), float(alpha_c), force_out.shape[1],
            contact_count, contact_shape0, contact_shape1, contact_distance,
        ],
        outputs=[force_out, cost_out],
        device=device,
    )  # fmt: skip


def launch_interior_forces(
    point_link: wp.array,
    point_local: wp.array,
    mesh_ids: wp.array,
    mesh_lower: wp.array,
    mesh_upper: wp.array,
    max_depth: float,
    stiffness: float,
    alpha_c: float,
    link_poses: wp.array,
    force_out: wp.array,
    cost_out: wp.array,
    device: str,
) -> None:
    """Add k depth [N] of every sample point inside an obstacle mesh to force_out (N, H) and alpha_c
    times it to cost_out (N, H). point_link (P,) int32 and point_local (P,) vec3 [m]: the points
    in their link frames; mesh_ids (M,) with bounding boxes mesh_lower / mesh_upper (M,) [m];
    link_poses (N, H, L) world transforms; max_depth [m]: deepest point counted."""
    sample_count, horizon = link_poses.shape[0], link_poses.shape[1]
    wp.launch(
        interior_force_kernel,
        dim=(sample_count, horizon, point_link.shape[0]),
        inputs=[
            point_link, point_local, mesh_ids, mesh_lower, mesh_upper,
            float(max_depth), float(stiffness), float(alpha_c), link_poses,
        ],
        outputs=[force_out, cost_out],
        device=device,
    )  # fmt: skip

"""Posing link ellipsoids by forward kinematics, with optional inflation (Warp, float32).

An ellipsoid is E = { c + L u : |u| <= 1 } (equivalently (x - c)^T (L L^T)^-1 (x - c) <= 1).
Ellipsoid e is rigid in link ``link[e]``'s frame, where it is (c_e, L_e). At a link pose (R, t)::

    c = R c_e + t          L = R L_e

Inflation by a radius r >= 0 (outer ellipsoid of the Minkowski sum E + ball(r)): with
Q = L L^T and p = sqrt(trace(Q) / (3 r^2)),

    Q' = (1 + 1/p) Q + (1 + p) r^2 I          L' = chol(Q')

contains E + ball(r) for every p > 0 because, for support functions,
(sqrt(u^T Q u) + r |u|)^2 <= (1 + 1/p) u^T Q u + (1 + p) r^2 |u|^2 (Cauchy-Schwarz); this p
minimises trace(Q').

The radius comes from ``inflation_radius_kernel``: with per-joint standard deviations sigma
(N, H, nq) and reach rho (E, nq) (a bound on how far a point of the ellipsoid's link moves per
radian or metre of joint j, see ``planner.safety.link_ellipsoids``),

    r = scale * sqrt(sum_j rho_ej^2 sigma_j^2)

``pose_ellipsoids`` is the one launcher; it allocates nothing.
"""

from __future__ import annotations

import warp as wp

__all__ = ["inflation_radius_kernel", "pose_ellipsoids", "pose_ellipsoids_kernel"]


@wp.func
def _cholesky3(Q: wp.mat33) -> wp.mat33:
    """Lower-triangular L with L L^T = Q for a symmetric positive definite 3x3 Q."""
    l00 = wp.sqrt(Q[0, 0])
    l10 = Q[1, 0] / l00
    l20 = Q[2, 0] / l00
    l11 = wp.sqrt(wp.max(Q[1, 1] - l10 * l10, 0.0))
    l21 = (Q[2, 1] - l20 * l10) / l11
    l22 = wp.sqrt(wp.max(Q[2, 2] - l20 * l20 - l21 * l21, 0.0))
    return wp.mat33(l00, 0.0, 0.0, l10, l11, 0.0, l20, l21, l22)


@wp.kernel
def inflation_radius_kernel(
    # model
    reach: wp.array2d(dtype=wp.float32),
    scale: float,
    # inputs
    joint_std_in: wp.array3d(dtype=wp.float32),
    # outputs
    radius_out: wp.array3d(dtype=wp.float32),
):
    n, h, e = wp.tid()
    total = float(0.0)  # noqa: UP018 - Warp needs a dynamic (loop-mutable) variable
    for j in range(reach.shape[1]):
        term = reach[e, j] * joint_std_in[n, h, j]
        total += term * term
    radius_out[n, h, e] = scale * wp.sqrt(total)


@wp.kernel
def pose_ellipsoids_kernel(
    # model
    ellipsoid_link: wp.array(dtype=wp.int32),
    local_centre: wp.array(dtype=wp.vec3),
    local_axes: wp.array(dtype=wp.mat33),
    inflate: int,
    # inputs
    link_poses_in: wp.array3d(dtype=wp.transform),
    radius_in: wp.array3d(dtype=wp.float32),
    # outputs
    centres_out: wp.array3d(dtype=wp.vec3),
    axes_out: wp.array3d(dtype=wp.mat33),
):
    n, h, e = wp.tid()
    pose = link_poses_in[n, h, ellipsoid_link[e]]
    R = wp.quat_to_matrix(wp.transform_get_rotation(pose))
    centres_out[n, h, e] = wp.transform_point(pose, local_centre[e])
    L = R * local_axes[e]
    if inflate != 0:
        r = radius_in[n, h, e]
        if r > 0.0:
            Q = L * wp.transpose(L)
            p = wp.sqrt(wp.trace(Q) / (3.0 * r * r))
            Q = (1.0 + 1.0 / p) * Q + ((1.0 + p) * r * r) * wp.identity(n=3, dtype=float)
            L = _cholesky3(Q)
    axes_out[n, h, e] = L


def pose_ellipsoids(
    link_poses: wp.array,
    ellipsoid_link: wp.array,
    local_centre: wp.array,
    local_axes: wp.array,
    radius: wp.array,
    centres: wp.array,
    axes: wp.array,
    device: str,
    inflate: bool = False,
    joint_std: wp.array | None = None,
    reach: wp.array | None = None,
    scale: float = 0.0,
) -> None:
    """Pose (and optionally inflate) ellipsoids for every state; launches only, allocates nothing.

    link_poses (N, H, L) wp.transform (from ``BatchedKinematics``); ellipsoid_link (E,) int32;
    local_centre (E,) vec3 and local_axes (E,) mat33 in the link frames [m];
    radius (N, H, E) float32 inflation radii [m], read when ``inflate``; when ``joint_std``
    (N, H, nq) [rad | m] and ``reach`` (E, nq) [m/rad | 1] are given it is first filled with
    scale * sqrt(sum_j reach^2 std^2).
    centres (N, H, E) vec3 and axes (N, H, E) mat33: outputs (world) [m].
    """
    N, H, E = centres.shape
    if joint_std is not None:
        wp.launch(
            inflation_radius_kernel,
            dim=(N, H, E),
            inputs=[reach, float(scale), joint_std],
            outputs=[radius],
            device=device,
        )
    wp.launch(
        pose_ellipsoids_kernel,
        dim=(N, H, E),
        inputs=[ellipsoid_link, local_centre, local_axes, int(bool(inflate)), link_poses, radius],
        outputs=[centres, axes],
        device=device,
    )

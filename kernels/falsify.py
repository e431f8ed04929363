"""Stage 1 of the certifier: falsification on a fixed, well-spread point set (Warp, float64).

For each ellipsoid E = {c + L u : |u| <= 1} (world frame) and obstacle i, evaluate at the points
p_s = c + L u_s (u_s from ``ball_points``: the centre, Fibonacci shells in the interior and on the
boundary), in the obstacle's local frame,

    P2(p_s),   q(p_s) = P2(p_s)^2 - (1 - Delta) P1(p_s).

Any point with q < 0 or P2 <= 0 is outside the Delta-safe set C(Delta), so E is not contained in
it: the verdict ``unsafe`` is exact for the evaluated point (up to float rounding of q at that
point, which can only turn a near-zero q either way: a falsified check is never certified, so
rounding never makes the certifier unsound). Outputs per (ellipsoid, obstacle): the minimum of q
and of P2 over the points, P2 at the centre (the sign check of Theorem 1) and the violation flag.

``Falsifier`` allocates its buffers once; ``launch`` only launches kernels (graph-capturable).
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from .polynomials import PackedPolynomials, eval_with_powers, pack_polynomials, powers

wp.set_module_options({"enable_backward": False})

__all__ = ["ball_points", "Falsifier", "falsify_points_kernel", "falsify_reduce_kernel"]


def ball_points(boundary_count: int = 96, shells: tuple[float, ...] = (0.35, 0.7)) -> np.ndarray:
    """Fixed points of the closed unit ball: (1 + boundary_count + sum shell counts, 3).

    Row 0 is the centre; then Fibonacci spheres of radius r in ``shells`` (count proportional to
    r^2, at least 8) and the unit sphere (``boundary_count`` points), which is where the minimum
    of a function growing away from the obstacle usually sits.
    """
    points = [np.zeros((1, 3))]
    for radius, count in [(r, max(8, int(round(boundary_count * r * r)))) for r in shells] + [
        (1.0, boundary_count)
    ]:
        k = np.arange(count) + 0.5
        polar = np.arccos(1.0 - 2.0 * k / count)
        azimuth = math.pi * (1.0 + math.sqrt(5.0)) * k
        sphere = np.stack(
            [np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth), np.cos(polar)], axis=1
        )
        points.append(radius * sphere)
    return np.concatenate(points)


@wp.kernel
def falsify_points_kernel(
    # model
    exponents: wp.array2d(dtype=wp.int32),
    coefficients: wp.array(dtype=wp.float64),
    offsets: wp.array(dtype=wp.int32),
    world_to_local: wp.array(dtype=wp.mat44d),
    ball_points: wp.array(dtype=wp.vec3d),
    delta: wp.float64,
    # inputs
    centres_in: wp.array(dtype=wp.vec3d),
    shapes_in: wp.array(dtype=wp.mat33d),
    # outputs
    q_out: wp.array3d(dtype=wp.float64),
    p2_out: wp.array3d(dtype=wp.float64),
):
    ellipsoid, obstacle, point = wp.tid()
    u = ball_points[point]
    p = centres_in[ellipsoid] + shapes_in[ellipsoid] * u
    T = world_to_local[obstacle]
    local = wp.vec3d(
        T[0, 0] * p[0] + T[0, 1] * p[1] + T[0, 2] * p[2] + T[0, 3],
        T[1, 0] * p[0] + T[1, 1] * p[1] + T[1, 2] * p[2] + T[1, 3],
        T[2, 0] * p[0] + T[2, 1] * p[1] + T[2, 2] * p[2] + T[2, 3],
    )
    px = powers(local[0])
    py = powers(local[1])
    pz = powers(local[2])
    p2 = eval_with_powers(
        exponents, coefficients, offsets[2 * obstacle], offsets[2 * obstacle + 1], px, py, pz
    )
    p1 = eval_with_powers(
        exponents, coefficients, offsets[2 * obstacle + 1], offsets[2 * obstacle + 2], px, py, pz
    )
    q_out[ellipsoid, obstacle, point] = p2 * p2 - (wp.float64(1.0) - delta) * p1
    p2_out[ellipsoid, obstacle, point] = p2


@wp.kernel
def falsify_reduce_kernel(
    point_count: int,
    q_in: wp.array3d(dtype=wp.float64),
    p2_in: wp.array3d(dtype=wp.float64),
    min_q_out: wp.array2d(dtype=wp.float64),
    min_p2_out: wp.array2d(dtype=wp.float64),
    centre_p2_out: wp.array2d(dtype=wp.float64),
    violated_out: wp.array2d(dtype=wp.int32),
):
    ellipsoid, obstacle = wp.tid()
    min_q = q_in[ellipsoid, obstacle, 0]
    min_p2 = p2_in[ellipsoid, obstacle, 0]
    for s in range(1, point_count):
        min_q = wp.min(min_q, q_in[ellipsoid, obstacle, s])
        min_p2 = wp.min(min_p2, p2_in[ellipsoid, obstacle, s])
    min_q_out[ellipsoid, obstacle] = min_q
    min_p2_out[ellipsoid, obstacle] = min_p2
    centre_p2_out[ellipsoid, obstacle] = p2_in[ellipsoid, obstacle, 0]
    violated = 0
    if min_q < wp.float64(0.0) or min_p2 <= wp.float64(0.0):
        violated = 1
    violated_out[ellipsoid, obstacle] = violated


class Falsifier:
    """Batched falsification of ellipsoids against a fixed set of obstacles on one device.

    Args:
        moment_polynomials: per obstacle ((P2 exponents (M, 3), coefficients), (P1 exponents,
            coefficients)) in the obstacle's local frame.
        world_to_local: (K, 4, 4) affine transforms.
        capacity: largest number of ellipsoids per launch.
        device: Warp device string.
        points: (S, 3) points of the unit ball, row 0 the centre (default ``ball_points()``).
    """

    def __init__(
        self, moment_polynomials, world_to_local: np.ndarray, capacity: int, device: str, points=None
    ):
        polys = []
        for p2, p1 in moment_polynomials:
            polys.extend([p2, p1])
        self.device = device
        self.obstacle_count = k = len(moment_polynomials)
        if k == 0:
            raise ValueError("Falsifier needs at least one obstacle")
        self.packed: PackedPolynomials = pack_polynomials(polys, device)
        transforms = np.asarray(world_to_local, dtype=np.float64).reshape(k, 4, 4)
        self.world_to_local = wp.array(transforms, dtype=wp.mat44d, device=device)
        pts = ball_points() if points is None else np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or np.any(np.linalg.norm(pts, axis=1) > 1.0 + 1e-12):
            raise ValueError("falsification points must be (S, 3) inside the unit ball")
        self.point_count = len(pts)
        self.points = wp.array(pts, dtype=wp.vec3d, device=device)
        self.capacity = cap = max(int(capacity), 1)
        self.centres = wp.zeros(cap, dtype=wp.vec3d, device=device)
        self.shapes = wp.zeros(cap, dtype=wp.mat33d, device=device)
        self.q = wp.zeros((cap, k, self.point_count), dtype=wp.float64, device=device)
        self.p2 = wp.zeros((cap, k, self.point_count), dtype=wp.float64, device=device)
        self.min_q = wp.zeros((cap, k), dtype=wp.float64, device=device)
        self.min_p2 = wp.zeros((cap, k), dtype=wp.float64, device=device)
        self.centre_p2 = wp.zeros((cap, k), dtype=wp.float64, device=device)
        self.violated = wp.zeros((cap, k), dtype=wp.int32, device=device)

    def launch(self, count: int, delta: float) -> None:
        """Falsify the first ``count`` ellipsoids of ``centres``/``shapes``; results stay on device."""
        wp.launch(
            falsify_points_kernel,
            dim=(count, self.obstacle_count, self.point_count),
            inputs=[
                self.packed.exponents,
                self.packed.coefficients,
                self.packed.offsets_device,
                self.world_to_local,
                self.points,
                wp.float64(delta),
                self.centres,
                self.shapes,
            ],
            outputs=[self.q, self.p2],
            device=self.device,
        )
        wp.launch(
            falsify_reduce_kernel,
            dim=(count, self.obstacle_count),
            inputs=[self.point_count, self.q, self.p2],
            outputs=[self.min_q, self.min_p2, self.centre_p2, self.violated],
            device=self.device,
        )

    def evaluate(self, centres: np.ndarray, shapes: np.ndarray, delta: float) -> dict[str, np.ndarray]:
        """Host convenience: centres (E, 3) [m], shapes L (E, 3, 3) [m] -> dict of (E, K) arrays
        ``min_q``, ``min_p2``, ``centre_p2`` and ``violated`` (bool)."""
        centres = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
        shapes = np.asarray(shapes, dtype=np.float64).reshape(-1, 3, 3)
        n = len(centres)
        if n > self.capacity:
            raise ValueError(f"{n} ellipsoids exceed the Falsifier capacity {self.capacity}")
        if n == 0:
            z = np.zeros((0, self.obstacle_count))
            return {"min_q": z, "min_p2": z, "centre_p2": z, "violated": z.astype(bool)}
        c = np.zeros((self.capacity, 3))
        c[:n] = centres
        s = np.zeros((self.capacity, 3, 3))
        s[:n] = shapes
        self.centres.assign(c)
        self.shapes.assign(s)
        self.launch(n, delta)
        return {
            "min_q": self.min_q.numpy()[:n].copy(),
            "min_p2": self.min_p2.numpy()[:n].copy(),
            "centre_p2": self.centre_p2.numpy()[:n].copy(),
            "violated": self.violated.numpy()[:n].astype(bool),
        }

"""Stage 1 of the certifier: falsification on a fixed, well-spread point set (Warp, float64).

For each ellipsoid E = {c + L u : |u| <= 1} (world frame) and obstacle i, evaluate at the points
p_s = c + L u_s (u_s from ``ball_points``: the centre, Fibonacci shells in the interior and on the
boundary), in the obstacle's local frame,

    P2(p_s),   q(p_s) = P2(p_s)^2 - (1 - Delta) P1(p_s).

With ``factors`` (o(p, w) = sum_m h_m(p) w^a_m, independent parameters) the kernel evaluates the M
polynomials h_m once per point and forms P2 = sum_m E[w^a_m] h_m, P1 = sum_mn E[w^(a_m + a_n)]
h_m h_n: the same moments from the terms of o instead of the ~5x longer expanded P1 (the
franka_hearts heart: 23 terms instead of 22 + 114). Only the rounding differs, which stage 1
tolerates (below); P2 at the centre, whose sign the certificate relies on, stays the expanded one.

Any point with q < 0 or P2 <= 0 is outside the Delta-safe set C(Delta), so E is not contained in
it: the verdict ``unsafe`` is exact for the evaluated point (up to float rounding of q at that
point, which can only turn a near-zero q either way: a falsified check is never certified, so
rounding never makes the certifier unsound). Outputs per (ellipsoid, obstacle): the minimum of q
and of P2 over the points, P2 at the centre (the sign check of Theorem 1) and the violation flag.

``Falsifier`` allocates its buffers once (``reserve`` grows them for a larger batch); ``launch``
only launches kernels (graph-capturable); ``submit`` / ``collect`` are one packed upload, one
replayed graph and one packed download.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from .polynomials import PackedPolynomials, eval_with_powers, pack_polynomials, vec25d
from .staging import HostMirror, LaunchGraphs, launch_dim

wp.set_module_options({"enable_backward": False})

__all__ = ["ball_points", "Falsifier", "FACTOR_MAX", "falsify_points_kernel", "falsify_reduce_kernel"]


def fibonacci_sphere(count: int) -> np.ndarray:
    """``count`` near-uniform points on the unit sphere (Fibonacci lattice), (count, 3) float64:
    z_k = 1 - 2 (k + 1/2) / count, azimuth_k = pi (1 + sqrt 5) (k + 1/2). The one copy of it
    (falsification points, contact-cost ellipsoid polytopes, risk-cost probes, audit probes)."""
    k = np.arange(int(count)) + 0.5
    polar = np.arccos(1.0 - 2.0 * k / count)
    azimuth = math.pi * (1.0 + math.sqrt(5.0)) * k
    return np.stack([np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth), np.cos(polar)], axis=1)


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
        points.append(radius * fibonacci_sphere(count))
    return np.concatenate(points)


#: Most parameter monomials an obstacle's o may have for the factored P1 (more: expanded P1).
FACTOR_MAX = 16
_factor_vector = wp.types.vector(length=FACTOR_MAX, dtype=wp.float64)


@wp.func
def _powers_to(v: wp.float64, top: int) -> vec25d:
    """(1, v, ..., v^top, 0, ...): only the powers the packed polynomials use."""
    out = vec25d()
    acc = wp.float64(1.0)
    for k in range(top + 1):
        out[k] = acc
        acc = acc * v
    return out


@wp.kernel
def falsify_points_kernel(
    # model
    exponents: wp.array2d(dtype=wp.int32),
    coefficients: wp.array(dtype=wp.float64),
    offsets: wp.array(dtype=wp.int32),
    first_polynomial: wp.array(dtype=wp.int32),  # (K,) index of obstacle k's P2 in the packed set
    factor_count: wp.array(dtype=wp.int32),  # (K,) M_k (0: P1 expanded)
    factor_start: wp.array(dtype=wp.int32),  # (K,) start of k's weights in mean_weights
    gram_start: wp.array(dtype=wp.int32),  # (K,) start of k's (M_k, M_k) moments in gram
    mean_weights: wp.array(dtype=wp.float64),
    gram: wp.array(dtype=wp.float64),
    top_exponent: int,
    world_to_local: wp.array(dtype=wp.mat44d),
    ball_points: wp.array(dtype=wp.vec3d),
    delta: wp.float64,
    # inputs: per ellipsoid [centre (3), shape L row-major (9)]
    poses_in: wp.array2d(dtype=wp.float64),
    # outputs
    q_out: wp.array3d(dtype=wp.float64),
    p2_out: wp.array3d(dtype=wp.float64),
):
    ellipsoid, obstacle, point = wp.tid()
    u = ball_points[point]
    p = wp.vec3d(poses_in[ellipsoid, 0], poses_in[ellipsoid, 1], poses_in[ellipsoid, 2])
    for r in range(3):
        p[r] = p[r] + (
            poses_in[ellipsoid, 3 + 3 * r] * u[0]
            + poses_in[ellipsoid, 4 + 3 * r] * u[1]
            + poses_in[ellipsoid, 5 + 3 * r] * u[2]
        )
    T = world_to_local[obstacle]
    local = wp.vec3d(
        T[0, 0] * p[0] + T[0, 1] * p[1] + T[0, 2] * p[2] + T[0, 3],
        T[1, 0] * p[0] + T[1, 1] * p[1] + T[1, 2] * p[2] + T[1, 3],
        T[2, 0] * p[0] + T[2, 1] * p[1] + T[2, 2] * p[2] + T[2, 3],
    )
    px = _powers_to(local[0], top_exponent)
    py = _powers_to(local[1], top_exponent)
    pz = _powers_to(local[2], top_exponent)
    base = first_polynomial[obstacle]
    count = factor_count[obstacle]
    p2 = wp.float64(0.0)
    p1 = wp.float64(0.0)
    if count == 0 or point == 0:
        # the expanded P2 at the centre: its sign check has the rounding allowance of certify.py
        p2 = eval_with_powers(exponents, coefficients, offsets[base], offsets[base + 1], px, py, pz)
    if count == 0:
        p1 = eval_with_powers(exponents, coefficients, offsets[base + 1], offsets[base + 2], px, py, pz)
    else:
        # o = sum_m h_m(p) w^a_m: P2 = sum_m E[w^a_m] h_m, P1 = sum_mn E[w^(a_m + a_n)] h_m h_n
        values = _factor_vector()
        mean = wp.float64(0.0)
        start = factor_start[obstacle]
        for m in range(count):
            h = eval_with_powers(
                exponents, coefficients, offsets[base + 2 + m], offsets[base + 3 + m], px, py, pz
            )
            values[m] = h
            mean += mean_weights[start + m] * h
        if point != 0:
            p2 = mean
        g = gram_start[obstacle]
        for m in range(count):
            acc = wp.float64(0.0)
            for n in range(count):
                acc += gram[g + m * count + n] * values[n]
            p1 += values[m] * acc
    q_out[ellipsoid, obstacle, point] = p2 * p2 - (wp.float64(1.0) - delta) * p1
    p2_out[ellipsoid, obstacle, point] = p2


@wp.kernel
def falsify_reduce_kernel(
    point_count: int,
    q_in: wp.array3d(dtype=wp.float64),
    p2_in: wp.array3d(dtype=wp.float64),
    results_out: wp.array3d(dtype=wp.float64),  # (E, K, [min q, min P2, P2 at centre, violated])
):
    ellipsoid, obstacle = wp.tid()
    min_q = q_in[ellipsoid, obstacle, 0]
    min_p2 = p2_in[ellipsoid, obstacle, 0]
    for s in range(1, point_count):
        min_q = wp.min(min_q, q_in[ellipsoid, obstacle, s])
        min_p2 = wp.min(min_p2, p2_in[ellipsoid, obstacle, s])
    results_out[ellipsoid, obstacle, 0] = min_q
    results_out[ellipsoid, obstacle, 1] = min_p2
    results_out[ellipsoid, obstacle, 2] = p2_in[ellipsoid, obstacle, 0]
    violated = wp.float64(0.0)
    if min_q < wp.float64(0.0) or min_p2 <= wp.float64(0.0):
        violated = wp.float64(1.0)
    results_out[ellipsoid, obstacle, 3] = violated


class Falsifier:
    """Batched falsification of ellipsoids against a fixed set of obstacles on one device.

    Args:
        moment_polynomials: per obstacle ((P2 exponents (M, 3), coefficients), (P1 exponents,
            coefficients)) in the obstacle's local frame.
        world_to_local: (K, 4, 4) affine transforms.
        capacity: largest number of ellipsoids per launch.
        device: Warp device string.
        points: (S, 3) points of the unit ball, row 0 the centre (default ``ball_points()``).
        factors: optional, per obstacle None or (h, mean (M,), gram (M, M)) with o(p, w) =
            sum_m h_m(p) w^a_m (h: M <= FACTOR_MAX polynomials (exponents, coefficients) in the
            local frame), mean_m = E[w^a_m], gram_mn = E[w^(a_m + a_n)]: then P2 = mean . h and
            P1 = h^T gram h (the same moments with far fewer terms than the expanded P1), except
            that P2 at the centre is always the expanded polynomial (its sign check is sound).
    """

    def __init__(
        self,
        moment_polynomials,
        world_to_local: np.ndarray,
        capacity: int,
        device: str,
        points=None,
        factors=None,
    ):
        k = len(moment_polynomials)
        if k == 0:
            raise ValueError("Falsifier needs at least one obstacle")
        factors = [None] * k if factors is None else list(factors)
        if len(factors) != k:
            raise ValueError(f"{len(factors)} factorisations for {k} obstacles")
        polys, first, counts, starts, grams, means, gram_values = [], [], [], [], [], [], []
        for (p2, p1), factor in zip(moment_polynomials, factors):
            if factor is not None and not 0 < len(factor[0]) <= FACTOR_MAX:
                factor = None  # too many parameter monomials: the expanded P1
            first.append(len(polys))
            starts.append(len(means))
            grams.append(len(gram_values))
            if factor is None:
                polys.extend([p2, p1])
                counts.append(0)
                continue
            parts, mean, second = factor
            polys.extend([p2, (np.zeros((0, 3), np.int32), np.zeros(0))] + list(parts))
            counts.append(len(parts))
            means.extend(np.asarray(mean, dtype=np.float64).reshape(len(parts)).tolist())
            gram_values.extend(np.asarray(second, dtype=np.float64).reshape(len(parts) ** 2).tolist())
        self.device = device
        self.obstacle_count = k
        self.packed: PackedPolynomials = pack_polynomials(polys, device)
        self.top_exponent = int(max([0] + [int(np.max(e, initial=0)) for e, _ in polys]))
        as_int = lambda values: wp.array(np.asarray(values, np.int32), dtype=wp.int32, device=device)  # noqa: E731
        self.first_polynomial, self.factor_count = as_int(first), as_int(counts)
        self.factor_start, self.gram_start = as_int(starts), as_int(grams)
        self.mean_weights = wp.array(np.asarray(means + [0.0]), dtype=wp.float64, device=device)
        self.gram = wp.array(np.asarray(gram_values + [0.0]), dtype=wp.float64, device=device)
        transforms = np.asarray(world_to_local, dtype=np.float64).reshape(k, 4, 4)
        self.world_to_local = wp.array(transforms, dtype=wp.mat44d, device=device)
        pts = ball_points() if points is None else np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or np.any(np.linalg.norm(pts, axis=1) > 1.0 + 1e-12):
            raise ValueError("falsification points must be (S, 3) inside the unit ball")
        self.point_count = len(pts)
        self.points = wp.array(pts, dtype=wp.vec3d, device=device)
        self.graphs = LaunchGraphs(device)
        self.capacity = 0
        self.reserve(capacity)

    def reserve(self, capacity: int) -> None:
        """Grow the per-ellipsoid buffers to hold ``capacity`` ellipsoids (never shrinks; only here)."""
        if capacity <= self.capacity:
            return
        cap = self.capacity = max(int(capacity), 1)
        k, device = self.obstacle_count, self.device
        #: per ellipsoid: centre (3) then the shape L row-major (9) [m]
        self.poses = wp.zeros((cap, 12), dtype=wp.float64, device=device)
        self.q = wp.zeros((cap, k, self.point_count), dtype=wp.float64, device=device)
        self.p2 = wp.zeros((cap, k, self.point_count), dtype=wp.float64, device=device)
        #: per (ellipsoid, obstacle): min q, min P2, P2 at the centre, violated (1.0 / 0.0)
        self.results = wp.zeros((cap, k, 4), dtype=wp.float64, device=device)
        self._poses_host = HostMirror(self.poses)
        self._results_host = HostMirror(self.results)
        self.graphs.clear()

    def launch(self, count: int, delta: float) -> None:
        """Falsify the first ``count`` ellipsoids of ``poses``; results stay on device."""
        wp.launch(
            falsify_points_kernel,
            dim=(count, self.obstacle_count, self.point_count),
            inputs=[
                self.packed.exponents,
                self.packed.coefficients,
                self.packed.offsets_device,
                self.first_polynomial,
                self.factor_count,
                self.factor_start,
                self.gram_start,
                self.mean_weights,
                self.gram,
                self.top_exponent,
                self.world_to_local,
                self.points,
                wp.float64(delta),
                self.poses,
            ],
            outputs=[self.q, self.p2],
            device=self.device,
        )
        wp.launch(
            falsify_reduce_kernel,
            dim=(count, self.obstacle_count),
            inputs=[self.point_count, self.q, self.p2],
            outputs=[self.results],
            device=self.device,
        )

    def submit(self, centres: np.ndarray, shapes: np.ndarray, delta: float) -> int:
        """Upload centres (E, 3) [m] and shapes L (E, 3, 3) [m] in one copy and start the kernels
        (asynchronous on CUDA: the host may work until ``collect``). Returns E."""
        centres = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
        shapes = np.asarray(shapes, dtype=np.float64).reshape(-1, 3, 3)
        n = len(centres)
        if len(shapes) != n:
            raise ValueError(f"{n} centres but {len(shapes)} shapes")
        if n == 0:
            return 0
        dim = launch_dim(n, self.device)
        self.reserve(dim)
        host = self._poses_host.host
        host[:n, :3] = centres
        host[:n, 3:] = shapes.reshape(n, 9)
        self._poses_host.upload(n)
        self.graphs.run((dim, float(delta)), lambda: self.launch(dim, delta))
        return n

    def collect(self, count: int) -> dict[str, np.ndarray]:
        """The results of the last ``submit`` of ``count`` ellipsoids, in one download: dict of
        (E, K) arrays ``min_q``, ``min_p2``, ``centre_p2`` and ``violated`` (bool)."""
        if count == 0:
            z = np.zeros((0, self.obstacle_count))
            return {"min_q": z, "min_p2": z, "centre_p2": z, "violated": z.astype(bool)}
        out = self._results_host.download(count)
        return {
            "min_q": out[:, :, 0].copy(),
            "min_p2": out[:, :, 1].copy(),
            "centre_p2": out[:, :, 2].copy(),
            "violated": out[:, :, 3] > 0.0,
        }

    def evaluate(self, centres: np.ndarray, shapes: np.ndarray, delta: float) -> dict[str, np.ndarray]:
        """Host convenience: ``submit`` then ``collect``."""
        return self.collect(self.submit(centres, shapes, delta))

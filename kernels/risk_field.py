"""Risk field of uncertain polynomial obstacles at batches of world points (Warp, float64).

For each point p and obstacle i (polynomials in the obstacle's local frame, p_local = T_i^-1 p)::

    P2 = E[o_i(p_local, w)]     V = Var o_i(p_local, w)     (the variance form: no P1 - P2^2)
    e2 = eps A_P2(|p_local|)    eV = eps A_V(|p_local|)     (rounding allowances, eps relative)
    risk = (V + eV) / (V + eV + (P2 - e2)^2)  if P2 - e2 > 0 and V >= -eV and all finite, else 1
    safe(p) = all_i  risk_i <= Delta

``risk`` is never below the Cantelli bound of the exact moments (scenes/obstacle.py explains the
allowance; ``eps = 0`` gives the plain float64 value for a cost term that needs no proof). The
outputs also hold P1 = V + P2^2 for callers that want it.

``RiskField`` allocates its model arrays once; ``evaluate`` launches one kernel over the points.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .polynomials import PackedPolynomials, eval_polynomial, pack_polynomials

__all__ = ["RiskField", "risk_field_kernel", "risk_polynomials"]


def risk_polynomials(obstacle) -> tuple:
    """(P2, V, A_P2, A_V) of a scenes.UncertainObstacle as packed-array pairs for RiskField."""
    a_p2, a_v = obstacle.magnitude_polynomials
    polys = (obstacle.mean_polynomial, obstacle.variance_polynomial, a_p2, a_v)
    return tuple(p.to_arrays(("x", "y", "z")) for p in polys)


@wp.kernel
def risk_field_kernel(
    # model
    exponents: wp.array2d(dtype=wp.int32),
    coefficients: wp.array(dtype=wp.float64),
    offsets: wp.array(dtype=wp.int32),
    world_to_local: wp.array(dtype=wp.mat44d),
    obstacle_count: int,
    delta: wp.float64,
    eps: wp.float64,
    # inputs
    points_in: wp.array(dtype=wp.vec3d),
    # outputs
    p1_out: wp.array2d(dtype=wp.float64),
    p2_out: wp.array2d(dtype=wp.float64),
    risk_out: wp.array2d(dtype=wp.float64),
    safe_out: wp.array(dtype=wp.int32),
):
    pid = wp.tid()
    p = points_in[pid]
    all_safe = wp.int32(1)
    for i in range(obstacle_count):
        T = world_to_local[i]
        local = wp.vec3d(
            T[0, 0] * p[0] + T[0, 1] * p[1] + T[0, 2] * p[2] + T[0, 3],
            T[1, 0] * p[0] + T[1, 1] * p[1] + T[1, 2] * p[2] + T[1, 3],
            T[2, 0] * p[0] + T[2, 1] * p[1] + T[2, 2] * p[2] + T[2, 3],
        )
        p2 = eval_polynomial(exponents, coefficients, offsets[4 * i], offsets[4 * i + 1], local)
        var = eval_polynomial(exponents, coefficients, offsets[4 * i + 1], offsets[4 * i + 2], local)
        e2 = wp.float64(0.0)
        ev = wp.float64(0.0)
        if eps > wp.float64(0.0):
            magnitude = wp.vec3d(wp.abs(local[0]), wp.abs(local[1]), wp.abs(local[2]))
            e2 = eps * eval_polynomial(
                exponents, coefficients, offsets[4 * i + 2], offsets[4 * i + 3], magnitude
            )
            ev = eps * eval_polynomial(
                exponents, coefficients, offsets[4 * i + 3], offsets[4 * i + 4], magnitude
            )
        low = p2 - e2
        high = var + ev
        risk = wp.float64(1.0)
        # comparisons are false for NaN, so a non-finite value keeps risk 1
        if low > wp.float64(0.0) and high >= wp.float64(0.0) and high + low * low < wp.float64(1.0e300):
            risk = wp.min(
                high / (high + low * low) * wp.float64(1.0 + 4.0 * 1.1102230246251565e-16), wp.float64(1.0)
            )
        if not (risk <= delta):
            all_safe = wp.int32(0)
        p1_out[pid, i] = var + p2 * p2
        p2_out[pid, i] = p2
        risk_out[pid, i] = risk
    safe_out[pid] = all_safe


class RiskField:
    """Batched risk field of a set of obstacles on one Warp device.

    Args:
        moment_polynomials: per obstacle, the four polynomials (P2, V, A_P2, A_V) as (exponents
            (M, 3), coefficients (M,)) in the obstacle's local frame (``risk_polynomials``).
        world_to_local: (n_obstacles, 4, 4) affine transforms.
        capacity: number of points the output buffers hold; ``evaluate`` takes up to that many.
        device: Warp device string.
        eps: relative rounding allowance (scenes.obstacle.COEFFICIENT_RELATIVE_ERROR: a risk never
            below the exact bound); 0 for a cost term (skips A_P2, A_V).
    """

    def __init__(
        self, moment_polynomials, world_to_local: np.ndarray, capacity: int, device: str, eps: float = 0.0
    ):
        polys = []
        for entry in moment_polynomials:
            if len(entry) != 4:
                raise ValueError("RiskField takes (P2, V, A_P2, A_V) per obstacle (risk_polynomials)")
            polys.extend(entry)
        self.eps = float(eps)
        self.device = device
        self.obstacle_count = len(moment_polynomials)
        self.packed: PackedPolynomials = pack_polynomials(polys, device)
        transforms = np.asarray(world_to_local, dtype=np.float64).reshape(self.obstacle_count, 4, 4)
        if self.obstacle_count == 0:
            transforms = np.eye(4)[None]
        self.world_to_local = wp.array(transforms, dtype=wp.mat44d, device=device)
        self.capacity = int(capacity)
        n_obs = max(self.obstacle_count, 1)
        self.points = wp.zeros(self.capacity, dtype=wp.vec3d, device=device)
        self.p1 = wp.zeros((self.capacity, n_obs), dtype=wp.float64, device=device)
        self.p2 = wp.zeros((self.capacity, n_obs), dtype=wp.float64, device=device)
        self.risk = wp.zeros((self.capacity, n_obs), dtype=wp.float64, device=device)
        self.safe = wp.zeros(self.capacity, dtype=wp.int32, device=device)

    def launch(self, points: wp.array, count: int, delta: float) -> None:
        """Evaluate on the first ``count`` points of a device array (vec3d); results stay on device."""
        wp.launch(
            risk_field_kernel,
            dim=count,
            inputs=[
                self.packed.exponents,
                self.packed.coefficients,
                self.packed.offsets_device,
                self.world_to_local,
                self.obstacle_count,
                wp.float64(delta),
                wp.float64(self.eps),
                points,
            ],
            outputs=[self.p1, self.p2, self.risk, self.safe],
            device=self.device,
        )

    def evaluate(self, points_world: np.ndarray, delta: float) -> dict[str, np.ndarray]:
        """Host convenience: (n, 3) world points -> dict of P1, P2, risk (n, n_obstacles), safe (n,)."""
        pts = np.ascontiguousarray(np.asarray(points_world, dtype=np.float64).reshape(-1, 3))
        n = len(pts)
        if n > self.capacity:
            raise ValueError(f"{n} points exceed the RiskField capacity {self.capacity}")
        if n == 0:
            k = self.obstacle_count
            empty = np.zeros((0, k))
            return {"p1": empty, "p2": empty, "risk": empty, "safe": np.zeros(0, bool)}
        wp.copy(self.points, wp.array(pts, dtype=wp.vec3d, device=self.device), count=n)
        self.launch(self.points, n, delta)
        k = self.obstacle_count
        return {
            "p1": self.p1.numpy()[:n, :k],
            "p2": self.p2.numpy()[:n, :k],
            "risk": self.risk.numpy()[:n, :k],
            "safe": self.safe.numpy()[:n].astype(bool),
        }

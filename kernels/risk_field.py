"""Risk field of uncertain polynomial obstacles at batches of world points (Warp, float64).

For each point p and obstacle i (polynomials in the obstacle's local frame, p_local = T_i^-1 p)::

    P2 = E[o_i(p_local, w)]     P1 = E[o_i(p_local, w)^2]
    risk = (P1 - P2^2) / P1  if P2 > 0  else 1          (Cantelli; clipped to [0, 1])
    safe(p) = all_i  P2 > 0  and  P2^2 >= (1 - Delta) P1

``RiskField`` allocates its model arrays once; ``evaluate`` launches one kernel over the points.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .polynomials import PackedPolynomials, eval_polynomial, pack_polynomials

__all__ = ["RiskField", "risk_field_kernel"]


@wp.kernel
def risk_field_kernel(
    # model
    exponents: wp.array2d(dtype=wp.int32),
    coefficients: wp.array(dtype=wp.float64),
    offsets: wp.array(dtype=wp.int32),
    world_to_local: wp.array(dtype=wp.mat44d),
    obstacle_count: int,
    delta: wp.float64,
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
        p2 = eval_polynomial(exponents, coefficients, offsets[2 * i], offsets[2 * i + 1], local)
        p1 = eval_polynomial(exponents, coefficients, offsets[2 * i + 1], offsets[2 * i + 2], local)
        risk = wp.float64(1.0)
        if p2 > wp.float64(0.0) and p1 > wp.float64(0.0):
            risk = wp.clamp((p1 - p2 * p2) / p1, wp.float64(0.0), wp.float64(1.0))
        if not (p2 > wp.float64(0.0) and p2 * p2 >= (wp.float64(1.0) - delta) * p1):
            all_safe = wp.int32(0)
        p1_out[pid, i] = p1
        p2_out[pid, i] = p2
        risk_out[pid, i] = risk
    safe_out[pid] = all_safe


class RiskField:
    """Batched risk field of a set of obstacles on one Warp device.

    Args:
        moment_polynomials: per obstacle, ((P2 exponents (M,3), coefficients (M,)),
            (P1 exponents, coefficients)) in the obstacle's local frame.
        world_to_local: (n_obstacles, 4, 4) affine transforms.
        capacity: number of points the output buffers hold; ``evaluate`` takes up to that many.
        device: Warp device string.
    """

    def __init__(self, moment_polynomials, world_to_local: np.ndarray, capacity: int, device: str):
        polys = []
        for p2, p1 in moment_polynomials:
            polys.extend([p2, p1])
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

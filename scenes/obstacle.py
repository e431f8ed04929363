"""Uncertain polynomial obstacles, their exact moments and Cantelli risk contours.

Obstacle (local frame of its prim; ``local_to_world`` maps local to world)::

    O(w) = { p : o(p, w) <= 0 },  w = (w_1..w_k) independent, any distribution

    P2(p) = E[o(p, w)]      P1(p) = E[o(p, w)^2]      (exact polynomials in p)

Cantelli: for P2(p) > 0,  Prob(o(p, w) <= 0) <= (P1 - P2^2) / P1.  The risk bound is that value
where P2 > 0 and 1 elsewhere. The Delta-safe set (DESIGN.md section 1) is

    C(Delta) = { p : P2(p) > 0  and  q(p) = P2^2 - (1 - Delta) P1 >= 0 }.

(The seed paper's Eq. (3) writes P2 <= 0, which is the sign of the {o >= 0} convention.)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .distributions import Distribution
from .polynomial import Polynomial

__all__ = ["UncertainObstacle", "SPATIAL"]

SPATIAL = ("x", "y", "z")


@dataclass
class UncertainObstacle:
    """One uncertain obstacle ``o(p, w) <= 0``.

    name: prim path (e.g. ``/World/Obstacles/Heart1``).
    polynomial: o over variables ``("x", "y", "z", *parameters)`` in local coordinates [m].
    distributions: one per parameter, independent.
    local_to_world: (4, 4) affine transform, column-vector convention.
    bounds: optional local box ((3,) min, (3,) max) [m] used for meshing.
    mesh: optional (vertices (V, 3) world [m], faces (F, 3)) scanned geometry.
    """

    name: str
    polynomial: Polynomial
    parameters: tuple[str, ...]
    distributions: tuple[Distribution, ...]
    local_to_world: np.ndarray = field(default_factory=lambda: np.eye(4))
    bounds: tuple[np.ndarray, np.ndarray] | None = None
    mesh: tuple[np.ndarray, np.ndarray] | None = None
    expression: str = ""

    def __post_init__(self):
        self.parameters = tuple(self.parameters)
        self.distributions = tuple(self.distributions)
        if len(self.parameters) != len(self.distributions):
            raise ValueError(
                f"{self.name}: {len(self.parameters)} parameters but {len(self.distributions)} distributions"
            )
        expected = SPATIAL + self.parameters
        if self.polynomial.variables != expected:
            self.polynomial = self.polynomial.reorder(expected)
        self.local_to_world = np.asarray(self.local_to_world, dtype=np.float64)
        if self.local_to_world.shape != (4, 4):
            raise ValueError(f"{self.name}: local_to_world must be 4x4")
        linear = self.local_to_world[:3, :3]
        if not np.all(np.isfinite(self.local_to_world)) or abs(np.linalg.det(linear)) < 1e-12:
            raise ValueError(f"{self.name}: the prim transform is singular or not finite")

    # ------------------------------------------------------------------------- moments
    def _expect(self, poly: Polynomial) -> Polynomial:
        for name, dist in zip(self.parameters, self.distributions):
            poly = poly.expectation(name, dist.raw_moments(poly.degree_in(name)))
        return poly

    @cached_property
    def mean_polynomial(self) -> Polynomial:
        """P2(p) = E[o(p, w)] in local coordinates."""
        return self._expect(self.polynomial)

    @cached_property
    def second_moment_polynomial(self) -> Polynomial:
        """P1(p) = E[o(p, w)^2] in local coordinates."""
        return self._expect(self.polynomial * self.polynomial)

    def safety_polynomial(self, delta: float) -> Polynomial:
        """q(p) = P2^2 - (1 - Delta) P1; q >= 0 and P2 > 0 on C(Delta)."""
        p2 = self.mean_polynomial
        return p2 * p2 - self.second_moment_polynomial.scale(1.0 - delta)

    # ------------------------------------------------------------------------- frames
    @cached_property
    def world_to_local(self) -> np.ndarray:
        return np.linalg.inv(self.local_to_world)

    def to_local(self, points_world: np.ndarray) -> np.ndarray:
        """(..., 3) world [m] -> (..., 3) local [m]."""
        points_world = np.asarray(points_world, dtype=np.float64)
        return points_world @ self.world_to_local[:3, :3].T + self.world_to_local[:3, 3]

    def to_world(self, points_local: np.ndarray) -> np.ndarray:
        points_local = np.asarray(points_local, dtype=np.float64)
        return points_local @ self.local_to_world[:3, :3].T + self.local_to_world[:3, 3]

    # ------------------------------------------------------------------------- risk
    def moments_at(self, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(P1, P2) at (..., 3) world points, float64."""
        local = self.to_local(points_world)
        return self.second_moment_polynomial(local), self.mean_polynomial(local)

    def risk(self, points_world: np.ndarray) -> np.ndarray:
        """Cantelli bound on Prob(p in O) at (..., 3) world points; 1 where P2 <= 0."""
        p1, p2 = self.moments_at(points_world)
        return cantelli_bound(p1, p2)

    def sample_parameters(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """(count, k) independent draws of the parameters."""
        if not self.parameters:
            return np.zeros((count, 0))
        return np.stack([d.sample(rng, count) for d in self.distributions], axis=-1)

    @cached_property
    def _parameter_split(self) -> tuple[np.ndarray, list]:
        """o(p, w) = sum_b c_b(p) w^b: parameter exponents (B, k) and the spatial c_b polynomials."""
        groups: dict[tuple[int, ...], dict] = {}
        for e, c in self.polynomial.terms.items():
            groups.setdefault(e[3:], {})[e[:3]] = c
        exponents = np.array(list(groups), dtype=np.int64).reshape(len(groups), len(self.parameters))
        return exponents, [Polynomial(SPATIAL, t) for t in groups.values()]

    def evaluate(self, points_local: np.ndarray, parameters: np.ndarray) -> np.ndarray:
        """o at every pair of (n, 3) local points and (m, k) parameter draws: shape (n, m).

        Uses o = C(p) W(w)^T with C the spatial coefficients of each parameter monomial, so the
        cost is one (n, B) x (B, m) product.
        """
        exponents, coefficient_polys = self._parameter_split
        pts = np.atleast_2d(np.asarray(points_local, dtype=np.float64))
        w = np.asarray(parameters, dtype=np.float64).reshape(-1, len(self.parameters))
        C = np.stack([poly(pts) for poly in coefficient_polys], axis=-1)  # (n, B)
        W = np.prod(w[:, None, :] ** exponents[None, :, :], axis=-1)  # (m, B)
        return C @ W.T

    def collision_frequency(
        self, points_world: np.ndarray, rng: np.random.Generator, draws: int
    ) -> np.ndarray:
        """Monte Carlo Prob(o(p, w) <= 0) at (n, 3) world points from ``draws`` parameter samples."""
        local = self.to_local(np.atleast_2d(points_world))
        w = self.sample_parameters(rng, draws)
        hits = np.zeros(len(local))
        chunk = max(1, 4_000_000 // max(draws, 1))
        for start in range(0, len(local), chunk):
            hits[start : start + chunk] = (self.evaluate(local[start : start + chunk], w) <= 0).mean(axis=1)
        return hits

    def describe(self) -> str:
        lines = [
            f"{self.name}: o(x, y, z, {', '.join(self.parameters)}) = {self.expression or self.polynomial}"
        ]
        for name, dist in zip(self.parameters, self.distributions):
            lines.append(f"    {name} ~ {dist.text}")
        t = self.local_to_world[:3, 3]
        lines.append(f"    origin (world) = ({t[0]:.4g}, {t[1]:.4g}, {t[2]:.4g}) m")
        return "\n".join(lines)


def cantelli_bound(p1: np.ndarray, p2: np.ndarray) -> np.ndarray:
    """(P1 - P2^2) / P1 where P2 > 0, else 1 (float64, elementwise)."""
    p1 = np.asarray(p1, dtype=np.float64)
    p2 = np.asarray(p2, dtype=np.float64)
    positive = p2 > 0
    safe_p1 = np.where(positive & (p1 > 0), p1, 1.0)
    bound = np.where(positive, (safe_p1 - p2 * p2) / safe_p1, 1.0)
    return np.clip(bound, 0.0, 1.0)

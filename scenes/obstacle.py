"""Uncertain polynomial obstacles, their exact moments and Cantelli risk contours.

Obstacle (local frame of its prim; ``local_to_world`` maps local to world)::

    O(w) = { p : o(p, w) <= 0 },  w = (w_1..w_k) independent, any distribution

    P2(p) = E[o(p, w)]      P1(p) = E[o(p, w)^2]      (exact polynomials in p)

Cantelli: for P2(p) > 0,  Prob(o(p, w) <= 0) <= (P1 - P2^2) / P1.  The risk bound is that value
where P2 > 0 and 1 elsewhere. The Delta-safe set (DESIGN.md section 1) is

    C(Delta) = { p : P2(p) > 0  and  q(p) = P2^2 - (1 - Delta) P1 >= 0 }.

(The seed paper's Eq. (3) writes P2 <= 0, which is the sign of the {o >= 0} convention.)

The variance form
-----------------
P1 - P2^2 cancels wherever the parameters' spread is small against o (a narrow window, a
well-known obstacle): both are large and the difference is the whole bound. So the variance is
a polynomial of its own, from the parameter covariances computed in mpmath::

    o(p, w) = sum_m h_m(p) w^a_m          (a_m: the parameter monomials of o)
    V(p) = Var o(p, w) = sum_mn Sigma_mn h_m(p) h_n(p),   Sigma_mn = Cov(w^a_m, w^a_n)
    risk(p) = V / (V + P2^2)   (P2 > 0),    q = Delta P2^2 - (1 - Delta) V

Fail closed, and never below the exact bound: ``risk`` evaluates P2 and V with a rounding
allowance ``e = COEFFICIENT_RELATIVE_ERROR * A(|p|)``, A the same polynomial with every
coefficient and moment replaced by a magnitude bound (``magnitude_polynomials``); it reports
``(V + e_V) / (V + e_V + (P2 - e_P2)^2)`` where ``P2 - e_P2 > 0``, and 1 where that is not
positive, where V < -e_V (impossible for exact moments) or where a value is not finite. So the
reported risk is >= the Cantelli bound of the exact moments at the (local) point.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .distributions import (
    MOMENT_RELATIVE_ERROR,
    Distribution,
    DistributionError,
    monomial_moments,
    validate_moments,
)
from .polynomial import Polynomial

__all__ = [
    "UncertainObstacle",
    "SPATIAL",
    "COEFFICIENT_RELATIVE_ERROR",
    "ParameterMoments",
    "cantelli_bound",
    "cantelli_upper_bound",
]

SPATIAL = ("x", "y", "z")

#: Relative error of P2, V and q, coefficient by coefficient and evaluated at a point, measured
#: against their magnitude polynomials: the moments' 2^-52 (``MOMENT_RELATIVE_ERROR``, in products
#: of at most a few factors) plus float64 algebra and evaluation of depth < 1e3 operations
#: (< 1e3 * 2^-53 = 1.1e-13). The certifier's coefficient-error majorant uses the same figure.
COEFFICIENT_RELATIVE_ERROR = 1e-12 + 8 * MOMENT_RELATIVE_ERROR


@dataclass(frozen=True)
class ParameterMoments:
    """o(p, w) = sum_m h_m(p) w^a_m and the moments of the parameter monomials w^a_m.

    exponents: (M, k) parameter exponents a_m. spatial: the M polynomials h_m in (x, y, z).
    mean: (M,) E[w^a_m]. covariance: (M, M) Cov(w^a_m, w^a_n), from mpmath moments (no float64
    cancellation). mean_magnitude, covariance_magnitude: bounds A >= |value| with
    |float value - exact| <= MOMENT_RELATIVE_ERROR * A (entrywise).
    """

    exponents: np.ndarray
    spatial: tuple[Polynomial, ...]
    mean: np.ndarray
    covariance: np.ndarray
    mean_magnitude: np.ndarray
    covariance_magnitude: np.ndarray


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
        self._check_moments()

    # ------------------------------------------------------------------------- moments
    def _check_moments(self) -> None:
        """Compute and validate every parameter's moments up to the order P1 needs (2 deg_w o);
        a sequence that fails is refused here, naming the obstacle and the parameter."""
        for name, dist in zip(self.parameters, self.distributions):
            order = 2 * self.polynomial.degree_in(name)
            try:
                validate_moments(dist, dist.raw_moments(order), dist.moment_errors(order))
            except DistributionError as exc:
                raise DistributionError(f"{self.name}: parameter {name!r}: {exc}") from None

    def _expect(self, poly: Polynomial, magnitudes: bool = False) -> Polynomial:
        """E over the parameters; with ``magnitudes``, |coefficients| and moment magnitude bounds
        (|m_n| + err_n / MOMENT_RELATIVE_ERROR), the majorant of the rounding of the exact form."""
        if magnitudes:
            poly = Polynomial(poly.variables, {e: abs(c) for e, c in poly.terms.items()})
        for name, dist in zip(self.parameters, self.distributions):
            n = poly.degree_in(name)
            moments = dist.raw_moments(n)
            if magnitudes:
                moments = [abs(m) + e / MOMENT_RELATIVE_ERROR for m, e in zip(moments, dist.moment_errors(n))]
            poly = poly.expectation(name, moments)
        return poly

    @cached_property
    def mean_polynomial(self) -> Polynomial:
        """P2(p) = E[o(p, w)] in local coordinates."""
        return self._expect(self.polynomial)

    @cached_property
    def second_moment_polynomial(self) -> Polynomial:
        """P1(p) = E[o(p, w)^2] = V + P2^2 in local coordinates (the falsifier's form; prefer V for
        bounds). Formed from V and P2, not by expanding o^2 in every variable (far slower for a fitted
        degree-8 scan with four parameters; docs/benchmarks.md, "Figures moved from the code")."""
        p2 = self.mean_polynomial
        return self.variance_polynomial + p2 * p2

    @cached_property
    def parameter_moments(self) -> ParameterMoments:
        """The parameter monomials of o and their mean and covariance (see ``ParameterMoments``)."""
        groups: dict[tuple[int, ...], dict] = {}
        for e, c in self.polynomial.terms.items():
            part = groups.setdefault(tuple(e[3:]), {})
            part[tuple(e[:3])] = part.get(tuple(e[:3]), 0.0) + c
        monomials = sorted(groups)
        mean, covariance, mean_mag, cov_mag = monomial_moments(self.distributions, monomials)
        spatial = tuple(Polynomial(SPATIAL, groups[a]) for a in monomials)
        return ParameterMoments(
            np.array(monomials, dtype=np.int64).reshape(len(monomials), len(self.parameters)),
            spatial,
            mean,
            covariance,
            mean_mag,
            cov_mag,
        )

    @cached_property
    def variance_polynomial(self) -> Polynomial:
        """V(p) = Var o(p, w) = sum_mn Sigma_mn h_m h_n in local coordinates (V = P1 - P2^2)."""
        return self._quadratic_form(self.parameter_moments.covariance, absolute=False)

    @cached_property
    def magnitude_polynomials(self) -> tuple[Polynomial, Polynomial]:
        """(A_P2, A_V): P2 and V with every coefficient and moment replaced by a magnitude bound,
        so that |computed - exact| <= COEFFICIENT_RELATIVE_ERROR * A(|p|) at every local point p."""
        pm = self.parameter_moments
        a_p2 = Polynomial(SPATIAL, {})
        for m, h in enumerate(pm.spatial):
            a_p2 = a_p2 + _absolute(h).scale(pm.mean_magnitude[m])
        return a_p2, self._quadratic_form(pm.covariance_magnitude, absolute=True)

    def _quadratic_form(self, matrix: np.ndarray, absolute: bool) -> Polynomial:
        """sum_mn matrix_mn h_m h_n (|h| with ``absolute``): with H the (M, T) coefficients of the
        h_m over their T spatial monomials e_t, the coefficient of x^(e_s + e_t) is (H^T matrix H)_st."""
        pm = self.parameter_moments
        basis = sorted({e for h in pm.spatial for e in h.terms})
        if not basis:
            return Polynomial(SPATIAL, {})
        column = {e: i for i, e in enumerate(basis)}
        H = np.zeros((len(pm.spatial), len(basis)))
        for m, h in enumerate(pm.spatial):
            for e, c in h.terms.items():
                H[m, column[e]] = abs(c) if absolute else c
        gram = H.T @ np.asarray(matrix, dtype=np.float64) @ H  # (T, T)
        exponents = np.array(basis, dtype=np.int64)
        sums = (exponents[:, None, :] + exponents[None, :, :]).reshape(-1, 3)
        keys, inverse = np.unique(sums, axis=0, return_inverse=True)
        coefficients = np.bincount(inverse.ravel(), weights=gram.ravel(), minlength=len(keys))
        return Polynomial(SPATIAL, {tuple(int(v) for v in k): float(c) for k, c in zip(keys, coefficients)})

    def safety_polynomial(self, delta: float) -> Polynomial:
        """q(p) = P2^2 - (1 - Delta) P1 = Delta P2^2 - (1 - Delta) V; q >= 0 and P2 > 0 on C(Delta).
        Formed from V, not P1, so that the coefficients do not cancel."""
        p2 = self.mean_polynomial
        return (p2 * p2).scale(delta) - self.variance_polynomial.scale(1.0 - delta)

    def safety_majorant(self, delta: float) -> Polynomial:
        """The magnitude polynomial of ``safety_polynomial``: its coefficient errors are at most
        COEFFICIENT_RELATIVE_ERROR times these coefficients."""
        a_p2, a_v = self.magnitude_polynomials
        return (a_p2 * a_p2).scale(2.0 * delta) + a_v.scale(1.0 - delta)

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

    def risk_local(self, local: np.ndarray) -> np.ndarray:
        """Cantelli bound on Prob(p in O) at (..., 3) local points, never below the bound of the
        exact moments (module docstring); 1 where P2 <= 0 or a value is not finite."""
        local = np.asarray(local, dtype=np.float64)
        a_p2, a_v = self.magnitude_polynomials
        magnitude = np.abs(local)
        return cantelli_upper_bound(
            self.mean_polynomial(local),
            self.variance_polynomial(local),
            COEFFICIENT_RELATIVE_ERROR * a_p2(magnitude),
            COEFFICIENT_RELATIVE_ERROR * a_v(magnitude),
        )

    def risk(self, points_world: np.ndarray) -> np.ndarray:
        """Cantelli bound on Prob(p in O) at (..., 3) world points (``risk_local``)."""
        return self.risk_local(self.to_local(points_world))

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

    def describe(self, max_chars: int = 240) -> str:
        """Readable lines: the polynomial (cut at ``max_chars``), its type, each parameter's
        distribution with mean and std, the local-to-world transform and the scanned mesh."""
        text = self.expression or str(self.polynomial)
        if len(text) > max_chars:
            text = text[:max_chars].rstrip() + f" ... ({len(self.polynomial.terms)} terms)"
        spatial = self.mean_polynomial.degree
        lines = [
            f"{self.name}: o(x, y, z{''.join(', ' + p for p in self.parameters)}) = {text}",
            f"    type: polynomial of degree {spatial} in x, y, z (local) with {len(self.parameters)} "
            f"uncertain parameter(s)"
            + ("" if self.mesh is None else f"; scanned mesh of {len(self.mesh[1])} faces"),
        ]
        for name, dist in zip(self.parameters, self.distributions):
            # a mean that is zero but for the rounding of its sum (discrete([-0.02, 0, 0.03], ...)) reads 0
            mean = 0.0 if abs(dist.mean) <= 1e-12 * max(dist.std, 1e-300) else dist.mean
            lines.append(f"    {name} ~ {dist.text}   (mean {mean:.4g}, std {dist.std:.4g})")
        t = self.local_to_world[:3, 3]
        linear = self.local_to_world[:3, :3]
        frame = f"    origin (world) = ({t[0]:.4g}, {t[1]:.4g}, {t[2]:.4g}) m"
        if not np.allclose(linear, np.eye(3)):
            scale = np.abs(np.linalg.det(linear)) ** (1 / 3)
            if np.allclose(linear, scale * np.eye(3)):
                frame += f", local units scaled by {scale:.4g}"
            else:
                rows = "; ".join(" ".join(f"{v:.4g}" for v in row) for row in linear)
                frame += f", linear part [{rows}]"
        lines.append(frame)
        if self.bounds is not None:
            lo, hi = self.bounds
            lines.append(
                "    riskmppi:bounds (local) = ({:.4g}, {:.4g}, {:.4g}) .. ({:.4g}, {:.4g}, {:.4g})".format(
                    *lo, *hi
                )
            )
        return "\n".join(lines)


def _absolute(poly: Polynomial) -> Polynomial:
    return Polynomial(poly.variables, {e: abs(c) for e, c in poly.terms.items()})


def cantelli_upper_bound(p2, variance, p2_error=0.0, variance_error=0.0) -> np.ndarray:
    """Sound Cantelli bound from P2, V and their absolute error bounds (float64, elementwise)::

        (V + e_V) / (V + e_V + (P2 - e_P2)^2)   where P2 - e_P2 > 0 and V >= -e_V, else 1

    Non-finite inputs give 1. Rounded up by 4 ulp so that the division cannot land below.
    """
    p2 = np.asarray(p2, dtype=np.float64)
    variance = np.asarray(variance, dtype=np.float64)
    low = p2 - p2_error
    high = variance + variance_error
    with np.errstate(invalid="ignore", over="ignore"):
        ok = np.isfinite(low) & np.isfinite(high) & (low > 0) & (high >= 0)
        low = np.where(ok, low, 1.0)
        high = np.where(ok, high, 0.0)
        bound = high / (high + low * low) * (1.0 + 4 * 2.0**-53)
    return np.where(ok & np.isfinite(bound), np.clip(bound, 0.0, 1.0), 1.0)


def cantelli_bound(p1: np.ndarray, p2: np.ndarray) -> np.ndarray:
    """(P1 - P2^2) / P1 where P2 > 0 and P1 > 0, else 1 (float64, elementwise; no rounding
    allowance: prefer ``UncertainObstacle.risk``). P1 <= 0, P1 < P2^2 (impossible for exact
    moments) or a non-finite value fail closed: 1."""
    p1 = np.asarray(p1, dtype=np.float64)
    p2 = np.asarray(p2, dtype=np.float64)
    with np.errstate(invalid="ignore", over="ignore"):
        ok = np.isfinite(p1) & np.isfinite(p2) & (p2 > 0) & (p1 > 0) & (p1 >= p2 * p2)
        safe_p1 = np.where(ok, p1, 1.0)
        bound = np.where(ok, (safe_p1 - p2 * p2) / safe_p1, 1.0)
    return np.clip(bound, 0.0, 1.0)

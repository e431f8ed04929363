"""Always a certified place to stop: the hold set of a park and the backup policy (DESIGN.md 1).

The simulated arm moves as q' = q + dt (u + w), w ~ D iid per joint with mean m and std s
[rad/s] (planner/dynamics/simulation.py). The backup policy toward a park p (``hold_command``) is

    u_hold(q) = clip((p - q) / dt - m, -v_max, v_max)

and, where the clip does not bind, q' = p + dt (w - m) whatever q was. So the arm lands in the
one-step noise set around p,

    S(p) = { q : sum_j (d_j / sigma_j)^2 <= r^2 },   d_j = max(|q_j - p_j| - eps, 0),  sigma_j = dt s,

with probability >= 1 - Delta_ell, r = ``inflation_scale(Delta_ell, nq, D)`` (the chi-square
quantile for normal D, Markov's bound otherwise: the same event K as the gate's inflation,
planner/safety/link_ellipsoids.py). eps (``tolerance``, 1e-5 rad) absorbs float32 rounding of the
simulated state and makes S(p) a small box when there is no motion noise.

Hold ellipsoids (``HoldSet.ellipsoids``): the nominal link ellipsoids at p inflated by
R_e = r sqrt(sum_j rho_ej^2 sigma_j^2) + eps sum_j rho_ej. For q = q1 + delta with q1 in K and
|delta|_inf <= eps, a point of link e moves from its pose at p by at most
sum_j rho_ej |q1_j - p_j| + sum_j rho_ej |delta_j| <= R_e (the reach argument of
planner/safety/link_ellipsoids.py), so every link at every q in S(p) lies in its hold ellipsoid. S(p) is
convex, so the straight joint path of a step between two points of S(p) stays in S(p): the swept
motion of a hold step is inside the hold ellipsoids too. Certifying them once against every
obstacle at Delta_o therefore certifies every later hold step from inside S(p) (the step leaves
S(p) only with probability <= Delta_ell, the gate's per-step budget). Joint-limit clipping keeps
the arm in S(p) when p is within the limits (it only shrinks |q_j - p_j|).

With a margin mu (``HoldModel.margin``) the hold ellipsoids are inflated by (1 + mu) r in place of r:
they contain every link at every point of S_mu(p) = {sum_j (d_j / sigma_j)^2 <= ((1 + mu) r)^2},
which holds S(p). A hold step from any q in S_mu(p) lands in S(p) (as above) along a straight
path inside S_mu(p) (convex, S(p) inside it), so the park's certificate covers it: a tube exit
that stays in S_mu(p) (``HoldSet.covers``) is held without a new certificate.

A step of a plan command u from q lands in S(q + dt (u + m)): that is the next park, and the
step check certifies the swept motion from q into its hold ellipsoids (``CertificationGate.check``
with ``end=``), so one certifier call certifies both the step and the next park.

A robot that clips q to its position limits (the simulated one does) lands at clip(x), x the
unclipped landing point; a park outside the limits would then miss every landing. So parks are
clipped too (``HoldModel`` with ``lower``/``upper``): clipping is a projection, per joint
|clip(x)_j - clip(p)_j| <= |x_j - p_j|, so x in S(p) gives clip(x) in S(clip(p)).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from planner.safety.link_ellipsoids import inflate_axes, inflation_scale

__all__ = ["HoldSet", "HoldModel", "hold_command", "HOLD_TOLERANCE"]

HOLD_TOLERANCE = 1e-5
"""eps [rad]: slack of the hold set for float32 rounding of the simulated joint positions."""


def hold_command(
    q: np.ndarray, park: np.ndarray, dt: float, noise_mean: float, velocity_limit: np.ndarray | None
) -> tuple[np.ndarray, bool]:
    """The backup policy: the command (nq,) [rad/s] that brings the arm at q (nq,) [rad] into the
    hold set of ``park`` (nq,) [rad] in one step, and whether it does (False where the velocity
    limit (nq,) [rad/s] clipped it). The one place to replace by a braking trajectory for an arm
    with inertia."""
    u = (np.asarray(park, dtype=np.float64) - np.asarray(q, dtype=np.float64)) / dt - noise_mean
    if velocity_limit is None:
        return u, True
    clipped = np.clip(u, -velocity_limit, velocity_limit)
    return clipped, bool(np.array_equal(clipped, u))


@dataclass(frozen=True)
class HoldModel:
    """What the hold sets of one run share: the declared motion noise and the risk budget.

    dt [s]; noise_mean m and noise_std s [rad/s] per joint; delta_ell; distribution ``gaussian`` |
    ``any``; nq joints; tolerance eps [rad]; reach (E, nq) rho of the link ellipsoids; lower,
    upper (nq,) [rad]: the position limits the robot clips q to (None: it does not clip), which
    every park is clipped to (module docstring); margin mu >= 0: the hold ellipsoids cover
    S_mu(p), radius (1 + mu) r (module docstring).
    """

    dt: float
    noise_mean: float
    noise_std: float
    delta_ell: float
    distribution: str
    nq: int
    reach: np.ndarray
    tolerance: float = HOLD_TOLERANCE
    lower: np.ndarray | None = None
    upper: np.ndarray | None = None
    margin: float = 0.0

    @property
    def sigma(self) -> float:
        """Per-joint std dt s [rad] of one step's landing point."""
        return self.dt * self.noise_std

    @cached_property
    def scale(self) -> float:
        """r: the Mahalanobis radius of S(p) (0 without motion noise)."""
        if self.sigma <= 0:
            return 0.0
        return inflation_scale(self.delta_ell, self.nq, self.distribution)

    @cached_property
    def radius(self) -> np.ndarray:
        """(E,) R_e [m] of the hold ellipsoids (module docstring); computed once per run."""
        rho = np.asarray(self.reach, dtype=np.float64)
        scale = (1.0 + self.margin) * self.scale
        return scale * self.sigma * np.sqrt((rho**2).sum(axis=1)) + self.tolerance * rho.sum(axis=1)

    def at(self, park: np.ndarray, links) -> HoldSet:
        """The hold set S(park) with its hold ellipsoids; links: planner.safety.link_ellipsoids.LinkEllipsoids."""
        park = np.asarray(park, dtype=np.float64).reshape(self.nq).copy()
        if self.lower is not None:
            park = np.maximum(park, self.lower)
        if self.upper is not None:
            park = np.minimum(park, self.upper)
        centres, axes = links.nominal(park)
        return HoldSet(park, self, centres, inflate_axes(axes, self.radius))


@dataclass(frozen=True)
class HoldSet:
    """S(park) and the link ellipsoids that contain every link at every point of it.

    park (nq,) [rad]; centres (E, 3), axes (E, 3, 3) [m], world frame.
    """

    park: np.ndarray
    model: HoldModel
    centres: np.ndarray
    axes: np.ndarray

    def distance(self, q: np.ndarray) -> float:
        """sum_j (d_j / sigma_j)^2 / r^2 for q (nq,): <= 1 inside S(park) (inf outside the eps box
        when there is no motion noise)."""
        d = np.maximum(np.abs(np.asarray(q, dtype=np.float64) - self.park) - self.model.tolerance, 0.0)
        if self.model.sigma <= 0:
            return 0.0 if not np.any(d > 0) else float("inf")
        return float(np.sum((d / self.model.sigma) ** 2) / self.model.scale**2)

    def contains(self, q: np.ndarray) -> bool:
        """q in S(park), the landing set (outside it: a tube exit)."""
        return self.distance(q) <= 1.0

    def covers(self, q: np.ndarray) -> bool:
        """q in S_mu(park), the set the hold ellipsoids are certified for (S(park) when mu = 0):
        a hold step from q is covered by the park's certificate (module docstring)."""
        return self.distance(q) <= (1.0 + self.model.margin) ** 2

    @property
    def ellipsoids(self) -> tuple[np.ndarray, np.ndarray]:
        return self.centres, self.axes

"""The safety gate of Algorithm 1 (lines 8-12): certify the next motion before it is applied.

Risk budget (paper appendix, Eq. (19)): over at most zbar planning cycles the links stay inside
their inflated ellipsoids with probability >= 1 - zbar Delta_ell, and the ellipsoids are certified
inside the obstacles' Delta_o-safe sets, so

    Prob(collision) <= Delta_o + zbar Delta_ell <= Delta.

``risk_budget`` splits Delta: zbar Delta_ell = share Delta and Delta_o = (1 - share) Delta.

The gate's input for a command u* at the observed state x_t = (q_t, qd_t):
- the predicted next joint positions q_{t+1} and their uncertainty. A learned backend gives a
  spread; a nominal one (integrator, Newton) does not know the motion noise, so the gate uses the
  scene's declared motion-noise distribution D of w [rad/s] (planner/dynamics/simulation.py applies
  q' = q + dt (u + w)): mean q_{t+1} + dt E[w], std dt std(w) per joint, independent joints.
  ``LinkEllipsoids.inflate`` turns that into ellipsoids that contain every link with
  probability >= 1 - Delta_ell (chi-square scale when D is normal, Markov's otherwise).
- the swept motion from the ellipsoids at q_t to those at q_{t+1}.

The certifier (issue 3, ``planner/safety/certify.py`` through planner/safety/adapter.py) is injected
as ``certify(centres, axes, start, delta_o) -> verdicts``; a command is applied only if every
ellipsoid is ``certified`` against every obstacle. This module does not decide soundness; it routes the inputs and the verdicts.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np

from planner.errors import InputError
from planner.safety.link_ellipsoids import inflate_axes, inflation_scale
from scenes.distributions import DistributionError, Normal, parse_noise

__all__ = ["RiskBudget", "risk_budget", "GateVerdict", "CertificationGate", "MotionUncertainty", "Certifier"]

#: certify(centres (E, 3), axes (E, 3, 3), start (centres, axes) of the swept motion or None,
#:         delta_o) -> list of verdict strings ("certified" | "unsafe" | "undecided"), one per check
Certifier = Callable[[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray] | None, float], list[str]]


@functools.lru_cache(maxsize=64)
def _inflation_scale(delta_ell: float, nq: int, distribution: str) -> float:
    """``inflation_scale`` (a chi-square quantile, costly per call) once per (Delta_ell, nq, distribution)."""
    return inflation_scale(delta_ell, nq, distribution)


@dataclass(frozen=True)
class RiskBudget:
    """Delta split into Delta_o (obstacles) and Delta_ell (ellipsoid containment per cycle)."""

    delta: float
    zbar: int
    delta_o: float
    delta_ell: float

    @property
    def total(self) -> float:
        """Delta_o + zbar Delta_ell (<= Delta by construction)."""
        return self.delta_o + self.zbar * self.delta_ell

    def to_dict(self) -> dict:
        return {**asdict(self), "total": self.total}


def risk_budget(delta: float, zbar: int, ellipsoid_share: float = 0.5) -> RiskBudget:
    """Delta_o = (1 - share) Delta, Delta_ell = share Delta / zbar (so Delta_o + zbar Delta_ell = Delta)."""
    if not 0.0 < delta < 1.0:
        raise InputError(f"risk tolerance Delta must lie in (0, 1), got {delta}")
    if int(zbar) < 1:
        raise InputError(f"zbar (max planning cycles) must be >= 1, got {zbar}")
    if not 0.0 < ellipsoid_share < 1.0:
        raise InputError(f"ellipsoid_share must lie in (0, 1), got {ellipsoid_share}")
    delta_o = (1.0 - ellipsoid_share) * delta
    delta_ell = ellipsoid_share * delta / int(zbar)
    # rounding must never push the total above Delta
    while delta_o + int(zbar) * delta_ell > delta:
        delta_ell = np.nextafter(delta_ell, 0.0)
    return RiskBudget(float(delta), int(zbar), float(delta_o), float(delta_ell))


@dataclass(frozen=True)
class MotionUncertainty:
    """Per-step joint uncertainty the gate assumes for a nominal rollout: w ~ D [rad/s] per joint."""

    mean: float
    std: float
    gaussian: bool

    @property
    def distribution(self) -> str:
        """``gaussian`` or ``any``: the argument of ``inflation_scale`` for this noise."""
        return "gaussian" if self.gaussian else "any"

    @staticmethod
    def from_text(text: str | None) -> MotionUncertainty:
        """From a scene-syntax distribution (None: no motion noise)."""
        try:
            d = parse_noise(text)
        except DistributionError as exc:
            raise InputError(f"motion noise {text!r}: {exc}") from None
        if d is None:
            return MotionUncertainty(0.0, 0.0, True)
        return MotionUncertainty(float(d.mean), float(d.std), isinstance(d, Normal))


@dataclass
class GateVerdict:
    """Outcome of one gate check. verdicts: one per (ellipsoid, obstacle) check, in certifier order."""

    certified: bool
    verdicts: list[str] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def summary(self) -> str:
        if self.certified:
            return "certified"
        return "unsafe" if "unsafe" in self.verdicts else "undecided"


class CertificationGate:
    """Certify the motion q_t -> q_{t+1} of the robot's link ellipsoids at Delta_o.

    link_ellipsoids: planner.safety.link_ellipsoids.LinkEllipsoids. certify: a Certifier.
    budget: RiskBudget. motion: MotionUncertainty of the nominal model. dt: step [s].
    swept: also certify the motion between the two poses (else only the pose at q_{t+1}).
    """

    def __init__(
        self,
        link_ellipsoids,
        certify: Certifier,
        budget: RiskBudget,
        motion: MotionUncertainty,
        dt: float,
        *,
        swept: bool = True,
    ):
        self.links, self.certify, self.budget = link_ellipsoids, certify, budget
        self.motion, self.dt, self.swept = motion, float(dt), swept
        self.last_ellipsoids: tuple[np.ndarray, np.ndarray] | None = None

    def ellipsoids(self, q_next: np.ndarray, spread: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Inflated ellipsoids (E, 3), (E, 3, 3) [m] at the predicted q_{t+1} (nq,) [rad].

        spread: (nq,) [rad] std from a learned model; None: the declared motion noise.
        """
        nq = len(q_next)
        if spread is not None:
            mean, std, distribution = q_next, np.asarray(spread, dtype=np.float64), "gaussian"
        else:
            mean = q_next + self.dt * self.motion.mean
            std = np.full(nq, self.dt * self.motion.std)
            distribution = self.motion.distribution
        if not np.any(std > 0):
            return self.links.nominal(mean)
        return self.links.inflate(
            mean=mean, std=std, delta_ell=self.budget.delta_ell, distribution=distribution
        )

    def _inflation_radius(self, spread, nq: int) -> np.ndarray | None:
        """Per-ellipsoid inflation radius R_e [m] of ``LinkEllipsoids.inflate`` for this step."""
        if spread is not None:
            std, distribution = np.asarray(spread, dtype=np.float64), "gaussian"
        else:
            std = np.full(nq, self.dt * self.motion.std)
            distribution = self.motion.distribution
        if not np.any(std > 0):
            return None
        scale = _inflation_scale(self.budget.delta_ell, nq, distribution)
        return scale * np.sqrt(np.einsum("ej,j,ej->e", self.links.reach, std**2, self.links.reach))

    def _start_pose(self, q_now: np.ndarray, spread: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """The swept check's start ellipsoids at q_now, inflated as the end pose is: that only adds
        volume (the links at q_t are inside either way), and two alike ellipsoids let the certifier
        cover the tube with a shape barely larger than theirs (a thin nominal start and a round
        inflated end would make it ~2x longer)."""
        centres0, axes0 = self.links.nominal(np.asarray(q_now, dtype=np.float64))
        radius = self._inflation_radius(spread, len(q_now))
        return (centres0, inflate_axes(axes0, radius)) if radius is not None else (centres0, axes0)

    def check(
        self,
        q_now: np.ndarray,
        q_next: np.ndarray | None,
        spread: np.ndarray | None = None,
        *,
        end: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> GateVerdict:
        """Certify the move from q_now (nq,) to the predicted q_next (nq,) [rad]; see the module doc.

        end: (centres (E, 3), axes (E, 3, 3)) [m] to certify at the end of the step instead of
        ``ellipsoids(q_next, spread)``; they must contain those (planner/loop/park.py passes the
        hold set of the next park, so that one check certifies the step and the park).
        """
        start = time.perf_counter()
        if end is None:
            centres, axes = self.ellipsoids(np.asarray(q_next, dtype=np.float64), spread)
        else:
            centres, axes = (np.asarray(a, dtype=np.float64) for a in end)
        self.last_ellipsoids = (centres, axes)
        origin = self._start_pose(q_now, spread) if self.swept else None
        verdicts = list(self.certify(centres, axes, origin, self.budget.delta_o))
        certified = all(v == "certified" for v in verdicts)  # no obstacle: nothing to collide with
        return GateVerdict(certified, verdicts, time.perf_counter() - start)

    def check_many(
        self, q_now: np.ndarray, ends: list[tuple[np.ndarray, np.ndarray]], *, first: bool = True
    ) -> list[GateVerdict]:
        """``check(q_now, None, end=ends[i])`` for several candidate steps under the declared noise,
        in order of preference, as one batch: their checks go through the certifier's stages
        together (one launch sequence per stage instead of one per candidate). Verdict i is
        ``certified`` exactly when ``check`` certifies ends[i] alone (the certifier's candidate
        contract, ``Certifier.certify_checks``; the adapter's SOS pass runs per candidate).
        first: the caller takes the first certified candidate, so the candidates after it are
        not worked on (not certified here, whatever they would be alone). Every end must have
        the same ellipsoid count E.

        ends: [(centres (E, 3), axes (E, 3, 3)) [m], ...]. A certify callable without the
        batch interface (``groups``) gets one call per candidate instead.
        """
        if not ends:
            return []
        if not getattr(self.certify, "batched", False):
            return [self.check(q_now, None, end=end) for end in ends]
        start = time.perf_counter()
        centres = np.concatenate([np.asarray(end[0], dtype=np.float64) for end in ends])
        axes = np.concatenate([np.asarray(end[1], dtype=np.float64) for end in ends])
        count = len(ends)
        origin = None
        if self.swept:  # the same start pose for every candidate: check()'s, tiled
            centres0, axes0 = self._start_pose(q_now, None)
            origin = (np.tile(centres0, (count, 1)), np.tile(axes0, (count, 1, 1)))
        verdicts = list(self.certify(centres, axes, origin, self.budget.delta_o, groups=count, first=first))
        seconds = (time.perf_counter() - start) / count
        size = len(verdicts) // count
        out = []
        for i in range(count):
            mine = verdicts[i * size : (i + 1) * size]
            out.append(GateVerdict(all(v == "certified" for v in mine), mine, seconds))
        self.last_ellipsoids = (
            np.asarray(ends[-1][0], dtype=np.float64),
            np.asarray(ends[-1][1], dtype=np.float64),
        )
        return out

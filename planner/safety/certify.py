"""Certify ellipsoids (robot links) against a scene's uncertain obstacles: sound filters, SOS last.

An ellipsoid is E = {c + L u : |u| <= 1} in the world frame (centre c (3,) [m], shape L (3, 3) [m];
axis-aligned semi-axes r give L = diag(r), a rotation R gives L = R diag(r)). E is *certified*
against obstacle i at Delta when every point of E lies in the Delta-safe set

    C(Delta) = { p : P2(p) > 0,  q(p) = P2(p)^2 - (1 - Delta) P1(p) >= 0 }     (DESIGN.md section 1)

(q is formed as Delta P2^2 - (1 - Delta) V with V the variance polynomial, from moments exact to
float64: scenes/obstacle.py; its coefficient errors are bounded by ``safety_majorant``.)

so that Prob(p in O_i) <= Delta for every p in E (Cantelli). The hierarchy, per (ellipsoid, obstacle):

1. ``falsify`` (Warp): q or P2 violated at a fixed point of E => ``unsafe`` (margin = min q < 0,
   or min P2 <= 0 when that is what failed).
2. ``bound``: g(u) = q(c + L u) is composed (``AffineComposition``, NumPy, with a rigorous error
   bound) and bounded below over the ball by Bernstein forms: fixed subdivision levels in Warp,
   then, for what they leave, adaptive branch and bound on the host (``refine_bound``), which
   may also find a point of E with q < 0 (``unsafe``). Bound > 0 and P2(c) > 0 => ``certified``
   (margin = the proved lower bound of q over E).
3. ``sos``: Theorem 1 with the a-posteriori check; LB > 0 and P2(c) > 0 => ``certified``.
   If q >= LB > 0 on the connected set E, P2 cannot vanish on E, so its sign at the centre is its
   sign everywhere: one program per check.
Everything else is ``undecided`` (never certified), with the best lower bound known as margin.
Verdicts are ``Verdict`` (a str enum) in every output; the arrays hold their int8 codes.

One pipeline (``certify_checks``) runs a batch of pose and swept checks through the three
stages together: each stage is one launch sequence for the whole batch, so that a control step's
checks (the command's step, its hold set) cost one pass. ``certify`` and ``certify_swept`` are
batches of one kind. The stages live in their own modules behind one interface
(planner/safety/checks.py): falsify_stage.py, bound_stage.py, sos_stage.py; this module is the
pipeline, the verdicts and the result.

Swept certification (``certify_swept``): the tube {c0 + tau (c1 - c0) + L(tau) u}, tau in [0, 1],
L(tau) = (1 - tau) L0 + tau L1, is contained in {c(tau) + L u} with L = s L0 enlarged to contain
E(L1) (convexity), which is what the bound and SOS stages certify; falsification uses points of
the interpolated tube itself.
"""

from __future__ import annotations

import contextlib
import ctypes
import enum
import functools
import glob
import math
import os
import time
from dataclasses import dataclass, field

import numpy as np

from kernels.bounds import WarpSymmetricPowers
from kernels.falsify import Falsifier, ball_points
from planner.errors import InputError
from planner.safety.bound_stage import BoundStage
from planner.safety.checks import CertifyStage, Checks, ObstacleModel, StageOutcome, p2_tolerance
from planner.safety.falsify_stage import FalsifyStage
from planner.safety.sos import SosConfig, SosProgram, SymmetricPowers
from planner.safety.sos_stage import SosStage
from scenes.obstacle import UncertainObstacle
from scenes.polynomial import Polynomial

__all__ = [
    "CertifyConfig",
    "Certification",
    "Certifier",
    "beyond_the_stages",
    "ellipsoid_shapes",
    "moment_factors",
    "Verdict",
    "VERDICT_NAMES",
    "STAGE_NAMES",
    "UNSAFE",
    "UNDECIDED",
    "CERTIFIED",
]


class Verdict(enum.StrEnum):
    """The verdict of one check against one obstacle, from the certifier to every output (the
    gate, the run record, ``--json``): a str, so it prints and compares as its name."""

    UNSAFE = "unsafe"
    UNDECIDED = "undecided"
    CERTIFIED = "certified"

    @property
    def code(self) -> int:
        """The int8 code of ``Certification.verdict`` arrays: -1, 0, 1."""
        return _VERDICT_CODES[self]


UNSAFE, UNDECIDED, CERTIFIED = -1, 0, 1  # codes of Certification.verdict (int8 arrays)
_VERDICT_CODES = {Verdict.UNSAFE: UNSAFE, Verdict.UNDECIDED: UNDECIDED, Verdict.CERTIFIED: CERTIFIED}
VERDICT_NAMES = {code: verdict for verdict, code in _VERDICT_CODES.items()}  # code -> Verdict
STAGE_NAMES = ("falsify", "bound", "sos")


@dataclass
class CertifyConfig:
    """Settings of the hierarchy (defaults: all three stages, SCS).

    boundary_points: falsification points on the unit sphere (plus interior shells and centre).
    shells: radii of the interior falsification shells.
    bound_levels: Bernstein subdivision levels (powers of two), tried in order (Warp).
    refine_budget: boxes the host-side adaptive Bernstein refinement may use per check left
        undecided by the fixed levels (0: off); it can also find a point with q < 0 (unsafe).
    use_bounds / use_sos: switch stages 2 / 3 off (for audits and benchmarks).
    sos: solver settings of stage 3.
    swept_segments / swept_max_segments: least / most enlarged ellipsoids covering a swept tube
        in stage 2; between them, as many as keep the enlargement factor <= 1 + swept_stretch.
    swept_stretch: largest enlargement of the covering ellipsoids (relative).
    sos_max_gram: largest Gram matrix stage 3 attempts; bigger programs (e.g. the swept degree-12
        heart: 210 x 210, slow to build and to solve; docs/benchmarks.md) are skipped
        (undecided, status "skipped"), so the planner never stalls on them.
    swept_falsify_steps: interpolated poses falsified along a swept tube.
    refine_device: a Warp device (e.g. ``cuda:0``) that runs the refinement's searches, up to
        ``refine_wave`` checks at once (``kernels.refine.WarpRefiner``: the host's search and
        verdicts, every level's decisions on the device); None: the host, one check at a time.
    ball_multiplier: the refinement bounds g + lam (|u|^2 - 1) on boxes reaching outside the ball
        (``kernels.bounds.ball_multiplier_bound``; False: the plain box bounds, as before).
    """

    boundary_points: int = 96
    shells: tuple[float, ...] = (0.35, 0.7)
    bound_levels: tuple[int, ...] = (1,)
    refine_budget: int = 4000
    use_bounds: bool = True
    use_sos: bool = True
    sos: SosConfig = field(default_factory=SosConfig)
    swept_segments: int = 4
    swept_max_segments: int = 64
    swept_stretch: float = 0.25
    sos_max_gram: int = 120
    swept_falsify_steps: int = 9
    refine_device: str | None = None
    refine_wave: int = 8
    ball_multiplier: bool = True


@dataclass
class Certification:
    """Verdicts of E ellipsoids (or swept tubes) against K obstacles.

    verdict: (E, K) int8, UNSAFE / UNDECIDED / CERTIFIED.
    stage: (E, K) int8 index into STAGE_NAMES of the stage that decided (or the last one tried).
    margin: (E, K) float64, in q units: min q found (< 0) when unsafe, the proved lower bound of q
        over the set when certified, the best (non-positive) lower bound known when undecided.
    seconds: wall time per stage and "total" [s] (swept: "falsify" includes the S_j(L) of the
        cover, computed while stage 1 runs on the device).
    """

    obstacle_names: list[str]
    verdict: np.ndarray
    stage: np.ndarray
    margin: np.ndarray
    seconds: dict[str, float]
    sos_status: dict[tuple[int, int], str] = field(default_factory=dict)

    @property
    def certified(self) -> np.ndarray:
        """(E,) bool: certified against every obstacle."""
        return np.all(self.verdict == CERTIFIED, axis=1)

    def verdicts(self) -> list[Verdict]:
        """Every (check, obstacle) verdict, row-major, as ``Verdict``."""
        return [VERDICT_NAMES[int(v)] for v in self.verdict.ravel()]

    def rows(self, start: int, stop: int) -> Certification:
        """Checks start..stop-1 of a batch (``Certifier.certify_checks``) as a result of their own."""
        status = {(e - start, k): v for (e, k), v in self.sos_status.items() if start <= e < stop}
        return Certification(
            self.obstacle_names, self.verdict[start:stop], self.stage[start:stop], self.margin[start:stop],
            dict(self.seconds), status,
        )  # fmt: skip

    def stage_shares(self) -> dict[str, float]:
        """Share of checks decided (certified or unsafe) by each stage, and undecided."""
        total = max(self.verdict.size, 1)
        decided = self.verdict != UNDECIDED
        out = {name: float(np.sum(decided & (self.stage == i))) / total for i, name in enumerate(STAGE_NAMES)}
        out["undecided"] = float(np.sum(~decided)) / total
        return out


def beyond_the_stages(obstacles: list[UncertainObstacle], config: CertifyConfig | None = None) -> list[str]:
    """One line per obstacle that no proving stage of ``config`` takes, so that no ellipsoid can ever be
    certified against it, near or far: its safety polynomial q (degree 2 x its degree in x, y, z)
    is above the bound stage's degree (``kernels.bounds.MAX_DEGREE``, 16) and its pose SOS
    program's Gram matrix above ``sos_max_gram`` (120: q of degree 14 at most). The falsifier
    still finds unsafe poses; nothing proves safe ones."""
    from kernels.bounds import MAX_DEGREE as BOUND_MAX_DEGREE

    cfg = config or CertifyConfig()
    sos_degree = max((2 * h for h in range(1, 32) if math.comb(h + 3, 3) <= cfg.sos_max_gram), default=0)
    lines = []
    for obstacle in obstacles:
        # q = Delta P2^2 - (1 - Delta) V (its top terms do not cancel but at isolated Delta)
        degree = max(1, 2 * obstacle.mean_polynomial.degree, obstacle.variance_polynomial.degree)
        half = (degree + degree % 2) // 2
        if (cfg.use_bounds and degree <= BOUND_MAX_DEGREE) or (cfg.use_sos and math.comb(half + 3, 3) <= cfg.sos_max_gram):
            continue
        lines.append(
            f"obstacle {obstacle.name} has degree {obstacle.mean_polynomial.degree} in x, y, z: its risk contour's "
            f"polynomial q has degree {degree}, above what the certifier proves (degree {BOUND_MAX_DEGREE} by "
            f"bounds, {sos_degree} by SOS), so no link could ever be certified against it; write it with degree <= 8 in "
            "x, y, z (e.g. x**2 + y**2 + z**2 - r**2 rather than (x**2 + y**2 + z**2)**5 - r**10)"
        )
    return lines


def ellipsoid_shapes(radii: np.ndarray, rotations: np.ndarray | None = None) -> np.ndarray:
    """L = R diag(r): (E, 3) semi-axes [m] and optional (E, 3, 3) rotations -> (E, 3, 3) [m]."""
    radii = np.asarray(radii, dtype=np.float64).reshape(-1, 3)
    if not np.all(np.isfinite(radii)) or np.any(radii <= 0):
        raise InputError("ellipsoid semi-axes must be finite and positive")
    shapes = np.zeros((len(radii), 3, 3))
    shapes[:, [0, 1, 2], [0, 1, 2]] = radii
    if rotations is not None:
        rotations = np.asarray(rotations, dtype=np.float64).reshape(-1, 3, 3)
        shapes = rotations @ shapes
    return shapes


def moment_factors(obstacle: UncertainObstacle):
    """o(p, w) = sum_m h_m(p) w^a_m grouped by parameter monomial: (h (M,) as (exponents (., 3),
    coefficients) in the local frame, mean_m = E[w^a_m] (M,), gram_mn = E[w^(a_m + a_n)] (M, M)),
    with the parameters independent (as in ``UncertainObstacle``): P2 = mean . h, P1 = h^T gram h."""
    groups: dict[tuple[int, ...], dict[tuple[int, ...], float]] = {}
    for exponent, coefficient in obstacle.polynomial.terms.items():
        part = groups.setdefault(tuple(exponent[3:]), {})
        part[tuple(exponent[:3])] = part.get(tuple(exponent[:3]), 0.0) + coefficient
    monomials = sorted(groups)
    top = [2 * max(a[j] for a in monomials) for j in range(len(obstacle.parameters))]
    moments = [d.raw_moments(n) for d, n in zip(obstacle.distributions, top)]

    def moment(a) -> float:
        return math.prod(float(moments[j][int(a[j])]) for j in range(len(a)))

    parts = [Polynomial(("x", "y", "z"), groups[a]).to_arrays(("x", "y", "z")) for a in monomials]
    mean = np.array([moment(a) for a in monomials])
    gram = np.array([[moment(np.add(a, b)) for b in monomials] for a in monomials])
    return parts, mean, gram


@functools.cache
def _blas_thread_setter():
    """OpenBLAS's per-thread thread-count setter of NumPy's bundled OpenBLAS, or None."""
    for path in glob.glob(os.path.join(os.path.dirname(np.__file__), os.pardir, "numpy.libs", "*openblas*")):
        try:
            setter = ctypes.CDLL(path).openblas_set_num_threads_local
        except (OSError, AttributeError):
            continue
        setter.restype, setter.argtypes = ctypes.c_int, [ctypes.c_int]
        return setter
    return None


@contextlib.contextmanager
def _single_threaded_blas():
    """The check's matrix products are small (<= 455 x 455): BLAS threads cost more than they
    save, and on a busy host their spinning starves the Warp kernels (docs/benchmarks.md, "Figures
    moved from the code"). Only this thread is affected."""
    setter = _blas_thread_setter()
    previous = setter(1) if setter is not None else None
    try:
        yield
    finally:
        if setter is not None:
            setter(previous)


#: Shapes are scaled by this before stages 2 and 3: the certified set then contains the exact
#: ellipsoid even though its centre was moved to the obstacle frame in float64 (an error below
#: 1e-14 m for coordinates of metres, covered because every semi-axis is >= MIN_SEMI_AXIS).
INFLATE = 1.0 + 1e-9
MIN_SEMI_AXIS = 1e-5  # [m]


class Certifier:
    """Batched certification of ellipsoids against the obstacles of a scene at one Delta: one
    pipeline (``certify_checks``) over a batch of checks through the stages (falsify, bound,
    SOS; planner/safety/checks.py gives their interface).

    Args:
        obstacles: the scene's uncertain obstacles (polynomials in their local frames).
        delta: risk tolerance Delta in (0, 1).
        capacity: ellipsoids per device batch to allocate for (the buffers grow when a larger
            batch comes, so that every stage is one upload, one launch sequence, one download).
        device: Warp device for stages 1 and 2 (stage 3 runs on the CPU).
        config: ``CertifyConfig``.
    """

    def __init__(
        self,
        obstacles: list[UncertainObstacle],
        delta: float,
        capacity: int = 128,
        device: str = "cpu",
        config: CertifyConfig | None = None,
    ):
        if not (isinstance(delta, int | float) and math.isfinite(delta) and 0.0 < delta < 1.0):
            raise InputError(f"risk tolerance delta must be in (0, 1), got {delta!r}")
        if not obstacles:
            raise InputError("the scene has no obstacles to certify against")
        self.config = cfg = config or CertifyConfig()
        self.delta = float(delta)
        self.device = device
        self.capacity = int(capacity)
        self.obstacles = list(obstacles)
        self.names = [o.name for o in self.obstacles]
        self.models = [ObstacleModel(o, self.delta) for o in self.obstacles]
        moments = [
            (o.mean_polynomial.to_arrays(), o.second_moment_polynomial.to_arrays()) for o in self.obstacles
        ]
        transforms = np.stack([o.world_to_local for o in self.obstacles])
        points = ball_points(cfg.boundary_points, tuple(cfg.shells))
        factors = [moment_factors(o) for o in self.obstacles]
        falsifier = Falsifier(moments, transforms, self.capacity, device, points, factors)
        powers = SymmetricPowers(3, max(m.degree for m in self.models))
        # S_j(L) of the world-frame shapes, shared by all obstacles (valid until the next call)
        warp_powers = WarpSymmetricPowers(powers, self.capacity, device)
        self.stages: list[CertifyStage] = [FalsifyStage(falsifier, self.models, self.delta)]
        if cfg.use_bounds:
            self.stages.append(BoundStage(
                self.models, powers, warp_powers, capacity=self.capacity, device=device,
                levels=tuple(cfg.bound_levels), refine_budget=cfg.refine_budget, inflate=INFLATE,
                refine_device=cfg.refine_device, refine_wave=cfg.refine_wave,
                ball_multiplier=cfg.ball_multiplier,
            ))  # fmt: skip
        self._sos = SosStage(self.models, powers, warp_powers, config=cfg.sos, max_gram=cfg.sos_max_gram,
                             inflate=INFLATE)  # fmt: skip
        if cfg.use_sos:
            self.stages.append(self._sos)
        for current in self.stages[:-1]:
            if hasattr(current, "final"):
                current.final = False

    def program(self, degree: int, swept: bool = False) -> SosProgram:
        """The SOS program of one degree, built on first use and reused."""
        return self._sos.program(degree, swept)

    def _p2_tolerance(self, centres: np.ndarray) -> np.ndarray:
        """(E, K) rounding allowance for the sign check of P2 at the centres."""
        return p2_tolerance(self.models, centres)

    @staticmethod
    def _validate(centres: np.ndarray, shapes: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray]:
        centres = np.asarray(centres, dtype=np.float64)
        shapes = np.asarray(shapes, dtype=np.float64)
        if centres.ndim != 2 or centres.shape[1] != 3:
            raise InputError(f"{what} centres must be (E, 3), got shape {centres.shape}")
        if shapes.shape != (len(centres), 3, 3):
            raise InputError(f"{what} shapes must be (E, 3, 3) matching the centres, got {shapes.shape}")
        if not (np.all(np.isfinite(centres)) and np.all(np.isfinite(shapes))):
            raise InputError(f"{what} centres and shapes must be finite")
        if len(centres) and np.any(np.linalg.svd(shapes, compute_uv=False)[:, -1] < MIN_SEMI_AXIS):
            raise InputError(
                f"{what} shape matrices must be non-singular with semi-axes >= {MIN_SEMI_AXIS:g} m"
            )
        return centres, shapes

    # ------------------------------------------------------------------------ public
    def certify(self, centres: np.ndarray, shapes: np.ndarray) -> Certification:
        """Certify E ellipsoids {c + L u : |u| <= 1}: centres (E, 3) [m], shapes L (E, 3, 3) [m]."""
        return self.certify_checks(poses=(centres, shapes))

    def certify_swept(
        self, centres0: np.ndarray, shapes0: np.ndarray, centres1: np.ndarray, shapes1: np.ndarray
    ) -> Certification:
        """Certify the tubes swept by E ellipsoids moving linearly from pose 0 to pose 1 (module doc)."""
        return self.certify_checks(sweeps=(centres0, shapes0, centres1, shapes1))

    def certify_checks(
        self, poses=None, sweeps=None, *, candidates: int | None = None, first_certified: bool = False
    ) -> Certification:
        """One pipeline over a batch of checks: ``poses`` (centres (P, 3), shapes (P, 3, 3)) and
        ``sweeps`` (centres0, shapes0, centres1, shapes1, each (S, ...)) [m] go through the
        stages together, each stage one launch sequence for the whole batch. The result has the
        P pose checks first, then the S swept ones (``Certification.rows`` splits it); the
        verdicts are those of separate ``certify`` / ``certify_swept`` calls.

        candidates: the checks are this many candidates of equal size, in order (the gate's
        commands), and only whether each is certified in full against every obstacle matters:
        work on a candidate stops once one of its pairs fails, and its other pairs may stay
        undecided (``Checks.candidate``). first_certified: stop at the first candidate
        certified in full as well. Either way a candidate is certified in full exactly when it
        is in a batch of its own, and so is the first such one; only the others' verdicts (and
        the time) change."""
        with _single_threaded_blas():
            parts = []
            if poses is not None:
                parts.append(self._pose_checks(*poses))
            if sweeps is not None:
                parts.append(self._swept_checks(*sweeps))
            checks = Checks.concatenate(parts)
            if candidates is not None:
                candidates = int(candidates)
                if candidates < 1 or checks.count % candidates:
                    raise InputError(
                        f"{checks.count} checks cannot form {candidates} candidates of equal size"
                    )
                checks.candidate = np.repeat(np.arange(candidates), checks.count // candidates)
                checks.first_certified = bool(first_certified)
            return self._run(checks)

    # ------------------------------------------------------------------------ the batch
    def _pose_checks(self, centres: np.ndarray, shapes: np.ndarray) -> Checks:
        """A pose check falsifies its ellipsoid, bounds it, and composes q over it (3 variables)."""
        centres, shapes = self._validate(centres, shapes, "ellipsoid")
        index = np.arange(len(centres))
        return Checks(
            swept=np.zeros(len(centres), bool),
            falsify_centres=centres, falsify_shapes=shapes, falsify_owner=index, sign_index=index,
            cover_centres=centres, cover_shapes=shapes, cover_shape_index=index, cover_owner=index,
            centres=centres, shapes=shapes, motion=np.zeros_like(centres),
        )  # fmt: skip

    def _swept_checks(self, centres0, shapes0, centres1, shapes1) -> Checks:
        """A swept check falsifies poses of the interpolated tube, bounds the enlarged cover of
        ``_swept_cover`` (whose negative points are not points of the tube: no witness) and
        composes q over (tau, u) (4 variables)."""
        centres0, shapes0 = self._validate(centres0, shapes0, "start ellipsoid")
        centres1, shapes1 = self._validate(centres1, shapes1, "end ellipsoid")
        if len(centres0) != len(centres1):
            raise InputError("swept certification needs as many end poses as start poses")
        count = len(centres0)
        # common shape L = s L0 with E(L1) inside E(L): s^2 = lambda_max(L0^-1 L1 L1^T L0^-T)
        rel = np.linalg.inv(shapes0) @ shapes1
        scale = np.sqrt(np.linalg.eigvalsh(rel @ rel.transpose(0, 2, 1))[:, -1]) * (1.0 + 1e-12)
        shapes = shapes0 * np.maximum(scale, 1.0)[:, None, None]
        motion = centres1 - centres0
        # stage 1 on poses of the interpolated tube (points of the swept set itself); tau = 0 first
        taus = np.linspace(0.0, 1.0, max(2, self.config.swept_falsify_steps))
        owner, cover_centres, cover_shapes = self._swept_cover(centres0, motion, shapes)
        return Checks(
            swept=np.ones(count, bool),
            falsify_centres=np.concatenate([centres0 + t * motion for t in taus]),
            falsify_shapes=np.concatenate([(1 - t) * shapes0 + t * shapes1 for t in taus]),
            falsify_owner=np.tile(np.arange(count), len(taus)), sign_index=np.arange(count),
            cover_centres=cover_centres, cover_shapes=cover_shapes, cover_shape_index=owner, cover_owner=owner,
            centres=centres0, shapes=shapes, motion=motion,
        )  # fmt: skip

    def _swept_cover(
        self, centres0: np.ndarray, motion: np.ndarray, shapes: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cover of each tube by n_e ellipsoids at tau_k = (k + 1/2)/n_e with shape L s_e,
        s_e = 1 + |L^-1 (c1 - c0)|/(2 n_e); n_e grows with the motion so that s_e <= 1 +
        swept_stretch (up to swept_max_segments). Returns owner (C,) (the tube of each cover
        ellipsoid), centres (C, 3) [m] and the shapes (E, 3, 3) [m], one per tube."""
        cfg = self.config
        travel = np.linalg.norm(np.linalg.solve(shapes, motion[:, :, None])[:, :, 0], axis=1)
        segments = np.ceil(travel / (2.0 * cfg.swept_stretch)).astype(int)
        segments = np.clip(segments, max(1, cfg.swept_segments), max(1, cfg.swept_max_segments))
        stretch = (1.0 + travel / (2.0 * segments)) * (1.0 + 1e-12)
        owner = np.repeat(np.arange(len(centres0)), segments)
        step = np.concatenate([(np.arange(n) + 0.5) / n for n in segments])
        centres = centres0[owner] + step[:, None] * motion[owner]
        return owner, centres, shapes * stretch[:, None, None]

    def _run(self, checks: Checks) -> Certification:
        """The hierarchy over a batch: every stage decides what the earlier ones left.

        All stages ``prepare`` first (stage 1's launches and stage 2's S_j(L) run together on
        CUDA), then each ``decide``s the pairs still undecided, in order; the first always runs,
        a later one only while something is left."""
        t0 = time.perf_counter()
        count, k_obs = checks.count, len(self.models)
        verdict, stage, margin, seconds, status = _blank_result(count, k_obs)
        if count == 0:
            return Certification(self.names, verdict, stage, margin, {**seconds, "total": 0.0}, status)
        prepared = [s.prepare(checks) for s in self.stages]
        todo = np.ones((count, k_obs), bool)
        for i, (current, ready) in enumerate(zip(self.stages, prepared)):
            if i and not todo.any():
                break
            start = t0 if i == 0 else time.perf_counter()
            outcome = current.decide(checks, ready, todo)
            todo = _fold(outcome, STAGE_NAMES.index(current.name), todo, verdict, stage, margin, status)
            if checks.candidate is not None:
                todo = _candidates_left(checks, todo, verdict)
            seconds[current.name] = time.perf_counter() - start
        seconds["total"] = time.perf_counter() - t0
        return Certification(self.names, verdict, stage, margin, seconds, status)


def _fold(outcome: StageOutcome, index: int, todo, verdict, stage, margin, status) -> np.ndarray:
    """Write one stage's outcome into the result arrays (in place); returns what is left to do.
    A decided pair takes the stage's margin, a tried undecided one the best lower bound known."""
    stage[outcome.tried] = index
    decided = outcome.certified | outcome.unsafe
    verdict[outcome.certified] = CERTIFIED
    verdict[outcome.unsafe] = UNSAFE
    margin[:] = np.where(
        decided, outcome.margin, np.where(outcome.tried, np.fmax(margin, outcome.margin), margin)
    )
    status.update(outcome.status)
    left = todo & ~decided
    return left if outcome.dropped is None else left & ~outcome.dropped


def _candidates_left(checks: Checks, todo: np.ndarray, verdict: np.ndarray) -> np.ndarray:
    """``todo`` without the pairs of candidates that already failed (a pair neither certified
    nor left to a later stage) and, with ``first_certified``, of those after the first
    candidate certified in full (``Checks.candidate``)."""
    candidate = np.asarray(checks.candidate)
    count = int(candidate[-1]) + 1 if len(candidate) else 0
    failed = np.zeros(count, bool)
    np.logical_or.at(failed, candidate, np.any((verdict != CERTIFIED) & ~todo, axis=1))
    left = todo & ~failed[candidate][:, None]
    if checks.first_certified:
        done = np.ones(count, bool)
        np.logical_and.at(done, candidate, np.all(verdict == CERTIFIED, axis=1))
        if done.any():
            left &= (candidate <= np.argmax(done))[:, None]
    return left


def _blank_result(count: int, obstacle_count: int):
    """Verdicts (all undecided), stages, margins (-inf), stage seconds and SOS statuses of a
    certification of ``count`` ellipsoids against ``obstacle_count`` obstacles, before any stage."""
    shape = (count, obstacle_count)
    status: dict[tuple[int, int], str] = {}
    seconds = {"falsify": 0.0, "bound": 0.0, "sos": 0.0}
    return np.zeros(shape, np.int8), np.zeros(shape, np.int8), np.full(shape, -math.inf), seconds, status

"""Stage 2 of the certifier: sound Bernstein lower bounds of q over every set.

g(u) = q(c + L u) is composed (``AffineComposition``, NumPy, with a rigorous error bound) and
bounded below over the ball by Bernstein forms: fixed subdivision levels in Warp
(``kernels.bounds.BernsteinBounds``), then, for what they leave, adaptive branch and bound on the
host (``refine_bound``) or, with ``refine_device``, on a device for a wave of checks at once
(``kernels.refine.WarpRefiner``, the same search and verdicts), which may also find a point of
the set with q < 0 (``unsafe``; pose checks only: a swept check's cover is larger than its tube). Bound > 0 => ``certified`` with the
proved bound as margin. Swept checks are bounded over their cover ellipsoids, the worst of which
decides. The stage interface is planner/safety/checks.py's.
"""

from __future__ import annotations

import math

import numpy as np

from kernels.bounds import MAX_DEGREE as BOUND_MAX_DEGREE
from kernels.bounds import BernsteinBounds, WarpSymmetricPowers, refine_bound
from kernels.refine import WarpRefiner
from planner.safety.checks import Checks, ObstacleModel, StageOutcome
from planner.safety.sos import SymmetricPowers, compose_batch

__all__ = ["BoundStage"]


class BoundStage:
    """models: the obstacles; powers / warp_powers: S_j(L) tables (3 variables) on the host and
    on ``device``; capacity: ellipsoids per device batch; levels: Bernstein subdivision levels;
    refine_budget: boxes of the host refinement per check (0: off); inflate: the factor the
    shapes are scaled by (``certify.INFLATE``); refine_device: where the refinement searches
    (None: the host's ``refine_bound``, one check at a time; a Warp device: ``WarpRefiner``, up to
    ``refine_wave`` checks at once); ball_multiplier: the refinement's bound for boxes on the
    sphere (``refine_bound``)."""

    name = "bound"

    def __init__(
        self,
        models: list[ObstacleModel],
        powers: SymmetricPowers,
        warp_powers: WarpSymmetricPowers,
        *,
        capacity: int,
        device: str,
        levels: tuple[int, ...],
        refine_budget: int,
        inflate: float,
        refine_device: str | None = None,
        refine_wave: int = 8,
        ball_multiplier: bool = True,
    ):
        self.models, self.powers, self.warp_powers = models, powers, warp_powers
        self.capacity, self.device, self.levels = int(capacity), device, tuple(levels)
        self.refine_budget, self.inflate = int(refine_budget), float(inflate)
        self.refine_device, self.refine_wave = refine_device, int(refine_wave)
        self.ball_multiplier = bool(ball_multiplier)
        self._bounds: dict[int, BernsteinBounds] = {}
        self._refiners: dict[int, WarpRefiner] = {}
        #: no later stage follows (the Certifier's SOS stage is off): a pair this stage leaves
        #: undecided stays so, and a candidate with one is not certified (``Checks.candidate``)
        self.final = True

    def prepare(self, checks: Checks) -> list[np.ndarray]:
        """S_j of the inflated cover shapes (on the device, while stage 1 runs)."""
        return self.warp_powers.compute(checks.cover_shapes * self.inflate)

    def decide(self, checks: Checks, prepared, todo: np.ndarray) -> StageOutcome:
        """The worst cover ellipsoid of each check decides it (module docstring)."""
        count, k_obs = todo.shape
        owner = checks.cover_owner
        cover_bound, cover_witness = self.bound(
            checks.cover_centres, checks.cover_shapes, todo[owner], checks.cover_shape_index, prepared,
            groups=checks.pair_groups(k_obs)[owner], first=checks.first_certified,
            skip_failed=checks.candidate is None or self.final,
        )  # fmt: skip
        bound = np.full((count, k_obs), math.inf)
        np.minimum.at(bound, owner, cover_bound)
        witness = np.zeros((count, k_obs), bool)
        np.logical_or.at(witness, owner, cover_witness & ~checks.swept[owner][:, None])
        return StageOutcome(
            tried=todo.copy(), certified=todo & (bound > 0), unsafe=todo & witness, margin=bound
        )

    def _bounder(self, degree: int) -> BernsteinBounds | None:
        if degree > BOUND_MAX_DEGREE:
            return None
        if degree not in self._bounds:
            count = sum(1 for m in self.models if m.degree == degree)
            self._bounds[degree] = BernsteinBounds(degree, self.capacity * count, self.device, self.levels)
        return self._bounds[degree]

    def bound(
        self,
        centres: np.ndarray,
        shapes: np.ndarray,
        todo: np.ndarray,
        shape_index: np.ndarray | None = None,
        powers: list[np.ndarray] | None = None,
        *,
        groups: np.ndarray | None = None,
        first: bool = False,
        skip_failed: bool = True,
    ) -> tuple[np.ndarray, np.ndarray]:
        """(E, K) proved lower bounds of q over each ellipsoid (-inf where not computed), and
        (E, K) bool: the refinement found a point of the ellipsoid with q < 0 (value in bound).

        centres (E, 3) [m]; shapes (S, 3, 3) [m], ellipsoid e has shape ``shapes[shape_index[e]]``
        (None: S == E); todo (E, K) bool; powers: S_j of ``shapes * inflate`` if already computed.
        groups (E, K) int (None: every pair its own): whose verdict each (ellipsoid, obstacle)
        serves (``Checks.pair_groups``); skip_failed: once one refinement of a group fails, the
        group's other refinements are skipped (their bound stays the fixed levels' one, <= 0;
        right when nothing later could still certify the failed pair, or when every group is one
        pair: the worst cover ellipsoid decides it). first: groups
        are candidates in order of preference, and the refinement stops at the first group whose
        every pair is proved (the later ones keep the fixed levels' bounds).
        """
        count, k_obs = todo.shape
        bound = np.full((count, k_obs), -math.inf)
        witness = np.zeros((count, k_obs), bool)
        rows = np.nonzero(todo.any(axis=1))[0]
        if len(rows) == 0:
            return bound, witness
        index = np.arange(count) if shape_index is None else np.asarray(shape_index, dtype=np.int64)
        jobs: list[tuple] = []  # (ellipsoid, obstacle, fixed-level bound, coefficients, error, degree)
        inflated = shapes * self.inflate
        if powers is None:
            powers = self.warp_powers.compute(inflated)
        for degree in sorted({m.degree for m in self.models}):
            bounder = self._bounder(degree)
            if bounder is None:
                continue
            ks = [k for k, m in enumerate(self.models) if m.degree == degree]
            # every obstacle of this degree and every ellipsoid in one composition and one launch
            coefs, errors = compose_batch(
                [self.models[k].composition(3, self.powers) for k in ks],
                np.stack([self.models[k].local_offsets(centres[rows]) for k in ks]),
                inflated,
                powers[: degree + 1],
                index[rows],
            )
            active = todo[rows][:, ks].T  # (K_d, R)
            values = bounder.evaluate(
                coefs.reshape(-1, coefs.shape[2]), errors.reshape(-1), active.reshape(-1)
            ).reshape(len(ks), len(rows))
            for i, k in enumerate(ks):
                bound[rows, k] = np.where(active[i], values[i], -math.inf)
                for j in np.nonzero(active[i] & (values[i] <= 0))[0]:
                    jobs.append((rows[j], k, values[i, j], coefs[i, j], errors[i, j], degree))
        if self.refine_budget > 0 and jobs:
            if groups is None:
                groups = np.arange(count * k_obs).reshape(count, k_obs)
            self._refine(jobs, todo, groups, first, skip_failed, bound, witness)
        return bound, witness

    def _refine(self, jobs: list, todo, groups, first: bool, skip_failed: bool, bound, witness) -> None:
        """Refinement of the pairs the fixed levels left (``bound``'s docstring): group by group in
        ascending order, within a group the lowest bound first (the likeliest to fail).
        skip_failed: a failed refinement ends its group. Writes ``bound`` and ``witness``.

        On a device the searches run in waves: the first search this order asks for brings the
        next ``refine_wave`` of the same degree with it (the rest of its group, then the next
        groups'). A search's verdict does not depend on its wave, and only those this order asks
        for are written, so the outcome is the one-at-a-time one; a wave may search pairs the
        order then skips (after a failure, or past the first group proved)."""
        job_group = np.array([groups[e, k] for e, k, *_ in jobs])
        left = groups[todo & (bound <= 0)]  # pairs to refine, and those of degrees not bounded here
        # groups that cannot be proved here whatever the refinement finds (a degree not bounded)
        stuck = set(np.setdiff1d(left, job_group).tolist())
        proved = np.setdiff1d(groups[todo], left) if first else np.zeros(0, np.int64)
        stop = proved.min() if len(proved) else math.inf  # the first group proved in full so far
        order = []  # the jobs in the order asked for, as far as nothing fails
        for group in np.unique(job_group):  # ascending
            if not (skip_failed and group in stuck):
                mine = np.flatnonzero(job_group == group)
                order.extend((group, n) for n in mine[np.argsort([jobs[m][2] for m in mine], kind="stable")])
        searched: dict[int, tuple[int, float]] = {}

        def search(position: int) -> tuple[int, float]:
            n = order[position][1]
            if n not in searched:
                if self.refine_device is None:
                    _, _, _, coefficients, error, degree = jobs[n]
                    searched[n] = refine_bound(coefficients, error, degree, self.refine_budget,
                                               ball_multiplier=self.ball_multiplier)  # fmt: skip
                else:
                    degree = jobs[n][5]
                    wave = [m for _, m in order[position:] if m not in searched and jobs[m][5] == degree]
                    wave = wave[: self.refine_wave]
                    results = self._refiner(degree).refine([(jobs[m][3], jobs[m][4]) for m in wave])
                    searched.update(zip(wave, results))
            return searched[n]

        position = 0
        while position < len(order):
            group = order[position][0]
            if group > stop:
                break
            ok = group not in stuck
            end = position
            while end < len(order) and order[end][0] == group:
                end += 1
            for at in range(position, end):
                e, k = jobs[order[at][1]][:2]
                verdict, value = search(at)
                if verdict != 0:
                    bound[e, k] = value
                    witness[e, k] = verdict < 0
                if verdict != 1:
                    ok = False
                    if skip_failed:
                        break
            if first and ok:
                stop = group
            position = end

    def _refiner(self, degree: int) -> WarpRefiner:
        if degree not in self._refiners:
            self._refiners[degree] = WarpRefiner.shared(degree, self.refine_device, budget=self.refine_budget,
                                                        pairs=self.refine_wave, ball_multiplier=self.ball_multiplier)  # fmt: skip
        return self._refiners[degree]

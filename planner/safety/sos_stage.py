"""Stage 3 of the certifier: Theorem 1's SOS program with the a-posteriori check (CPU).

Every (check, obstacle) pair the earlier stages leave is composed (pose checks: q(c + L u), 3
variables; swept ones: q(c0 + tau m + L u), 4 variables) and solved, one program per degree and
kind; LB > 0 => ``certified`` with margin LB, else the best lower bound known stays its margin.
Programs with a Gram matrix above ``max_gram`` are skipped (status "skipped: ..."), so that the
planner never stalls on them. The stage interface is planner/safety/checks.py's.
"""

from __future__ import annotations

import math

import numpy as np

from kernels.bounds import WarpSymmetricPowers
from planner.safety.checks import Checks, ObstacleModel, StageOutcome
from planner.safety.sos import SosConfig, SosProgram, SymmetricPowers

__all__ = ["SosStage"]


class SosStage:
    """models: the obstacles; powers / warp_powers: the 3-variable S_j(L) tables (host, device);
    config: the solver's settings; max_gram: largest Gram matrix attempted; inflate: the factor
    the shapes are scaled by (``certify.INFLATE``)."""

    name = "sos"

    def __init__(
        self,
        models: list[ObstacleModel],
        powers: SymmetricPowers,
        warp_powers: WarpSymmetricPowers,
        *,
        config: SosConfig,
        max_gram: int,
        inflate: float,
    ):
        self.models, self.warp_powers, self.config = models, warp_powers, config
        self.max_gram, self.inflate = int(max_gram), float(inflate)
        self.max_degree = max(m.degree for m in models)
        self._powers = {3: powers}
        self._programs: dict[tuple[int, bool], SosProgram] = {}

    def program(self, degree: int, swept: bool = False) -> SosProgram:
        """The SOS program of one degree, built on first use and reused."""
        key = (degree, swept)
        if key not in self._programs:
            self._programs[key] = SosProgram(degree, swept, self.config)
        return self._programs[key]

    def _program_within_limit(self, degree: int, swept: bool) -> SosProgram | None:
        half = (degree + degree % 2) // 2
        gram = math.comb(half + (4 if swept else 3), 4 if swept else 3)
        return self.program(degree, swept) if gram <= self.max_gram else None

    def prepare(self, checks: Checks) -> None:
        """Nothing: the compositions need the shapes' S_j, which stage 2's buffers hold until it ends."""
        return None

    def decide(self, checks: Checks, prepared, todo: np.ndarray) -> StageOutcome:
        """One program per (check, obstacle) pair in ``todo`` (module docstring)."""
        shape = todo.shape
        outcome = StageOutcome(
            tried=np.zeros(shape, bool), certified=np.zeros(shape, bool), unsafe=np.zeros(shape, bool),
            margin=np.full(shape, -math.inf),
        )  # fmt: skip
        if 4 not in self._powers and checks.swept.any():
            self._powers[4] = SymmetricPowers(4, self.max_degree)
        pose_rows = np.nonzero(todo.any(axis=1) & ~checks.swept)[0]
        powers = self.warp_powers.compute(checks.shapes[pose_rows] * self.inflate) if len(pose_rows) else []
        for k, model in enumerate(self.models):
            for swept in (False, True):
                sel = np.nonzero(todo[:, k] & (checks.swept == swept))[0]
                if len(sel) == 0:
                    continue
                outcome.tried[sel, k] = True
                program = self._program_within_limit(model.degree, swept)
                if program is None:
                    for e in sel:
                        outcome.status[(int(e), k)] = "skipped: Gram matrix above sos_max_gram"
                    continue
                offsets = model.local_offsets(checks.centres[sel])
                if swept:
                    matrices = np.concatenate([checks.motion[sel, :, None], checks.shapes[sel]], axis=2)
                    coefs, errors = model.composition(4, self._powers[4]).compose(
                        offsets, matrices * self.inflate
                    )
                else:
                    local_rows = np.searchsorted(pose_rows, sel)
                    coefs, errors = model.composition(3, self._powers[3]).compose(
                        offsets,
                        checks.shapes[sel] * self.inflate,
                        [p[local_rows] for p in powers[: model.degree + 1]],
                    )
                for i, e in enumerate(sel):
                    result = program.solve(coefs[i], float(errors[i]))
                    outcome.status[(int(e), k)] = result.status
                    outcome.certified[e, k] = bool(result.certified)
                    outcome.margin[e, k] = result.lower_bound
        return outcome

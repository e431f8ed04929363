"""What the certifier's stages share: a batch of checks, one obstacle's model, and the stage interface.

A *check* is one set to certify against every obstacle: a pose (an ellipsoid) or a swept tube.
``Certifier`` (planner/safety/certify.py) turns its inputs into one ``Checks`` batch and runs it
through its stages in order (planner/safety/falsify_stage.py, bound_stage.py, sos_stage.py). Every
stage has the same two calls:

    prepared = stage.prepare(checks)              # device work that needs no earlier verdict
    outcome = stage.decide(checks, prepared, todo) # todo (E, K) bool: the pairs still undecided

so that stage 1's launches and stage 2's S_j(L) run together, and each ``decide`` returns a
``StageOutcome`` that the pipeline folds into the verdicts (the stages never write them).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from planner.safety.sos import AffineComposition, SymmetricPowers
from scenes.obstacle import COEFFICIENT_RELATIVE_ERROR, UncertainObstacle

__all__ = ["CertifyStage", "Checks", "ObstacleModel", "StageOutcome", "p2_tolerance"]


@dataclass
class Checks:
    """A batch of E checks in the form every stage reads (``Certifier._pose_checks``,
    ``_swept_checks``). Falsified ellipsoids (F,), cover ellipsoids (C,) and checks (E,) are
    linked by the ``*_owner`` indices; the reductions take the worst over what a check owns.

    swept (E,) bool; falsify_centres (F, 3), falsify_shapes (F, 3, 3), falsify_owner (F,);
    sign_index (E,): the falsified ellipsoid whose centre gives the check's P2 sign;
    cover_centres (C, 3), cover_shapes (S, 3, 3), cover_shape_index (C,) into them, cover_owner (C,);
    centres (E, 3), shapes (E, 3, 3), motion (E, 3) [m]: what the SOS stage composes over.

    candidate (E,) int, non-decreasing, or None: the batch is candidates (e.g. the gate's
    alternative commands, in order of preference) of which the caller needs only whether each
    is certified in full (every check against every obstacle). Then the stages stop working on
    a candidate once one of its pairs cannot be certified; its other pairs stay undecided.
    first_certified: moreover stop at the first candidate certified in full (the later ones are
    not worked on). A candidate certified in full is certified exactly as in a batch of its own,
    so ``candidate`` changes only how much is computed for the ones that are not
    (``Certifier.certify_checks``).
    """

    swept: np.ndarray
    falsify_centres: np.ndarray
    falsify_shapes: np.ndarray
    falsify_owner: np.ndarray
    sign_index: np.ndarray
    cover_centres: np.ndarray
    cover_shapes: np.ndarray
    cover_shape_index: np.ndarray
    cover_owner: np.ndarray
    centres: np.ndarray
    shapes: np.ndarray
    motion: np.ndarray
    candidate: np.ndarray | None = None
    first_certified: bool = False

    @property
    def count(self) -> int:
        return len(self.swept)

    def pair_groups(self, obstacle_count: int) -> np.ndarray:
        """(E, K) int: the group whose verdict a (check, obstacle) pair serves; a pair of a group
        that already failed need not be worked on. Without candidates every pair is its own group
        (a swept pair is decided by the worst of its cover ellipsoids); with them, the candidate."""
        if self.candidate is None:
            return np.arange(self.count * obstacle_count).reshape(self.count, obstacle_count)
        return np.repeat(np.asarray(self.candidate, dtype=np.int64)[:, None], obstacle_count, axis=1)

    @staticmethod
    def concatenate(parts: list[Checks]) -> Checks:
        """One batch from several, in order (the indices shifted to the joined arrays)."""
        if len(parts) == 1:
            return parts[0]
        if not parts:
            empty = np.zeros((0, 3))
            index = np.zeros(0, np.int64)
            return Checks(np.zeros(0, bool), empty, np.zeros((0, 3, 3)), index, index, empty,
                          np.zeros((0, 3, 3)), index, index, empty, np.zeros((0, 3, 3)), empty)  # fmt: skip
        checks = np.cumsum([0] + [p.count for p in parts])
        falsified = np.cumsum([0] + [len(p.falsify_centres) for p in parts])
        covers = np.cumsum([0] + [len(p.cover_shapes) for p in parts])

        def join(name, offsets=None):
            arrays = [getattr(p, name) for p in parts]
            if offsets is not None:
                arrays = [a + o for a, o in zip(arrays, offsets)]
            return np.concatenate(arrays)

        return Checks(
            swept=join("swept"),
            falsify_centres=join("falsify_centres"), falsify_shapes=join("falsify_shapes"),
            falsify_owner=join("falsify_owner", checks), sign_index=join("sign_index", falsified),
            cover_centres=join("cover_centres"), cover_shapes=join("cover_shapes"),
            cover_shape_index=join("cover_shape_index", covers), cover_owner=join("cover_owner", checks),
            centres=join("centres"), shapes=join("shapes"), motion=join("motion"),
        )  # fmt: skip


@dataclass
class StageOutcome:
    """What one stage found about the (check, obstacle) pairs it was given, all (E, K):

    tried: pairs the stage examined (their ``Certification.stage`` becomes this stage's index);
    certified / unsafe: pairs it decided (unsafe wins where both hold);
    dropped: pairs that leave the pipeline undecided without a later stage (stage 1: the sign of
        P2 at the centre is not proved);
    margin [q units]: of a decided pair, its margin; of a tried undecided one, a lower bound of q
        (the pipeline keeps the best known, -inf where none);
    status: SOS solver status per (check, obstacle) pair (stage 3).
    """

    tried: np.ndarray
    certified: np.ndarray
    unsafe: np.ndarray
    margin: np.ndarray
    dropped: np.ndarray | None = None
    status: dict[tuple[int, int], str] = field(default_factory=dict)


class CertifyStage(Protocol):
    """One stage of the certification hierarchy (module docstring)."""

    name: str

    def prepare(self, checks: Checks) -> Any:
        """Start what needs no verdict of an earlier stage (asynchronous device work)."""

    def decide(self, checks: Checks, prepared: Any, todo: np.ndarray) -> StageOutcome:
        """Decide what it can of the (E, K) pairs ``todo``."""


class ObstacleModel:
    """One obstacle: q in its local frame, the world-to-local map, and an error majorant."""

    def __init__(self, obstacle: UncertainObstacle, delta: float):
        self.name = obstacle.name
        xyz = ("x", "y", "z")
        q = obstacle.safety_polynomial(delta)
        # q = Delta P2^2 - (1 - Delta) V from exact moments (scenes/obstacle.py): its coefficients
        # err by at most COEFFICIENT_RELATIVE_ERROR times the majorant's, which replaces every
        # coefficient and moment by a magnitude bound (the moments' stated error included).
        majorant = obstacle.safety_majorant(delta)
        self.degree = max(1, q.degree)
        self.exponents, self.coefficients = q.to_arrays(xyz)
        self.majorant = majorant.to_arrays(xyz)
        self.world_to_local = np.asarray(obstacle.world_to_local, dtype=np.float64)
        self.p2_abs = obstacle.magnitude_polynomials[0]
        self._p2_abs_arrays = self.p2_abs.to_arrays(xyz)
        self.compositions: dict[int, AffineComposition] = {}

    def composition(self, variable_count: int, powers: SymmetricPowers) -> AffineComposition:
        if variable_count not in self.compositions:
            self.compositions[variable_count] = AffineComposition(
                self.exponents,
                self.coefficients,
                self.degree,
                variable_count,
                majorant=self.majorant,
                relative_error=COEFFICIENT_RELATIVE_ERROR,
                powers=powers,
                pre_map=self.world_to_local[:3, :3],
            )
        return self.compositions[variable_count]

    def local_offsets(self, centres: np.ndarray) -> np.ndarray:
        """(E, 3) world centres -> local frame. Its rounding (< 1e-15 |c| m) is absorbed by the
        INFLATE factor on the shapes (valid for semi-axes above ~1e-5 m)."""
        return centres @ self.world_to_local[:3, :3].T + self.world_to_local[:3, 3]


def p2_tolerance(models: list[ObstacleModel], centres: np.ndarray) -> np.ndarray:
    """(E, K) rounding allowance for the sign check of P2 at the (E, 3) centres [m]."""
    out = np.zeros((len(centres), len(models)))
    for k, m in enumerate(models):
        exponents, coefficients = m._p2_abs_arrays
        local = np.abs(m.local_offsets(centres))
        magnitude = np.prod(local[:, None, :] ** exponents[None], axis=2) @ coefficients
        out[:, k] = COEFFICIENT_RELATIVE_ERROR * (1.0 + magnitude)
    return out

"""Adapter from the gate's ``Certifier`` signature to planner/safety/certify.py (issue 3).

    certify(centres (E, 3), axes (E, 3, 3), start, delta_o) -> verdicts, one per (ellipsoid, obstacle)

``start`` is (centres, axes) at q_t for the swept check (``Certifier.certify_swept`` from the
start poses to the given ones), or None for the poses only (``Certifier.certify``). One
``planner.safety.certify.Certifier`` is built per Delta_o (its SOS programs and Warp buffers are reused).
A scene without obstacles certifies everything (there is nothing to collide with).
"""

from __future__ import annotations

import numpy as np

from planner.errors import InputError
from planner.safety.certify import (
    CERTIFIED,
    UNSAFE,
    VERDICT_NAMES,
    Certifier,
    CertifyConfig,
    beyond_the_stages,
)

__all__ = ["scene_certifier"]


def scene_certifier(
    scene,
    *,
    device: str = "cpu",
    use_sos: bool = True,
    refine_budget: int | None = None,
    refine_device: str | None = None,
    ball_multiplier: bool = False,
):
    """A gate Certifier over every obstacle of ``scene`` (see the module docstring).

    refine_budget: boxes of the host-side Bernstein refinement per undecided check
    (``CertifyConfig.refine_budget``; None: its default). A smaller budget only turns some
    certificates into "undecided" (rejections), never the other way: it cannot make the gate unsound.
    refine_device: a Warp device for the refinement's searches (``CertifyConfig.refine_device``).
    ball_multiplier: ``CertifyConfig.ball_multiplier`` (off by default here: ``GateConfig.ball_multiplier``).
    """
    problems = beyond_the_stages(scene.obstacles)
    if problems:
        raise InputError(problems[0])
    certifiers: dict[tuple[float, bool], Certifier] = {}
    budget = {} if refine_budget is None else {"refine_budget": int(refine_budget)}
    if refine_device is not None:
        budget["refine_device"] = str(refine_device)
    budget["ball_multiplier"] = bool(ball_multiplier)

    def certifier_for(delta_o: float, sos: bool, count: int) -> Certifier:
        key = (delta_o, sos)
        if key not in certifiers:
            certifiers[key] = Certifier(scene.obstacles, delta_o, capacity=max(16, count), device=device,
                                        config=CertifyConfig(use_sos=sos, **budget))  # fmt: skip
        return certifiers[key]

    def run(certifier: Certifier, centres, axes, start, groups: int, first: bool):
        # the gate needs only whether each candidate is certified in full (Checks.candidate)
        poses = (centres, axes) if start is None else None
        sweeps = None if start is None else (start[0], start[1], centres, axes)
        return certifier.certify_checks(poses=poses, sweeps=sweeps, candidates=groups, first_certified=first)

    def certify(
        centres: np.ndarray, axes: np.ndarray, start, delta_o: float, groups: int = 1, first: bool = False
    ) -> list:
        """Verdicts, ellipsoid-major (E * K,). groups: the batch holds this many candidates of
        E / groups ellipsoids each (CertificationGate.check_many); each gets the SOS pass exactly
        when it would alone. Only whether a candidate is certified in full is computed exactly:
        once one of its checks fails, its others may stay "undecided". first: candidates after
        the first one certified in full are not worked on (their verdicts say "undecided")."""
        if not scene.obstacles:
            return []
        # Two passes: the sound Warp stages first; SOS (seconds per program) only for a candidate
        # where nothing was falsified, since one unsafe check already rejects it.
        result = run(certifier_for(delta_o, False, len(centres)), centres, axes, start, groups, first)
        verdict = np.array(result.verdict)  # (E, K)
        certify.last = result
        if use_sos:
            rows = verdict.reshape(groups, -1)
            redo = ~np.any(rows == UNSAFE, axis=1) & ~np.all(rows == CERTIFIED, axis=1)  # (groups,)
            done = np.all(rows == CERTIFIED, axis=1)
            if first and done.any():  # nothing after the first certified candidate matters
                redo[np.argmax(done) :] = False
            if np.any(redo):
                pick = np.repeat(redo, len(centres) // groups)
                sub_start = None if start is None else (start[0][pick], start[1][pick])
                again = run(
                    certifier_for(delta_o, True, int(pick.sum())), centres[pick], axes[pick], sub_start,
                    int(redo.sum()), first,
                )  # fmt: skip
                verdict[pick] = again.verdict
                if groups == 1:
                    certify.last = again
        return [VERDICT_NAMES[int(v)] for v in verdict.ravel()]  # planner.safety.certify.Verdict, a str enum

    certify.batched = True
    certify.last = None
    return certify

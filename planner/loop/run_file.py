"""Run records: ``RUN.npz`` (arrays) + ``RUN.json`` (outcome, scene, robot, config), for the viewer
and for tools outside the project.

RUN.npz (T executed steps, nq joints, R shown rollouts, H horizon), plain arrays, no pickles:

    q_true (T+1, nq) [rad]        the simulated robot's joint positions
    q_observed (T+1, nq) [rad]    what the planner saw
    u (T, nq) [rad/s]             the applied commands
    ee (T+1, 3) [m]               true end-effector positions
    goal_distance (T+1,) [m]      |ee - goal|
    time (T+1,) [s]               simulated time
    certified (T,) bool           the applied command was certified (all True with the gate on)
    gate_attempts (T,) int32      commands the gate rejected in that step (u* and its re-optimised
                                  and alternative successors)
    applied (T,) str              plan | hold: what step t applied (planner/loop/select.py)
    park (T, nq) [rad]            the committed park after step t's decision (the start is the
                                  first park; a plan step commits its predicted next park)
    tube_exit (T,) bool           q_observed[t] was outside the hold set of the park
    fallback (T,) bool            applied == hold (kept for older readers)
    uncertified_fallback (T,) bool  a hold without certificate (never, with the gate on)
    verdict (T,) str              certified | unsafe | undecided | skipped: the certificate of
                                  the applied command (a hold: the park's; skipped: gate off)
    rollouts_ee (T, R, H, 3) [m]  end-effector paths of the R lowest-cost rollouts
    stage_ms (T, 4) [ms]          optimize, predict, certify, simulate
    goal (3,) [m]

RUN.json: {"format": "riskmppi-run/1", "outcome": {...}, "scene": path, "scene_file": absolute path, "robot": name,
"config": {...}, "risk": {delta, zbar, delta_o, delta_ell, total}, "stages": [...]}.
"""

from __future__ import annotations

import json
import os
import pathlib

import numpy as np

from planner.errors import InputError
from planner.loop.record import STAGES

__all__ = ["save_run", "load_run", "FORMAT", "REQUIRED_ARRAYS"]

FORMAT = "riskmppi-run/1"
REQUIRED_ARRAYS = ("q_true", "q_observed", "u", "ee")


def _paths(out: str | pathlib.Path) -> tuple[pathlib.Path, pathlib.Path]:
    base = pathlib.Path(out)
    if base.suffix in (".npz", ".json"):
        base = base.with_suffix("")
    return base.with_name(base.name + ".npz"), base.with_name(base.name + ".json")


def scene_candidates(doc: dict, record_path: str | os.PathLike) -> list[pathlib.Path]:
    """Where a run record's scene may be, in order: its absolute path at recording time
    (``scene_file``), the path as written (from the working folder), and a relative one beside the
    record (a record moved with its scene)."""
    text = doc.get("scene")
    candidates = []
    if isinstance(doc.get("scene_file"), str) and doc["scene_file"]:
        candidates.append(pathlib.Path(doc["scene_file"]))
    if isinstance(text, str) and text:
        candidates.append(pathlib.Path(text))
        if not pathlib.Path(text).is_absolute():
            candidates.append(pathlib.Path(record_path).parent / text)
    return candidates


def save_run(
    out: str | pathlib.Path, result, *, scene_path: str | None, robot: str
) -> tuple[pathlib.Path, pathlib.Path]:
    """Write ``OUT.npz`` and ``OUT.json`` (OUT may end in .npz/.json; the suffix is replaced)."""
    npz_path, json_path = _paths(out)
    npz_path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(npz_path, **result.arrays)
    doc = {
        "format": FORMAT,
        "outcome": result.outcome,
        "scene": scene_path,
        # the same file as an absolute path: a later `plan --config` from another folder finds it
        "scene_file": None if scene_path is None else str(pathlib.Path(scene_path).resolve()),
        "robot": robot,
        "config": result.config,
        "risk": result.budget.to_dict(),
        "stages": list(STAGES),
        "arrays": npz_path.name,
    }
    json_path.write_text(json.dumps(doc, indent=1, default=_jsonable) + "\n")
    return npz_path, json_path


def _jsonable(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, pathlib.Path):
        return str(value)
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def load_run(path: str | pathlib.Path) -> tuple[dict[str, np.ndarray], dict]:
    """Read a run record back: (arrays, json document). Raises InputError on a malformed record."""
    npz_path, json_path = _paths(path)
    missing = [p for p in (json_path, npz_path) if not p.is_file()]
    if missing:
        given = pathlib.Path(path)
        if len(missing) == 2:
            what = (
                f"no such run record (looked for {json_path.name} and {npz_path.name} in {json_path.parent})"
            )
        else:
            what = f"{missing[0].name} is missing beside {(json_path if missing[0] == npz_path else npz_path).name}"
        hint = (
            ""
            if given.suffix in ("", ".json", ".npz")
            else f"; a run record is the pair OUT.json + OUT.npz that `riskmppi plan --out OUT` writes, not a {given.suffix} file"
        )
        raise InputError(f"run record {given}: {what}{hint}")
    doc = json.loads(json_path.read_text())
    if doc.get("format") != FORMAT:
        raise InputError(
            f"{json_path}: not a riskmppi run record (format {doc.get('format')!r}, expected {FORMAT})"
        )
    with np.load(npz_path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    missing = [k for k in REQUIRED_ARRAYS if k not in arrays]
    if missing:
        raise InputError(f"{npz_path}: missing arrays {', '.join(missing)}")
    return arrays, doc

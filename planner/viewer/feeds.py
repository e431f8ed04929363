"""Where the viewer's frames come from: a run record (replay) or the running closed loop (live).

Replay: ``load_run_checked(RUN)`` reads and validates RUN.npz / RUN.json (planner/loop/run_file.py),
``RecordFrames`` turns frame t (the state q_true[t] and the decision step t took from it) into a
StepInfo; ``open_replay`` starts a LiveViewer on it.

Live: ``attach_live_viewer(loop)`` starts a LiveViewer and chains it onto the loop's
``progress(step, info)`` callback (planner/loop/closed_loop.py), which the loop calls after each step.
Only steps the viewer will draw (throttle) pay for reading the loop's state. The ellipsoids are
the gate's last checked ones (``CertificationGate.last_ellipsoids``); per-ellipsoid verdicts and
the shown rollouts are taken from ``info["verdicts"]`` / ``info["rollouts_ee"]`` when the loop
provides them (see ``attach_live_viewer``).
"""

from __future__ import annotations

import json
import pathlib
import sys
import time
import zipfile

import numpy as np
import torch

import scenes
from planner.errors import InputError
from planner.loop.run_file import _paths, load_run
from planner.safety.certify import VERDICT_NAMES
from planner.safety.gate import CertificationGate, MotionUncertainty, RiskBudget
from planner.safety.link_ellipsoids import LinkEllipsoids
from planner.viewer.arguments import add_server_arguments, add_view_arguments  # noqa: F401 (their old home)
from planner.viewer.server import LiveViewer, StepInfo, ViewerConfig
from scenes.robots import load_scene_robot

__all__ = [
    "load_run_checked",
    "RecordFrames",
    "open_replay",
    "attach_live_viewer",
    "add_server_arguments",
    "add_view_arguments",
    "live_viewer_from_args",
    "finish_live_view",
]

VERDICTS = ("certified", "unsafe", "undecided", "skipped")


def load_run_checked(path: str | pathlib.Path) -> tuple[dict[str, np.ndarray], dict]:
    """``run_record.load_run`` plus the checks the viewer relies on; InputError names the file and
    what is wrong (missing, unreadable, not a run record, inconsistent shapes, non-finite values).

    Shapes (T steps, nq joints): q_true, q_observed (T+1, nq); u (T, nq); ee (T+1, 3); optional
    rollouts_ee (T, R, H, 3), verdict / certified / fallback / gate_attempts (T,), stage_ms (T, 4),
    time (T+1,), goal (3,).
    """
    npz_path, json_path = _paths(path)
    try:
        arrays, doc = load_run(path)
    except json.JSONDecodeError as exc:
        raise InputError(f"{json_path}: not valid JSON ({exc})") from None
    except (zipfile.BadZipFile, EOFError, OSError, ValueError) as exc:
        if isinstance(exc, InputError):
            raise
        raise InputError(
            f"{npz_path}: unreadable or corrupt run arrays ({type(exc).__name__}: {exc})"
        ) from None
    if not isinstance(doc, dict):
        raise InputError(f"{json_path}: expected a JSON object")
    q = arrays["q_true"]
    if q.ndim != 2 or q.shape[0] < 1 or q.shape[1] < 1:
        raise InputError(f"{npz_path}: q_true must be (T+1, nq), got shape {q.shape}")
    frames, nq = q.shape
    steps = frames - 1
    expected = {
        "q_observed": (frames, nq),
        "u": (steps, nq),
        "ee": (frames, 3),
        "verdict": (steps,),
        "certified": (steps,),
        "fallback": (steps,),
        "uncertified_fallback": (steps,),
        "applied": (steps,),
        "park": (steps, nq),
        "tube_exit": (steps,),
        "gate_attempts": (steps,),
        "stage_ms": (steps, 4),
        "time": (frames,),
        "goal": (3,),
    }
    for name, shape in expected.items():
        if name in arrays and arrays[name].shape != shape:
            raise InputError(f"{npz_path}: {name} must have shape {shape}, got {arrays[name].shape}")
    if "rollouts_ee" in arrays:
        r = arrays["rollouts_ee"]
        if r.ndim != 4 or r.shape[0] != steps or r.shape[3] != 3:
            raise InputError(f"{npz_path}: rollouts_ee must be ({steps}, R, H, 3), got {r.shape}")
    for name, value in arrays.items():
        if value.dtype.kind == "f" and not np.all(np.isfinite(value)):
            raise InputError(f"{npz_path}: {name} has non-finite values")
        if value.dtype.kind == "O":
            raise InputError(f"{npz_path}: {name} holds Python objects, expected plain arrays")
    if "verdict" in arrays:
        unknown = sorted(set(arrays["verdict"].tolist()) - set(VERDICTS))
        if unknown:
            raise InputError(f"{npz_path}: verdict has unknown values {unknown}, expected {VERDICTS}")
    risk = doc.get("risk")
    if not isinstance(risk, dict) or not all(
        isinstance(risk.get(k), (int, float)) for k in ("delta", "delta_o")
    ):
        raise InputError(f'{json_path}: "risk" must hold numbers delta, delta_o, delta_ell')
    return arrays, doc


def _resolve_scene(doc: dict, run_path: pathlib.Path, scene: str | None):
    if scene is not None:
        return scenes.load(scene)
    from planner.loop.run_file import scene_candidates

    text = doc.get("scene")
    if not isinstance(text, str) or not text:
        raise InputError(f"{run_path}: the run record names no scene; give --scene SCENE")
    candidates = scene_candidates(doc, run_path)
    for candidate in candidates:
        if candidate.is_file():
            return scenes.load(str(candidate))
    raise InputError(
        f"{run_path}: its scene {text!r} is not found (looked in {', '.join(map(str, candidates))}); give --scene SCENE"
    )


class RecordFrames:
    """Frame t of a run record as a StepInfo: the robot at q_true[t] and what step t decided there.

    The record keeps one verdict per step, not per ellipsoid, so every ellipsoid gets one colour:
    the verdict of u* (``verdict``), or, where the fallback was applied, that of the fallback's
    check (certified, else undecided: the record does not say which failure). Ellipsoids are those
    of the applied command, reconstructed: the integrator's prediction q_observed[t] + dt u[t],
    inflated with the run's declared motion noise at Delta_ell (``CertificationGate.ellipsoids``).
    """

    def __init__(self, arrays: dict[str, np.ndarray], doc: dict, robot):
        self.arrays, self.doc, self.robot = arrays, doc, robot
        self.frames = len(arrays["q_true"])
        self.steps = self.frames - 1
        if arrays["q_true"].shape[1] != robot.nq:
            raise InputError(
                f"run record: q_true has {arrays['q_true'].shape[1]} joints but robot {robot.name} has {robot.nq}"
            )
        recorded = doc.get("robot")
        if isinstance(recorded, str) and recorded and recorded != robot.name:  # same joint count, another arm
            raise InputError(
                f"run record: it ran robot {recorded!r}, the scene's is {robot.name!r}: pass that run's scene (--scene)"
            )
        times = arrays.get("time")
        self.dt = float(times[1] - times[0]) if times is not None and len(times) > 1 else 0.05
        risk = doc["risk"]
        self.delta_ell = float(risk.get("delta_ell") or 0.0)
        noise = (doc.get("config") or {}).get("simulation", {}).get("motion_noise")
        self.links = LinkEllipsoids(robot)
        self.gate = None
        if self.delta_ell > 0:
            budget = RiskBudget(
                float(risk["delta"]), int(risk.get("zbar", 1)), float(risk["delta_o"]), self.delta_ell
            )
            self.gate = CertificationGate(
                self.links, None, budget, MotionUncertainty.from_text(noise), self.dt
            )
        verdict = arrays.get("verdict")
        self.verdicts = verdict.tolist() if verdict is not None else ["skipped"] * self.steps
        zeros = np.zeros(self.steps)
        self.certified_total = np.cumsum(arrays.get("certified", zeros).astype(int))
        self.fallback_total = np.cumsum(arrays.get("fallback", zeros).astype(int))
        self.rejection_total = np.cumsum(arrays.get("gate_attempts", zeros).astype(int))
        self.tube_exit_total = np.cumsum(arrays.get("tube_exit", zeros).astype(int))
        outcome = doc.get("outcome") or {}
        self.gate_label = str(outcome.get("gate", "on"))

    def __len__(self) -> int:
        return self.frames

    def _applied_verdict(self, t: int) -> str:
        a = self.arrays
        if "fallback" in a and bool(a["fallback"][t]):
            uncertified = "uncertified_fallback" in a and bool(a["uncertified_fallback"][t])
            return "undecided" if uncertified else "certified"
        return self.verdicts[t]

    def __call__(self, t: int) -> StepInfo:
        a, t = self.arrays, int(t)
        step = min(t, self.steps - 1)  # the final state has no decision: show the last one's totals
        deciding = t < self.steps
        ellipsoids = None
        if deciding:
            predicted = a["q_observed"][t] + self.dt * a["u"][t]
            if self.gate is not None:
                ellipsoids = self.gate.ellipsoids(predicted, None)
            else:
                ellipsoids = self.links.nominal(predicted)
        rollouts = a.get("rollouts_ee")
        return StepInfo(
            step=t,
            q=a["q_true"][t],
            rollouts_ee=rollouts[t] if deciding and rollouts is not None else np.zeros((0, 0, 3)),
            trail=a["ee"][: t + 1],
            ellipsoids=ellipsoids,
            ellipsoid_verdicts=None
            if ellipsoids is None
            else [self._applied_verdict(t)] * len(ellipsoids[0]),
            verdict=self.verdicts[t] if deciding else "skipped",
            fallback=bool(a["fallback"][t]) if deciding and "fallback" in a else False,
            stage_ms=a["stage_ms"][t] if deciding and "stage_ms" in a else np.zeros(4),
            goal_distance=float(a["goal_distance"][t]) if "goal_distance" in a else float("nan"),
            time_s=float(a["time"][t]) if "time" in a else t * self.dt,
            certified_steps=int(self.certified_total[step]) if self.steps else 0,
            rejections=int(self.rejection_total[step]) if self.steps else 0,
            fallbacks=int(self.fallback_total[step]) if self.steps else 0,
            applied=str(a["applied"][t]) if deciding and "applied" in a else "plan",
            park=a["park"][step] if self.steps and "park" in a else None,
            tube_exits=int(self.tube_exit_total[step]) if self.steps else 0,
            gate=self.gate_label,
            total_steps=self.steps,
        )


def open_replay(
    run: str | pathlib.Path, config: ViewerConfig | None = None, scene: str | None = None
) -> LiveViewer:
    """Validate RUN, load its scene and robot, and serve a replay viewer (frame 0 shown, paused)."""
    arrays, doc = load_run_checked(run)
    run_path = pathlib.Path(run)
    scene_obj = _resolve_scene(doc, run_path, scene)
    robot = load_scene_robot(scene_obj)
    if "goal" in arrays:  # a --task run has its own goal
        scene_obj.goal_position = np.asarray(arrays["goal"], dtype=np.float64)
    frames = RecordFrames(arrays, doc, robot)
    return LiveViewer(scene_obj, robot, doc["risk"], config, replay=frames, frames=len(frames))


def attach_live_viewer(loop, config: ViewerConfig | None = None) -> LiveViewer:
    """Serve a LiveViewer of ``loop`` (planner.loop.closed_loop.ClosedLoop) and chain it onto
    ``loop.progress``; the previous callback (e.g. the CLI's progress printer) still runs first.

    Per step the loop's ``info`` dict is read for ``certified``, ``fallback``, ``stage_ms``,
    ``goal_distance_m`` and, when present, ``verdicts`` (the gate's per-(ellipsoid, obstacle) list,
    ellipsoid-major; else the certifier's ``last`` Certification) and ``rollouts_ee`` (R, H, 3).
    Without ``rollouts_ee`` the joint paths of the lowest-cost rollouts of the last MPPI iteration
    (``mppi.total_costs``, ``mppi.states``) are handed over and the viewer's thread does their FK.
    """
    cfg = config or ViewerConfig()
    cfg.shown_rollouts = min(cfg.shown_rollouts, max(loop.config.run.shown_rollouts, 1))
    viewer = LiveViewer(loop.scene, loop.robot, loop.budget.to_dict(), cfg)
    previous = loop.progress
    totals = {"certified": 0, "fallbacks": 0, "rejections": 0, "tube_exits": 0}
    gate = "on" if loop.gate is not None else "off (UNSAFE: commands applied without certificate)"
    count = min(loop.config.run.shown_rollouts, loop.mppi.config.sample_count)
    n_obstacles = max(len(loop.scene.obstacles), 1)

    def progress(step: int, info: dict) -> None:
        if previous is not None:
            previous(step, info)
        totals["certified"] += bool(info.get("certified"))
        totals["fallbacks"] += bool(info.get("fallback"))
        totals["rejections"] += int(info.get("attempts", 0))
        totals["tube_exits"] += bool(info.get("tube_exit"))
        if not viewer.wants_update():
            return
        # only cheap copies here: FK of the robot, the rollouts and nominal ellipsoids happen on
        # the viewer's drawing thread
        q = loop.simulation.q[0].double().cpu().numpy()
        # the ellipsoids the applied command's certificate covers (a hold: the park's hold set)
        ellipsoids = info.get("ellipsoids")
        if ellipsoids is None and loop.gate is not None:
            ellipsoids = loop.gate.last_ellipsoids
        per_ellipsoid = _ellipsoid_verdicts(loop, info, ellipsoids, n_obstacles)
        stage = info.get("stage_ms", {})
        rollouts = info.get("rollouts_ee")
        rollouts_q = None
        if rollouts is None and count > 0:
            index = torch.topk(-loop.mppi.total_costs, count).indices
            rollouts_q = loop.mppi.states[index][..., : loop.robot.nq].double().cpu().numpy()
        if loop.gate is None:
            verdict = "skipped"
        elif per_ellipsoid is not None:
            verdict = _worst(per_ellipsoid)
        else:  # the gate refused u*, the reason is not known here
            verdict = "certified" if info.get("certified") else "undecided"
        viewer.update(
            StepInfo(
                step=step,
                q=q,
                rollouts_ee=np.zeros((0, 0, 3)) if rollouts is None else np.asarray(rollouts),
                rollouts_q=rollouts_q,
                ellipsoids=ellipsoids,
                ellipsoid_verdicts=per_ellipsoid,
                verdict=info.get("verdict", verdict),
                fallback=bool(info.get("fallback")),
                stage_ms=np.array(
                    [stage.get(k, 0.0) for k in ("optimize", "predict", "certify", "simulate")]
                ),
                goal_distance=float(info.get("goal_distance_m", float("nan"))),
                time_s=(step + 1) * loop.mppi.config.dt,
                certified_steps=totals["certified"],
                rejections=totals["rejections"],
                fallbacks=totals["fallbacks"],
                applied=str(info.get("kind", "plan")),
                park=info.get("park"),
                tube_exits=totals["tube_exits"],
                gate=gate,
            ),
            force=True,
        )

    loop.progress = progress
    return viewer


def _ellipsoid_verdicts(loop, info: dict, ellipsoids, n_obstacles: int) -> list[str] | None:
    """(E,) worst verdict over the obstacles per ellipsoid of the gate's last check, from
    ``info["verdicts"]`` (ellipsoid-major (E * K,) names) or else the certifier's last
    ``Certification`` (``certify.last.verdict`` (E, K), planner/safety/adapter.py); None if neither."""
    if ellipsoids is None:
        return None
    count = len(ellipsoids[0])
    names = info.get("verdicts")
    if names is None and loop.gate is not None:
        last = getattr(loop.gate.certify, "last", None)
        if last is not None:
            names = [VERDICT_NAMES[int(v)] for v in np.asarray(last.verdict).ravel()]
    if not names or len(names) != count * n_obstacles:
        return None
    return [_worst(names[k * n_obstacles : (k + 1) * n_obstacles]) for k in range(count)]


def _worst(verdicts) -> str:
    for v in ("unsafe", "undecided", "skipped"):
        if v in verdicts:
            return v
    return "certified"


def live_viewer_from_args(args, loop) -> LiveViewer | None:
    """The plan command's hook: with ``--view``, attach a live viewer to ``loop`` and print its URL."""
    if not getattr(args, "view", False):
        return None

    viewer = attach_live_viewer(loop, ViewerConfig(host=args.host, port=args.port))
    print(f"viewer: {viewer.url}", file=sys.stderr, flush=True)
    return viewer


def finish_live_view(viewer: LiveViewer | None, loop, result, *, block: bool = True) -> LiveViewer | None:
    """After ``loop.run()`` with ``--view``: swap the live view for a replay of ``result`` (time
    slider, play) on the same port, showing the last frame. block: serve it until Ctrl+C, then
    stop; else return the replay viewer. No-op (None) when ``viewer`` is None."""
    if viewer is None:
        return None

    config, scene, robot = viewer.config, viewer.scene, viewer.robot
    config.port = viewer.server.get_port()
    viewer.close()
    doc = {"risk": result.budget.to_dict(), "config": result.config}
    frames = RecordFrames(result.arrays, doc, robot)
    replay = LiveViewer(scene, robot, doc["risk"], config, replay=frames, frames=len(frames))
    replay.show_frame(len(frames) - 1)
    if not block:
        return replay
    try:  # the line is inside: a Ctrl+C while it is written must still close the server (its
        # threads would keep the process alive) and exit 0
        print(
            f"viewer: planning finished; replay at {replay.url} (Ctrl+C to stop)", file=sys.stderr, flush=True
        )
        while True:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        replay.close()
    return None

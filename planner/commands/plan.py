"""``riskmppi plan SCENE``: drive the arm from the scene's start to its goal with risk-bounded MPPI.

With ``--json`` it prints exactly one object (stable keys)::

    {"success", "time_to_goal_s", "wall_time_s", "path_length_m", "steps", "final_goal_distance_m",
     "goal_radius_m", "certification_failures", "fallbacks", "uncertified_fallbacks",
     "uncertified_commands", "holds", "tube_exits", "retreats", "stalls", "stalled", "stopped", "gate",
     "certified_steps", "replan_hz", "speculated_steps", "stage_ms": {optimize, predict, certify, simulate},
     "risk": {delta, zbar, delta_o, delta_ell, total}, "audit": {...}, "collision", "scene",
     "robot", "dynamics", "device", "samples", "horizon", "seed"}

Never an uncertified command (planner/loop/select.py): ``uncertified_commands`` is 0 with the
gate on; ``holds`` counts steps that applied the hold command toward the committed park,
``tube_exits`` steps that found the arm outside the park's hold set (motion noise beyond the
inflation), ``retreats`` steps toward an earlier park taken where nothing else was certified
(instead of a stop, ``SelectConfig.retreat_before_stop``), ``stalls`` how often the command choice saw no progress toward the goal for
``SelectConfig.stall_steps`` steps and acted (planner/loop/select.py), ``stalled`` a run whose
step budget ended without the goal after holding,
``stopped`` the reason a run ended because nothing could be certified (else null). ``gate`` is
``on`` or, with ``--no-gate``, ``off (UNSAFE: ...)``: every command then counts as uncertified.
``fallbacks`` (= holds) and ``uncertified_fallbacks`` (0) stay for older readers. A start that
cannot be certified for holding is refused (exit 2) with one line naming the link, the obstacle
and the margin.

``collision`` is MPPI's collision term actually used: ``contact`` (Newton contact force against
the obstacle meshes), ``risk`` (risk of the inflated link ellipsoids), ``both`` or ``none``;
``--collision auto`` (default) means ``both`` on CUDA and ``risk`` on the CPU; ``--contact-shapes``
picks what the contact term collides (``links``: the link hulls; ``ellipsoids``: the gate's
inflated link ellipsoids, which ``--collision contact`` alone needs to plan without rejections).

``--out RUN`` writes RUN.npz and RUN.json (planner/loop/run_file.py); RUN.json records the whole
nested ClosedLoopConfig (planner/loop/config.py) with the start and goal, and ``plan --config
RUN.json`` reruns it: the recorded scene, start and goal unless a SCENE is given (then its own
start and goal), every option given on the command line overriding the file's value (``--seed``
sets all three seeds: sampler, noise, audit). The command line only fills the configs; their
``__post_init__`` checks the values (an error names the option). Progress goes to stderr
unless ``--json``. ``--task K`` replaces the scene's start and goal by task K of the scene's
deterministic task list (planner/loop/tasks.py, seeded by ``--seed``).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys

from planner.commands import positive_int as _positive_int
from planner.commands import seed as seed_type
from planner.errors import InputError

HELP = "plan and execute a risk-bounded trajectory from the scene's start to its goal"


def add_arguments(parser) -> None:
    parser.add_argument(
        "scene", nargs="?", default=None, help="scene file (.usda / .usd; default: the --config run's scene)"
    )
    parser.add_argument(
        "--config",
        default=None,
        metavar="RUN.json",
        help="rerun the configuration a run record holds (its scene, start and goal too, unless given); "
        "the options below override the file's values",
    )
    parser.add_argument(
        "--dynamics",
        default=None,
        help="rollout model: integrator | newton | rmdesko | rmdesko-n | rmdesko-a | dku | lstm | mlp | transformer "
        "(default integrator)",
    )
    parser.add_argument(
        "--weights", default=None, help="weights file of a learned --dynamics (default: the shipped one)"
    )
    parser.add_argument(
        "--dt",
        type=float,
        default=None,
        help="control period [s] (default 0.02; a learned model needs its training dt)",
    )
    parser.add_argument(
        "--samples", type=_positive_int, default=None, metavar="N", help="MPPI samples N (default 1000)"
    )
    parser.add_argument(
        "--horizon", type=_positive_int, default=None, metavar="H", help="MPPI horizon H (default 15)"
    )
    parser.add_argument(
        "--iterations",
        type=_positive_int,
        default=None,
        metavar="K",
        help="MPPI iterations per step (default 1)",
    )
    parser.add_argument(
        "--risk", type=float, default=None, metavar="D", help="risk tolerance Delta (default: the scene's)"
    )
    parser.add_argument("--device", default="cpu", help="cpu | cuda | cuda:K (default cpu)")
    parser.add_argument(
        "--seed", type=seed_type, default=None, metavar="S", help="seed of sampling and noise (default 0)"
    )
    parser.add_argument(
        "--steps", type=_positive_int, default=None, metavar="MAX", help="step budget (default 400)"
    )
    parser.add_argument(
        "--simulator", default=None, help="the 'real' robot: integrator | newton (default integrator)"
    )
    parser.add_argument(
        "--motion-noise",
        default=None,
        metavar="DIST",
        help="motion noise w_d per joint velocity [rad/s, m/s for a prismatic joint], e.g. 'normal(0.2, 0.2)' or none (default: the scene's)",
    )
    parser.add_argument(
        "--observation-noise",
        default=None,
        metavar="DIST",
        help="observation noise on q [rad] (default none; only with --no-gate: the certificates cover motion noise only)",
    )
    parser.add_argument(
        "--collision",
        default=None,
        metavar="COST",
        help="MPPI's collision term: auto | risk | contact | both (default auto: both, the Newton contact "
        "force against the obstacle meshes plus the risk of the inflated link ellipsoids, on CUDA; risk on the CPU)",
    )
    parser.add_argument(
        "--contact-shapes",
        default=None,
        metavar="SHAPES",
        help="what the contact term collides: links (the links' hulls, default) | ellipsoids (the gate's "
        "inflated link ellipsoids)",
    )
    parser.add_argument(
        "--risk-field",
        default=None,
        metavar="FIELD",
        help="how the risk cost evaluates the Cantelli risk: grid (a per-scene grid sampled trilinearly, "
        "default) | exact (the moment polynomials at every probe point); the gate is exact either way",
    )
    parser.add_argument(
        "--risk-margin",
        type=float,
        default=None,
        metavar="M",
        help="fraction of Delta_o from which the risk cost counts, in [0, 1] (default 0.5): each probe point "
        "adds relu(risk - M Delta_o) / Delta_o",
    )
    parser.add_argument(
        "--recovery",
        default=None,
        metavar="MODE",
        help="how a held arm leaves a wedge: configuration (an IK goal configuration the gate can hold, on a clear joint path, "
        "default) | detour | waypoint | alternate | retreat | subgoal | explore | repel | persist | none "
        "(planner/loop/select.py)",
    )
    parser.add_argument(
        "--threads",
        type=_positive_int,
        default=None,
        metavar="T",
        help="torch intra-op threads (default: 1 on --device cpu, where MPPI's tensors are small and a "
        "second thread mostly waits for a core; torch's default on CUDA)",
    )
    parser.add_argument(
        "--graph",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="CUDA: replay MPPI's iteration as one captured CUDA graph (MPPIConfig.graph; the same plans as "
        "launched directly, faster: docs/benchmarks.md); default: on for CUDA",
    )
    parser.add_argument(
        "--speculate",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="CUDA: optimise the next step from the predicted state on a second stream while the gate "
        "certifies this one (RunConfig.speculate; every command is still certified from the observed state); "
        "default: on for CUDA",
    )
    parser.add_argument("--no-gate", action="store_true", help="ablation: apply u* without certification")
    parser.add_argument(
        "--gate-prediction",
        default=None,
        metavar="WHAT",
        help="what the gate certifies for a learned --dynamics: declared (the nominal motion under the "
        "declared noise, default; the proved containment bound) | model (the model's own mean and spread, "
        "the paper's)",
    )
    parser.add_argument(
        "--task", type=int, default=None, metavar="K", help="use task K of the scene's task list"
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--out", default=None, metavar="RUN", help="write RUN.npz and RUN.json")
    from planner.viewer.arguments import add_view_arguments  # no viewer import unless --view

    add_view_arguments(parser)


#: flag -> (component of ClosedLoopConfig, its field) that the flag sets when given
FLAGS = {
    "--dynamics": ("dynamics", "backend", "dynamics"),
    "--weights": ("dynamics", "weights", "weights"),
    "--gate-prediction": ("dynamics", "gate_prediction", "gate_prediction"),
    "--dt": ("mppi", "dt", "dt"),
    "--samples": ("mppi", "sample_count", "samples"),
    "--horizon": ("mppi", "horizon", "horizon"),
    "--iterations": ("mppi", "iterations", "iterations"),
    "--graph": ("mppi", "graph", "graph"),
    "--speculate": ("run", "speculate", "speculate"),
    "--risk": ("gate", "delta", "risk"),
    "--collision": ("collision", "term", "collision"),
    "--contact-shapes": ("collision", "contact_shapes", "contact_shapes"),
    "--risk-field": ("collision", "risk_field", "risk_field"),
    "--risk-margin": ("collision", "risk_margin", "risk_margin"),
    "--recovery": ("select", "recovery", "recovery"),
    "--steps": ("run", "max_steps", "steps"),
}
#: flag -> SimulationConfig field (RunConfig.simulation)
SIMULATION_FLAGS = {
    "--simulator": ("backend", "simulator"),
    "--motion-noise": ("motion_noise", "motion_noise"),
    "--observation-noise": ("observation_noise", "observation_noise"),
}


def read_recorded_run(path) -> dict:
    """The JSON document of a run record (``RUN.json``, planner/loop/run_file.py) for ``--config``;
    InputError names the file when it is missing, not JSON or not a run record with a config."""
    import pathlib

    from planner.loop.run_file import FORMAT

    given = path = pathlib.Path(path)
    if path.suffix != ".json":
        path = path.with_name(path.name + ".json") if path.suffix != ".npz" else path.with_suffix(".json")
    if not path.is_file():
        if given.is_file() and given.suffix not in (".json", ".npz"):  # e.g. a weights file, a scene
            raise InputError(f"--config {given}: not a run record (RUN.json, written by `riskmppi plan --out RUN`)")
        raise InputError(f"--config {path}: no such run record")
    try:
        doc = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"--config {path}: not JSON ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        found = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise InputError(f"--config {path}: not a riskmppi run record (format {found!r}, expected {FORMAT})")
    config = doc.get("config")
    if not isinstance(config, dict) or not isinstance(config.get("closed_loop"), dict):
        raise InputError(f"--config {path}: the record holds no config.closed_loop table")
    doc["path"] = path
    return doc


def build_config(args, recorded: dict | None = None):
    """The ClosedLoopConfig of ``riskmppi plan``: the recorded run's (``--config``) or the defaults,
    then every flag given on the command line. InputError names the flag or the file's key path."""
    import dataclasses

    from planner.config_io import config_from_dict
    from planner.loop.config import ClosedLoopConfig

    if recorded is None:
        config = ClosedLoopConfig()
    else:
        try:
            config = config_from_dict(
                ClosedLoopConfig, recorded["config"]["closed_loop"], "config.closed_loop"
            )
        except InputError as exc:
            raise InputError(f"--config {recorded['path']}: {exc}") from None
    if args.seed is not None:
        config = config.seeded(args.seed)
    for flag, (component, name, dest) in FLAGS.items():
        value = getattr(args, dest)
        if value is not None:
            try:
                setattr(config, component, dataclasses.replace(getattr(config, component), **{name: value}))
            except InputError as exc:
                raise InputError(f"{flag}: {exc}") from None
    if args.no_gate:
        config.gate = dataclasses.replace(config.gate, enabled=False)
    simulation = {name: getattr(args, dest) for name, dest in SIMULATION_FLAGS.values()}
    simulation = {name: value for name, value in simulation.items() if value is not None}
    if simulation:
        try:
            run = config.run
            config.run = dataclasses.replace(
                run, simulation=dataclasses.replace(run.simulation, **simulation)
            )
        except InputError as exc:
            flags = ", ".join(f for f, (name, _) in SIMULATION_FLAGS.items() if name in simulation)
            raise InputError(f"{flags}: {exc}") from None
    return config


@contextlib.contextmanager
def _stdout_to_stderr(active: bool):
    """While the run goes: file descriptor 1 is stderr's, so that what kernels print (Newton's
    "Triangle pair buffer overflowed" from a Warp printf, which no Python redirect catches) goes
    to stderr and ``--json`` leaves one object on stdout. C's stdout buffer is flushed before fd 1
    is put back."""
    if not active:
        yield
        return
    import os

    from kernels import flush_c_stdio

    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    try:
        with contextlib.redirect_stdout(sys.stderr):  # Python's prints, wherever sys.stdout writes
            yield
    finally:
        sys.stdout.flush()
        flush_c_stdio()
        os.dup2(saved, 1)
        os.close(saved)


def _check_writable(out: str) -> None:
    """Refuse an ``--out`` whose folder cannot be made or written, before the run, not after."""
    import os
    import pathlib

    folder = pathlib.Path(out).expanduser().parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"--out {out}: cannot make the folder {folder} ({exc.strerror or exc})") from None
    if not os.access(folder, os.W_OK | os.X_OK):
        raise InputError(f"--out {out}: the folder {folder} is not writable")


def _recorded_scene(recorded: dict) -> str:
    """The recorded scene (``run_file.scene_candidates``): the first that exists, else the path as
    written (whose load then says it is missing)."""
    from planner.loop.run_file import scene_candidates

    candidates = scene_candidates(recorded, recorded["path"])
    found = next((c for c in candidates if c.is_file()), None)
    return str(found if found is not None else recorded["scene"])


def _warn_robot_notes(scene, robot) -> None:
    """Warn on stderr where links the planned joints move are drawn but not guarded (the
    certificates do not cover them) and where planned joints do not move the end effector
    (``scenes.robots.robot_notes``)."""
    from scenes.robots import robot_notes

    for note in robot_notes(robot, scene):
        print(f"warning: {note}", file=sys.stderr)


def _check_goal_in_reach(scene, robot, goal) -> None:
    """Refuse a goal sphere that lies entirely beyond the arm's reach (``goal_reach_problem``)."""
    from scenes.robots import goal_reach_problem

    problem = goal_reach_problem(robot, goal, scene.goal_radius)
    if problem is not None:
        raise InputError(problem)


def _check_goal_certifiable(loop) -> bool | None:
    """Whether some configuration with the end effector in the goal sphere can be certified for
    holding (``ClosedLoop.goal_check``; None with the gate off); InputError first where joints are
    too slow to cancel the noise's mean (the start would be refused for it). When none of the
    IK solutions tried can, warn on stderr. It is a search, not a proof, and a run may still
    enter the goal sphere while moving (Table V's Newton runs with this warning at tasks 1 and 9:
    138 of 141 reached by 2026-12-24, docs/experiments.md); what it cannot do is stop there certified."""
    weak = None if loop.gate is None else loop.selector.weak_joints()
    if weak is not None:  # the start would be refused for it: say so before a goal search blames obstacles
        raise InputError(weak)
    check = loop.goal_check()
    if check is None:
        return None
    import numpy as np

    from planner.loop.select import GOAL_CHECK_SEEDS, GOAL_CHECK_TRIES

    q, found, clear = check
    if q is not None:
        return True
    radius = loop.scene.goal_radius
    if found == 0:
        robot, goal = loop.gate.links.robot, loop.selector.cost.goal_position.double().cpu().numpy()
        message = (
            f"inverse kinematics from {GOAL_CHECK_SEEDS} starts found no configuration of {robot.name} "
            f"within its joint limits with {robot.end_effector_link} within {radius:g} m of the "
            f"goal, {float(np.linalg.norm(goal)):.3g} m from the base (its reach is at most {robot.reach():.3g} m): "
            "the goal is likely out of the arm's reach, and the run will end short of it: move the goal closer."
        )
    elif clear == 0:
        message = (
            f"all {found} configurations inverse kinematics found with the end effector within "
            f"{radius:g} m of the goal put a link where the collision risk exceeds Delta_o: the goal "
            "may lie outside the certified set (obstacles closer than the inflated links fit), and a run may end short "
            "of it: move the goal or the obstacles, or lower the motion noise."
        )
    else:
        message = (
            f"none of the {min(clear, GOAL_CHECK_TRIES)} configurations tried (of {clear} with the end "
            f"effector within {radius:g} m of the goal and clear of the risk contours, {found} IK "
            "solutions) could be certified for holding: the goal "
            "may lie outside the certified set (obstacles closer than the inflated links fit). A run can still "
            "pass through the goal sphere, but not stop there under a certificate, and may end short of it: "
            "then move the goal or the obstacles, or lower the motion noise."
        )
    print(f"WARNING: {message}", file=sys.stderr, flush=True)
    return False


def run(args) -> int:
    import numpy as np

    import scenes
    from planner.device import resolve_device
    from planner.loop.closed_loop import ClosedLoop

    recorded = None if args.config is None else read_recorded_run(args.config)
    if args.out:
        _check_writable(args.out)
    config = build_config(args, recorded)
    scene_path = args.scene
    if scene_path is None:
        if recorded is None or not recorded.get("scene"):
            raise InputError("plan: give a SCENE file, or --config RUN.json of a run that recorded its scene")
        scene_path = _recorded_scene(recorded)
    device = resolve_device(args.device)
    threads = args.threads if args.threads is not None else (1 if device == "cpu" else None)
    if threads is not None:
        import torch

        torch.set_num_threads(threads)
    scene = scenes.load(scene_path)
    start = goal = None
    if args.task is not None:
        from planner.loop.tasks import generate_tasks

        if args.task < 0:
            raise InputError(f"--task {args.task}: expected a task index >= 0")
        task = generate_tasks(scene, args.task + 1, seed=config.mppi.seed)[args.task]
        start, goal = task.start, task.goal_position
    elif recorded is not None and args.scene is None:
        problem = recorded["config"]
        try:
            start = None if problem.get("start") is None else np.asarray(problem["start"], dtype=np.float64)
            goal = None if problem.get("goal") is None else np.asarray(problem["goal"], dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError(f"--config {args.config}: config.start and config.goal must be lists of numbers") from None
        if goal is not None and (goal.shape != (3,) or not np.all(np.isfinite(goal))):
            raise InputError(f"--config {args.config}: config.goal must be 3 finite coordinates [m], got {goal.tolist()}")
    from scenes.robots import load_scene_robot

    robot = load_scene_robot(scene)
    _warn_robot_notes(scene, robot)
    _check_goal_in_reach(scene, robot, scene.goal_position if goal is None else goal)
    blocked = scene.goal_blocked(goal, config.gate.delta)  # inside an obstacle's Delta contour (scenes/)
    if blocked is not None:
        raise InputError(blocked)
    mppi = config.mppi

    def progress(step: int, info: dict) -> None:
        if step % 10 == 0:
            flags = f"{info['kind']} " + ("certified" if info["certified"] else "UNCERTIFIED")
            ms = sum(info["stage_ms"].values())
            print(
                f"step {step:4d}  goal distance {info['goal_distance_m']:.3f} m  {flags:11s}  {ms:7.1f} ms",
                file=sys.stderr,
                flush=True,
            )

    from planner.viewer.feeds import finish_live_view, live_viewer_from_args

    with _stdout_to_stderr(args.json):  # --json: stdout is the outcome object alone
        loop = ClosedLoop(
            scene, config, device=device, progress=None if args.json else progress, start=start, goal=goal
        )
        viewer = live_viewer_from_args(args, loop)  # --view: serve the live view, print its URL
        goal_certifiable = _check_goal_certifiable(loop)
        result = loop.run()
    outcome = {
        **result.outcome,
        "goal_certifiable": goal_certifiable,
        "scene": str(scene_path),
        "robot": loop.robot.name,
        "dynamics": config.dynamics.backend,
        "device": device,
        "samples": mppi.sample_count,
        "horizon": mppi.horizon,
        "seed": mppi.seed,
    }
    result.outcome = outcome
    if args.out:
        from planner.loop.run_file import save_run

        save_run(args.out, result, scene_path=str(scene_path), robot=loop.robot.name)
    if args.json:
        print(json.dumps(outcome))
        finish_live_view(viewer, loop, result)  # --view: replay until Ctrl+C
        return 0
    status = "reached the goal" if outcome["success"] else "did NOT reach the goal"
    print(
        f"{status} in {outcome['steps']} steps ({outcome['time_to_goal_s'] or outcome['steps'] * mppi.dt:.2f} s simulated, "
        f"{outcome['wall_time_s']:.1f} s wall); path {outcome['path_length_m']:.3f} m; "
        f"final distance {outcome['final_goal_distance_m']:.3f} m"
    )
    risk = outcome["risk"]
    print(
        f"risk budget: Delta_o {risk['delta_o']:.4g} + zbar {risk['zbar']} x Delta_ell {risk['delta_ell']:.3g} "
        f"= {risk['total']:.4g} <= Delta {risk['delta']:.4g}"
    )
    print(
        f"certification failures {outcome['certification_failures']}, holds {outcome['holds']}, "
        f"tube exits {outcome['tube_exits']}, uncertified commands {outcome['uncertified_commands']}"
        f"{', stalled (out of steps after holding)' if outcome['stalled'] else ''}, replanning {outcome['replan_hz'] or 0:.1f} Hz, "
        f"collision cost {outcome['collision']}"
    )
    if outcome["gate"] != "on":
        print(f"WARNING: safety gate {outcome['gate']}")
    if outcome["stopped"]:
        print(f"stopped: {outcome['stopped']}")
    print("ms per step: " + ", ".join(f"{k} {v:.1f}" for k, v in outcome["stage_ms"].items()))
    audit = outcome["audit"]
    print(
        f"audit: collision frequency {audit['collision_frequency']:.4f} over {audit['draws']} obstacle draws"
    )
    if args.out:
        print(f"run record: {args.out}.npz, {args.out}.json")
    finish_live_view(viewer, loop, result)  # --view: replay until Ctrl+C
    return 0

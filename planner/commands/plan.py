"""``riskmppi plan SCENE``: drive the arm from the scene's start to its goal with risk-bounded MPPI.

With ``--json`` it prints exactly one object (stable keys)::

    {"success", "time_to_goal_s", "wall_time_s", "path_length_m", "steps", "final_goal_distance_m",
     "goal_radius_m", "certification_failures", "fallbacks", "uncertified_fallbacks",
     "uncertified_commands", "holds", "tube_exits", "stalled", "stopped", "gate",
     "certified_steps", "replan_hz", "stage_ms": {optimize, predict, certify, simulate},
     "risk": {delta, zbar, delta_o, delta_ell, total}, "audit": {...}, "collision", "scene",
     "robot", "dynamics", "device", "samples", "horizon", "seed"}

Never an uncertified command (planner/loop/select.py): ``uncertified_commands`` is 0 with the
gate on; ``holds`` counts steps that applied the hold command toward the committed park,
``tube_exits`` steps that found the arm outside the park's hold set (motion noise beyond the
inflation), ``stalled`` a run whose step budget ended without the goal after holding,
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

``--out RUN`` writes RUN.npz and RUN.json (planner/loop/run_file.py). Progress goes to stderr
unless ``--json``. ``--task K`` replaces the scene's start and goal by task K of the scene's
deterministic task list (planner/loop/tasks.py, seeded by ``--seed``).
"""

from __future__ import annotations

import json
import math
import sys

from planner.commands import positive_int as _positive_int
from planner.commands import seed as seed_type
from planner.errors import InputError

HELP = "plan and execute a risk-bounded trajectory from the scene's start to its goal"


def add_arguments(parser) -> None:
    parser.add_argument("scene", help="scene file (.usda / .usd)")
    parser.add_argument(
        "--dynamics",
        default="integrator",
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
        "--seed", type=seed_type, default=0, metavar="S", help="seed of sampling and noise (default 0)"
    )
    parser.add_argument(
        "--steps", type=_positive_int, default=None, metavar="MAX", help="step budget (default 400)"
    )
    parser.add_argument(
        "--simulator", default="integrator", help="the 'real' robot: integrator | newton (default integrator)"
    )
    parser.add_argument(
        "--motion-noise",
        default=None,
        metavar="DIST",
        help="motion noise w_d [rad/s], e.g. 'normal(0.2, 0.2)' or none (default: the scene's)",
    )
    parser.add_argument(
        "--observation-noise",
        default=None,
        metavar="DIST",
        help="observation noise on q [rad] (default none)",
    )
    parser.add_argument(
        "--collision",
        default="auto",
        metavar="COST",
        help="MPPI's collision term: auto | risk | contact | both (default auto: both, the Newton contact "
        "force against the obstacle meshes plus the risk of the inflated link ellipsoids, on CUDA; risk on the CPU)",
    )
    parser.add_argument(
        "--contact-shapes",
        choices=("links", "ellipsoids"),
        default="links",
        help="what the contact term collides: the links' hulls (default) or the gate's inflated link ellipsoids",
    )
    parser.add_argument(
        "--risk-field",
        choices=("grid", "exact"),
        default="grid",
        help="how the risk cost evaluates the Cantelli risk: a per-scene grid sampled trilinearly (default) "
        "or the exact moment polynomials at every probe point; the gate is exact either way",
    )
    parser.add_argument(
        "--threads",
        type=_positive_int,
        default=None,
        metavar="T",
        help="torch intra-op threads (default: 1 on --device cpu, where MPPI's tensors are small and a "
        "second thread mostly waits for a core; torch's default on CUDA)",
    )
    parser.add_argument("--no-gate", action="store_true", help="ablation: apply u* without certification")
    parser.add_argument(
        "--gate-prediction",
        choices=("declared", "model"),
        default="declared",
        help="what the gate certifies for a learned --dynamics: the nominal motion under the declared "
        "noise (default; the proved containment bound) or the model's own mean and spread (the paper)",
    )
    parser.add_argument(
        "--task", type=int, default=None, metavar="K", help="use task K of the scene's task list"
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--out", default=None, metavar="RUN", help="write RUN.npz and RUN.json")
    from planner.viewer.feeds import add_view_arguments  # no viser import unless --view

    add_view_arguments(parser)


def _check_goal_in_reach(scene, goal) -> None:
    """Refuse a goal sphere that lies entirely beyond the arm's reach (``RobotDescription.reach``,
    an upper bound from the base at the world origin): planning could only run out of steps."""
    import numpy as np

    from scenes.robots import load_scene_robot

    robot = load_scene_robot(scene)
    distance, reach = float(np.linalg.norm(goal)), robot.reach()
    if distance - scene.goal_radius > reach:
        where = ", ".join(f"{v:g}" for v in np.asarray(goal, dtype=float))
        raise InputError(
            f"goal ({where}) is {distance:.3g} m from the base of {robot.name}, beyond its reach "
            f"(at most {reach:.3g} m to {robot.end_effector_link}, goal radius {scene.goal_radius:g} m)"
        )


def run(args) -> int:
    import scenes
    from planner.device import resolve_device
    from planner.dynamics.simulation import SimulationConfig
    from planner.loop.closed_loop import ClosedLoop, ClosedLoopConfig
    from planner.mpc.mppi import MPPIConfig

    if args.risk is not None and not (math.isfinite(args.risk) and 0.0 < args.risk < 1.0):
        raise InputError(f"--risk {args.risk}: expected a number in (0, 1)")
    from planner.dynamics.learned import LEARNED_MODELS

    if args.dynamics not in ("integrator", "newton", *LEARNED_MODELS):
        raise InputError(
            f"--dynamics {args.dynamics!r}: expected integrator, newton or {', '.join(LEARNED_MODELS)}"
        )
    if args.dt is not None and not (math.isfinite(args.dt) and args.dt > 0):
        raise InputError(f"--dt {args.dt}: expected a positive step [s]")
    if args.simulator not in ("integrator", "newton"):
        raise InputError(f"--simulator {args.simulator!r}: expected integrator or newton")
    from planner.loop.closed_loop import COLLISION_COSTS

    if args.collision not in COLLISION_COSTS:
        raise InputError(f"--collision {args.collision!r}: expected {', '.join(COLLISION_COSTS)}")
    device = resolve_device(args.device)
    threads = args.threads if args.threads is not None else (1 if device == "cpu" else None)
    if threads is not None:
        import torch

        torch.set_num_threads(threads)
    scene = scenes.load(args.scene)
    mppi = MPPIConfig(seed=args.seed, **({} if args.dt is None else {"dt": args.dt}))
    for name, value in (
        ("sample_count", args.samples),
        ("horizon", args.horizon),
        ("iterations", args.iterations),
    ):
        if value is not None:
            setattr(mppi, name, value)
    mppi.__post_init__()
    sim = SimulationConfig(backend=args.simulator, seed=args.seed,
                           motion_noise=args.motion_noise if args.motion_noise is not None else scene.motion_noise
                           or SimulationConfig().motion_noise,
                           observation_noise=args.observation_noise)  # fmt: skip
    config = ClosedLoopConfig(
        mppi=mppi,
        simulation=sim,
        dynamics=args.dynamics,
        weights=args.weights,
        delta=args.risk,
        gate=not args.no_gate,
        gate_prediction=args.gate_prediction,
        collision=args.collision,
        contact_shapes=args.contact_shapes,
        risk_field=args.risk_field,
        seed=args.seed,
        max_steps=args.steps or ClosedLoopConfig.max_steps,
    )
    start = goal = None
    if args.task is not None:
        from planner.loop.tasks import generate_tasks

        if args.task < 0:
            raise InputError(f"--task {args.task}: expected a task index >= 0")
        task = generate_tasks(scene, args.task + 1, seed=args.seed)[args.task]
        start, goal = task.start, task.goal_position
    _check_goal_in_reach(scene, scene.goal_position if goal is None else goal)
    blocked = scene.goal_blocked(goal)  # a goal inside an obstacle's Delta contour (scenes/scene.py)
    if blocked is not None:
        raise InputError(blocked)

    def progress(step: int, info: dict) -> None:
        if step % 10 == 0:
            flags = f"{info['kind']} " + ("certified" if info["certified"] else "UNCERTIFIED")
            ms = sum(info["stage_ms"].values())
            print(
                f"step {step:4d}  goal distance {info['goal_distance_m']:.3f} m  {flags:11s}  {ms:7.1f} ms",
                file=sys.stderr,
                flush=True,
            )

    loop = ClosedLoop(
        scene, config, device=device, progress=None if args.json else progress, start=start, goal=goal
    )
    from planner.viewer.feeds import finish_live_view, live_viewer_from_args

    viewer = live_viewer_from_args(args, loop)  # --view: serve the live view, print its URL
    result = loop.run()
    outcome = {
        **result.outcome,
        "scene": str(args.scene),
        "robot": loop.robot.name,
        "dynamics": args.dynamics,
        "device": device,
        "samples": mppi.sample_count,
        "horizon": mppi.horizon,
        "seed": args.seed,
    }
    result.outcome = outcome
    if args.out:
        from planner.loop.run_file import save_run

        save_run(args.out, result, scene_path=str(args.scene), robot=loop.robot.name)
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
        f"{', stalled' if outcome['stalled'] else ''}, replanning {outcome['replan_hz'] or 0:.1f} Hz, "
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

"""Milliseconds per safety-gate check (Algorithm 1 line 10) and where they go.

    python benchmarks/gate.py [--device cpu|cuda] [--scene scenes/franka_hearts.usda] [--checks 50]
                              [--no-swept] [--profile]

Each check certifies the move of the robot's inflated link ellipsoids from q_t to
q_{t+1} = q_t + dt u (the scene's declared motion noise, Delta_o and Delta_ell of its risk
budget), exactly as ``planner.safety.gate.CertificationGate.check`` does inside the closed loop:
q_t is the scene's start plus N(0, 0.05^2) rad, u uniform in half the velocity limits. Prints the
median and the minimum per check, the certifier's own stage split (falsify, bound, sos), the
verdicts and the device traffic per check: kernel launches, graph replays and host<->device
transfers as they are on CUDA (``HostMirror`` uploads/downloads and any ``wp.array.numpy()``/
``assign``, counted on the CPU device too, where they cost no copy); ``--profile`` adds the 20
functions with the most own time (cProfile).
"""

from __future__ import annotations

import argparse
import cProfile
import pathlib
import platform
import pstats
import statistics
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
# benchmarks/kernels.py would shadow the ``kernels`` package when this runs as a script
sys.path[:] = [str(ROOT)] + [p for p in sys.path if pathlib.Path(p or ".").resolve() != ROOT / "benchmarks"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--scene", default=str(ROOT / "scenes" / "franka_hearts.usda"))
    parser.add_argument("--checks", type=int, default=50)
    parser.add_argument("--dt", type=float, default=0.02)
    parser.add_argument("--no-swept", action="store_true", help="certify the next pose only")
    parser.add_argument("--profile", action="store_true", help="print the top 20 functions by own time")
    args = parser.parse_args()

    import scenes
    from planner.device import resolve_device
    from planner.safety.adapter import scene_certifier
    from planner.safety.gate import CertificationGate, MotionUncertainty, risk_budget
    from planner.safety.link_ellipsoids import LinkEllipsoids
    from scenes.robots import load_scene_robot

    device = resolve_device(args.device)
    scene = scenes.load(args.scene)
    robot = load_scene_robot(scene)
    budget = risk_budget(scene.delta, scene.max_planning_cycles or 400)
    motion = MotionUncertainty.from_text(scene.motion_noise)
    gate = CertificationGate(
        LinkEllipsoids(robot), scene_certifier(scene, device=device, use_sos=False), budget, motion, args.dt,
        swept=not args.no_swept,
    )  # fmt: skip
    rng = np.random.default_rng(0)
    moves = []
    for _ in range(args.checks):
        q_now = scene.start + rng.normal(0.0, 0.05, robot.nq)
        u = rng.uniform(-0.5, 0.5, robot.nq) * np.asarray(robot.velocity_limits)
        moves.append((q_now, q_now + args.dt * u))
    for q_now, q_next in moves[:3]:  # warm-up: kernels compile, buffers grow
        gate.check(q_now, q_next)

    def run_all() -> tuple[list[float], list, list[dict]]:
        times, verdicts, stages = [], [], []
        for q_now, q_next in moves:
            start = time.perf_counter()
            verdict = gate.check(q_now, q_next)
            times.append(1e3 * (time.perf_counter() - start))
            verdicts.append(verdict.summary)
            stages.append(dict(gate.certify.last.seconds))
        return times, verdicts, stages

    counts = _count_device_calls(lambda: run_all())
    times, verdicts, stages = run_all()
    hardware = (
        __import__("warp").get_device(device).name if device != "cpu" else platform.processor() or "CPU"
    )
    checks = len(gate.last_ellipsoids[0]) * len(scene.obstacles)
    print(
        f"scene {pathlib.Path(args.scene).name} ({robot.name}), {'swept' if not args.no_swept else 'pose'} "
        f"checks of {checks} ellipsoid-obstacle pairs, device {device}: {hardware}"
    )
    print()
    print("| per gate check | median ms | min ms |")
    print("| --- | ---: | ---: |")
    print(f"| whole check | {statistics.median(times):.2f} | {min(times):.2f} |")
    for key in ("falsify", "bound", "sos"):
        values = [1e3 * s.get(key, 0.0) for s in stages]
        print(f"| certifier {key} | {statistics.median(values):.2f} | {min(values):.2f} |")
    print()
    print("verdicts: " + ", ".join(f"{v} {verdicts.count(v)}" for v in sorted(set(verdicts))))
    print(
        "per check: "
        + ", ".join(f"{name} {value / len(moves):.1f}" for name, value in counts.items())
        + " (transfers: as on CUDA)"
    )
    if args.profile:
        profile = cProfile.Profile()
        profile.enable()
        run_all()
        profile.disable()
        pstats.Stats(profile).sort_stats("tottime").print_stats(20)


def _count_device_calls(run) -> dict[str, int]:
    """Run ``run()`` with Warp's launch, graph-replay and copy entry points counted."""
    import warp as wp

    import kernels.staging as staging

    counts = {"kernel launches": 0, "graph replays": 0, "uploads": 0, "downloads": 0, "other copies": 0}
    originals = {
        (wp, "launch"): "kernel launches",
        (wp, "capture_launch"): "graph replays",
        (staging.HostMirror, "upload"): "uploads",
        (staging.HostMirror, "download"): "downloads",
        (wp.array, "numpy"): "other copies",
        (wp.array, "assign"): "other copies",
    }
    saved = {key: getattr(*key) for key in originals}

    def counted(function, name):
        def wrapper(*args, **kwargs):
            counts[name] += 1
            return function(*args, **kwargs)

        return wrapper

    for (owner, attribute), name in originals.items():
        setattr(owner, attribute, counted(saved[(owner, attribute)], name))
    try:
        run()
    finally:
        for (owner, attribute), function in saved.items():
            setattr(owner, attribute, function)
    return counts


if __name__ == "__main__":
    from planner.errors import InputError
    from scenes.errors import SceneError

    try:
        main()
    except (InputError, SceneError) as error:  # bad scene file or option: one line, no traceback
        sys.exit(f"error: {error}")

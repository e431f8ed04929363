"""Milliseconds per safety-gate check (Algorithm 1 line 10) and where they go.

    python benchmarks/gate.py [--device cpu|cuda] [--scene scenes/franka_hearts.usda] [--checks 50]
                              [--no-swept] [--profile] [--batch K]

Each check certifies the move of the robot's inflated link ellipsoids from q_t to
q_{t+1} = q_t + dt u (the scene's declared motion noise, Delta_o and Delta_ell of its risk
budget), exactly as ``planner.safety.gate.CertificationGate.check`` does inside the closed loop:
q_t is the scene's start plus N(0, 0.05^2) rad, u uniform in half the velocity limits. Prints the
median and the minimum per check, the certifier's own stage split (falsify, bound, sos), the
verdicts and, on CUDA, the device traffic per check: kernel launches, graph replays and
host<->device copies as Warp's activity timing (``wp.timing_begin``) records them; ``--profile``
adds the 20 functions with the most own time (cProfile). ``--batch K`` adds the command choice's
alternatives: K candidate steps from one q_t checked one at a time (``check``) against one batch
(``check_many``), side by side in the same run, with the ratio (both must pick the same first
certified candidate).
"""

from __future__ import annotations

import argparse
import cProfile
import pathlib
import platform
import pstats
import statistics

import numpy as np

from planner.commands import non_negative_int
from planner.errors import exit_with_user_errors
from planner.timing import timed_call

ROOT = pathlib.Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--scene", default=str(ROOT / "scenes" / "franka_hearts.usda"))
    parser.add_argument("--checks", type=int, default=50)
    parser.add_argument("--dt", type=float, default=0.02)
    parser.add_argument("--no-swept", action="store_true", help="certify the next pose only")
    parser.add_argument("--profile", action="store_true", help="print the top 20 functions by own time")
    parser.add_argument(
        "--batch", type=non_negative_int, default=0, help="K: also time K alternatives one by one vs batched"
    )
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
            verdict, ms = timed_call(lambda a=q_now, b=q_next: gate.check(a, b), device)
            times.append(ms)
            verdicts.append(verdict.summary)
            stages.append(dict(gate.certify.last.seconds))
        return times, verdicts, stages

    counts = _count_device_calls(lambda: run_all(), device)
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
    if counts is None:
        print("per check: device traffic is counted on CUDA only (Warp's activity timing)")
    else:
        print("per check: " + ", ".join(f"{name} {value / len(moves):.1f}" for name, value in counts.items()))
    if args.batch > 0:
        _batch_table(gate, moves, args.batch, args.dt, robot, rng, device)
    if args.profile:
        profile = cProfile.Profile()
        profile.enable()
        run_all()
        profile.disable()
        pstats.Stats(profile).sort_stats("tottime").print_stats(20)


def _batch_table(gate, moves, count: int, dt: float, robot, rng, device: str) -> None:
    """K alternatives per q_t: one check each against one check_many (module docstring)."""
    limits = np.asarray(robot.velocity_limits)
    sets = []
    for q_now, _ in moves:
        ends = [
            gate.ellipsoids(q_now + dt * rng.uniform(-0.5, 0.5, robot.nq) * limits, None)
            for _ in range(count)
        ]
        sets.append((q_now, ends))
    gate.check_many(*sets[0])  # warm-up: the batch's buffers grow
    one, many, agree = [], [], True
    for q_now, ends in sets:
        singles, ms_one = timed_call(lambda q=q_now, s=ends: [gate.check(q, None, end=e) for e in s], device)
        batch, ms_many = timed_call(lambda q=q_now, s=ends: gate.check_many(q, s), device)
        agree &= _first_certified(singles) == _first_certified(batch)
        one.append(ms_one)
        many.append(ms_many)
    print()
    print(f"| {count} alternatives per q_t | median ms | min ms |")
    print("| --- | ---: | ---: |")
    print(f"| one check each | {statistics.median(one):.2f} | {min(one):.2f} |")
    print(f"| one batch (check_many) | {statistics.median(many):.2f} | {min(many):.2f} |")
    ratio = statistics.median(o / m for o, m in zip(one, many))
    print(f"| ratio one-by-one / batch (median of pairs) | {ratio:.2f} | |")
    print(f"the batch picks the one-by-one checks' first certified candidate: {agree}")


def _first_certified(verdicts) -> int | None:
    """Index of the first certified verdict (what the command choice takes), or None."""
    return next((i for i, v in enumerate(verdicts) if v.certified), None)


def _count_device_calls(run, device: str) -> dict[str, int] | None:
    """Run ``run()`` under Warp's CUDA activity timing (``wp.timing_begin``) and count its kernel
    launches, graph replays and host<->device copies; None on the CPU (nothing recorded there)."""
    import warp as wp

    if not str(device).startswith("cuda"):
        run()
        return None
    wp.timing_begin(cuda_filter=wp.TIMING_KERNEL | wp.TIMING_GRAPH | wp.TIMING_MEMCPY)
    try:
        run()
    finally:
        results = wp.timing_end()
    names = {
        wp.TIMING_KERNEL: "kernel launches",
        wp.TIMING_GRAPH: "graph replays",
        wp.TIMING_MEMCPY: "copies",
    }
    counts = dict.fromkeys(names.values(), 0)
    for result in results:
        if result.filter in names:
            counts[names[result.filter]] += 1
    return counts


if __name__ == "__main__":
    exit_with_user_errors(main)

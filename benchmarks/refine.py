"""The gate's refinement on the host against the Warp search of kernels/refine.py, side by side.

    python benchmarks/refine.py [--device cuda] [--samples 50] [--steps 40] [--wave 8]
                                [--repeat 1] [--scene scenes/franka_hearts.usda]

The refinements (the branch and bound of the pairs the fixed Bernstein levels leave) are recorded
from a closed loop on ``--device`` that wedges: the scene's first through-obstacles task
(``generate_tasks(..., through_obstacles=True)``, seed 0), ``--samples`` N, ``--steps`` control
steps, the gate as in ``riskmppi plan``. Each certifier call's searches are then run again in this
process: one at a time on the host (``kernels.bounds.refine_bound``), and as one batch in waves
of ``--wave`` on ``--device`` (``kernels.refine.WarpRefiner``). Prints, per host verdict
(certified / witness / undecided after the whole budget), the count, then the total time of each way over every call and their ratio, per call size,
and whether every verdict agrees. The gate's own step time is benchmarks/plan.py's (``--refine``).
"""

from __future__ import annotations

import argparse
import pathlib
import platform
import time

from planner.commands import positive_int
from planner.device import resolve_device
from planner.errors import exit_with_user_errors

ROOT = pathlib.Path(__file__).resolve().parents[1]
NAMES = {1: "certified", -1: "witness (q < 0)", 0: "undecided (budget)"}


def record(scene_path: str, samples: int, steps: int, device: str) -> list[list[tuple]]:
    """Per certifier call of the wedging run (the closed loop on ``device``), its searches:
    (coefficients, error, degree, budget) each."""
    import scenes
    from planner.loop.closed_loop import ClosedLoop
    from planner.loop.config import ClosedLoopConfig
    from planner.loop.tasks import generate_tasks
    from planner.safety.bound_stage import BoundStage

    scene = scenes.load(scene_path)
    task = generate_tasks(scene, 1, seed=0, through_obstacles=True, max_draws=200_000)[0]
    config = ClosedLoopConfig()
    config.mppi.sample_count, config.run.max_steps = samples, steps
    calls: list[list[tuple]] = []
    original = BoundStage._refine

    def recorded(self, jobs, *args, **kwargs):
        calls.append([(j[3].copy(), float(j[4]), int(j[5]), self.refine_budget) for j in jobs])
        return original(self, jobs, *args, **kwargs)

    BoundStage._refine = recorded
    try:
        ClosedLoop(scene, config, device=device, start=task.start, goal=task.goal_position).run()
    finally:
        BoundStage._refine = original
    return calls


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--device", default="cpu", help="Warp device of the batched search (cpu | cuda | cuda:K)"
    )
    parser.add_argument("--scene", default=str(ROOT / "scenes" / "franka_hearts.usda"))
    parser.add_argument("--samples", type=positive_int, default=50)
    parser.add_argument("--steps", type=positive_int, default=40)
    parser.add_argument("--wave", type=positive_int, default=8, help="checks per device wave")
    parser.add_argument("--repeat", type=positive_int, default=1, help="timed passes over the recorded calls")
    args = parser.parse_args()
    args.device = resolve_device(args.device)  # an InputError naming a device that is not there

    import warp as wp

    from kernels.bounds import refine_bound
    from kernels.refine import WarpRefiner

    t0 = time.perf_counter()
    calls = [c for c in record(args.scene, args.samples, args.steps, args.device) if c]
    recorded_s = time.perf_counter() - t0
    refiners: dict[tuple[int, int], WarpRefiner] = {}

    def batched(jobs):
        out = [None] * len(jobs)
        for key in sorted({(d, b) for _, _, d, b in jobs}):
            if key not in refiners:
                refiners[key] = WarpRefiner(key[0], args.device, budget=key[1], pairs=args.wave)
            rows = [i for i, (_, _, d, b) in enumerate(jobs) if (d, b) == key]
            for i, result in zip(rows, refiners[key].refine([(jobs[i][0], jobs[i][1]) for i in rows])):
                out[i] = result
        return out

    for jobs in calls[:2]:  # warm-up: kernels compiled, graphs captured
        batched(jobs)
        batched(jobs)
    per = dict.fromkeys(NAMES, 0)
    by_size: dict[str, list[float]] = {}
    totals, agree = [0.0, 0.0], True
    for _ in range(args.repeat):
        for jobs in calls:
            t = time.perf_counter()
            host = [refine_bound(c, e, d, b) for c, e, d, b in jobs]
            middle = time.perf_counter()
            device = batched(jobs)
            end = time.perf_counter()
            agree &= [v for v, _ in host] == [v for v, _ in device]
            totals[0] += middle - t
            totals[1] += end - middle
            size = "1" if len(jobs) == 1 else "2-8" if len(jobs) <= 8 else "> 8"
            row = by_size.setdefault(size, [0, 0.0, 0.0])
            row[0] += 1
            row[1] += middle - t
            row[2] += end - middle
            for verdict, _ in host:
                per[verdict] += 1
    hardware = (
        wp.get_device(args.device).name if args.device.startswith("cuda") else platform.processor() or "cpu"
    )
    searches = sum(len(c) for c in calls)
    print(
        f"scene {pathlib.Path(args.scene).name}, first through-obstacles task, N = {args.samples}, {args.steps} steps "
        f"(recorded on {args.device} in {recorded_s:.1f} s): {len(calls)} certifier calls with {searches} searches; "
        f"device search on {args.device} ({hardware}), waves of {args.wave}; Warp {wp.__version__}"
    )
    print()
    print("| host verdict | searches |")
    print("| --- | ---: |")
    for verdict, n in per.items():
        if n:
            print(f"| {NAMES[verdict]} | {n // args.repeat} |")
    print()
    print("| searches per call | calls | host total s | device total s | host / device |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for size in ("1", "2-8", "> 8"):
        if size in by_size:
            n, a, b = by_size[size]
            print(f"| {size} | {n // args.repeat} | {a:.3f} | {b:.3f} | {a / max(b, 1e-12):.2f}x |")
    print(
        f"| all | {len(calls)} | {totals[0]:.3f} | {totals[1]:.3f} | {totals[0] / max(totals[1], 1e-12):.2f}x |"
    )
    print()
    print(f"every verdict agrees with the host's: {agree}")


if __name__ == "__main__":
    exit_with_user_errors(main)

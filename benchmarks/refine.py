"""The gate's host refinement against its continuation on a torch device, side by side.

    python benchmarks/refine.py [--device cuda] [--samples 50] [--steps 40] [--handoff 256]
                                [--repeat 1] [--scene scenes/franka_hearts.usda]

The refinements (``kernels.bounds.refine_bound``: the branch and bound of the pairs the fixed
Bernstein levels leave) are recorded from a closed loop on ``--device`` that wedges: the scene's first
through-obstacles task (``generate_tasks(..., through_obstacles=True)``, seed 0), ``--samples`` N,
``--steps`` control steps, the gate as in ``riskmppi plan``. Each recorded search then runs twice
in this process: on the host, and with ``ops=TorchOps(--device)`` (planner/safety/refine_device.py),
which moves a search to the device once it holds more than ``--handoff`` boxes. Prints, per host
verdict (certified / witness / undecided after the whole budget), the count and the median and
total milliseconds of each, the ratio, and whether every verdict agrees. This is what decides
``GateConfig.refine_on_device``'s default (off until measured on a GPU).
"""

from __future__ import annotations

import argparse
import pathlib
import platform
import statistics
import time

from planner.commands import non_negative_int, positive_int
from planner.device import resolve_device
from planner.errors import exit_with_user_errors

ROOT = pathlib.Path(__file__).resolve().parents[1]
NAMES = {1: "certified", -1: "witness (q < 0)", 0: "undecided (budget)"}


def record(scene_path: str, samples: int, steps: int, device: str) -> list[tuple]:
    """(coefficients, error, degree, budget) of every refinement of the wedging run, the closed
    loop on ``device`` (the benchmark's: a GPU machine may have no CPU compiler for Warp)."""
    import planner.safety.bound_stage as bound_stage
    import scenes
    from planner.loop.closed_loop import ClosedLoop
    from planner.loop.config import ClosedLoopConfig
    from planner.loop.tasks import generate_tasks

    scene = scenes.load(scene_path)
    task = generate_tasks(scene, 1, seed=0, through_obstacles=True, max_draws=200_000)[0]
    config = ClosedLoopConfig()
    config.mppi.sample_count, config.run.max_steps = samples, steps
    jobs = []
    original = bound_stage.refine_bound

    def recorded(coefficients, error, degree, budget, **kwargs):
        jobs.append((coefficients.copy(), float(error), int(degree), int(budget)))
        return original(coefficients, error, degree, budget, **kwargs)

    bound_stage.refine_bound = recorded
    try:
        ClosedLoop(scene, config, device=device, start=task.start, goal=task.goal_position).run()
    finally:
        bound_stage.refine_bound = original
    return jobs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu", help="torch device of the continuation (cpu | cuda | cuda:K)")
    parser.add_argument("--scene", default=str(ROOT / "scenes" / "franka_hearts.usda"))
    parser.add_argument("--samples", type=positive_int, default=50)
    parser.add_argument("--steps", type=positive_int, default=40)
    parser.add_argument("--handoff", type=non_negative_int, default=256, help="open boxes before a search moves")
    parser.add_argument("--repeat", type=positive_int, default=1, help="timed passes over the recorded searches")
    args = parser.parse_args()
    args.device = resolve_device(args.device)  # an InputError naming a device that is not there

    import torch

    from kernels.bounds import refine_bound
    from planner.safety.refine_device import TorchOps

    t0 = time.perf_counter()
    jobs = record(args.scene, args.samples, args.steps, args.device)
    recorded_s = time.perf_counter() - t0
    ops = TorchOps(args.device)
    for c, e, d, b in jobs[:3]:  # warm-up: the device's context and kernels
        refine_bound(c, e, d, b, ops=ops, handoff=0)
    per = {v: ([], []) for v in NAMES}
    agree = True
    for _ in range(args.repeat):
        for c, e, d, b in jobs:
            t = time.perf_counter()
            host = refine_bound(c, e, d, b)
            middle = time.perf_counter()
            moved = refine_bound(c, e, d, b, ops=ops, handoff=args.handoff)
            end = time.perf_counter()
            agree &= host[0] == moved[0]
            per[host[0]][0].append(1000 * (middle - t))
            per[host[0]][1].append(1000 * (end - middle))
    hardware = torch.cuda.get_device_name(0) if args.device.startswith("cuda") else platform.processor() or "cpu"
    print(
        f"scene {pathlib.Path(args.scene).name}, first through-obstacles task, N = {args.samples}, {args.steps} steps "
        f"(recorded on {args.device} in {recorded_s:.1f} s): {len(jobs)} refinements; continuation on {args.device} "
        f"({hardware}) past {args.handoff} boxes; torch {torch.__version__}"
    )
    print()
    print("| host verdict | count | host median ms | device median ms | host total s | device total s | host / device |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    totals = [0.0, 0.0]
    for verdict, (host_ms, device_ms) in per.items():
        if not host_ms:
            continue
        a, b = sum(host_ms) / 1000, sum(device_ms) / 1000
        totals[0] += a
        totals[1] += b
        print(
            f"| {NAMES[verdict]} | {len(host_ms)} | {statistics.median(host_ms):.2f} | "
            f"{statistics.median(device_ms):.2f} | {a:.2f} | {b:.2f} | {a / b:.2f}x |"
        )
    print(f"| all | {sum(len(h) for h, _ in per.values())} | | | {totals[0]:.2f} | {totals[1]:.2f} | "
          f"{totals[0] / max(totals[1], 1e-12):.2f}x |")  # fmt: skip
    print()
    print(f"every verdict agrees with the host's: {agree}")


if __name__ == "__main__":
    exit_with_user_errors(main)

"""What a run checkpoint costs (planner/loop/checkpoint.py): the time of a save beside the time of
a control step, the file's size as the run grows, and the time to go on from it in a fresh loop.

    python benchmarks/checkpoint.py [--device cpu] [--samples 64] [--horizon 15] [--steps 60] [--every 10]

On franka_hearts' first through-obstacles task (holds and rejections: the selector's state is
not empty). Prints one row per save: the step, the save's ms, the file's KiB; then the median
step, the median save as a share of the steps between two saves, and the resume.
"""

from __future__ import annotations

import argparse
import pathlib
import statistics
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--samples", type=int, default=64)
    parser.add_argument("--horizon", type=int, default=15)
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--every", type=int, default=10)
    args = parser.parse_args()

    import scenes
    from planner.loop.checkpoint import RunCheckpoint
    from planner.loop.closed_loop import ClosedLoop
    from planner.loop.config import ClosedLoopConfig, CollisionConfig, RunConfig
    from planner.loop.record import RunRecorder
    from planner.loop.tasks import generate_tasks
    from planner.mpc.mppi import MPPIConfig

    scene = scenes.load(ROOT / "scenes" / "franka_hearts.usda")
    task = generate_tasks(scene, 1, seed=0, through_obstacles=True, max_draws=200_000)[0]
    collision = CollisionConfig(term="risk") if args.device == "cpu" else CollisionConfig()

    def config() -> ClosedLoopConfig:
        return ClosedLoopConfig(
            mppi=MPPIConfig(sample_count=args.samples, horizon=args.horizon),
            collision=collision,
            run=RunConfig(max_steps=args.steps, audit_draws=0),
        )

    step_ends: list[float] = []
    with tempfile.TemporaryDirectory() as folder:
        path = pathlib.Path(folder) / "run.pt"
        rows: list[tuple[int, float, float]] = []

        class Timed(RunCheckpoint):
            def save(self, loop_state, step, first_step, wall_s):
                t0 = time.perf_counter()
                super().save(loop_state, step, first_step, wall_s)
                rows.append((step, 1000 * (time.perf_counter() - t0), path.stat().st_size / 1024))

        loop = ClosedLoop(scene, config(), device=args.device, start=task.start, goal=task.goal_position,
                          progress=lambda k, info: step_ends.append(time.perf_counter()))  # fmt: skip
        checkpoint = Timed(path, {"run": "benchmark"}, every=args.every)
        t0 = time.perf_counter()
        result = loop.run(checkpoint=checkpoint)
        wall = time.perf_counter() - t0
        # the state the loop reads after the save is taken before the save: a save's time is
        # the gap it adds to its step; a step's time here includes the saves that fell in it
        steps = [b - a for a, b in zip([t0, *step_ends[:-1]], step_ends)]
        print(f"{args.device}, N = {args.samples}, H = {args.horizon}: {result.outcome['steps']} steps in {wall:.1f} s "
              f"({result.outcome['holds']} holds, {result.outcome['certification_failures']} rejections)")  # fmt: skip
        print(f"{'after step':>10} {'save ms':>8} {'file KiB':>9}")
        for step, ms, kib in rows:
            print(f"{step:>10} {ms:>8.1f} {kib:>9.1f}")
        if not rows:
            print("no save: the run ended before step", args.every)
            return
        step_ms = 1000 * statistics.median(steps)
        save_ms = statistics.median(ms for _, ms, _ in rows)
        print(f"median step {step_ms:.1f} ms; median save {save_ms:.1f} ms = "
              f"{100 * save_ms / (args.every * step_ms):.2f} % of the {args.every} steps between saves")  # fmt: skip
        fresh = ClosedLoop(scene, config(), device=args.device, start=task.start, goal=task.goal_position)
        resume = RunCheckpoint(path, {"run": "benchmark"}, every=0)
        t0 = time.perf_counter()
        resume.load()
        loaded = time.perf_counter() - t0
        saved_step = resume.segments[-1]["to_step"]
        recorder = RunRecorder(fresh.robot.nq, fresh.mppi.config.dt, fresh.mppi.config.horizon, fresh.goal)
        t0 = time.perf_counter()
        fresh._load_loop_state(resume.state, recorder)
        restored = time.perf_counter() - t0
        print(f"resume from step {saved_step}: file read {1000 * loaded:.1f} ms, state set {1000 * restored:.1f} ms "
              f"(a step: {step_ms:.1f} ms; building the loop is the rest of a resume's set-up)")  # fmt: skip


if __name__ == "__main__":
    main()

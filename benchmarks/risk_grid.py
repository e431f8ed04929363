"""The precomputed risk grid (kernels/risk_grid.py) against the exact risk field: error, time, outcomes.

    python benchmarks/risk_grid.py [--device cpu|cuda] [--scene scenes/franka_hearts.usda]
                                   [--cells 64,96,128] [--cost-cells 96] [--samples 1000] [--horizon 15]
                                   [--repeat 5]
                                   [--tasks 0] [--task-samples 64] [--task-steps 100] [--through-obstacles]
                                   [--parts error,cost,tasks]

Parts (``--parts``):

- ``error``: for each grid resolution (``--cells`` along each obstacle box's longest side), the
  build time (cache cleared; float64 host build of the margin z = P2 / sqrt(P1 - P2^2)) and the
  absolute error of the sampled risk against the exact Cantelli bound at 200,000 uniform points
  per obstacle box: max and mean over all, and near the contours (0.03 < exact risk < 0.5), with the
  grid's stated bound (median near the contours, and its max).
- ``cost``: one evaluation of MPPI's risk cost (planner.costs.risk.RiskContourCost, 26 probes per link
  ellipsoid, one-step inflation: the closed loop's setting) for N x H states (default 15,000), the
  exact float64 field against the grid (``--cost-cells``): best of ``--repeat`` [ms]
  (link-ellipsoid posing included) and the grid kernel alone; on CUDA also as a captured CUDA graph.
  States: the scene's start + N(0, 0.3^2) rad per joint.
- ``tasks``: ``--tasks K`` tasks of planner.loop.tasks.generate_tasks(scene, K), each run once with
  ``risk_field="exact"`` and once with ``"grid"`` (same seed, interleaved), N = ``--task-samples``,
  gate on: success, steps, path length, certification failures, fallbacks, optimize ms / step.
"""

from __future__ import annotations

import argparse
import pathlib
import platform
import statistics
import time

from planner.errors import exit_with_user_errors

ROOT = pathlib.Path(__file__).resolve().parents[1]


def error_table(scene, cells_list: list[int]) -> None:
    import numpy as np

    from kernels import risk_grid
    from kernels.risk_grid import RiskGrid, build_risk_grid

    moments = [(o.mean_polynomial.to_arrays(), o.variance_polynomial.to_arrays()) for o in scene.obstacles]
    transforms = np.array([o.world_to_local for o in scene.obstacles])
    print(
        "\nfield error (risk, absolute) at 200,000 uniform points per obstacle box; near = 0.03 < risk < 0.5"
    )
    print(f"{'cells':>6} {'build s':>8} {'obstacle':<28} {'nodes':>15} {'max':>7} {'mean':>8} {'near max':>9} "
          f"{'near mean':>10} {'bound near med':>15} {'bound max':>10}")  # fmt: skip
    rng = np.random.default_rng(0)
    for cells in cells_list:
        risk_grid._CACHE.clear()
        start = time.perf_counter()
        model = build_risk_grid(
            moments, transforms, floor=0.01, cells=cells, bounds=[o.bounds for o in scene.obstacles]
        )
        build = time.perf_counter() - start
        grid = RiskGrid(model, "cpu")
        for i, obstacle in enumerate(scene.obstacles):
            lo = model.lower[i]
            hi = lo + model.spacing[i] * (model.counts[i] - 1)
            points = obstacle.to_world(lo + (hi - lo) * rng.random((200_000, 3)))
            exact = obstacle.risk(points)
            error = np.abs(grid.evaluate(points)[:, i] - exact)
            near = (exact > 0.03) & (exact < 0.5)
            bound = model.cell_bound_at(i, points)
            nodes = "x".join(str(int(c)) for c in model.counts[i])
            print(f"{cells:>6} {build:8.3f} {obstacle.name:<28} {nodes:>15} {error.max():7.4f} {error.mean():8.5f} "
                  f"{error[near].max():9.4f} {error[near].mean():10.5f} {np.median(bound[near]):15.4f} "
                  f"{model.cell_bound(i).max():10.4f}")  # fmt: skip


def cost_table(scene, device: str, cells: int, n: int, h: int, repeat: int) -> None:
    import torch

    from planner.costs.risk import RiskContourCost
    from planner.safety.gate import MotionUncertainty, risk_budget
    from planner.timing import best_time_ms
    from scenes.robots import load_robot

    robot = load_robot(scene.robot)
    budget = risk_budget(scene.delta, scene.max_planning_cycles or 400, 0.5)
    motion = MotionUncertainty.from_text(scene.motion_noise or "normal(0.2, 0.2)")
    generator = torch.Generator(device=device).manual_seed(0)
    start = torch.tensor(scene.start, dtype=torch.float32, device=device)
    q = start + 0.3 * torch.randn(n, h, robot.nq, generator=generator, device=device)
    states = torch.cat([q, torch.zeros_like(q)], dim=-1)
    print(f"\nrisk cost for N x H = {n} x {h} = {n * h} states (26 probes x {len(robot.ellipsoid_links)} ellipsoids "
          f"x {len(scene.obstacles)} obstacles per state), Delta_o = {budget.delta_o:.3g}, best of {repeat} [ms]")  # fmt: skip
    times, values = {}, {}
    for field in ("exact", "grid"):
        start_build = time.perf_counter()
        cost = RiskContourCost(robot, scene.obstacles, budget.delta_o, motion, 0.02, budget.delta_ell, sample_count=n,
                               horizon=h, device=device, probe_count=26, inflation="step", field=field,
                               grid_cells=cells)  # fmt: skip
        build = time.perf_counter() - start_build
        values[field] = cost(states).clone()  # warm-up (compiles)
        times[field] = best_time_ms(lambda c=cost: c(states), repeat, device)
        line = f"  {field:<6} whole term {times[field]:9.3f}   (build {build:.3f} s)"
        if field == "grid":
            kernel = best_time_ms(lambda c=cost: c.grid.ellipsoid_cost(
                c.links.centres, c.links.axes, c._probe_wp, c.margin * c.delta_o, c.delta_o, c._ellipsoid_costs_wp),
                repeat, device)  # fmt: skip
            line += f"   grid kernel alone {kernel:.3f}"
            if device.startswith("cuda"):
                stream = torch.cuda.Stream()
                stream.wait_stream(torch.cuda.current_stream())
                with torch.cuda.stream(stream):
                    cost(states)
                torch.cuda.current_stream().wait_stream(stream)
                graph = torch.cuda.CUDAGraph()
                with torch.cuda.graph(graph):
                    cost(states)
                line += f"   as CUDA graph {best_time_ms(graph.replay, repeat, device):.3f}"
        print(line)
    difference = (values["grid"] - values["exact"]).abs()
    print(f"  exact / grid: {times['exact'] / times['grid']:.1f}x; cost difference max {difference.max().item():.3f}, "
          f"mean {difference.mean().item():.4f} (exact cost mean {values['exact'].mean().item():.3f}, "
          f"max {values['exact'].max().item():.1f})")  # fmt: skip


def task_table(scene, device: str, task_count: int, samples: int, steps: int, through: bool = False) -> None:
    from planner.loop.closed_loop import ClosedLoop
    from planner.loop.config import ClosedLoopConfig, CollisionConfig, RunConfig
    from planner.loop.tasks import generate_tasks
    from planner.mpc.mppi import MPPIConfig

    tasks = generate_tasks(scene, task_count, seed=0, through_obstacles=through, max_draws=200_000)
    print(
        f"\noutcomes: {task_count} tasks of generate_tasks(seed 0{', through_obstacles' if through else ''}), "
        f"N = {samples}, H = 15, <= {steps} steps, gate on"
    )
    print(f"{'task':>4} {'field':<6} {'success':>7} {'steps':>6} {'path m':>7} {'final m':>8} {'cert fail':>9} "
          f"{'fallbacks':>9} {'audit':>6} {'optimize ms':>11}")  # fmt: skip
    totals = {"exact": [], "grid": []}
    for task in tasks:
        for field in ("exact", "grid"):
            cfg = ClosedLoopConfig(mppi=MPPIConfig(sample_count=samples), collision=CollisionConfig(risk_field=field),
                                   run=RunConfig(max_steps=steps, audit_draws=50)).seeded(task.index)  # fmt: skip
            loop = ClosedLoop(scene, cfg, device=device, start=task.start, goal=task.goal_position)
            result = loop.run()
            o = result.outcome
            optimize = statistics.median(result.arrays["stage_ms"][:, 0].tolist())
            totals[field].append(o)
            print(f"{task.index:>4} {field:<6} {str(o['success']):>7} {o['steps']:>6} {o['path_length_m']:7.3f} "
                  f"{o['final_goal_distance_m']:8.3f} {o['certification_failures']:>9} {o.get('fallbacks', 0):>9} "
                  f"{o['audit']['collision_frequency']:6.3f} {optimize:11.1f}", flush=True)  # fmt: skip
    for field, outcomes in totals.items():
        success = sum(bool(o["success"]) for o in outcomes)
        steps_ok = [o["steps"] for o in outcomes if o["success"]]
        print(f"  {field}: {success}/{len(outcomes)} reached, mean steps of the reached "
              f"{statistics.mean(steps_ok) if steps_ok else float('nan'):.1f}, cert. failures "
              f"{sum(o['certification_failures'] for o in outcomes)}")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--scene", default=str(ROOT / "scenes" / "franka_hearts.usda"))
    parser.add_argument("--cells", default="64,96,128")
    parser.add_argument("--cost-cells", type=int, default=96, help="grid of the cost part (default 96)")
    parser.add_argument("--samples", type=int, default=1000)
    parser.add_argument("--horizon", type=int, default=15)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--tasks", type=int, default=0)
    parser.add_argument("--task-samples", type=int, default=64)
    parser.add_argument("--task-steps", type=int, default=100)
    parser.add_argument(
        "--through-obstacles", action="store_true", help="tasks whose straight path crosses a heart"
    )
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default 1 on the CPU)")
    parser.add_argument("--parts", default="error,cost,tasks")
    args = parser.parse_args()

    import torch

    import scenes
    from planner.device import resolve_device

    device = resolve_device(args.device)
    threads = args.threads if args.threads is not None else (1 if device == "cpu" else None)
    if threads is not None:
        torch.set_num_threads(threads)
    scene = scenes.load(args.scene)
    cells = [int(c) for c in args.cells.split(",")]
    name = torch.cuda.get_device_name(0) if device.startswith("cuda") else (platform.processor() or "cpu")
    print(
        f"scene {pathlib.Path(args.scene).name}, device {device} ({name}), torch threads {torch.get_num_threads()}"
    )
    parts = set(args.parts.split(","))
    if "error" in parts:
        error_table(scene, cells)
    if "cost" in parts:
        cost_table(scene, device, args.cost_cells, args.samples, args.horizon, args.repeat)
    if "tasks" in parts and args.tasks > 0:
        task_table(scene, device, args.tasks, args.task_samples, args.task_steps, args.through_obstacles)


if __name__ == "__main__":
    exit_with_user_errors(main)

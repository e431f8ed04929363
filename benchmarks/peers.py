"""riskmppi's MPPI side by side with pytorch-mppi (PyPI ``pytorch-mppi``) on one task and device.

    python benchmarks/peers.py [--device cpu|cuda] [--samples 200] [--horizon 15] [--iterations 20]
                               [--threads T] [--no-graph] [--no-pipeline]

The shared task: the Panda of ``--scene`` (default franka_hearts) from the scene's start to its
goal, integrator dynamics q' = q + dt u (state x = (q, qd = u)), the end-effector forward
kinematics in the cost, no obstacles. Both planners get the same per-step cost (PlannerCost's
terms: 10 |p_ee - p_goal| + 0.1 (1 - cos angle to the start orientation) + 100 x joint-position and
velocity-limit excess), evaluated by the same Warp FK kernel, the same N, H and one policy update
per control step; each planner's command is applied (without noise) before its next iteration, so
both also show that they head for the goal (the distance after the timed steps).

Rows (median and min wall time of one iteration, device synchronised around it):

- ``pytorch-mppi``: ``pytorch_mppi.MPPI`` (noise N(0, init_std^2 I), lambda 1, clamped to the
  velocity limits); its ``command`` rolls out and costs the H steps one by one (H calls of the
  dynamics and the cost over N states).
- ``riskmppi MPPI``: ``planner.mpc.mppi.MPPI`` with ``IntegratorRollout`` and ``PlannerCost`` (no
  collision term): the whole (N, H) batch at once; on CUDA also as one captured CUDA graph.
- ``riskmppi full pipeline``: a ``ClosedLoop`` control step on the scene WITH its obstacles: MPPI
  with the collision term of ``--collision`` (auto: risk grid on the CPU, Newton contact + risk on
  CUDA), the safety gate certifying every applied command, the simulated arm; ms per control step.

Ratios are pytorch-mppi's time over each row's time. Install the peer with
``pip install -e '.[bench]'`` (or ``pip install pytorch-mppi``).
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import platform
import statistics
import sys

from planner.errors import exit_with_user_errors
from planner.timing import timed_call

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _timed_loop(step, apply, iterations: int, warmup: int, device: str) -> list[float]:
    """Run ``warmup + iterations`` control steps; returns the timed steps' wall times [ms]."""
    times = []
    for k in range(warmup + iterations):
        command, ms = timed_call(step, device)
        if k >= warmup:
            times.append(ms)
        apply(command)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--scene", default=str(ROOT / "scenes" / "franka_hearts.usda"))
    parser.add_argument("--samples", type=int, default=200, help="N (default 200)")
    parser.add_argument("--horizon", type=int, default=15, help="H (default 15)")
    parser.add_argument("--iterations", type=int, default=20, help="timed control steps (default 20)")
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default 1 on the CPU)")
    parser.add_argument("--no-graph", action="store_true", help="CUDA: skip the CUDA-graph row")
    parser.add_argument("--no-pipeline", action="store_true", help="skip the full-pipeline row")
    parser.add_argument("--collision", default="auto", help="full pipeline's collision term (default auto)")
    args = parser.parse_args()

    import numpy as np
    import torch

    try:
        from pytorch_mppi import MPPI as PeerMPPI
    except ImportError:
        sys.exit("error: pytorch-mppi is not installed (pip install -e '.[bench]')")

    import scenes
    from planner.costs.terms import PlannerCost, WarpEndEffector, orientation_error
    from planner.costs.weights import CostWeights
    from planner.device import resolve_device
    from planner.dynamics.rollout import IntegratorRollout
    from planner.loop.closed_loop import ClosedLoop
    from planner.loop.config import ClosedLoopConfig, CollisionConfig, RunConfig
    from planner.mpc.mppi import MPPI, MPPIConfig
    from scenes.robots import load_robot

    device = resolve_device(args.device)
    threads = args.threads if args.threads is not None else (1 if device == "cpu" else None)
    if threads is not None:
        torch.set_num_threads(threads)
    scene = scenes.load(args.scene)
    robot = load_robot(scene.robot)
    n, h, nq = args.samples, args.horizon, robot.nq
    # graph=False: the bare rows call MPPI.iterate themselves (and capture it themselves below), with
    # the lean cost (a capturable cost computes every term); the pipeline row takes the defaults
    cfg, weights = MPPIConfig(sample_count=n, horizon=h, graph=False), CostWeights()
    fk = WarpEndEffector(robot, device=device)
    start = torch.tensor(scene.start, dtype=torch.float32, device=device)
    goal = torch.tensor(scene.goal_position, dtype=torch.float32, device=device)
    _, start_rotation = fk(start[None])
    lower = torch.tensor(robot.lower, dtype=torch.float32, device=device) + 0.05
    upper = torch.tensor(robot.upper, dtype=torch.float32, device=device) - 0.05
    velocity = torch.tensor(robot.velocity_limits, dtype=torch.float32, device=device)
    name = torch.cuda.get_device_name(0) if device.startswith("cuda") else (platform.processor() or "cpu")
    print(f"task: {pathlib.Path(args.scene).stem} start -> goal, Panda, integrator, FK in the cost, no obstacles; "
          f"N = {n}, H = {h}, 1 update per step, {args.iterations} timed steps after {args.warmup}; device {device} "
          f"({name}), torch threads {torch.get_num_threads()}")  # fmt: skip

    def goal_distance(q: torch.Tensor) -> float:
        return float((fk(q[None])[0][0] - goal).norm())

    rows = []

    # -- pytorch-mppi --------------------------------------------------------------------------
    def peer_dynamics(state, action):
        return torch.cat([state[:, :nq] + cfg.dt * action, action], dim=1)

    def peer_cost(state, action):  # the same terms as PlannerCost, one step of N states
        q = state[:, :nq]
        position, rotation = fk(q)
        cost = weights.alpha_p * (position - goal).norm(dim=-1)
        cost = cost + weights.alpha_o * orientation_error(rotation, start_rotation[0])
        cost = cost + weights.alpha_limits * (torch.relu(q - upper) + torch.relu(lower - q)).sum(-1)
        return cost + weights.alpha_limits * torch.relu(action.abs() - velocity).sum(-1)

    peer = PeerMPPI(peer_dynamics, peer_cost, 2 * nq, cfg.init_std**2 * torch.eye(nq, device=device),
                    num_samples=n, horizon=h, device=device, lambda_=cfg.temperature, u_min=-velocity,
                    u_max=velocity)  # fmt: skip
    state = {"x": torch.cat([start, torch.zeros_like(start)])}

    def peer_apply(u):
        state["x"] = torch.cat([state["x"][:nq] + cfg.dt * u, u])

    peer_times = _timed_loop(
        lambda: peer.command(state["x"]), peer_apply, args.iterations, args.warmup, device
    )
    rows.append(("pytorch-mppi 0.9", "per-step rollout + cost", peer_times, goal_distance(state["x"][:nq])))

    # -- riskmppi MPPI ---------------------------------------------------------------------------
    def make_ours():
        rollout = IntegratorRollout(nq, cfg.dt, sample_count=n, horizon=h, device=device)
        cost = PlannerCost(weights, fk, goal, dof=nq, goal_rotation=start_rotation[0], lower=robot.lower,
                           upper=robot.upper, velocity_limit=velocity, device=device)  # fmt: skip
        mppi = MPPI(cfg, rollout, cost, velocity_limit=velocity)
        mppi.state.copy_(torch.cat([start, torch.zeros_like(start)]))
        return mppi

    mppi = make_ours()

    def ours_step():
        mppi.iterate()
        command = mppi.command.clone()
        mppi.shift()
        return command

    def ours_apply(u):
        mppi.state.copy_(torch.cat([mppi.state[:nq] + cfg.dt * u, u]))

    times = _timed_loop(ours_step, ours_apply, args.iterations, args.warmup, device)
    rows.append(("riskmppi MPPI", "batched (N, H)", times, goal_distance(mppi.state[:nq])))

    if device.startswith("cuda") and not args.no_graph:
        mppi = make_ours()
        stream = torch.cuda.Stream()
        stream.wait_stream(torch.cuda.current_stream())
        with torch.cuda.stream(stream):
            for _ in range(2):
                mppi.iterate()  # warm up outside the graph
        torch.cuda.current_stream().wait_stream(stream)
        mppi.reset()
        graph = torch.cuda.CUDAGraph()
        if hasattr(graph, "register_generator_state"):
            graph.register_generator_state(mppi.sampler.generator)
        with torch.cuda.graph(graph):
            mppi.iterate()

        def graph_step():
            graph.replay()
            command = mppi.command.clone()
            mppi.shift()
            return command

        times = _timed_loop(graph_step, ours_apply, args.iterations, args.warmup, device)
        rows.append(("riskmppi MPPI", "one CUDA graph", times, goal_distance(mppi.state[:nq])))

    # -- riskmppi full pipeline ------------------------------------------------------------------------
    if not args.no_pipeline:
        loop_cfg = ClosedLoopConfig(mppi=dataclasses.replace(cfg, graph=None), collision=CollisionConfig(term=args.collision),
                                    run=RunConfig(audit_draws=0, max_steps=args.warmup + args.iterations))  # fmt: skip
        loop = ClosedLoop(scene, loop_cfg, device=device)
        loop.run(max_steps=args.warmup)  # compiles the kernels
        result = loop.run(max_steps=args.iterations)
        step_ms = result.arrays["stage_ms"].sum(axis=1).tolist()
        what = f"{loop.collision} cost + gate, with obstacles"
        rows.append(("riskmppi full pipeline", what, step_ms, float(result.outcome["final_goal_distance_m"])))

    peer_median = statistics.median(peer_times)
    print(
        f"{'planner':<24} {'how':<34} {'median ms':>10} {'min ms':>8} {'Hz':>8} {'vs peer':>8} {'goal dist m':>12}"
    )
    for label, how, values, distance in rows:
        med = statistics.median(values)
        print(f"{label:<24} {how:<34} {med:10.2f} {min(values):8.2f} {1e3 / med:8.1f} {peer_median / med:7.2f}x "
              f"{distance:12.3f}")  # fmt: skip
    print(f"start goal distance {goal_distance(start):.3f} m; success radius {scene.goal_radius} m "
          f"(the full pipeline stops at the goal: its step count may be below --iterations); "
          f"numpy {np.__version__}, torch {torch.__version__}")  # fmt: skip


if __name__ == "__main__":
    exit_with_user_errors(main)

"""Host work of a control step outside MPPI: torch ops per step, and the end-effector positions.

    python benchmarks/loop_ops.py [--device cpu|cuda] [--steps 10] [--repeat 300]

With MPPI's iteration one CUDA graph and the next step's MPPI beside the gate (the CUDA
defaults), a control step's time is the host's: the gate and the loop's own small tensor work,
each op at least one kernel launch on CUDA. Part 1 counts the torch ops the closed loop dispatches
per step outside ``MPPI.optimize`` (a TorchDispatchMode over franka_hearts' own task, N = 50,
``--steps`` steps after two), with the ten lines of planner/ that dispatch most.

Part 2: each control step asks for end-effector positions three times outside MPPI and the certifier:
the observed state (M = 1, planner/loop/closed_loop.py), the stall check (M = 1,
planner/loop/select.py) and the viewer's shown rollouts (M = 8 x H = 120). The full call
(``WarpEndEffector.__call__``) also builds rotation matrices from quaternions, about 30 small
tensor ops, each a kernel launch on CUDA, which the host issues in series with the gate;
``WarpEndEffector.position`` skips them. For each M both ways, in one process, alternating:
torch ops dispatched per call (a TorchDispatchMode count: on CUDA each is at least one launch)
and the median time per call (synchronised), then the three calls of one step.

Part 3: the gate's float64 host FK (twice a gate step) and the NumPy FK at larger batches.
"""

from __future__ import annotations

import argparse
import collections
import os
import pathlib
import platform
import statistics
import traceback

import torch

from planner.errors import exit_with_user_errors
from planner.timing import timed_call

ROOT = pathlib.Path(__file__).resolve().parents[1]


def loop_ops(device: str, steps: int) -> None:
    """Part 1: torch ops per control step outside MPPI.optimize, and where they come from."""
    import scenes
    from planner.loop.closed_loop import ClosedLoop
    from planner.loop.config import ClosedLoopConfig, CollisionConfig, RunConfig
    from planner.mpc.mppi import MPPIConfig

    scene = scenes.load(ROOT / "scenes" / "franka_hearts.usda")
    cfg = ClosedLoopConfig(mppi=MPPIConfig(sample_count=50), collision=CollisionConfig(term="risk"),
                           run=RunConfig(max_steps=steps + 2, audit_draws=0, speculate=False))  # fmt: skip
    loop = ClosedLoop(scene, cfg, device=device)
    loop.run(max_steps=2)
    inside = [False]
    optimize = loop.mppi.optimize

    def counted_optimize(*args, **kwargs):
        inside[0] = True
        try:
            return optimize(*args, **kwargs)
        finally:
            inside[0] = False

    loop.mppi.optimize = counted_optimize
    ours = str(ROOT) + os.sep

    def where() -> str:
        frames = [f for f in traceback.extract_stack() if f.filename.startswith(ours)
                  and f.filename != __file__ and ".venv" not in f.filename]  # fmt: skip
        return (
            "?" if not frames else f"{frames[-1].filename[len(ours) :]}:{frames[-1].lineno} {frames[-1].name}"
        )

    with _DispatchCount(where, lambda: inside[0]) as count:
        result = loop.run(max_steps=steps)
    sources = count.sources
    taken = result.outcome["steps"]
    print(f"# torch ops per control step outside MPPI.optimize on {device}: "
          f"{sum(sources.values()) / taken:.1f} ({taken} steps of franka_hearts' own task, N = 50)")  # fmt: skip
    print("| ops per step | dispatched at |")
    print("| ---: | --- |")
    for where, count in sources.most_common(10):
        print(f"| {count / taken:.1f} | {where} |")
    print()


class _DispatchCount:
    """Counts the torch ops dispatched inside it; ``where(...)`` (optional) names each op's
    source, and ``skip()`` (optional) leaves ops out while it is true."""

    def __init__(self, where=None, skip=None):
        self.where, self.skip = where, skip or (lambda: False)
        self.sources: collections.Counter = collections.Counter()

    def __enter__(self):
        from torch.utils._python_dispatch import TorchDispatchMode

        counter = self

        class Mode(TorchDispatchMode):
            def __torch_dispatch__(self, func, types, args=(), kwargs=None):
                if not counter.skip():
                    counter.sources[counter.where() if counter.where else "all"] += 1
                return func(*args, **(kwargs or {}))

        self._mode = Mode()
        self._mode.__enter__()
        return self

    def __exit__(self, *exc):
        return self._mode.__exit__(*exc)


def _ops(function) -> int:
    """Torch ops that one call of ``function`` dispatches (each at least one launch on CUDA)."""
    with _DispatchCount() as count:
        function()
    return sum(count.sources.values())


def _median_ms(function, repeat: int, device: str) -> float:
    return statistics.median(timed_call(function, device)[1] for _ in range(repeat))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--repeat", type=int, default=300)
    parser.add_argument("--horizon", type=int, default=15)
    parser.add_argument("--steps", type=int, default=10)
    args = parser.parse_args()

    from planner.costs.terms import WarpEndEffector
    from planner.device import resolve_device
    from scenes.robots import load_robot

    device = resolve_device(args.device)
    cuda = device.startswith("cuda")
    torch.set_num_threads(1)
    loop_ops(device, args.steps)
    robot = load_robot("panda")
    fk = WarpEndEffector(robot, device=device)
    name = torch.cuda.get_device_name(0) if cuda else (platform.processor() or "cpu")
    print(f"# end-effector positions per control step on {device} ({name}), median of {args.repeat} calls")
    print("| M | call | torch ops per call | ms per call |")
    print("| ---: | --- | ---: | ---: |")
    per_step = {"full": [0, 0.0], "position": [0, 0.0]}
    generator = torch.Generator().manual_seed(0)
    for count, calls in ((1, 2), (8 * args.horizon, 1)):
        lower, upper = torch.as_tensor(robot.lower), torch.as_tensor(robot.upper)
        q = (lower + (upper - lower) * torch.rand(count, robot.nq, generator=generator)).float().to(device)
        ways = {"full": lambda q=q: fk(q)[0], "position": lambda q=q: fk.position(q)}
        for way in ways.values():  # warm-up: kernels load, buffers for this M
            way()
        ms = {k: [] for k in ways}
        for _ in range(3):  # alternating rounds
            for key, way in ways.items():
                ms[key].append(_median_ms(way, args.repeat // 3, device))
        for key, way in ways.items():
            ops, median = _ops(way), statistics.median(ms[key])
            per_step[key][0] += calls * ops
            per_step[key][1] += calls * median
            print(f"| {count} | {key} | {ops} | {median:.3f} |")
    full, position = per_step["full"], per_step["position"]
    print(f"| per step (2 x M = 1, 1 x M = {8 * args.horizon}) | full | {full[0]} | {full[1]:.3f} |")
    print(
        f"| per step | position | {position[0]} | {position[1]:.3f} ({full[1] / max(position[1], 1e-9):.2f}x) |"
    )
    host_fk(robot, args.repeat)


def host_fk(robot, repeat: int) -> None:
    """Part 3: the gate's float64 host FK (``KinematicChain.forward_numpy`` through
    ``LinkEllipsoids.nominal``, twice a gate step) and the NumPy FK at batch sizes the viewer and
    the task generator use; run it against two versions of the code to compare them."""
    import numpy as np

    from planner.safety.link_ellipsoids import LinkEllipsoids

    chain = robot.kinematic_chain()
    links = LinkEllipsoids(robot, (1, 1), "cpu")
    rng = np.random.default_rng(0)
    print()
    print(f"# the host's float64 FK, best of 3 rounds of {repeat} calls")
    print("| call | batch | us per call |")
    print("| --- | ---: | ---: |")
    rows = [("LinkEllipsoids.nominal", (robot.nq,), lambda q: links.nominal(q), repeat)]
    rows += [("forward_numpy", shape, chain.forward_numpy, max(repeat // max(shape[0] // 20, 1), 5))
             for shape in ((robot.nq,), (120, robot.nq), (1000, robot.nq))]  # fmt: skip
    for name, shape, function, count in rows:
        q = rng.uniform(robot.lower, robot.upper, size=shape)
        best = min(_median_ms(lambda q=q, f=function: f(q), count, "cpu") for _ in range(3))
        print(f"| {name} | {shape[0] if len(shape) == 2 else 1} | {1000.0 * best:.1f} |")


if __name__ == "__main__":
    exit_with_user_errors(main)

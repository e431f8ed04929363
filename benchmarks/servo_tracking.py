"""How closely Newton's joint servo follows a velocity command, per robot (the ``newton`` rollout's
and simulator's model error; planner/dynamics/newton_arm.py).

    python benchmarks/servo_tracking.py [ROBOT ...] [--speed 0.5] [--stiffness 100 --damping 10]

ROBOT: ``panda``, ``ur5e`` or a URDF path (default: panda ur5e). Every joint starts mid-range
(limits clipped to +-2 rad) at rest and is commanded ``--speed`` rad/s together for 1 s at the
planner's dt = 0.02 s and 4 substeps; the table gives max_j |q_j - (q0_j + t u)| at 0.1, 0.5 and
1 s and the joint that lags most at 1 s. The servo's gains are the same for every arm, so its
lag and ringing depend on the arm's inertia: with a user's URDF this says how far a ``newton``
rollout's prediction is from the commanded motion (the integrator's) before any noise. Gains far above the default diverge at 4 substeps (the
solver is explicit; the table then reads nan).
"""

from __future__ import annotations

import argparse
import math
import platform

import numpy as np
import torch
import warp as wp

from planner.dynamics.newton_arm import NewtonArm
from planner.errors import InputError
from scenes.errors import SceneError
from scenes.robots import load_robot


def tracking(robot, speed: float, stiffness: float, damping: float, dt: float = 0.02, seconds: float = 1.0):
    """(lag at 0.1 s, 0.5 s, 1 s [rad], name of the joint lagging most at 1 s)."""
    arm = NewtonArm(robot, 1, dt, device="cpu", stiffness=stiffness, damping=damping)
    q0 = torch.tensor(0.5 * (np.clip(robot.lower, -2, 2) + np.clip(robot.upper, -2, 2)), dtype=torch.float32)
    arm.reset(q0[None])
    u = torch.full((1, robot.nq), float(speed))
    lags, steps = {}, int(round(seconds / dt))
    for k in range(1, steps + 1):
        arm.step(u)
        error = (arm.q[0] - (q0 + k * dt * u[0])).abs()
        for t in (0.1, 0.5, seconds):
            if k == int(round(t / dt)):
                lags[t] = float(error.max()) if torch.isfinite(error).all() else math.nan
        if k == steps:
            worst = robot.joint_names[int(error.nan_to_num(math.inf).argmax())]
    return lags[0.1], lags[0.5], lags[seconds], worst


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("robots", nargs="*", default=["panda", "ur5e"])
    parser.add_argument("--speed", type=float, default=0.5, help="commanded joint speed [rad/s]")
    parser.add_argument("--stiffness", type=float, nargs="+", default=[100.0], help="servo ke [Nm/rad]")
    parser.add_argument("--damping", type=float, nargs="+", default=[10.0], help="servo kd [Nms/rad]")
    args = parser.parse_args()
    if len(args.stiffness) != len(args.damping):
        parser.error("--stiffness and --damping take as many values")
    if not math.isfinite(args.speed) or args.speed == 0:
        parser.error(f"--speed must be a finite, non-zero joint speed [rad/s], got {args.speed}")
    if not all(math.isfinite(v) and v > 0 for v in [*args.stiffness, *args.damping]):
        parser.error("--stiffness and --damping must be finite and > 0")
    wp.config.quiet = True
    print(
        f"# servo tracking, Warp CPU, {platform.processor() or platform.machine()}, speed {args.speed} rad/s"
    )
    print(
        "| robot | joints | ke | kd | lag 0.1 s [rad] | lag 0.5 s [rad] | lag 1 s [rad] | most lag at 1 s |"
    )
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |")
    for name in args.robots:
        try:
            robot = load_robot(name)
        except (SceneError, InputError) as error:
            parser.error(f"robot {name}: {error}")
        for ke, kd in zip(args.stiffness, args.damping):
            a, b, c, worst = tracking(robot, args.speed, ke, kd)
            print(f"| {robot.name} | {robot.nq} | {ke:g} | {kd:g} | {a:.4f} | {b:.4f} | {c:.4f} | {worst} |")


if __name__ == "__main__":
    main()

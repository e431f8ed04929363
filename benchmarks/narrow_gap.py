"""The narrowest franka_hearts gap the certified hand allows (issue 11's narrow-space variant).

    python benchmarks/narrow_gap.py [--scene scenes/franka_hearts.usda] [--samples 64] [--clearance 0.02]

1. Run the scene's own task (gate on, N = --samples) and take the configuration at which the end
   effector crosses the hearts' plane (x of the hearts' origins): the pose of the arm between them.
2. Bisect the hearts' offset s (they sit at y = +-s, mirror images as in the scene) for the
   smallest s at which the hold ellipsoids of every link at that configuration (the one-step noise
   set at Delta_ell, planner/loop/park.py) are certified against both hearts at Delta_o: the
   hearts as close as the certified hand allows.
3. Print s_min, the gap, and the offset s_min + --clearance of the shipped narrow scene
   (scenes/franka_hearts_narrow.usda).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import pathlib
import sys

from planner.errors import exit_with_user_errors

ROOT = pathlib.Path(__file__).resolve().parents[1]


def shifted(scene, offset: float):
    """A copy of ``scene`` with its two hearts at y = +-offset [m] (signs as in the scene)."""
    moved = copy.copy(scene)
    moved.obstacles = []
    for obstacle in scene.obstacles:
        pose = obstacle.local_to_world.copy()
        pose[1, 3] = offset if pose[1, 3] > 0 else -offset
        # a new obstacle: its cached world-to-local transform must not survive the move
        moved.obstacles.append(dataclasses.replace(obstacle, local_to_world=pose))
    return moved


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default=str(ROOT / "scenes" / "franka_hearts.usda"))
    parser.add_argument("--samples", type=int, default=64)
    parser.add_argument("--clearance", type=float, default=0.02, help="added to the minimal offset [m]")
    args = parser.parse_args(argv)

    import numpy as np

    import scenes
    from planner.loop.closed_loop import ClosedLoop
    from planner.loop.config import ClosedLoopConfig, RunConfig
    from planner.mpc.mppi import MPPIConfig
    from planner.safety.adapter import scene_certifier

    scene = scenes.load(args.scene)
    loop = ClosedLoop(
        scene,
        ClosedLoopConfig(
            mppi=MPPIConfig(sample_count=args.samples), run=RunConfig(max_steps=120, audit_draws=0)
        ),
    )
    result = loop.run()
    a = result.arrays
    hearts_x = float(scene.obstacles[0].local_to_world[0, 3])
    crossing = int(np.argmin(np.abs(a["ee"][:, 0] - hearts_x)))
    q = a["q_true"][crossing]
    hold = loop.hold_model.at(q, loop.gate.links)
    delta_o = loop.budget.delta_o
    print(f"run: success {result.outcome['success']} in {result.outcome['steps']} steps; crossing at step "
          f"{crossing}, end effector {np.round(a['ee'][crossing], 3).tolist()} m")  # fmt: skip

    def certified(offset: float) -> bool:
        certify = scene_certifier(shifted(scene, offset), use_sos=False)
        return all(v == "certified" for v in certify(hold.centres, hold.axes, None, delta_o))

    low, high = 0.05, float(abs(scene.obstacles[0].local_to_world[1, 3]))
    if not certified(high):
        print(
            f"error: the crossing pose is not certified even at the scene's offset {high} m", file=sys.stderr
        )
        return 1
    while high - low > 5e-4:
        middle = 0.5 * (low + high)
        low, high = (low, middle) if certified(middle) else (middle, high)
    narrow = high + args.clearance
    print(f"hearts' offset: scene {abs(scene.obstacles[0].local_to_world[1, 3]):.3f} m, smallest certified "
          f"{high:.4f} m (gap between the origins {2 * high:.4f} m), narrow scene +-{narrow:.3f} m "
          f"(+{args.clearance} m)")  # fmt: skip
    return 0


if __name__ == "__main__":
    exit_with_user_errors(main)

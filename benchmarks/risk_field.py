"""Points per second of the Warp risk field (P1, P2, Cantelli bound, safety) on franka_hearts.

    python benchmarks/risk_field.py [--device cpu|cuda] [--points 10000 100000 1000000] [--repeat 5]

Prints one table row per batch size, after a warm-up launch (kernel compile excluded), and the
NumPy float64 reference for comparison on the smallest batch.
"""

from __future__ import annotations

import argparse
import pathlib
import platform
import time

import numpy as np

from planner.errors import exit_with_user_errors
from planner.timing import best_time_ms

ROOT = pathlib.Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--points", type=int, nargs="+", default=[10_000, 100_000, 1_000_000])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--scene", default=str(ROOT / "scenes" / "franka_hearts.usda"))
    args = parser.parse_args()

    import warp as wp

    import scenes
    from kernels.risk_field import RiskField, risk_polynomials
    from planner.device import resolve_device

    device = resolve_device(args.device)
    scene = scenes.load(args.scene)
    capacity = max(args.points)
    field = RiskField(
        [risk_polynomials(ob) for ob in scene.obstacles],
        np.array([ob.world_to_local for ob in scene.obstacles]),
        capacity,
        device,
    )
    rng = np.random.default_rng(0)
    pts = rng.uniform([0.1, -0.7, 0.0], [0.9, 0.7, 0.9], (capacity, 3))
    points = wp.array(pts, dtype=wp.vec3d, device=device)
    field.launch(points, 16, scene.delta)  # compile + warm up
    wp.synchronize_device(device)

    name = wp.get_device(device).name
    print(
        f"risk field of {pathlib.Path(args.scene).name}: {len(scene.obstacles)} obstacles, "
        f"P1 degree {max(o.second_moment_polynomial.degree for o in scene.obstacles)}, device {device} ({name}), "
        f"host {platform.processor() or platform.machine()}"
    )
    print(f"{'points':>10} {'ms / launch':>12} {'points / s':>14}")
    for n in args.points:
        best = 1e-3 * best_time_ms(lambda n=n: field.launch(points, n, scene.delta), args.repeat, device)
        print(f"{n:>10} {best * 1e3:>12.3f} {n / best:>14.3e}")
    n = min(args.points)
    t0 = time.perf_counter()
    scene.risk(pts[:n])
    ref = time.perf_counter() - t0
    print(f"NumPy float64 reference, {n} points: {ref * 1e3:.1f} ms ({n / ref:.3e} points / s)")


if __name__ == "__main__":
    exit_with_user_errors(main)

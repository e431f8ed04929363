"""Seconds of ``riskmppi fit`` on synthetic point clouds, for one or more checkouts side by side
(the same interpreter, alternating runs, best of R):

    python benchmarks/fit_cloud.py [ROOT ...] [--repeat R] [--points N]

ROOT: a checkout of this repository (default: this one), e.g. ``git worktree add /tmp/before
HEAD~1``. The clouds (written once, to a temporary folder): a forearm, a capsule of radius 4 cm
and length 30 cm sampled uniformly at N points, without noise (all points on the hull) and with
1.5 mm of noise; and two noisy forearms 20 cm apart (2 N points: two pieces). Each is fitted at degree 4 (pose std 5 mm) as ``python -m planner.cli fit``
with ROOT first on PYTHONPATH; the table gives each checkout's best wall time and the fit's worst
Hausdorff distance (the same scan, so the same fit is expected of every version).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

import numpy as np
from cli_startup import best_row, checkouts, header  # beside this file

ROOT = pathlib.Path(__file__).resolve().parents[1]


def capsule(rng: np.random.Generator, count: int, centre, noise: float = 0.0015) -> np.ndarray:
    """(count, 3) points uniform on the surface of a capsule along x (radius 0.04 m, cylinder
    0.3 m long, hemispherical caps), with ``noise`` [m]: a forearm as a depth camera sees it. Without
    noise every point is on the convex hull: the most hull tetrahedra to bound, the slow case."""
    radius, length = 0.04, 0.3
    on_cylinder = rng.random(count) < length / (length + 2 * radius)  # area shares: 2 pi r L : 4 pi r^2
    t = rng.uniform(-length / 2, length / 2, count)
    angle = rng.uniform(0, 2 * np.pi, count)
    points = np.stack([t, radius * np.cos(angle), radius * np.sin(angle)], 1)
    caps = rng.normal(size=(count, 3))
    caps = radius * caps / np.linalg.norm(caps, axis=1, keepdims=True)
    caps[:, 0] += np.sign(caps[:, 0]) * length / 2
    points = np.where(on_cylinder[:, None], points, caps)
    return points + rng.normal(0.0, noise, points.shape) + np.asarray(centre)


def write_ply(path: pathlib.Path, points: np.ndarray) -> None:
    header = f"ply\nformat ascii 1.0\nelement vertex {len(points)}\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    path.write_text(header + "\n".join(f"{x:.6f} {y:.6f} {z:.6f}" for x, y, z in points) + "\n")


def fit_seconds(root: pathlib.Path, scan: pathlib.Path, out: pathlib.Path) -> tuple[float, float]:
    env = {**os.environ, "PYTHONPATH": f"{root}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    argv = ["fit", str(scan), "--degree", "4", "--pose-std", "0.005", "--translate", "0.6,0,0.4",
            "--out", str(out), "--json"]  # fmt: skip
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "planner.cli", *argv], cwd=root, env=env, capture_output=True)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"{root}: riskmppi {' '.join(argv)} exited {done.returncode}: {done.stderr.decode()[-300:]}")
    report = json.loads(done.stdout)
    return wall, max(p["hausdorff_m"] for p in report["parts"])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("roots", nargs="*", type=pathlib.Path, default=[ROOT])
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--points", type=int, default=10_000)
    args = parser.parse_args()
    roots = checkouts(args.roots)
    if args.repeat < 1 or args.points < 100:
        raise SystemExit("--repeat must be >= 1 and --points >= 100")
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        clouds = {
            f"one forearm, no noise ({args.points} points)": capsule(rng, args.points, (0, 0, 0), noise=0.0),
            f"one forearm ({args.points} points)": capsule(rng, args.points, (0, 0, 0)),
            f"two forearms ({2 * args.points} points)": np.concatenate(
                [capsule(rng, args.points, (0, -0.1, 0)), capsule(rng, args.points, (0, 0.1, 0))]
            ),
        }
        print(f"best of {args.repeat} runs, seconds (worst Hausdorff distance, mm); {sys.executable}")
        header(roots, "cloud")
        for j, (name, points) in enumerate(clouds.items()):
            scan = tmp / f"cloud{j}.ply"
            write_ply(scan, points)
            best_row(name, roots, args.repeat, lambda r, scan=scan: fit_seconds(r, scan, tmp / "out.usda"),
                     shown=lambda best: f"{best[0]:.1f} ({1000 * best[1]:.1f})")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

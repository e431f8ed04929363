"""Scan fitting (``riskmppi fit``): time and over-approximation per degree on the test meshes.

    python benchmarks/fit.py [--degrees 2 4 6 8] [--meshes torus box_with_hole ...] [--pose-std 0.01]
                             [--split-degree 4]

For each mesh of tests/scan_meshes.py and each degree: one polynomial (no split), both fits
(gradient-one least squares, Christoffel function), the one kept, its one-sided Hausdorff
distance of the zero set to the scan [mm], volume ratio (closed meshes), certified margin [mm]
and the wall time [s]. Then the same at --split-degree with the k-means split allowed (<= 4 parts).
"""

from __future__ import annotations

import argparse
import importlib.util
import pathlib
import platform
import tempfile
import time

from planner.errors import exit_with_user_errors

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _scan_meshes():
    """tests/scan_meshes.py (the test meshes), loaded from its file: tests/ is not an installed package."""
    spec = importlib.util.spec_from_file_location("scan_meshes", ROOT / "tests" / "scan_meshes.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _mm(value) -> str:
    return "inf" if value is None or value == float("inf") else f"{1000 * value:.1f}"


def main() -> None:
    from scenes.fitting import FitConfig, fit_scan
    from scenes.scan import read_scan

    scan_meshes = _scan_meshes()

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--degrees", type=int, nargs="+", default=[2, 4, 6, 8])
    parser.add_argument(
        "--meshes", nargs="+", default=list(scan_meshes.SCANS), choices=list(scan_meshes.SCANS)
    )
    parser.add_argument("--pose-std", type=float, default=0.01)
    parser.add_argument("--split-degree", type=int, default=4)
    args = parser.parse_args()

    print(
        f"# {platform.processor() or platform.machine()}, {platform.python_version()}, pose std {args.pose_std} m"
    )
    print(
        "mesh           D  kept          Hausdorff mm (g1 / chr)   vol ratio (g1 / chr)   margin mm   time s"
    )
    with tempfile.TemporaryDirectory() as tmp:
        scans = {}
        for name in args.meshes:
            path = pathlib.Path(tmp) / f"{name}.ply"
            scan_meshes.write(path, *scan_meshes.SCANS[name]())
            scans[name] = read_scan(path)
        for name, scan in scans.items():
            for degree in args.degrees:
                t0 = time.perf_counter()
                fit = fit_scan(scan, FitConfig(degree=degree, pose_std=args.pose_std, max_parts=1))
                seconds = time.perf_counter() - t0
                part = fit.report["parts"][0]
                g1, ch = part["compared"]["gradient-one"], part["compared"]["christoffel"]

                def ratio(c):
                    return "-" if c["volume_ratio"] is None else f"{c['volume_ratio']:.2f}"

                flag = lambda c: "" if c["bounded_far"] else "*"  # noqa: E731
                print(
                    f"{name:14s} {degree}  {part['method']:12s}  "
                    f"{_mm(g1['hausdorff_m']) + flag(g1):>8s} / {_mm(ch['hausdorff_m']) + flag(ch):<8s}       "
                    f"{ratio(g1):>5s} / {ratio(ch):<5s}          {1000 * part['margin_m']:6.2f}   {seconds:6.1f}"
                )
        print(f"\nsplit allowed (<= 4 parts), degree {args.split_degree}")
        print("mesh           parts  worst Hausdorff mm per tried part count          time s")
        for name, scan in scans.items():
            t0 = time.perf_counter()
            fit = fit_scan(scan, FitConfig(degree=args.split_degree, pose_std=args.pose_std, max_parts=4))
            seconds = time.perf_counter() - t0
            tried = ", ".join(f"{t['parts']}: {_mm(t['hausdorff_m'])}" for t in fit.report["tried"])
            print(f"{name:14s} {len(fit.parts):5d}  {tried:46s}  {seconds:6.1f}")
    print(
        "\n* = the mean obstacle has a second component within 10 radii (sampled); auto keeps it only if both do"
    )


if __name__ == "__main__":
    exit_with_user_errors(main)

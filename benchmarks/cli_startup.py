"""Seconds from starting ``riskmppi`` to its exit for commands that do little work, for one or
more checkouts side by side (the same interpreter, alternating runs, best of R):

    python benchmarks/cli_startup.py [ROOT ...] [--repeat R]

ROOT: a checkout of this repository (default: this one); e.g. an older commit's
``git worktree add /tmp/before HEAD~1``. Each run is ``python -m planner.cli ...`` with ROOT
first on PYTHONPATH, in ROOT. The commands: the command list, a scene summary, a certification of
one ellipsoid on the shipped hearts, a fit's help and a plan's help.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]

COMMANDS = {
    "--help": ["--help"],
    "scene": ["scene", "scenes/franka_hearts.usda"],
    "certify": ["certify", "scenes/franka_hearts.usda", "--ellipsoid", "0.5,0,0.1,0.05,0.05,0.05"],
    "fit --help": ["fit", "--help"],
    "plan --help": ["plan", "--help"],
}


def seconds(root: pathlib.Path, argv: list[str]) -> float:
    env = {**os.environ, "PYTHONPATH": f"{root}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    t0 = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-m", "planner.cli", *argv], cwd=root, env=env, capture_output=True
    )
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(
            f"{root}: riskmppi {' '.join(argv)} exited {done.returncode}: {done.stderr.decode()[-300:]}"
        )
    return wall


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("roots", nargs="*", type=pathlib.Path, default=[ROOT])
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    roots = [r.resolve() for r in args.roots]
    for r in roots:
        if not (r / "planner" / "cli.py").is_file():
            raise SystemExit(f"{r}: not a checkout of this repository (no planner/cli.py)")
    if args.repeat < 1:
        raise SystemExit(f"--repeat {args.repeat}: expected at least 1")
    print(f"best of {args.repeat} runs, seconds; {sys.executable}")
    print(
        "| command | "
        + " | ".join(str(r) for r in roots)
        + (" | ratio first / last |" if len(roots) > 1 else " |")
    )
    print("| --- |" + " ---: |" * (len(roots) + (len(roots) > 1)))
    for name, argv in COMMANDS.items():
        best = {r: float("inf") for r in roots}
        for _ in range(args.repeat):
            for r in roots:  # alternating: a busy moment slows both
                best[r] = min(best[r], seconds(r, argv))
        cells = [f"{best[r]:.2f}" for r in roots]
        if len(roots) > 1:
            cells.append(f"{best[roots[0]] / best[roots[-1]]:.1f}")
        print(f"| {name} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

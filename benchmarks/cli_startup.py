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


def checkouts(roots: list[pathlib.Path]) -> list[pathlib.Path]:
    """The ROOT arguments, resolved; each must be a checkout of this repository."""
    roots = [r.resolve() for r in roots]
    for r in roots:
        if not (r / "planner" / "cli.py").is_file():
            raise SystemExit(f"{r}: not a checkout of this repository (no planner/cli.py)")
    return roots


def header(roots: list[pathlib.Path], first: str) -> None:
    """The table's head: ``first``, a column per checkout, and the ratio where there are several."""
    print(f"| {first} | " + " | ".join(str(r) for r in roots) + (" | ratio first / last |" if len(roots) > 1 else " |"))
    print("| --- |" + " ---: |" * (len(roots) + (len(roots) > 1)))


def best_row(name: str, roots: list[pathlib.Path], repeat: int, measure, shown=lambda best: f"{best:.2f}") -> None:
    """One table row: the least of ``repeat`` rounds of ``measure(root)`` per checkout, the rounds
    alternating between the checkouts (a busy moment slows all of them), and first / last."""
    best = {r: None for r in roots}
    for _ in range(repeat):
        for r in roots:
            value = measure(r)
            best[r] = value if best[r] is None else min(best[r], value)
    cells = [shown(best[r]) for r in roots]
    if len(roots) > 1:
        first, last = (best[r][0] if isinstance(best[r], tuple) else best[r] for r in (roots[0], roots[-1]))
        cells.append(f"{first / last:.1f}")
    print(f"| {name} | " + " | ".join(cells) + " |")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("roots", nargs="*", type=pathlib.Path, default=[ROOT])
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    roots = checkouts(args.roots)
    if args.repeat < 1:
        raise SystemExit(f"--repeat {args.repeat}: expected at least 1")
    print(f"best of {args.repeat} runs, seconds; {sys.executable}")
    header(roots, "command")
    for name, argv in COMMANDS.items():
        best_row(name, roots, args.repeat, lambda r, argv=argv: seconds(r, argv))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

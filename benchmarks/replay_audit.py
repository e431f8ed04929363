"""Replay a sample of the committed CPU records at the current code and say, per results file and
commit, whether the outcomes are the records' (``riskmppi experiment SPEC --replay ID``).

    python benchmarks/replay_audit.py experiments/results/table3_cpu.jsonl ... [--per-group 2]

Per (experiment, commit) group of a file's CPU records (reused copies aside), ``--per-group`` runs
are drawn (seed 0) from the quickest quarter (steps x N) and replayed in one ``--replay`` call;
each line prints the group and the command's verdicts ("the same outcome as the record ..." or
"differs from the record ... in FIELDS"). GPU records are left out: on the CPU the collision term
is ``risk``, not ``both``, so a CPU replay is not the same run.
"""

from __future__ import annotations

import argparse
import collections
import pathlib
import random
import subprocess
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from planner.errors import InputError  # noqa: E402
from planner.experiments.spec import machine_kind, read_results  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("results", nargs="+", help="results files (.jsonl)")
    parser.add_argument("--per-group", type=int, default=2, help="runs replayed per (experiment, commit)")
    args = parser.parse_args(argv)
    missing = [f for f in args.results if not pathlib.Path(f).is_file()]
    if missing or args.per_group < 1:
        print(f"replay_audit: {'no such file: ' + ', '.join(missing) if missing else '--per-group must be >= 1'}",
              file=sys.stderr)  # fmt: skip
        return 2
    rng = random.Random(0)
    out_dir = tempfile.mkdtemp(prefix="replay_audit_")
    for path in args.results:
        try:
            records = read_results(path)
        except InputError as error:
            print(f"replay_audit: {error}", file=sys.stderr)
            return 2
        groups = collections.defaultdict(list)
        for r in records:
            name = r.get("experiment", {}).get("name")
            if machine_kind(r) == "CPU" and "reused_from" not in r and name:
                groups[(name, str(r.get("commit", "unknown"))[:7])].append(r)
        for (name, commit), group in sorted(groups.items()):
            quick = sorted(group, key=lambda r: r["outcome"]["steps"] * r["samples"])[
                : max(1, len(group) // 4)
            ]
            chosen = rng.sample(quick, min(args.per_group, len(quick)))
            command = [sys.executable, "-m", "planner.cli", "experiment", str(ROOT / f"experiments/specs/{name}.toml"),
                       "--device", "cpu", "--threads", "1", "--results", path, "--out", out_dir,
                       *[a for r in chosen for a in ("--replay", r["id"])]]  # fmt: skip
            done = subprocess.run(command, capture_output=True, text=True)
            verdicts = [line.strip() for line in done.stdout.splitlines() if line.startswith("  ")]
            error = f" (exit {done.returncode}: {done.stderr.strip()[-200:]})" if done.returncode else ""
            print(f"{pathlib.Path(path).name} {name} {commit}: {' | '.join(verdicts)}{error}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

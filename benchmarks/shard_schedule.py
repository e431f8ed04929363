"""How many time-limited calls a grid's pending runs need, by how the shards pick their runs: a
model from the recorded run walls, not a measurement.

    python benchmarks/shard_schedule.py [--spec experiments/specs/table5.toml] [--dynamics newton]
                                        [--machine "NVIDIA H200"] [--shards 17] [--limit 530]

Each pending run is taken to last its ``WallEstimate`` (the median ``run_wall_s`` of recorded runs
like it on ``--machine``, recorded under the same sharing of the card; unknown: ``--unknown`` s).
Per call, every shard runs its runs one after another for ``--limit`` seconds. Rows:

- grid, cut: ``--shard I/N`` (a fixed part of the grid), runs in grid order, a run past the
  limit is cut off and lost whole (gpu_session.sh before f5876a3);
- pending, --deadline: ``--shard-pending I/N --deadline``: the runs still pending, longest
  expected first, dealt round; a run that would not end by the limit is not started.

What it leaves out: a card shared by fewer processes runs each faster (at the end of a call, or
in the last calls), runs vary around their medians, and the call's start-up and warm-up.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from planner.commands import positive_int, positive_seconds  # noqa: E402
from planner.errors import InputError, exit_with_user_errors  # noqa: E402
from planner.experiments.spec import (  # noqa: E402
    WallEstimate,
    expand_runs,
    load_spec,
    machine_kind,
    pending_runs,
    read_results,
)


def simulate(grid, pending, estimate, shards: int, limit: float, unknown: float, pending_split: bool):
    """Runs finished per call until none is left (at most 50 calls)."""
    wall = lambda run: estimate(run) or unknown  # noqa: E731
    left, per_call = list(pending), []
    while left and len(per_call) < 50:
        ids = {r["id"] for r in left}
        if pending_split:
            ordered = estimate.longest_first(left)  # as riskmppi experiment --deadline deals them
            parts = [ordered[i::shards] for i in range(shards)]
        else:
            parts = [[r for r in grid[i::shards] if r["id"] in ids] for i in range(shards)]
        finished = set()
        for part in parts:
            t = 0.0
            for run in part:
                if pending_split and t + wall(run) > limit:
                    continue  # --deadline: not started
                if t >= limit:
                    break
                t += wall(run)
                if t <= limit:
                    finished.add(run["id"])
        if not finished:
            raise InputError(f"no run ends within --limit {limit:g} s")
        per_call.append(len(finished))
        left = [r for r in left if r["id"] not in finished]
    return per_call


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--spec", type=pathlib.Path, default=ROOT / "experiments" / "specs" / "table5.toml")
    parser.add_argument("--results", type=pathlib.Path, action="append", default=None,
                        help="results files (default experiments/results/<spec name>.jsonl)")  # fmt: skip
    parser.add_argument("--dynamics", default="newton")
    parser.add_argument("--machine", default="NVIDIA H200", help="a card's name, or CPU")
    parser.add_argument("--shards", type=positive_int, default=17)
    parser.add_argument(
        "--limit", type=positive_seconds, default=530.0, help="seconds of shard time per call"
    )
    parser.add_argument(
        "--unknown", type=positive_seconds, default=120.0, help="seconds for a run with no estimate"
    )
    args = parser.parse_args(argv)
    spec = load_spec(args.spec)
    paths = args.results or [ROOT / "experiments" / "results" / f"{spec.name}.jsonl"]
    for path in paths:
        if not pathlib.Path(path).is_file():
            raise InputError(f"--results {path}: no such results file")
    records = [r for p in paths for r in read_results(p)]
    mine = [r for r in records if machine_kind(r) == args.machine and r.get("dynamics") == args.dynamics]
    # the tasks as the records drew them (a run's id and task define it; drawing them anew would
    # check every start's hold certificate)
    drawn: dict[str, dict[int, dict]] = {s: {} for s in spec.task_sets}
    for r in records:
        if r.get("task_set") in drawn and "start" in r:
            drawn[r["task_set"]].setdefault(
                r["task"], {"index": r["task"], "start": r["start"], "goal_position": r["goal_position"]}
            )
    tasks = {s: [by_task[k] for k in sorted(by_task)] for s, by_task in drawn.items()}
    grid = [r for r in expand_runs(spec, tasks, "cuda") if r["dynamics"] == args.dynamics]
    pending = pending_runs(grid, mine)
    estimate = WallEstimate(records, args.machine)
    known = sum(estimate(r) is not None for r in pending)
    print(f"{spec.name}, {args.dynamics} on {args.machine}: {len(grid)} runs in the grid, {len(pending)} pending "
          f"({known} with an estimate), {args.shards} shards, {args.limit:g} s a call (a model)")  # fmt: skip
    print("| shards pick | calls | runs finished per call |")
    print("| --- | ---: | --- |")
    for name, split in (("grid, cut at the limit", False), ("pending, --deadline", True)):
        per_call = simulate(grid, pending, estimate, args.shards, args.limit, args.unknown, split)
        print(f"| {name} | {len(per_call)} | {', '.join(map(str, per_call))} |")
    return 0


if __name__ == "__main__":
    exit_with_user_errors(main)

"""One table from the task protocol's JSON files of a run split into units (``--only`` subsets,
parallel processes: ``bash benchmarks/gpu_session.sh units``).

    python benchmarks/merge_tasks.py RUNS.json [RUNS.json ...] [--plot OUT.png]

Runs are grouped by scene (the file's ``scene``) and dynamics; each group gets the row of
``benchmarks/tasks.py`` (success, TTG, holds, stalls, tube exits, uncertified commands, audit),
its failed tasks and its steps per second of wall time. Files of one group must agree on N, H and
the step budget (an InputError names the first that does not); a (task, run) met twice is an
error too (two units overlapped).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from tasks import _fmt, print_table, summarise  # noqa: E402  (benchmarks/tasks.py)

from planner.errors import InputError, exit_with_user_errors  # noqa: E402

SETTINGS = ("samples", "horizon", "max_steps", "collision", "hardware")
#: what a run record and its outcome must hold for the table (benchmarks/tasks.py's summarise)
RUN_KEYS = ("dynamics", "task", "run", "outcome")
OUTCOME_KEYS = ("success", "steps", "time_to_goal_s", "path_length_m", "certification_failures", "fallbacks",
                "uncertified_fallbacks", "audit", "replan_hz")  # fmt: skip


def _check_run(path: str, number: int, run) -> None:
    """InputError naming the file and the run when a record lacks what the table needs."""
    missing = [k for k in RUN_KEYS if not isinstance(run, dict) or k not in run]
    if not missing and isinstance(run["outcome"], dict):
        missing = [f"outcome.{k}" for k in OUTCOME_KEYS if k not in run["outcome"]]
        if not missing and not isinstance(run["outcome"]["audit"], dict):
            missing = ["outcome.audit.collision_frequency"]
    elif not missing:
        missing = ["outcome (an object)"]
    if missing:
        raise InputError(
            f"{path}: run {number} lacks {', '.join(missing)} (not a benchmarks/tasks.py run record)"
        )


def merge(paths: list[str]) -> dict[tuple[str, str], dict]:
    """{(scene stem, dynamics): {"settings": ..., "runs": [run dicts], "files": [...]}}."""
    groups: dict[tuple[str, str], dict] = {}
    for path in paths:
        try:
            document = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as error:
            raise InputError(f"{path}: not a benchmarks/tasks.py JSON file ({error})") from None
        if not isinstance(document, dict) or "runs" not in document or "scene" not in document:
            raise InputError(f"{path}: not a benchmarks/tasks.py JSON file (no 'scene' and 'runs')")
        settings = {k: document.get(k) for k in SETTINGS}
        if not isinstance(document["runs"], list):
            raise InputError(f"{path}: 'runs' is not a list of run records")
        for number, run in enumerate(document["runs"]):
            _check_run(path, number, run)
            key = (Path(document["scene"]).stem, run["dynamics"])
            group = groups.setdefault(key, {"settings": settings, "runs": [], "files": []})
            if group["settings"] != settings:
                raise InputError(f"{path}: settings {settings} differ from {group['settings']} of {key}")
            if any((r["task"], r["run"]) == (run["task"], run["run"]) for r in group["runs"]):
                raise InputError(f"{path}: task {run['task']} run {run['run']} of {key} is in two files")
            group["runs"].append(run)
            if path not in group["files"]:
                group["files"].append(path)
    return groups


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="benchmarks/tasks.py --json files")
    parser.add_argument("--plot", default=None, metavar="OUT.png", help="success per task of every group")
    args = parser.parse_args()
    groups = merge(args.runs)
    print("| scene | dynamics | success | holds / run | stalls | tube exits | uncertified | audit max "
          "| failed tasks (runs) | steps / s of wall |")  # fmt: skip
    print("|" + " --- |" * 10)
    for (scene, dynamics), group in sorted(groups.items()):
        outcomes = [r["outcome"] for r in group["runs"]]
        row = summarise(outcomes)
        failed: dict[int, int] = defaultdict(int)
        for r in group["runs"]:
            failed[r["task"]] += not r["outcome"]["success"]
        lost = ", ".join(f"{k} ({v})" for k, v in sorted(failed.items()) if v) or "-"
        wall = sum(o.get("wall_time_s") or 0.0 for o in outcomes)
        rate = sum(o["steps"] for o in outcomes) / wall if wall > 0 else None
        print(f"| {scene} | {dynamics} | {row['successes']}/{row['runs']} | {_fmt(row['holds_mean'], '.1f')} "
              f"| {row['stalls']} | {row['tube_exits']} | {row['uncertified_commands']} "
              f"| {_fmt(row['audit_collision_max'], '.3f')} | {lost} | {_fmt(rate, '.1f')} |")  # fmt: skip
    for (scene, dynamics), group in sorted(groups.items()):
        per_task: dict[int, list[dict]] = defaultdict(list)
        for r in group["runs"]:
            per_task[r["task"]].append(r["outcome"])
        s = group["settings"]
        print(f"\n{scene}: N = {s['samples']}, H = {s['horizon']}, {s['max_steps']} steps, {s['hardware']}")
        print_table(dynamics, s["collision"], summarise([r["outcome"] for r in group["runs"]]), per_task)
    if args.plot:
        plot(args.plot, groups)
        print(f"\nfigure: {args.plot}")


def plot(path: str, groups: dict[tuple[str, str], dict]) -> None:
    """Success rate per task, one panel per scene, one bar colour per dynamics."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    scenes = sorted({scene for scene, _ in groups})
    fig, axes = plt.subplots(1, len(scenes), figsize=(4.2 * len(scenes), 3.6), squeeze=False)
    for ax, scene in zip(axes[0], scenes):
        names = sorted(d for s, d in groups if s == scene)
        width = 0.8 / len(names)
        for i, name in enumerate(names):
            runs = groups[(scene, name)]["runs"]
            tasks = sorted({r["task"] for r in runs})
            rates = [100 * np.mean([r["outcome"]["success"] for r in runs if r["task"] == k]) for k in tasks]
            ax.bar(np.array(tasks) + (i - (len(names) - 1) / 2) * width, rates, width, label=name)
        ax.set_title(scene)
        ax.set_xlabel("task")
        ax.set_ylim(0, 105)
        ax.legend(loc="lower right", fontsize=8)
    axes[0][0].set_ylabel("success rate [%]")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    exit_with_user_errors(main)

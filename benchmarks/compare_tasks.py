"""Compare task tables side by side: per-task success and holds of several ``benchmarks/tasks.py
--json`` files, as a table and a figure.

    python benchmarks/compare_tasks.py LABEL=RUNS.json [LABEL=RUNS.json ...] [--png OUT.png]

Each file's runs are grouped by scene (the file's ``scene``) and task index; a task's cell is
"reached / runs" and the mean holds. Files of one scene appear as rows of one panel, in the
order given; a file that ran only some tasks (``--only``) leaves the others blank.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from planner.errors import InputError  # noqa: E402


def load(item: str) -> tuple[str, str, dict[int, tuple[int, int, float]]]:
    """``LABEL=PATH`` -> (label, scene name, {task: (reached, runs, mean holds)})."""
    label, sep, path = item.partition("=")
    if not sep or not label or not path:
        raise InputError(f"{item!r}: expected LABEL=RUNS.json")
    try:
        doc = json.loads(Path(path).read_text())
    except OSError as error:
        raise InputError(f"{path}: cannot read ({error.strerror or error})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise InputError(f"{path}: not JSON ({error})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("runs"), list) or "scene" not in doc:
        raise InputError(f"{path}: not a benchmarks/tasks.py --json file (no 'scene' and 'runs')")
    cells: dict[int, list] = defaultdict(list)
    for k, run in enumerate(doc["runs"]):
        try:
            outcome = run["outcome"]
            cells[int(run["task"])].append((bool(outcome["success"]), float(outcome.get("holds", 0))))
        except (KeyError, TypeError, ValueError):
            raise InputError(
                f"{path}: run {k} is not a task run (expected 'task' and 'outcome.success')"
            ) from None
    table = {
        task: (sum(s for s, _ in runs), len(runs), float(np.mean([h for _, h in runs])))
        for task, runs in cells.items()
    }
    return label, Path(str(doc["scene"])).stem, table


def markdown(rows: list[tuple[str, str, dict]]) -> str:
    tasks = sorted({t for _, _, table in rows for t in table})
    head = "| scene | setting | success | " + " | ".join(f"task {t}" for t in tasks) + " |"
    lines = [head, "| --- | --- | --- | " + " | ".join("---" for _ in tasks) + " |"]
    for label, scene, table in rows:
        reached = sum(r for r, _, _ in table.values())
        runs = sum(n for _, n, _ in table.values())
        cells = [f"{table[t][0]}/{table[t][1]} ({table[t][2]:.0f} h)" if t in table else "" for t in tasks]
        lines.append(f"| {scene} | {label} | {reached}/{runs} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(rows: list[tuple[str, str, dict]], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = list(dict.fromkeys(scene for _, scene, _ in rows))
    tasks = sorted({t for _, _, table in rows for t in table})
    fig, axes = plt.subplots(len(scenes), 1, figsize=(1.0 + 0.7 * len(tasks), 1.2 + 0.9 * len(rows)),
                             squeeze=False)  # fmt: skip
    for ax, scene in zip(axes[:, 0], scenes):
        mine = [(label, table) for label, s, table in rows if s == scene]
        grid = np.full((len(mine), len(tasks)), np.nan)
        for i, (_, table) in enumerate(mine):
            for j, t in enumerate(tasks):
                if t in table:
                    grid[i, j] = table[t][0] / table[t][1]
        ax.imshow(grid, cmap="RdYlGn", vmin=0, vmax=1, aspect="auto")
        for i, (_, table) in enumerate(mine):
            for j, t in enumerate(tasks):
                if t in table:
                    ax.text(j, i, f"{table[t][2]:.0f}", ha="center", va="center", fontsize=8)
        ax.set_yticks(range(len(mine)), [label for label, _ in mine], fontsize=8)
        ax.set_xticks(range(len(tasks)), [str(t) for t in tasks], fontsize=8)
        ax.set_title(f"{scene}: reached (green) per task, holds in the cells", fontsize=9)
    axes[-1, 0].set_xlabel("task")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("files", nargs="+", metavar="LABEL=RUNS.json")
    parser.add_argument("--png", default=None, metavar="OUT.png", help="write the per-task figure")
    args = parser.parse_args(argv)
    try:
        rows = [load(item) for item in args.files]
    except InputError as error:
        print(f"compare_tasks: {error}", file=sys.stderr)
        return 2
    print(markdown(rows))
    if args.png:
        plot(rows, args.png)
        print(f"figure: {args.png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""benchmarks/tasks.py (the paper's task protocol) runs end to end on the CPU with small N."""

from __future__ import annotations

import json
import statistics
import subprocess
import sys

from conftest import ROOT

SCRIPT = ROOT / "benchmarks" / "tasks.py"


def _run(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *argv], capture_output=True, text=True, timeout=300)


def test_task_protocol_smoke_run_writes_consistent_json_and_a_figure(tmp_path):
    """2 tasks x 1 run, N = 32, H = 6, the Newton contact cost: ~15 s here."""
    out, figure = tmp_path / "runs.json", tmp_path / "runs.png"
    scene = str(ROOT / "scenes" / "sphere_radius.usda")
    done = _run("--scene", scene, "--samples", "32", "--horizon", "6", "--runs", "1", "--tasks", "2",
                "--steps", "60", "--collision", "contact", "--json", str(out), "--plot", str(figure))  # fmt: skip
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert "collision cost contact" in lines[0] and "N = 32" in lines[0] and "H = 6" in lines[0]
    assert sum(line.startswith("integrator task ") for line in lines) == 2  # one progress line per run
    assert any(line.startswith("| success |") for line in lines)
    doc = json.loads(out.read_text())
    runs = doc["runs"]
    assert [(r["task"], r["run"]) for r in runs] == [(0, 0), (1, 0)]
    assert len({r["seed"] for r in runs}) == 2  # every run has its own seed
    assert all(r["outcome"]["collision"] == "contact" and r["outcome"]["steps"] <= 60 for r in runs)
    # the start of each run is its task's start (the recorded task list is the planner's)
    assert [t["index"] for t in doc["tasks"]] == [0, 1] and doc["tasks"][0]["start"] != doc["tasks"][1][
        "start"
    ]
    row = doc["summary"]["integrator"]
    outcomes = [r["outcome"] for r in runs]
    assert row["runs"] == 2 and row["success_rate"] == statistics.fmean(o["success"] for o in outcomes)
    assert row["audit_collision_max"] == max(o["audit"]["collision_frequency"] for o in outcomes)
    assert row["fallbacks_mean"] == statistics.fmean(o["fallbacks"] for o in outcomes)
    wins = [o["time_to_goal_s"] for o in outcomes if o["success"]]
    assert row["time_to_goal_mean_s"] == (statistics.fmean(wins) if wins else None)
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # benchmarks/compare_tasks.py reads the same file: its row counts the runs' own outcomes
    compare = tmp_path / "compare.png"
    done = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "compare_tasks.py"), f"a={out}",
                           "--png", str(compare)], capture_output=True, text=True, timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
    reached = sum(o["success"] for o in outcomes)
    row = next(line for line in done.stdout.splitlines() if line.startswith("| sphere_radius | a |"))
    assert f"| {reached}/2 |" in row
    assert f"{int(outcomes[0]['success'])}/1 ({outcomes[0]['holds']:.0f} h)" in row
    assert compare.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    done = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "compare_tasks.py"), f"a={bad}"],
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert done.returncode == 2 and "not a benchmarks/tasks.py --json file" in done.stderr
    assert "Traceback" not in done.stderr
    bad.write_text('{"scene": "s.usda", "runs": [{"task": 0}]}')
    for target, needle in ((bad, "run 0 is not a task run"), (tmp_path, "cannot read")):
        done = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "compare_tasks.py"), f"a={target}"],
                              capture_output=True, text=True, timeout=120)  # fmt: skip
        assert done.returncode == 2 and needle in done.stderr and "Traceback" not in done.stderr


def test_task_protocol_bad_arguments_give_one_line_errors():
    done = _run("--dynamics", "magic", "--scene", str(ROOT / "scenes" / "sphere_radius.usda"))
    assert done.returncode == 2 and "--dynamics 'magic'" in done.stderr and "Traceback" not in done.stderr
    done = _run("--collision", "mesh", "--scene", str(ROOT / "scenes" / "sphere_radius.usda"))
    assert (
        done.returncode == 2
        and "collision.term = 'mesh': expected one of auto" in done.stderr
        and "Traceback" not in done.stderr
    )


def test_task_protocol_runs_only_the_named_tasks_with_the_overrides(tmp_path):
    """--only K runs task K of the same task list; --risk-margin and --set reach the configs."""
    out = tmp_path / "runs.json"
    done = _run("--scene", str(ROOT / "scenes" / "sphere_radius.usda"), "--samples", "16", "--horizon", "4",
                "--runs", "1", "--tasks", "2", "--only", "1", "--steps", "8", "--risk-margin", "0.8",
                "--set", "select.detour_distance=0.3", "--set", "select.recovery=retreat", "--json", str(out))  # fmt: skip
    assert done.returncode == 0, done.stderr
    doc = json.loads(out.read_text())
    assert [(r["task"], r["run"], r["seed"]) for r in doc["runs"]] == [(1, 0, 1000)]
    assert [t["index"] for t in doc["tasks"]] == [0, 1] and doc["only"] == [1]
    assert doc["risk_margin"] == 0.8
    assert doc["overrides"] == {"select": {"detour_distance": 0.3, "recovery": "retreat"}}


def test_task_protocol_bad_overrides_give_one_line_errors():
    scene = str(ROOT / "scenes" / "sphere_radius.usda")
    for argv, needle in (
        (["--risk-margin", "1.5"], "collision.risk_margin = 1.5: expected a fraction of Delta_o in [0, 1]"),
        (["--only", "3", "--tasks", "2"], "--only '3': expected indices in 0..1"),
        (["--only", "a"], "--only 'a': expected task indices"),
        (["--set", "select.detour=0.3"], "--set select.detour: unknown field"),
        (["--set", "brake.on=1"], "--set brake.*: unknown component"),
        (["--set", "select.detour_distance"], "expected COMPONENT.FIELD=VALUE"),
        (["--set", "select.recovery=brake"], "recovery 'brake': expected one of"),
        (["--set", 'run.max_steps="a"'], "--set run.max_steps='a': not a valid value"),
        (
            ["--set", 'select.configuration_hold_limit="a"'],
            "select.configuration_hold_limit = 'a': expected an integer",
        ),
    ):
        done = _run("--scene", scene, *argv)
        assert done.returncode == 2 and needle in done.stderr and "Traceback" not in done.stderr, (
            argv,
            done.stderr,
        )


def test_refine_benchmark_records_a_wedge_and_compares_the_device_search():
    """benchmarks/refine.py on the CPU (Warp's CPU device for the batched search): it records the
    refinements of a short wedging run, times both ways, prints its table and finds every
    verdict equal to the host's."""
    done = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "refine.py"), "--steps", "12", "--samples", "20", "--wave", "3"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "| host verdict | searches |" in done.stdout and "| all |" in done.stdout
    assert "every verdict agrees with the host's: True" in done.stdout
    count = int(done.stdout.split(" searches;")[0].rsplit(" with ", 1)[1])
    assert count > 0


def test_merge_tasks_joins_units_and_refuses_overlaps(tmp_path):
    """benchmarks/merge_tasks.py: two --only units of one protocol make one row with every run;
    the same unit twice (a (task, run) met twice) and a file that is not a task file are errors."""
    scene = str(ROOT / "scenes" / "sphere_radius.usda")
    parts = []
    for only in ("0", "1"):
        out = tmp_path / f"unit-{only}.json"
        done = _run("--scene", scene, "--samples", "16", "--horizon", "4", "--runs", "1", "--tasks", "2",
                    "--steps", "20", "--only", only, "--json", str(out))  # fmt: skip
        assert done.returncode == 0, done.stderr
        parts.append(out)
    merge = [sys.executable, str(ROOT / "benchmarks" / "merge_tasks.py")]
    done = subprocess.run([*merge, *map(str, parts), "--plot", str(tmp_path / "m.png")],
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
    outcomes = [r["outcome"] for p in parts for r in json.loads(p.read_text())["runs"]]
    row = next(line for line in done.stdout.splitlines() if line.startswith("| sphere_radius | integrator |"))
    assert f"| {sum(o['success'] for o in outcomes)}/2 |" in row
    assert f"| {sum(o['uncertified_commands'] for o in outcomes)} |" in row
    assert (tmp_path / "m.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    done = subprocess.run([*merge, str(parts[0]), str(parts[0])], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "task 0 run 0" in done.stderr and "two files" in done.stderr
    bad = tmp_path / "bad.json"
    bad.write_text("[]")
    done = subprocess.run([*merge, str(bad)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "not a benchmarks/tasks.py JSON file" in done.stderr
    bad.write_text(
        '{"scene": "s.usda", "runs": [{"dynamics": "integrator", "task": 0, "run": 0, "outcome": {}}]}'
    )
    done = subprocess.run([*merge, str(bad)], capture_output=True, text=True, timeout=120)
    assert (
        done.returncode == 2
        and "run 0 lacks outcome.success" in done.stderr
        and "Traceback" not in done.stderr
    )

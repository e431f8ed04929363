"""planner/experiments/spec.py and friends: spec validation, the paper's grids, resumable results,
Ray == serial, and the generated report (~2-3 min on the 2-core CPU, most of it the one Ray test)."""

from __future__ import annotations

import dataclasses
import itertools
import json
import pathlib
import re
import statistics

import pytest
from conftest import ROOT

from planner.cli import main
from planner.errors import InputError
from planner.experiments.report import summarise, write_report
from planner.experiments.spec import (
    TIMING_FIELDS,
    append_result,
    attempts_path,
    expand_runs,
    load_spec,
    read_attempts,
    read_results,
)

SPECS = ROOT / "experiments" / "specs"
# 4 runs: 2 task sets x 2 values of N; every run reaches the goal in ~30 steps (sphere_radius)
TINY = """
name = "tiny"
scene = "scenes/sphere_radius.usda"
device = "cpu"
dynamics = ["integrator"]
runs = 1
sweep = "samples"
[tasks]
sets = ["scene", "random"]
count = 1
[parameters]
samples = [24, 32]
horizon = 8
max_steps = 40
"""


def _spec(tmp_path, text: str, name: str = "spec.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def _fake_tasks(spec, count: int) -> dict:
    """Task lists of the right size without generating them (expand_runs only needs the indices)."""
    return {s: [{"index": k, "start": [0.0], "goal_position": [0.0, 0.0, 0.0]} for k in range(1 if s == "scene" else count)]
            for s in spec.task_sets}  # fmt: skip


@pytest.mark.parametrize(
    "text, fragment",
    [
        (TINY.replace('dynamics = ["integrator"]', 'dynamics = ["magic"]'), "dynamics 'magic'"),
        (TINY.replace("runs = 1", "runs = 0"), "runs = 0"),
        (TINY.replace("runs = 1", "runz = 1"), "unknown key(s) runz"),
        (TINY.replace("horizon = 8", "horizn = 8"), "[parameters]: unknown horizn"),
        (TINY.replace("samples = [24, 32]", "samples = [24, 24]"), "repeated values"),
        (TINY.replace("samples = [24, 32]", "samples = [2]"), "parameters.samples = 2"),
        (TINY + 'motion_noise = "gauss(0, 1)"\n', "motion noise 'gauss(0, 1)'"),
        (TINY + "cost_weights = [[10, 0.1], [5]]\n", "is not an (alpha_p, alpha_o) pair"),
        (TINY + "delta = 1.5\n", "parameters.delta = 1.5"),
        (TINY + "hold_margin = -0.1\n", "parameters.hold_margin = -0.1"),
        (TINY.replace('"scene", "random"', '"scene", "hard"'), "tasks.sets 'hard'"),
        (TINY.replace("sphere_radius.usda", "nowhere.usda"), "scene 'scenes/nowhere.usda': no such file"),
        (TINY.replace('device = "cpu"', 'device = "tpu"'), "device 'tpu'"),
        (TINY.replace("[tasks]", "[tasks"), "not valid TOML"),
        (TINY.replace('scene = "scenes/sphere_radius.usda"', ""), "missing 'scene'"),
        (
            TINY.replace("runs = 1", 'runs = 1\nreuse = "table2.jsonl"'),
            "reuse: expected a list of results files",
        ),
    ],
)
def test_bad_specs_are_refused_naming_the_file_and_key(tmp_path, text, fragment):
    path = _spec(tmp_path, text)
    with pytest.raises(InputError) as error:
        load_spec(path)
    assert fragment in str(error.value) and str(path) in str(error.value)


def test_bad_input_on_the_command_line_is_one_line_exit_2(tmp_path, capsys):
    for argv in (
        ["experiment", str(_spec(tmp_path, "[1, 2]", "list.json"))],
        ["experiment", str(tmp_path / "missing.toml")],
        ["experiment", "report", str(tmp_path / "missing.jsonl")],
        ["experiment", str(_spec(tmp_path, TINY.replace("integrator", "lstm_typo")))],
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("riskmppi experiment: error:") and "\n" not in err and "Traceback" not in err


def test_shipped_specs_declare_the_papers_grids():
    shipped = {load_spec(path).name for path in SPECS.glob("*.toml")}
    assert {
        "table2",
        "table3",
        "table4",
        "table5",
        "ur5e",
        "table2_cpu_reduced",
        "ur5e_cpu_reduced",
    } <= shipped
    table2 = load_spec(SPECS / "table2.toml")
    assert sorted(table2.dynamics) == ["lstm", "newton", "rmdesko", "transformer"]
    assert table2.task_sets == ["through_obstacles", "random"] and table2.runs == 10
    runs = expand_runs(table2, _fake_tasks(table2, 10), "cpu")
    assert len(runs) == 4 * 10 * 10 * 2 and len({r["id"] for r in runs}) == len(runs)
    # run r of task k: seed 1000 k + r, the same for every dynamics (common random numbers)
    assert all(r["seed"] == 1000 * r["task"] + r["run"] for r in runs)
    assert {r["parameters"]["samples"] for r in runs} == {1000}
    assert {tuple(r["parameters"]["cost_weights"]) for r in runs} == {(10.0, 0.1)}
    assert load_spec(SPECS / "table3.toml").parameters["motion_noise"] == [
        "normal(0.2, 0.2)", "normal(0.22, 0.22)", "normal(0.25, 0.25)"]  # fmt: skip
    assert load_spec(SPECS / "table4.toml").parameters["samples"] == [200, 500, 1000]
    assert load_spec(SPECS / "table5.toml").parameters["cost_weights"] == [
        [10, 0.1],
        [5, 0.1],
        [1, 0.1],
        [10, 1],
    ]
    ur5e = load_spec(SPECS / "ur5e.toml")
    assert ur5e.scene_path.name == "ur5e_rebar.usda" and ur5e.task_sets == ["scene"]
    assert ur5e.parameters["motion_noise"] == ["normal(0, 0.15)", "normal(0, 0.2)", "normal(0, 0.25)"]
    assert len(expand_runs(ur5e, _fake_tasks(ur5e, 1), "cpu")) == 2 * 3 * 10
    reduced = load_spec(SPECS / "table2_cpu_reduced.toml")
    assert reduced.label == "CPU reduced" and reduced.device == "cpu"
    # growing a grid to more tasks keeps its records (task k is the same in a longer list)
    assert {r["id"] for r in expand_runs(reduced, _fake_tasks(reduced, 2), "cpu")} < {
        r["id"] for r in expand_runs(reduced, _fake_tasks(reduced, 3), "cpu")
    }

    # the specs' reuse lists name committed files, and the shared rows are the same runs (ids)
    def ids(name, **where):
        spec = load_spec(SPECS / f"{name}.toml")
        runs = expand_runs(spec, _fake_tasks(spec, 10), "cpu")
        return {r["id"] for r in runs if all(r["parameters"][k] == v for k, v in where.items())}, spec

    table2_ids, _ = ids("table2")
    for name, where, other, other_where in (
        ("table4", {"samples": 1000}, "table2", {}),
        ("table5", {"cost_weights": [10, 0.1]}, "table2", {}),
        ("table3", {"motion_noise": "normal(0.2, 0.2)"}, "table2", {}),
        ("table5_cpu", {"cost_weights": [10, 0.1]}, "table4", {"samples": 200}),
        ("table3_cpu", {"motion_noise": "normal(0.2, 0.2)"}, "table4", {"samples": 200}),
    ):
        shared, spec = ids(name, **where)
        assert shared and shared <= ids(other, **other_where)[0], name
        assert spec.reuse and len(spec.reuse_paths()) == len(spec.reuse), name
    # a run's id does not depend on the device it runs on (a CPU record is not redone on a GPU)
    assert [r["id"] for r in expand_runs(reduced, _fake_tasks(reduced, 3), "cpu")] == [
        r["id"] for r in expand_runs(reduced, _fake_tasks(reduced, 3), "cuda:0")
    ]


def test_results_file_survives_a_cut_line_and_refuses_garbage(tmp_path, capsys):
    path = tmp_path / "r.jsonl"
    append_result(path, {"id": "a", "outcome": {"success": True}})
    with open(path, "a") as file:
        file.write('{"id": "b", "outc')  # a crash in the middle of a write
    assert [r["id"] for r in read_results(path)] == ["a"]
    assert f"{path}:2: a record cut short" in capsys.readouterr().err  # said, not silently skipped
    append_result(path, {"id": "c", "outcome": {}})
    assert [r["id"] for r in read_results(path)] == ["a", "c"]  # the cut line stays, skipped
    assert capsys.readouterr().err == ""  # once a process
    path.write_text('{"id": "a", "outcome": {}}\nnot json\n{"id": "c", "outcome": {}}\n')
    with pytest.raises(InputError, match=r"r.jsonl:2"):
        read_results(path)
    for bad in ('"start": null', '"start": [0.1, "x"]', '"goal_position": [NaN, 0, 0]', '"start": [true]'):
        path.write_text('{"id": "a", "outcome": {}}\n{"id": "b", "outcome": {}, ' + bad + "}\n")
        with pytest.raises(
            InputError, match=r"r.jsonl:2: '(start|goal_position)' is not a list of finite numbers"
        ):
            read_results(path)


@pytest.fixture(scope="module")
def serial_results(tmp_path_factory):
    """The tiny grid run serially in two calls (--limit 2, then the rest: the resume)."""
    folder = tmp_path_factory.mktemp("experiment")
    spec, results = _spec(folder, TINY), folder / "serial.jsonl"
    argv = ["experiment", str(spec), "--serial", "--threads", "1", "--results", str(results)]
    assert main([*argv, "--limit", "2"]) == 0
    first = [r["id"] for r in read_results(results)]
    assert main(argv) == 0
    return spec, results, first


def test_serial_grid_appends_every_run_once_and_resumes(serial_results, capsys):
    spec, results, first = serial_results
    records = read_results(results)
    assert len(first) == 2 and [r["id"] for r in records][:2] == first
    grid = expand_runs(load_spec(spec), _fake_tasks(load_spec(spec), 1), "cpu")
    assert sorted(r["id"] for r in records) == sorted(r["id"] for r in grid)
    before = results.read_text()
    assert main(["experiment", str(spec), "--serial", "--results", str(results)]) == 0
    assert "4 already in" in capsys.readouterr().out and results.read_text() == before
    for r in records:
        o = r["outcome"]
        assert (
            r["commit"] and r["device"] == "cpu" and r["card"] and r["samples"] == r["parameters"]["samples"]
        )
        assert o["steps"] <= 40 and isinstance(o["success"], bool) and isinstance(o["goal_certifiable"], bool)
        assert o["success"] == (o["final_goal_distance_m"] <= o["goal_radius_m"])
        assert r["seed"] == 1000 * r["task"] + r["run"]


def test_ray_grid_on_the_cpu_equals_the_serial_run(serial_results, tmp_path):
    pytest.importorskip("ray")
    import scenes
    from planner.experiments.pool import run_ray
    from planner.experiments.spec import make_tasks

    spec_path, results, _ = serial_results
    spec = load_spec(spec_path)
    runs = expand_runs(spec, make_tasks(spec, scenes.load(spec.scene_path)), "cpu")
    got: list[dict] = []
    info = run_ray(runs, got.append, num_cpus=2, cpus_per_run=1, threads=1)
    assert info["workers"] == 2 and len(got) == len(runs)
    assert not [r["error"] for r in got if "error" in r]
    serial = {r["id"]: r for r in read_results(results)}
    assert sorted(serial) == sorted(r["id"] for r in got)
    for r in got:
        a = {k: v for k, v in serial[r["id"]]["outcome"].items() if k not in TIMING_FIELDS}
        b = {k: v for k, v in r["outcome"].items() if k not in TIMING_FIELDS}
        assert a == b, r["id"]


def test_shards_partition_the_grid_and_add_up_to_the_serial_run(serial_results, tmp_path, capsys):
    """``--shard I/N`` (N processes without Ray, the GPU machine's way): the parts are disjoint,
    cover the grid, and their runs equal the serial run's; ``--skip`` counts another file's runs
    as done, so a shard resumes from a committed results file."""
    spec, results, _ = serial_results
    serial = {r["id"]: r for r in read_results(results)}
    argv = ["experiment", str(spec), "--serial", "--threads", "1"]
    shards = [tmp_path / f"shard-{i}.jsonl" for i in range(3)]
    for i, path in enumerate(shards):
        assert main([*argv, "--shard", f"{i}/3", "--results", str(path)]) == 0
    parts = [[r["id"] for r in read_results(path)] for path in shards]
    assert sorted(sum(parts, [])) == sorted(serial) and all(parts[1:])  # disjoint, all of it
    for path in shards:
        for r in read_results(path):
            a = {k: v for k, v in serial[r["id"]]["outcome"].items() if k not in TIMING_FIELDS}
            assert a == {k: v for k, v in r["outcome"].items() if k not in TIMING_FIELDS}, r["id"]
    capsys.readouterr()
    extra = tmp_path / "again.jsonl"
    assert main([*argv, "--shard", "0/3", "--results", str(extra), "--skip", str(results), "--dry-run"]) == 0
    assert "(part 0 of 3)" in (out := capsys.readouterr().out) and ", 0 to run" in out
    assert main([*argv, "--results", str(extra), "--skip", str(tmp_path / "none.jsonl")]) == 2
    assert "--skip" in capsys.readouterr().err and not extra.exists()
    for bad in ("3/3", "1", "a/b", "0/0"):
        with pytest.raises(SystemExit) as exit_info:
            main([*argv, "--shard", bad, "--dry-run"])
        assert exit_info.value.code == 2 and "expected I/N" in capsys.readouterr().err


def test_replay_reruns_a_recorded_run_for_the_viewer_and_matches_its_record(serial_results, tmp_path, capsys):
    """``--replay ID --out DIR``: the run again, its arrays written for ``riskmppi view``, its outcome
    the record's (same machine and commit: common random numbers); the results file untouched."""
    from planner.loop.run_file import load_run

    spec, results, _ = serial_results
    records = read_results(results)
    chosen = records[-1]
    before = results.read_text()
    argv = ["experiment", str(spec), "--threads", "1", "--results", str(results)]
    capsys.readouterr()
    assert main([*argv, "--replay", chosen["id"], "--out", str(tmp_path / "replays")]) == 0
    out = capsys.readouterr().out
    assert results.read_text() == before
    assert f"{chosen['id']} (integrator {chosen['task_set']} task {chosen['task']} run 0)" in out
    assert "the same outcome as the record" in out, out
    arrays, doc = load_run(tmp_path / "replays" / f"{chosen['id']}.json")
    o = chosen["outcome"]
    assert len(arrays["u"]) == o["steps"] and doc["outcome"]["success"] == o["success"]
    assert abs(float(arrays["goal_distance"][-1]) - o["final_goal_distance_m"]) < 1e-9
    # a later record of the run from another machine (a GPU's) is not what a CPU replay compares with
    gpu = tmp_path / "with_gpu.jsonl"
    for r in records:
        append_result(gpu, r)
    append_result(gpu, {**chosen, "device": "cuda:0", "card": "NVIDIA H100 80GB HBM3", "finished_utc": "9999",
                        "outcome": {**o, "steps": o["steps"] + 7}})  # fmt: skip
    assert (
        main([*argv[:-2], "--results", str(gpu), "--replay", chosen["id"], "--out", str(tmp_path / "r3")])
        == 0
    )
    assert "the same outcome as the record" in capsys.readouterr().out
    # a record that says otherwise is reported as such
    other = tmp_path / "other.jsonl"
    append_result(other, {**chosen, "outcome": {**o, "steps": o["steps"] + 5}})
    assert (
        main([*argv[:-2], "--results", str(other), "--replay", chosen["id"], "--out", str(tmp_path / "r2")])
        == 0
    )
    assert "differs from the record" in (out := capsys.readouterr().out) and "steps" in out
    assert "vector units" not in out  # the record's CPU used this CPU's units
    # a CPU record names the vector units torch ran on; a replay on others says why it may differ
    import torch

    assert chosen["cpu_isa"] == torch.backends.cpu.get_cpu_capability()
    elsewhere = tmp_path / "elsewhere.jsonl"
    append_result(elsewhere, {**chosen, "cpu_isa": "NO_AVX", "outcome": {**o, "steps": o["steps"] + 5}})
    assert (
        main(
            [*argv[:-2], "--results", str(elsewhere), "--replay", chosen["id"], "--out", str(tmp_path / "r4")]
        )
        == 0
    )
    assert f"ran on NO_AVX vector units, this replay on {chosen['cpu_isa']}" in capsys.readouterr().out
    for bad, needle in (([chosen["id"]], "--replay needs --out"), (["nope", "--out", str(tmp_path)], "--replay nope: not a run"),
                        ([chosen["id"], "--out", str(results)], "not a folder")):  # fmt: skip
        assert main([*argv, "--replay", *bad]) == 2
        assert needle in capsys.readouterr().err


def test_report_names_the_failed_runs_to_replay(serial_results, tmp_path):
    from planner.experiments.report import write_report

    spec, results, _ = serial_results
    records = read_results(results)
    path = tmp_path / "some_failed.jsonl"
    failed = records[0]
    for r in records:
        if r is failed:
            r = {**r, "outcome": {**r["outcome"], "success": False, "stalled": True, "steps": 40}}
        append_result(path, r)
    write_report([str(path)], str(tmp_path / "report.md"), str(tmp_path))
    text = (tmp_path / "report.md").read_text()
    line = next(line for line in text.splitlines() if "failed runs" in line)
    assert f"`{failed['id']}` (task {failed['task']} run 0: stalled, 40 steps)" in line
    assert line.startswith("  - failed runs: ") and text.count("failed runs: ") == 1 and "--replay ID" in text


def test_report_tables_and_figures_follow_the_records(serial_results, tmp_path):
    _, results, _ = serial_results
    records = read_results(results)
    out = tmp_path / "docs" / "experiments.md"
    figures = write_report([str(results)], str(out))
    text = out.read_text()
    assert "## tiny" in text and "| dynamics | success | TTG sim [s] | TTG wall [s]" in text
    for path in figures:
        assert open(path, "rb").read(8) == b"\x89PNG\r\n\x1a\n"
        assert f"]({path.split('/')[-1]})" in text  # linked relative to the report
    assert sorted(pathlib.Path(f).name for f in figures) == [
        "experiments_tiny_success.png", "experiments_tiny_sweep.png", "experiments_tiny_ttg.png"]  # fmt: skip
    for task_set, samples in itertools.product(("scene", "random"), (24, 32)):
        group = [r for r in records if r["task_set"] == task_set and r["parameters"]["samples"] == samples]
        row = summarise(group)
        wins = [r["outcome"] for r in group if r["outcome"]["success"]]
        assert row["successes"] == len(wins) and row["runs"] == len(group)
        if wins:
            assert row["ttg_sim_s"] == pytest.approx(statistics.fmean(o["time_to_goal_s"] for o in wins))
            wall = [o["time_to_goal_s"] / 0.02 / o["replan_hz"] for o in wins]
            assert row["ttg_wall_s"] == pytest.approx(statistics.fmean(wall))
        assert row["audit_max"] == max(r["outcome"]["audit"]["collision_frequency"] for r in group)
        assert f"| integrator, samples = {samples} | {row['successes']}/{row['runs']} " in text
    assert json.loads(results.read_text().splitlines()[0])["experiment"]["name"] == "tiny"


def test_without_ray_the_grid_runs_serially_and_filters_name_the_spec(tmp_path, capsys):
    """The GPU machine has no ``ray``: the command falls back to one process by itself."""
    import subprocess
    import sys

    spec, results = _spec(tmp_path, TINY), str(tmp_path / "r.jsonl")
    code = "import sys; sys.modules['ray'] = None; from planner.cli import main; sys.exit(main(sys.argv[1:]))"
    argv = [sys.executable, "-c", code, "experiment", str(spec), "--results", results, "--dry-run"]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    assert (
        "4 runs in the grid, 0 already in" in done.stdout and "(serial; ray is not installed)" in done.stdout
    )
    argv = ["experiment", str(spec), "--results", results, "--dry-run", "--serial"]
    assert main([*argv, "--task-sets", "scene"]) == 0 and "2 runs in the grid" in capsys.readouterr().out
    assert main([*argv, "--dynamics", "newton"]) == 2
    assert "--dynamics 'newton': the spec has integrator" in capsys.readouterr().err


def test_runs_option_takes_the_first_runs_of_every_task_with_the_grids_ids(tmp_path, capsys):
    spec = _spec(tmp_path, TINY.replace("runs = 1", "runs = 3"))
    argv = ["experiment", str(spec), "--results", str(tmp_path / "r.jsonl"), "--dry-run", "--serial"]
    assert main(argv) == 0 and "12 runs in the grid" in capsys.readouterr().out
    assert main([*argv, "--runs", "2"]) == 0 and "8 runs in the grid" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exit_info:  # argparse's usage error
        main([*argv, "--runs", "0"])
    assert exit_info.value.code == 2 and "--runs: expected a positive integer" in capsys.readouterr().err
    full = expand_runs(load_spec(spec), _fake_tasks(load_spec(spec), 1), "cpu")
    one = expand_runs(load_spec(_spec(tmp_path, TINY, "one.toml")), _fake_tasks(load_spec(spec), 1), "cpu")
    assert {r["id"] for r in one} == {r["id"] for r in full if r["run"] == 0}  # a slice resumes into the grid


def test_where_option_takes_the_runs_of_one_parameter_value_with_the_grids_ids(tmp_path, capsys):
    """--where NAME=VALUE: the runs of that value of a swept parameter (values of one NAME add up;
    JSON values, lists and strings included), ids those of the whole grid; an unknown parameter
    or value is one line naming what the spec has, before any task is drawn."""
    from planner.commands.experiment import _where

    spec_path = _spec(tmp_path, TINY.replace("runs = 1", "runs = 2"))
    argv = ["experiment", str(spec_path), "--results", str(tmp_path / "r.jsonl"), "--dry-run", "--serial"]
    assert main(argv) == 0 and "8 runs in the grid" in capsys.readouterr().out
    assert main([*argv, "--where", "samples=24"]) == 0 and "4 runs in the grid" in capsys.readouterr().out
    assert main([*argv, "--where", "samples=24", "--where", "samples=32"]) == 0
    assert "8 runs in the grid" in capsys.readouterr().out
    spec = load_spec(spec_path)
    grid = expand_runs(spec, _fake_tasks(spec, 1), "cpu")
    chosen = _where(grid, spec, ["samples=32"])
    assert chosen == [r for r in grid if r["parameters"]["samples"] == 32] and len(chosen) == 4
    for bad, needle in (("noise=1", "the spec's parameters are samples, horizon, max_steps"),
                        ("samples=48", "samples takes 24; 32 in this spec"), ("samples", "expected NAME=VALUE")):  # fmt: skip
        assert main([*argv, "--where", bad]) == 2
        err = capsys.readouterr().err.strip()
        assert needle in err and "\n" not in err and "Traceback" not in err
    table5 = load_spec("experiments/specs/table5.toml")
    rows = [{"parameters": {"cost_weights": w, "motion_noise": n}} for w in table5.parameters["cost_weights"]
            for n in table5.parameters["motion_noise"]]  # fmt: skip
    picked = _where(
        rows, table5, ["cost_weights=[10, 0.1]", f"motion_noise={table5.parameters['motion_noise'][0]}"]
    )
    assert [r["parameters"]["cost_weights"] for r in picked] == [[10, 0.1]]


def test_a_start_that_cannot_be_held_is_a_refused_run_not_a_crash(tmp_path):
    """A grid point whose start the gate cannot certify for holding is recorded as a stop."""
    import numpy as np
    from test_loop_select import READY, _ball_scene

    import scenes
    from planner.experiments.spec import execute_run

    hand = np.array([0.31, 0.0, 0.49])  # the ready pose's hand: the ball grazes it
    path = scenes.save(_ball_scene([hand + [0.08, 0.0, 0.0]], [0.05], "normal(0.2, 0.2)", hand + [0.4, 0, 0]),
                       tmp_path / "grazed.usda")  # fmt: skip
    run = {"id": "refused", "device": "cpu", "seed": 0, "dynamics": "integrator", "scene_path": str(path),
           "start": READY, "goal_position": list(hand + [0.4, 0, 0]),
           "parameters": {"samples": 16, "horizon": 4, "max_steps": 5, "collision": "risk"}}  # fmt: skip
    record = execute_run(run, {})
    outcome = record["outcome"]
    assert outcome["stopped"].startswith("refused: ") and "/World/Obstacles/Ball0" in outcome["stopped"]
    assert outcome["steps"] == 0 and outcome["uncertified_commands"] == 0 and not outcome["success"]


def test_generated_starts_are_ones_the_loop_accepts_and_a_refusal_names_the_link():
    """Table II's through-obstacles list as drawn before the starts' hold check held a start (task 3)
    whose hand hold set reaches into Heart1 (brute force: dense samples of the ellipsoid reach risk
    above Delta_o), and 10 of 10 runs were refused. The refusal names the hand and its margin (it
    named an unchecked pair, panda_link1 at margin -inf); make_tasks redraws that start and keeps
    the tasks before it; every start it returns is one the loop accepts."""
    import numpy as np

    import scenes
    from planner.experiments.spec import make_tasks, run_config
    from planner.loop.closed_loop import ClosedLoop
    from planner.loop.select import StartNotHoldable
    from planner.loop.tasks import generate_tasks

    spec = load_spec(SPECS / "table2.toml")
    spec = dataclasses.replace(spec, task_sets=["through_obstacles"])
    scene = scenes.load(spec.scene_path)
    drawn = generate_tasks(scene, 10, seed=0, through_obstacles=True, max_draws=200_000)
    parameters = {k: v[0] for k, v in spec.parameters.items()}
    probe_scene, config = run_config(scene, "integrator", {**parameters, "samples": 8, "horizon": 2,
                                                            "collision": "risk"}, 0)  # fmt: skip
    loop = ClosedLoop(probe_scene, config, device="cpu")
    selector = loop.selector
    with pytest.raises(StartNotHoldable) as refusal:
        selector.reset(drawn[3].start)
    message = str(refusal.value)
    assert "link panda_hand against obstacle /World/Obstacles/Heart1 is unsafe" in message
    margin = float(re.search(r"margin (-?[0-9.e+-]+) in q units", message).group(1))
    assert -0.05 < margin < 0
    hold = selector.hold_set(drawn[3].start)
    rng = np.random.default_rng(0)
    u = rng.normal(size=(100_000, 3))
    u *= rng.uniform(size=(len(u), 1)) ** (1 / 3) / np.linalg.norm(u, axis=1, keepdims=True)
    hand = list(selector.gate.links.links).index("panda_hand")
    points = np.asarray(hold.centres)[hand] + u @ np.asarray(hold.axes)[hand].T
    heart1 = [o.name for o in probe_scene.obstacles].index("/World/Obstacles/Heart1")
    risk = np.asarray(probe_scene.risk(points)).reshape(len(points), -1)[:, heart1]
    assert risk.max() > selector.gate.budget.delta_o

    tasks = make_tasks(spec, scene, "cpu")["through_obstacles"]
    assert len(tasks) == 10
    assert all(np.allclose(tasks[k]["start"], drawn[k].start) for k in range(3))
    assert not any(np.allclose(t["start"], drawn[3].start) for t in tasks)
    for t in tasks:
        selector.reset(np.array(t["start"]))  # raises if the loop would refuse it


def test_a_record_of_another_task_list_is_rerun_not_skipped(serial_results, tmp_path, capsys):
    """Records carry their task's start and goal; one whose id matches but whose start does not
    (a task list drawn otherwise) is not a finished run."""
    spec, results, _ = serial_results
    records = read_results(results)
    assert all(len(r["start"]) == 7 and len(r["goal_position"]) == 3 for r in records)
    moved = tmp_path / "moved.jsonl"
    records[0]["start"] = [v + 0.1 for v in records[0]["start"]]
    moved.write_text("".join(json.dumps(r) + "\n" for r in records))
    assert main(["experiment", str(spec), "--serial", "--results", str(moved), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "3 already in" in out and "(1 of another task list, rerun), 1 to run" in out


def test_another_experiments_records_of_the_same_runs_are_reused_not_rerun(serial_results, tmp_path, capsys):
    """--reuse OTHER.jsonl: where another spec's grid holds the same run (same id: scene, dynamics,
    parameters, task and seed; and the same task), its record is copied into this experiment's
    results as this experiment's, marked ``reused_from``; of two records of one run the newest is
    taken, one of another task is not reused, --dry-run writes nothing, a missing file is refused;
    the report says which runs are reused."""
    spec, results, _ = serial_results
    other = _spec(
        tmp_path,
        TINY.replace('name = "tiny"', 'name = "other"').replace("[24, 32]", "[32, 40]"),
        "other.toml",
    )
    records = read_results(results)
    shared = [r for r in records if r["parameters"]["samples"] == 32]
    assert len(shared) == 2
    newer = tmp_path / "newer.jsonl"  # the scene task run again later (an invented later record)
    again = {**shared[0], "finished_utc": "2999-01-01T00:00:00Z", "commit": "later"}
    moved = {**shared[1], "start": [v + 0.1 for v in shared[1]["start"]]}  # another task: not the run
    newer.write_text(json.dumps(again) + "\n" + json.dumps(moved) + "\n")
    mine = tmp_path / "other.jsonl"
    argv = [
        "experiment",
        str(other),
        "--serial",
        "--results",
        str(mine),
        "--reuse",
        str(results),
        "--reuse",
        str(newer),
    ]
    capsys.readouterr()
    assert main([*argv, "--dry-run"]) == 0
    assert (
        "0 already in" in (out := capsys.readouterr().out) and "2 to reuse from" in out and "2 to run" in out
    )
    assert not mine.exists()
    assert main([*argv, "--reuse-only"]) == 0  # copies the two, runs neither of samples = 40
    assert "2 reused from" in capsys.readouterr().out
    copies = {r["id"]: r for r in read_results(mine)}
    assert sorted(copies) == sorted(r["id"] for r in shared)
    for r in shared:
        copy = copies[r["id"]]
        assert copy["experiment"]["name"] == "other" and copy["reused_from"]["experiment"] == "tiny"
        assert copy["outcome"] == r["outcome"] and copy["start"] == r["start"]
    assert copies[shared[0]["id"]]["commit"] == "later" and copies[shared[0]["id"]]["reused_from"][
        "file"
    ] == str(newer)
    assert copies[shared[1]["id"]]["commit"] == shared[1]["commit"]  # the moved record was not taken
    assert main([*argv, "--where", "samples=32"]) == 0 and "2 already in" in capsys.readouterr().out
    assert len(read_results(mine)) == 2  # a rerun neither runs nor copies them again
    assert main([*argv, "--reuse", str(tmp_path / "none.jsonl"), "--dry-run"]) == 2
    assert "--reuse" in capsys.readouterr().err
    assert main(["experiment", str(other), "--serial", "--results", str(mine), "--reuse-only"]) == 2
    assert "--reuse-only needs --reuse" in capsys.readouterr().err
    declared = _spec(
        tmp_path,
        other.read_text().replace("runs = 1", f"runs = 1\nreuse = ['{results}', 'gone.jsonl']"),
        "declared.toml",
    )  # the spec's own reuse list (a missing file is passed over)
    assert (
        main(["experiment", str(declared), "--serial", "--results", str(tmp_path / "d.jsonl"), "--dry-run"])
        == 0
    )
    assert f"2 to reuse from {results}, 2 to run" in capsys.readouterr().out
    out = tmp_path / "report.md"
    write_report([str(mine)], str(out))
    assert "Reused runs" in (text := out.read_text()) and "2 integrator (32) from `tiny`" in text


def test_report_rows_follow_the_grid_not_the_finish_order(tmp_path):
    """A Ray sweep appends runs as its workers finish: the report of the shipped Table III results
    with the lines shuffled (in a folder of the same name) equals the report of the file as
    written, tables, per-task lines and all."""
    import random

    from planner.experiments.report import write_report

    source = pathlib.Path("experiments/results/table3_cpu_reduced.jsonl")
    lines = source.read_text().splitlines()
    shuffled = lines[:]
    random.Random(3).shuffle(shuffled)
    assert shuffled != lines
    texts = []
    for folder, content in (("a", lines), ("b", shuffled)):
        path = tmp_path / folder / "results.jsonl"
        path.parent.mkdir()
        path.write_text("\n".join(content) + "\n")
        out = tmp_path / folder / "report.md"
        write_report([str(path)], str(out))
        texts.append(out.read_text().split("\n## ", 1)[1])
    assert texts[0] == texts[1]
    assert (
        texts[0].index("normal(0.2, 0.2)")
        < texts[0].index("normal(0.22, 0.22)")
        < texts[0].index("normal(0.25, 0.25)")
    )


def test_a_goal_that_cannot_be_held_is_recorded_and_reported(tmp_path):
    """ur5e_rebar's old layout (forearms at +-0.2 m, no configuration at the goal can be held):
    the grid's record says goal_certifiable false, and the report says so under its table."""
    from test_ik_goal import _ur5e_with_forearms_at

    from planner.cli import main
    from planner.experiments.report import write_report

    path = _ur5e_with_forearms_at(0.2, tmp_path)
    spec = tmp_path / "blocked.toml"
    spec.write_text(
        f'name = "blocked"\ntitle = "blocked goal"\nscene = "{path.name}"\ndevice = "cpu"\n'
        'dynamics = ["integrator"]\nruns = 1\n[tasks]\nsets = ["scene"]\n'
        "[parameters]\nsamples = 16\nhorizon = 4\nmax_steps = 3\n"
    )
    results = tmp_path / "blocked.jsonl"
    assert main(["experiment", str(spec), "--serial", "--results", str(results)]) == 0
    assert [r["outcome"]["goal_certifiable"] for r in read_results(results)] == [False]
    out = tmp_path / "report.md"
    write_report([str(results)], str(out))
    assert (
        "**goal likely not certifiable**" in out.read_text()
        and "for task(s) 0 (0/1 reached)" in out.read_text()
    )


def test_report_rows_of_two_machines_name_their_machine(tmp_path):
    """A table whose runs come from two machines (the UR5e study: RM-DeSKO on the CPU, Newton on
    a GPU) names each row's machine, keeps the paper's column, and says why in the reading notes;
    a table of one machine has no brackets."""
    from planner.experiments.report import write_report

    source = pathlib.Path("experiments/results/table2_cpu_reduced.jsonl")
    records = [json.loads(line) for line in source.read_text().splitlines()]
    for record in records[: len(records) // 2]:
        record["device"], record["card"] = "cuda:0", "NVIDIA H100 80GB HBM3"
    machines = {r["dynamics"]: set() for r in records}
    for record in records:
        machines[record["dynamics"]].add(record["card"])
    path = tmp_path / "mixed.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in records))
    out = tmp_path / "report.md"
    write_report([str(path)], str(out))
    text = out.read_text()
    rows = [line for line in text.splitlines() if line.startswith("| ") and " [" in line.split("|")[1]]
    labels = {line.split("|")[1].strip() for line in rows}
    assert labels and all(
        label.endswith("[CPU]") or label.endswith("[NVIDIA H100 80GB HBM3]") for label in labels
    )
    assert {label.split(" [")[0] for label in labels} == set(machines)
    rmdesko = [line for line in rows if line.startswith("| rmdesko [")]
    assert rmdesko and all(line.rstrip(" |").endswith("94 % / 34.59 s / 1.168") for line in rmdesko)
    write_report([str(source)], str(out))
    assert not [
        line for line in out.read_text().splitlines() if line.startswith("| ") and " [" in line.split("|")[1]
    ]


def test_a_row_run_again_is_reported_by_its_latest_records_and_the_earlier_ones_are_named(tmp_path):
    """Table IV's N = 200 CPU row was run twice (e08df52, then again after the gate-checked
    recovery): given both files, the report's row equals the report of the newer file alone, and a
    line names the superseded runs with their commit and their own success count; a GPU record of
    one of those ids is a row of its own, not a rerun."""
    from planner.experiments.report import write_report

    old = pathlib.Path("experiments/results/table4_cpu_e08df52.jsonl")
    new = pathlib.Path("experiments/results/table4_cpu.jsonl")
    old_records = read_results(old)
    assert {r["id"] for r in old_records} == {r["id"] for r in read_results(new)}
    wins = {
        ts: sum(r["outcome"]["success"] for r in old_records if r["task_set"] == ts)
        for ts in ("through_obstacles", "random")
    }
    both, alone = tmp_path / "both.md", tmp_path / "alone.md"
    write_report([str(old), str(new)], str(both), figures=str(tmp_path / "f1"))
    write_report([str(new)], str(alone), figures=str(tmp_path / "f2"))
    rows = lambda path: [line for line in path.read_text().splitlines() if line.startswith("| rmdesko")]  # noqa: E731
    assert rows(both) == rows(alone) and len(rows(both)) == 2
    note = [
        line for line in both.read_text().splitlines() if line.startswith("Superseded: 200 earlier record(s)")
    ]
    assert len(note) == 1, both.read_text()[-2000:]
    named = re.findall(
        r"rmdesko \[CPU\], (\w+), commit (\w+): (\d+)/(\d+) successful, 0 uncertified", note[0]
    )
    assert {c for _, c, _, _ in named} == {r["commit"][:10] for r in old_records}
    for task_set, n in wins.items():
        assert sum(int(s) for ts, _, s, _ in named if ts == task_set) == n
        assert sum(int(k) for ts, _, _, k in named if ts == task_set) == 100
    assert "Superseded" not in alone.read_text()
    gpu = {
        **old_records[0],
        "device": "cuda:0",
        "card": "NVIDIA H100 80GB HBM3",
        "finished_utc": "2030-01-01T00:00:00Z",
    }
    path = tmp_path / "gpu.jsonl"
    path.write_text(json.dumps(gpu) + "\n")
    write_report([str(new), str(path)], str(both), figures=str(tmp_path / "f3"))
    text = both.read_text()
    assert "Superseded" not in text and "rmdesko [NVIDIA H100 80GB HBM3]" in text and "rmdesko [CPU]" in text


def test_a_declared_commit_names_the_runs_and_a_stale_checkout_does_not_claim_local_changes(monkeypatch):
    """``$RISKMPPI_COMMIT`` (a copy of the tree on a GPU machine, whose .git may be another
    commit's) names the records' commit and leaves ``dirty`` unknown; unset, or equal to the
    checkout's HEAD (``git rev-parse`` here), the checkout's commit and its status are used."""
    import subprocess

    from planner.experiments.spec import environment

    done = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip("not a git checkout")
    head = done.stdout.strip()
    monkeypatch.delenv("RISKMPPI_COMMIT", raising=False)
    plain = environment("cpu")
    assert plain["commit"] == head and isinstance(plain["dirty"], bool)
    monkeypatch.setenv("RISKMPPI_COMMIT", "0123456789abcdef0123456789abcdef01234567")
    declared = environment("cpu")
    assert declared["commit"] == "0123456789abcdef0123456789abcdef01234567" and declared["dirty"] is None
    monkeypatch.setenv("RISKMPPI_COMMIT", head)
    assert environment("cpu")["dirty"] == plain["dirty"]


def _grid_line(path, out, spec: str) -> str:
    """The report's note of how much of the shipped spec's grid the results file holds."""
    write_report([str(path)], str(out))
    return next(
        line
        for line in out.read_text().splitlines()
        if line.startswith(f"Grid of `experiments/specs/{spec}.toml`")
    )


def test_report_says_how_much_of_a_shipped_grid_is_recorded_and_which_rows_are_short(tmp_path):
    """The committed UR5e results against ur5e.toml's grid (2 dynamics x 3 noises x 10 runs of the
    scene's task): the note counts the records by run id, row by row, independently of the tables."""
    path = ROOT / "experiments" / "results" / "ur5e.jsonl"
    records = read_results(path)
    spec = load_spec(SPECS / "ur5e.toml")
    grid = expand_runs(spec, _fake_tasks(spec, 1), "cpu")
    have = {r["id"] for r in records}
    line = _grid_line(path, tmp_path / "report.md", "ur5e")
    assert f"{sum(r['id'] in have for r in grid)} of {len(grid)} runs recorded" in line
    for dynamics in spec.dynamics:
        for noise in spec.parameters["motion_noise"]:
            row = [r for r in grid if r["dynamics"] == dynamics and r["parameters"]["motion_noise"] == noise]
            done = sum(r["id"] in have for r in row)
            assert (f"{dynamics}, motion_noise = {noise} {done}/{len(row)}" in line) == (done < len(row))


def test_report_says_how_many_runs_left_a_calls_limit_cut_off(tmp_path):
    """Table V's committed results (not complete) copied, with a note beside them that a call's
    limit cut off two of the runs left (and one of a finished run, which is not counted)."""
    import shutil

    path = tmp_path / "table5.jsonl"
    shutil.copy(ROOT / "experiments" / "results" / "table5.jsonl", path)
    spec = load_spec(SPECS / "table5.toml")
    have = {r["id"] for r in read_results(path)}
    grid = [r["id"] for r in expand_runs(spec, _fake_tasks(spec, spec.task_count), "cpu")]
    left = [i for i in grid if i not in have][:2]
    done = next(i for i in grid if i in have)
    notes = [
        {"id": i, "after_s": s, "shards": 17, "machine": "NVIDIA H200"}
        for i, s in zip([*left, done], [480.5, 300, 900])
    ]
    attempts_path(path).write_text("".join(json.dumps(n) + "\n" for n in notes))
    line = _grid_line(path, tmp_path / "report.md", "table5")
    assert (
        "2 of the runs left were cut off by a call's time limit (the longest after 480 s among 17 shards on NVIDIA H200)"
        in line
    )
    assert "saved a checkpoint" not in line and "`--deadline` holds such a run back" in line
    # with --checkpoints the cut-off saved one of them; a finished run that went on from one is counted
    notes[0]["checkpoint_step"] = 120
    attempts_path(path).write_text("".join(json.dumps(n) + "\n" for n in notes))
    records = read_results(path)
    plain = next(r for r in records if not r.get("segments"))  # the committed file has resumed runs too
    plain["segments"] = [{"from_step": 0, "to_step": 50}, {"from_step": 50, "to_step": 90}]
    resumed = sum(bool(r.get("segments")) for r in records)
    path.write_text("".join(json.dumps(r) + "\n" for r in records))
    line = _grid_line(path, tmp_path / "report.md", "table5")
    assert "; 1 of them saved a checkpoint to go on from (`--checkpoints`)." in line
    assert f" {resumed} recorded runs went on from a checkpoint" in line
    attempts_path(path).unlink()
    assert "cut off by a call's time limit" not in _grid_line(path, tmp_path / "report.md", "table5")


def test_a_hold_margin_parameter_reaches_the_gate_and_the_hold_sets():
    """``hold_margin`` of a grid fills GateConfig.hold_margin, and the loop's hold sets then cover
    (1 + m)^2 of the landing set's Mahalanobis radius squared."""
    import numpy as np

    import scenes
    from planner.experiments.spec import run_config
    from planner.loop.closed_loop import ClosedLoop

    spec = load_spec(SPECS / "hold_margin_cpu.toml")
    assert spec.parameters["hold_margin"] == [0, 0.25, 0.5] and spec.sweep == "hold_margin"
    scene, config = run_config(
        scenes.load(spec.scene_path), "integrator", {"hold_margin": 0.5, "samples": 8, "horizon": 2}, 0
    )
    assert config.gate.hold_margin == 0.5
    loop = ClosedLoop(scene, config)
    hold = loop.selector.hold_set(np.asarray(scene.start, dtype=np.float64))
    model = hold.model
    step = np.zeros(len(hold.park))
    step[0] = model.tolerance + 1.4 * model.scale * model.sigma  # 1.4 r along joint 0
    assert not hold.contains(hold.park + step) and hold.covers(hold.park + step)
    step[0] = model.tolerance + 1.6 * model.scale * model.sigma
    assert not hold.covers(hold.park + step)


def test_deadline_starts_only_the_runs_likely_to_end_in_time(serial_results, tmp_path, capsys):
    """``--deadline S``: a run whose expected wall (recorded runs like it on this kind of machine)
    exceeds the time left is not started and stays pending; unknown or short ones run."""
    spec, results, _ = serial_results
    records = read_results(results)
    argv = ["experiment", str(spec), "--serial", "--threads", "1"]

    def prior(wall: float) -> pathlib.Path:
        """The runs' records under other ids (so not done), each with this wall time."""
        path = tmp_path / f"prior-{wall:g}.jsonl"
        for r in records:
            append_result(path, {**r, "id": f"other-{r['id']}", "run_wall_s": wall})
        return path

    slow = tmp_path / "slow.jsonl"
    capsys.readouterr()
    assert main([*argv, "--results", str(slow), "--skip", str(prior(1000.0)), "--deadline", "300"]) == 0
    assert not slow.exists() and "0 runs appended" in (out := capsys.readouterr().out)
    assert "4 left for a later call (--deadline 300 s" in out
    quick = tmp_path / "quick.jsonl"
    assert main([*argv, "--results", str(quick), "--skip", str(prior(0.5)), "--deadline", "300"]) == 0
    assert sorted(r["id"] for r in read_results(quick)) == sorted(r["id"] for r in records)
    assert "left for a later call" not in capsys.readouterr().out
    # the longest expected first: runs of task 0 recorded as slow come before the others
    mixed = tmp_path / "mixed.jsonl"
    for r in records:
        append_result(
            mixed, {**r, "id": f"other-{r['id']}", "run_wall_s": 50.0 if r["task_set"] == "random" else 1.0}
        )
    order = tmp_path / "order.jsonl"
    assert main([*argv, "--results", str(order), "--skip", str(mixed), "--deadline", "300"]) == 0
    assert [r["task_set"] for r in read_results(order)] == ["random", "random", "scene", "scene"]
    # nothing known of these runs: they are started
    unknown = tmp_path / "unknown.jsonl"
    assert main([*argv, "--results", str(unknown), "--limit", "1", "--deadline", "300"]) == 0
    assert len(read_results(unknown)) == 1
    for bad in ("0", "-5", "nan", "soon"):
        with pytest.raises(SystemExit):
            main([*argv, "--results", str(unknown), "--deadline", bad])
    from planner.experiments.pool import ray_available

    if ray_available():  # on Ray it is refused before anything is read or written
        capsys.readouterr()
        ray_results = tmp_path / "ray.jsonl"
        assert main(["experiment", str(spec), "--results", str(ray_results), "--deadline", "300"]) == 2
        assert "--deadline: serial runs only" in capsys.readouterr().err and not ray_results.exists()


def test_a_run_cut_off_by_a_time_limit_is_noted_and_then_held_back(tmp_path):
    """SIGTERM (``timeout``'s signal at a device call's limit) during a run: the run in flight is
    written beside the results file (``.attempts``: id, seconds it had run, shards, machine) and
    the process exits 143. A later ``--deadline`` call among as many shards or more holds a run
    back where its cut-off time does not fit the time left; among fewer shards it runs it."""
    import signal
    import subprocess
    import sys
    import time

    spec = _spec(tmp_path, TINY.replace("runs = 1", "runs = 3").replace("max_steps = 40", "max_steps = 60"))
    results = tmp_path / "cut.jsonl"
    argv = [sys.executable, "-m", "planner.cli", "experiment", str(spec), "--serial", "--threads", "1",
            "--results", str(results), "--shard-pending", "0/1"]  # fmt: skip
    proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    t0 = time.monotonic()
    while not (results.exists() and results.read_text().strip()) and time.monotonic() - t0 < 240:
        time.sleep(0.2)
    time.sleep(0.3)  # a run has finished and the next (about 1 s) is in flight
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 143, out
    cut = read_attempts(results)
    assert len(cut) == 1, out
    (entry,) = cut
    finished = {r["id"] for r in read_results(results)}
    assert entry["id"] not in finished and entry["shards"] == 1 and entry["machine"] == "CPU"
    assert 0 < entry["after_s"] < time.monotonic() - t0 and f"run {entry['id']}: noted in" in out

    # say that run was cut off after over an hour among 3 shards: a 3-shard call of 300 s holds
    # it back, a 1-shard call runs it (fewer processes: it may run faster)
    attempts_path(results).write_text(json.dumps({**entry, "after_s": 5000.0, "shards": 3}) + "\nnot json\n")
    base = ["experiment", str(spec), "--serial", "--threads", "1", "--skip", str(results)]
    base += ["--deadline", "300"]
    held, alone = tmp_path / "held.jsonl", tmp_path / "alone.jsonl"
    handler = signal.getsignal(signal.SIGTERM)
    assert main([*base, "--results", str(held), "--shard-pending", "0/3"]) == 0
    assert signal.getsignal(signal.SIGTERM) == handler  # put back after the runs
    assert entry["id"] not in {r["id"] for r in read_results(held)}  # dealt first, held back
    assert main([*base, "--results", str(alone), "--shard-pending", "0/1"]) == 0
    assert entry["id"] in {r["id"] for r in read_results(alone)}


def test_a_ray_grid_cut_off_notes_its_runs_in_flight_and_shuts_down(tmp_path):
    """SIGTERM to a Ray driver: each run still on a worker is noted beside the results file (its
    id, the seconds since it went out, the worker count as ``shards``), none of them is in the
    results file, every line of that file is whole, and the driver exits 143 after shutting its
    local cluster down (no Ray process of it is left)."""
    pytest.importorskip("ray")
    import signal
    import subprocess
    import sys
    import time

    spec = _spec(tmp_path, TINY.replace("runs = 1", "runs = 4").replace("max_steps = 40", "max_steps = 60"))
    results = tmp_path / "ray_cut.jsonl"
    argv = [sys.executable, "-m", "planner.cli", "experiment", str(spec), "--cpus", "2", "--threads", "1",
            "--results", str(results)]  # fmt: skip
    proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)  # fmt: skip
    t0 = time.monotonic()
    while not (results.exists() and results.read_text().strip()) and time.monotonic() - t0 < 300:
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 143, out
    finished = [json.loads(line) for line in results.read_text().splitlines()]  # every line whole
    # the file itself: read_attempts keeps only entries that say something (after_s > 0), and a
    # run sent out just before the signal may have run for less than 0.05 s
    cut = [json.loads(line) for line in attempts_path(results).read_text().splitlines()]
    assert 1 <= len(cut) <= 2 and len(finished) + len(cut) <= 16, out
    for entry in cut:
        assert entry["id"] not in {r["id"] for r in finished} and entry["shards"] == 2
        assert entry["machine"] == "CPU" and 0 <= entry["after_s"] < time.monotonic() - t0
        assert f"run {entry['id']}: noted in" in out
    left = subprocess.run(["pgrep", "-s", str(proc.pid)], capture_output=True, text=True)
    deadline = time.monotonic() + 30
    while left.stdout.strip() and time.monotonic() < deadline:  # Ray's processes take a moment to go
        time.sleep(0.5)
        left = subprocess.run(["pgrep", "-s", str(proc.pid)], capture_output=True, text=True)
    assert not left.stdout.strip(), f"processes of the driver's session left: {left.stdout}"


def test_wall_estimate_takes_the_closest_records_of_this_machine():
    from planner.experiments.spec import WallEstimate

    def rec(task, wall, weights=(10, 0.1), card="NVIDIA H200", **extra):
        return {"dynamics": "newton", "task_set": "random", "task": task, "parameters": {"cost_weights": list(weights)},
                "device": "cuda:0", "card": card, "run_wall_s": wall, **extra}  # fmt: skip

    est = WallEstimate([rec(0, 10.0), rec(0, 30.0), rec(0, 20.0), rec(1, 100.0), rec(2, 7.0, weights=(5, 0.1)),
                        rec(0, 999.0, card="NVIDIA H100 80GB HBM3"), rec(0, 999.0, reused_from={"experiment": "x"}),
                        {**rec(0, 999.0), "error": "Traceback"}], "NVIDIA H200")  # fmt: skip
    run = {k: v for k, v in rec(0, None).items() if k in ("dynamics", "task_set", "task", "parameters")}
    assert est(run) == 20.0  # the same task and weights: median of 10, 30, 20 (others' records left out)
    assert (
        est({**run, "task": 5}) == 25.0
    )  # no record of task 5: the same weights, any task (10, 20, 30, 100)
    assert est({**run, "task": 2, "parameters": {"cost_weights": [1, 0.1]}}) == 7.0  # task 2 at other weights
    assert est({**run, "task": 9, "parameters": {"cost_weights": [1, 0.1]}}) is None
    assert est({**run, "dynamics": "rmdesko"}) is None
    est.add(rec(9, 4.0, weights=(1, 0.1)))
    assert est({**run, "task": 9, "parameters": {"cost_weights": [1, 0.1]}}) == 4.0
    # a card without records of its own takes other cards' (never the CPU's), a CPU only the CPU's
    h100 = WallEstimate(
        [rec(0, 50.0), rec(0, 5000.0, card="AMD EPYC", device="cpu")], "NVIDIA H100 80GB HBM3"
    )
    assert h100(run) == 50.0
    assert WallEstimate([rec(0, 50.0)], "CPU")(run) is None
    cpu = WallEstimate([rec(0, 50.0), rec(0, 5000.0, card="AMD EPYC", device="cpu")], "CPU")
    assert cpu(run) == 5000.0
    # runs a time limit cut off: at least the time they had run, where as many processes or more
    # share the machine now; the longest cut of a run counts, other machines' are left out
    cut = [{"id": "r", "after_s": 600.0, "shards": 17, "machine": "NVIDIA H200"},
           {"id": "r", "after_s": 400.0, "shards": 5, "machine": "NVIDIA H200"},
           {"id": "r", "after_s": 9000.0, "shards": 1, "machine": "NVIDIA H100 80GB HBM3"},
           {"id": "q", "after_s": 5.0, "shards": 1, "machine": "NVIDIA H200"}]  # fmt: skip
    records = [rec(0, 10.0), rec(0, 30.0), rec(0, 20.0)]
    assert WallEstimate(records, "NVIDIA H200", cut, shards=17)({**run, "id": "r"}) == 600.0
    assert WallEstimate(records, "NVIDIA H200", cut, shards=8)({**run, "id": "r"}) == 400.0
    assert WallEstimate(records, "NVIDIA H200", cut, shards=4)({**run, "id": "r"}) == 20.0  # the median
    assert WallEstimate(records, "NVIDIA H200", cut, shards=17)({**run, "id": "q"}) == 20.0  # cut short early
    assert WallEstimate([], "NVIDIA H200", cut, shards=17)({**run, "id": "q"}) == 5.0


def test_shards_agree_when_handed_their_own_file_twice(serial_results, tmp_path, capsys):
    """gpu_session.sh passes every shard file as --skip, the shard's own (its --results) too. Read
    twice, a shard's own records weighed double in its wall estimates, so shards ordered the
    pending runs differently and dealt some to two shards (4 of 84 H200 runs ran twice,
    2026-12-24). Each file is read once: the shards see the same records and split them
    disjointly. Here the other-id records only set the estimates (medians per task and weights)."""
    spec, results, _ = serial_results
    records = read_results(results)
    done = tmp_path / "done.jsonl"
    for r in records[:2]:
        append_result(done, r)
    p1, p2 = records[2], records[3]
    own = [tmp_path / "part-0.jsonl", tmp_path / "part-1.jsonl"]
    append_result(own[0], {**p2, "id": "x0", "run_wall_s": 1000.0})
    append_result(own[1], {**p2, "id": "x1", "run_wall_s": 1.0})
    append_result(own[1], {**p1, "id": "x2", "run_wall_s": 500.0})
    # the shards run at once: each reads the others' files as they were before any started (a
    # copy taken now) and its own as its --results and a --skip, as gpu_session.sh passes them
    before = []
    for path in own:
        before.append(tmp_path / f"before-{path.name}")
        before[-1].write_text(path.read_text())
    argv = ["experiment", str(spec), "--serial", "--threads", "1", "--deadline", "3000", "--skip", str(done)]
    taken = []
    for i in range(2):
        skips = [arg for k in range(2) for arg in ("--skip", str(own[k] if k == i else before[k]))]
        assert main([*argv, *skips, "--results", str(own[i]), "--shard-pending", f"{i}/2"]) == 0
        capsys.readouterr()
        taken.append([r["id"] for r in read_results(own[i]) if not r["id"].startswith("x")])
    assert sorted(taken[0] + taken[1]) == sorted([p1["id"], p2["id"]]), taken


def test_shards_deal_alike_while_a_peer_writes_its_reused_copies(serial_results, tmp_path, capsys):
    """A shard appends its reused copies (--reuse) to its file as it starts; a peer starting a
    moment later reads them. Were they finished runs to it, its pending list would be shorter
    and its deal shifted: two shards would take one run and none another. The split ignores
    reused copies (every shard derives them from the same sources); a copy already held is not
    appended again on a later call."""
    spec, results, _ = serial_results
    records = read_results(results)
    done, other = tmp_path / "done.jsonl", tmp_path / "other.jsonl"
    append_result(done, records[0])
    append_result(other, records[1])  # the same run, recorded elsewhere: shard 0's part reuses it
    own = [tmp_path / "part-0.jsonl", tmp_path / "part-1.jsonl"]
    argv = ["experiment", str(spec), "--serial", "--threads", "1", "--reuse", str(other), "--skip", str(done)]
    assert main([*argv, "--results", str(own[0]), "--shard-pending", "0/2"]) == 0
    # shard 1 started while shard 0 held only its copy (its run not finished yet)
    early = tmp_path / "part-0-early.jsonl"
    early.write_text(
        "".join(line + "\n" for line in own[0].read_text().splitlines() if '"reused_from"' in line)
    )
    assert early.read_text()
    assert main([*argv, "--skip", str(early), "--results", str(own[1]), "--shard-pending", "1/2"]) == 0
    ran = [[r["id"] for r in read_results(path) if "reused_from" not in r] for path in own]
    assert sorted(ran[0] + ran[1]) == sorted(r["id"] for r in records[2:]), ran
    # a later call of shard 0: nothing left, and its copy is not written twice
    assert main([*argv, "--skip", str(own[1]), "--results", str(own[0]), "--shard-pending", "0/2"]) == 0
    copies = [r["id"] for r in read_results(own[0]) if "reused_from" in r]
    assert copies == [records[1]["id"]]
    capsys.readouterr()


def test_shard_pending_splits_what_is_left_evenly(serial_results, tmp_path, capsys):
    """``--shard-pending I/N``: N processes that see the same finished runs each take 1/N of the
    runs still pending (not of the grid), disjoint, together all of them."""
    spec, results, _ = serial_results
    records = read_results(results)
    done = tmp_path / "done.jsonl"
    for r in records[:2]:  # two runs finished already
        append_result(done, r)
    argv = ["experiment", str(spec), "--serial", "--threads", "1", "--skip", str(done)]
    parts = []
    for i in range(2):
        part = tmp_path / f"part-{i}.jsonl"
        assert main([*argv, "--results", str(part), "--shard-pending", f"{i}/2"]) == 0
        assert f"(part {i} of 2 of the pending runs), 2 already in" in capsys.readouterr().out
        parts.append([r["id"] for r in read_results(part)])
    assert [len(p) for p in parts] == [1, 1]  # one each of the two pending runs
    assert sorted(parts[0] + parts[1]) == sorted(r["id"] for r in records[2:])
    assert (
        main([*argv, "--results", str(tmp_path / "x.jsonl"), "--shard", "0/2", "--shard-pending", "0/2"]) == 2
    )
    assert "--shard and --shard-pending exclude each other" in capsys.readouterr().err


def test_a_report_header_lists_every_delta_and_horizon_of_its_runs(tmp_path):
    """A user's grid that sweeps Delta (and, here, H): the section's header gives every value the
    records hold, not the first record's alone (it read "Delta = 0.1" for a 0.1 / 0.2 sweep)."""
    records = read_results(ROOT / "experiments" / "results" / "ur5e_cpu_reduced.jsonl")
    assert {r["delta"] for r in records} == {0.1} and len(records) >= 2
    records[-1] = {**records[-1], "delta": 0.2, "horizon": 9}
    path = tmp_path / "sweep.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in records))
    write_report([str(path)], str(tmp_path / "report.md"))
    header = next(
        line for line in (tmp_path / "report.md").read_text().splitlines() if line.startswith("Spec `")
    )
    assert "Delta = 0.1, 0.2," in header and f"H = 9, {records[0]['horizon']}," in header
    # a scene without riskmppi:motionNoise: its runs used the simulator's default, which the header names
    from planner.dynamics.simulation import DEFAULT_MOTION_NOISE

    path.write_text("".join(json.dumps({**r, "motion_noise": None}) + "\n" for r in records))
    write_report([str(path)], str(tmp_path / "report.md"))
    text = (tmp_path / "report.md").read_text()
    assert f"w_d = {DEFAULT_MOTION_NOISE} (the default)," in text and "None" not in text.split("## ")[1].splitlines()[2]


def test_a_grid_runs_a_learned_dynamics_with_weights_of_ones_own(tmp_path, capsys):
    """``[weights]`` in a spec: the runs of that dynamics use the named file (one of another joint
    count or a corrupt one is refused before anything runs, naming it), their ids and records carry
    the file's content hash (retrained weights are other runs), and a shipped-weights dynamics
    keeps its ids."""
    import shutil

    from planner.experiments.spec import weights_hash

    own = tmp_path / "mine.pt"
    shutil.copy(ROOT / "rmdesko" / "weights" / "ur5e_rmdesko.pt", own)
    text = (
        'name = "own_weights"\nscene = "{scene}"\ndevice = "cpu"\ndynamics = ["integrator", "rmdesko"]\n'
        'runs = 1\n[tasks]\nsets = ["scene"]\ncount = 1\n[parameters]\nsamples = 8\nhorizon = 3\n'
        'max_steps = 3\n[weights]\nrmdesko = "{weights}"\n'
    )
    spec_path = tmp_path / "grid.toml"
    results = tmp_path / "r.jsonl"

    def write(weights: str) -> None:
        spec_path.write_text(text.format(scene=ROOT / "scenes" / "ur5e_rebar.usda", weights=weights))

    for bad, needle in (
        (str(ROOT / "rmdesko" / "weights" / "panda_rmdesko.pt"), "nq = 7 joints, expected 6"),
        ("missing.pt", "no such file"),
    ):
        write(bad)
        assert main(["experiment", str(spec_path), "--serial", "--results", str(results)]) == 2
        err = capsys.readouterr().err
        assert needle in err and len(err.strip().splitlines()) == 1 and not results.exists()
    write("mine.pt")  # beside the spec
    spec = load_spec(spec_path)
    runs = expand_runs(
        spec, {"scene": [{"index": 0, "start": [0.0] * 6, "goal_position": [0.4, 0, 0.4]}]}, "cpu"
    )
    learned = next(r for r in runs if r["dynamics"] == "rmdesko")
    assert learned["weights"] == weights_hash(own) and learned["weights_path"] == str(own)
    assert "weights" not in next(r for r in runs if r["dynamics"] == "integrator")
    assert main(["experiment", str(spec_path), "--serial", "--results", str(results)]) == 0
    records = {r["dynamics"]: r for r in read_results(results)}
    assert records["rmdesko"]["weights"] == weights_hash(own) and records["rmdesko"]["id"] == learned["id"]
    assert records["rmdesko"]["outcome"]["uncertified_commands"] == 0
    spec_path.write_text(spec_path.read_text().replace("rmdesko = ", "integrator = "))
    with pytest.raises(InputError, match="'integrator' is not a learned dynamics"):
        load_spec(spec_path)


def test_a_report_of_ones_own_grid_has_no_paper_framing(tmp_path):
    """Results of a grid that is not a shipped spec: no "the paper's Tables II-V" title, no list
    of the shipped specs it lacks; the shipped ones keep both."""
    records = read_results(ROOT / "experiments" / "results" / "ur5e_cpu_reduced.jsonl")
    own = [{**r, "experiment": {**r["experiment"], "name": "my_arm", "title": "My arm"}} for r in records]
    path = tmp_path / "mine.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in own))
    write_report([str(path)], str(tmp_path / "mine.md"))
    text = (tmp_path / "mine.md").read_text()
    assert text.startswith("# Experiments\n") and "paper" not in text.split("## My arm")[0]
    assert "Not in these results yet" not in text and "## My arm" in text
    write_report(
        [str(ROOT / "experiments" / "results" / "ur5e_cpu_reduced.jsonl")], str(tmp_path / "ur5e.md")
    )
    shipped = (tmp_path / "ur5e.md").read_text()
    assert (
        shipped.startswith("# Experiments: the paper's Tables II-V") and "Not in these results yet" in shipped
    )

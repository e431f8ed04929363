"""benchmarks/gpu_session.sh's table2 part, run on the CPU over tests/data/smoke.toml: the
shards of three calls on one machine resume each other's work, hold back a run an earlier call's
limit cut off until fewer shards share the machine, and run every run once."""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import subprocess
import sys

import pytest
from conftest import ROOT, experiment_cut_at_first_checkpoint


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
def test_sharded_calls_finish_the_grid_once_and_hold_back_a_cut_off_run(tmp_path):
    results, out = tmp_path / "results", tmp_path / "out"
    env = {
        **os.environ,
        "PATH": f"{pathlib.Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}",
        "DEVICE": "cpu",
        "WARMUP": "0",
        "MPS": "0",
        "SAVE_KERNELS": "0",
        "OUT": str(out),
        "RESULTS": str(results),
        "TMPDIR": str(tmp_path),
        "SPECS_DIR": "tests/data",
        "CHECKPOINTS": "0",  # the hold-back of runs that are lost whole when cut off
    }

    def call(grid_args: str, jobs: int = 2) -> str:
        done = subprocess.run(
            ["bash", "benchmarks/gpu_session.sh", "table2"],
            cwd=ROOT, env={**env, "GRIDS": f"smoke:{jobs}:{grid_args}"}, capture_output=True, text=True,
            timeout=600,
        )  # fmt: skip
        assert done.returncode == 0, done.stdout + done.stderr
        return done.stdout

    def ids() -> list[str]:
        return [
            json.loads(line)["id"]
            for f in results.glob("smoke-*.jsonl")
            for line in f.read_text().splitlines()
        ]

    call("--limit 1")  # a call cut short: one run per shard
    assert len(ids()) == 2 and len(set(ids())) == 2
    # one pending run was cut off by an earlier call's limit after an hour among 2 shards (the
    # note `riskmppi experiment` leaves on SIGTERM, beside a shard's file): held back in a
    # 2-shard call, run in a 1-shard one
    import scenes
    from planner.experiments.spec import attempts_path, expand_runs, load_spec, make_tasks

    spec = load_spec(ROOT / "tests" / "data" / "smoke.toml")
    grid = [r["id"] for r in expand_runs(spec, make_tasks(spec, scenes.load(spec.scene_path), "cpu"), "cpu")]
    long_run = next(i for i in grid if i not in ids())
    first_file = sorted(results.glob("smoke-*.jsonl"))[0]
    entry = {"id": long_run, "after_s": 3600.0, "shards": 2, "machine": "CPU"}
    attempts_path(first_file).write_text(json.dumps(entry) + "\n")
    second = call("")  # the next call on the warm machine: the rest, split between the shards
    logs = "".join(f.read_text() for f in results.glob("smoke-*.log"))  # to diagnose a failure
    assert len(ids()) == 7 and len(set(ids())) == 7 and long_run not in ids(), second + logs
    assert "left for a later call" in second
    assert len(list(results.glob("smoke-*.jsonl"))) == 4  # a file per shard and call
    call("", jobs=1)
    assert len(ids()) == 8 and len(set(ids())) == 8, ids()  # the whole grid, no run twice
    assert sorted(ids()) == sorted(grid) and (out / "smoke.tar.gz").is_file()
    assert not list(tmp_path.glob("smoke-done-*"))  # the copies the shards read are gone


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
def test_a_call_goes_on_from_the_checkpoint_of_a_run_an_earlier_limit_cut_off(tmp_path):
    """CHECKPOINTS=1 (default): the shards save a run the limit cuts off and share the folder
    ($RESULTS/checkpoints, in the tarball); the next call goes on from the checkpoint and the
    record lists both parts. The cut-off here is a real SIGTERM to ``riskmppi experiment``."""

    results, out = tmp_path / "results", tmp_path / "out"
    folder = results / "checkpoints"
    results.mkdir()
    spec = ROOT / "tests" / "data" / "smoke.toml"
    status, log = experiment_cut_at_first_checkpoint(spec, results / "smoke-0-000000.jsonl", folder)
    assert status == 143, log
    (saved,) = folder.glob("*.pt")
    env = {
        **os.environ,
        "PATH": f"{pathlib.Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}",
        "DEVICE": "cpu", "WARMUP": "0", "MPS": "0", "SAVE_KERNELS": "0", "OUT": str(out),
        "RESULTS": str(results), "TMPDIR": str(tmp_path), "SPECS_DIR": "tests/data", "GRIDS": "smoke:2:",
    }  # fmt: skip
    done = subprocess.run(["bash", "benchmarks/gpu_session.sh", "table2"], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600)  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    logs = "".join(f.read_text() for f in results.glob("smoke-*.log"))
    assert "1 of them go on from a checkpoint" in logs
    records = [json.loads(line) for f in results.glob("smoke-*.jsonl") for line in f.read_text().splitlines()]
    assert len({r["id"] for r in records}) == len(records) == 8  # the whole grid, none twice
    (resumed,) = [r for r in records if r["id"] == saved.stem]
    assert len(resumed["segments"]) == 2 and resumed["outcome"]["resumed_at"] == [
        resumed["segments"][0]["to_step"]
    ]
    assert not list(folder.glob("*.pt"))

"""benchmarks/gpu_session.sh's table2 part, run on the CPU over experiments/specs/smoke.toml: the
shards of two calls on one machine resume each other's work and run every run once."""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import subprocess
import sys

import pytest
from conftest import ROOT


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
def test_two_calls_of_sharded_runs_finish_the_grid_with_no_run_twice(tmp_path):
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
    }

    def call(grid_args: str) -> str:
        done = subprocess.run(
            ["bash", "benchmarks/gpu_session.sh", "table2"],
            cwd=ROOT, env={**env, "GRIDS": f"smoke:2:{grid_args}"}, capture_output=True, text=True, timeout=600,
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
    second = call("")  # the next call on the warm machine: the rest, split between the shards
    assert len(ids()) == 8 and len(set(ids())) == 8, ids()  # the whole grid, no run twice
    assert "8 smoke runs" in second and (out / "smoke.tar.gz").is_file()
    assert len(list(results.glob("smoke-*.jsonl"))) == 4  # a file per shard and call
    assert not list(tmp_path.glob("smoke-done-*"))  # the copies the shards read are gone

"""benchmarks/warm_kernels.py: the modules a run loads, recorded, then compiled up front from the record."""

from __future__ import annotations

import subprocess
import sys

from conftest import ROOT

SCRIPT = ROOT / "benchmarks" / "warm_kernels.py"


def _run(*argv: str) -> subprocess.CompletedProcess:
    scene = str(ROOT / "scenes" / "sphere_radius.usda")
    args = [sys.executable, str(SCRIPT), scene, "--device", "cpu", "--samples", "16", "--horizon", "4", *argv]
    return subprocess.run(args, capture_output=True, text=True, timeout=300)


def test_recorded_modules_cover_the_next_run_and_unknown_hints_are_named(tmp_path):
    record, hints = tmp_path / "loaded.txt", tmp_path / "hints.txt"
    done = _run("--collision", "both", "--steps", "2", "--hints", "/dev/null", "--record", str(record))
    assert done.returncode == 0, done.stderr
    names = record.read_text().split()
    # the loop's own kernels and Newton's contact pipeline (--collision both) were loaded
    assert {"kernels.kinematics", "kernels.contact_cost", "newton._src.sim.collide"} <= set(names), names
    assert "loaded by the steps, not hinted" in done.stdout  # nothing was hinted
    hints.write_text("# a comment\n" + "\n".join(names) + "\nno_such_module_abc\n")
    done = _run("--collision", "both", "--steps", "2", "--hints", str(hints))
    assert done.returncode == 0, done.stderr
    # every module the run loaded was compiled before its steps: the steps loaded none
    assert "loaded by the steps, not hinted" not in done.stdout, done.stdout
    assert "hints naming no module here (1): no_such_module_abc" in done.stdout
    missing = _run("--hints", str(tmp_path / "absent.txt"))
    assert missing.returncode == 2 and "--hints" in missing.stderr and "absent.txt" in missing.stderr

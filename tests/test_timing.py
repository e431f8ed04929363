"""planner.timing (the stage timer and the benchmarks' timers) and planner.errors' script wrapper
(a benchmark's bad input: one line on stderr, exit status 2)."""

from __future__ import annotations

import pathlib
import subprocess
import sys
import time

import pytest

from planner.errors import InputError, exit_with_user_errors
from planner.timing import StageTimer, best_time_ms, call_times_ms, timed_call

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_stage_timer_adds_the_time_since_start_per_stage():
    timer = StageTimer({"optimize": 0.0})
    past = time.perf_counter() - 2.0
    timer.add("optimize", past)
    timer.add("optimize", past)
    timer.add("gate", time.perf_counter())
    assert timer.seconds["optimize"] >= 4.0 and 0.0 <= timer.seconds["gate"] < timer.seconds["optimize"]


def test_call_times_warm_up_then_time_every_call():
    calls = []
    times = call_times_ms(lambda: calls.append(1), repeat=4, device="cpu", warmup=3)
    assert len(calls) == 7 and len(times) == 4 and all(t >= 0.0 for t in times)
    value, ms = timed_call(lambda: "done", "cpu")
    assert value == "done" and ms >= 0.0
    assert 0.0 <= best_time_ms(lambda: None, 3, "cpu")


def test_exit_with_user_errors_prints_one_line_and_exits_2(capsys):
    def bad() -> int:
        raise InputError("--checks: expected a positive integer")

    with pytest.raises(SystemExit) as stop:
        exit_with_user_errors(bad, "gate.py")
    assert stop.value.code == 2
    assert capsys.readouterr().err == "gate.py: error: --checks: expected a positive integer\n"
    with pytest.raises(SystemExit) as stop:
        exit_with_user_errors(lambda: 3)
    assert stop.value.code == 3
    with pytest.raises(ZeroDivisionError):  # a bug keeps its traceback
        exit_with_user_errors(lambda: 1 / 0)


def test_a_benchmark_with_a_bad_option_says_so_in_one_line():
    """Run as a script (no sys.path patching): benchmarks/contact.py with a malformed variant."""
    result = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "contact.py"), "--variants", "coarse:convex_hull"],
        capture_output=True, text=True, cwd=ROOT / "benchmarks", timeout=300,
    )  # fmt: skip
    assert result.returncode == 2, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip() and "warning" not in line.lower()]
    assert lines == [
        "contact.py: error: --variants 'coarse:convex_hull': expected "
        "RESOLUTION:LINK_SHAPE[+sdf][+noreduce][+nointerior]"
    ]

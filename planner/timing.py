"""Wall-clock timing of device work, one helper for the closed loop's stage timer and the benchmarks.

Kernel launches (torch's and Warp's) are asynchronous on CUDA: a clock read right after a launch
measures the launch, not the work. Every reading here first waits for the device
(``synchronize``, a device-wide wait covering every stream); on the CPU the work is done when the
call returns. Speed is reported only by benchmarks/ (docs/benchmarks.md), never asserted in tests.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TypeVar

import torch

__all__ = ["StageTimer", "best_time_ms", "call_times_ms", "synchronize", "timed_call"]

T = TypeVar("T")


def synchronize(device: str) -> None:
    """Wait until the device has finished its queued work (nothing to wait for on the CPU)."""
    if str(device).startswith("cuda"):
        torch.cuda.synchronize(device)


def timed_call(function: Callable[[], T], device: str) -> tuple[T, float]:
    """``function()`` and its wall time [ms], the device synchronised before and after."""
    synchronize(device)
    start = time.perf_counter()
    value = function()
    synchronize(device)
    return value, 1e3 * (time.perf_counter() - start)


def call_times_ms(function: Callable[[], object], repeat: int, device: str, warmup: int = 0) -> list[float]:
    """Wall times [ms] of ``repeat`` calls of ``function()`` after ``warmup`` untimed ones (compiles,
    buffer growth), each synchronised as in ``timed_call``."""
    for _ in range(max(int(warmup), 0)):
        function()
    return [timed_call(function, device)[1] for _ in range(max(int(repeat), 1))]


def best_time_ms(function: Callable[[], object], repeat: int, device: str) -> float:
    """Best of ``repeat`` wall times [ms] of ``function()`` (``call_times_ms``)."""
    return min(call_times_ms(function, repeat, device))


@dataclass
class StageTimer:
    """Seconds per stage of one control step: ``add(stage, start)`` adds the time since
    ``start = time.perf_counter()``, the device synchronised first (``synchronize``)."""

    seconds: dict[str, float] = field(default_factory=dict)
    #: wait for torch's current stream only, not the whole device: work on another stream (the
    #: next step's speculative MPPI, planner/loop/speculate.py) goes on while a stage is timed
    stream_only: bool = False

    def add(self, stage: str, start: float, device: str = "cpu") -> None:
        """Add perf_counter() - start [s] to ``stage``."""
        if self.stream_only and str(device).startswith("cuda"):
            torch.cuda.current_stream(device).synchronize()
        else:
            synchronize(device)
        self.seconds[stage] = self.seconds.get(stage, 0.0) + time.perf_counter() - start

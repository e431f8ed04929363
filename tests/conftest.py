"""Shared fixtures: the Warp devices to test on (CPU always, CUDA when present)."""

from __future__ import annotations

import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
SCENES = ROOT / "scenes"


def _cuda_available() -> bool:
    try:
        import warp as wp

        wp.config.quiet = True
        wp.init()
        return wp.get_cuda_device_count() > 0
    except Exception:
        return False


DEVICES = ["cpu"] + (["cuda:0"] if _cuda_available() else [])


@pytest.fixture(params=DEVICES)
def device(request) -> str:
    """Warp device string; parametrises a test over CPU and (when present) CUDA."""
    return request.param


@pytest.fixture
def rng():
    import numpy as np

    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def scenes_dir() -> pathlib.Path:
    return SCENES


def experiment_cut_at_first_checkpoint(spec, results, folder, every: int = 2) -> tuple[int, str]:
    """Run ``riskmppi experiment SPEC --serial --checkpoints FOLDER`` in a subprocess and send it
    SIGTERM (a device call's limit) as soon as a run has saved a checkpoint; returns (exit
    status, output)."""
    import signal
    import subprocess
    import sys
    import time

    argv = [sys.executable, "-m", "planner.cli", "experiment", str(spec), "--serial", "--threads", "1",
            "--results", str(results), "--checkpoints", str(folder), "--checkpoint-every", str(every)]  # fmt: skip
    proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    t0 = time.monotonic()
    while not list(pathlib.Path(folder).glob("*.pt")) and proc.poll() is None and time.monotonic() - t0 < 240:
        time.sleep(0.02)
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=120)
    return proc.returncode, out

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

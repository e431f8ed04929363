"""Weights files: a model's parameters together with the config that built it.

A weights file is ``torch.save`` of a plain dict (tensors, numbers, strings, lists, dicts), so
it loads with ``torch.load(..., weights_only=True)`` and cannot run code:

    format        "riskmppi-dynamics-weights"
    version       1
    config        ModelConfig.to_dict()
    state_dict    the model's parameters and normalisation buffers
    dataset       the training dataset's metadata (robot, dt, noise, seed, ...)
    training      how it was trained (epochs, best epoch, validation loss, seed, ...)
"""

from __future__ import annotations

import os
import pathlib
import pickle
from typing import Any

import torch

from .base import DynamicsModel, ModelConfig
from .errors import WeightsError
from .models import build_model

__all__ = ["WEIGHTS_FORMAT", "WEIGHTS_VERSION", "save_weights", "load_weights"]

WEIGHTS_FORMAT = "riskmppi-dynamics-weights"
WEIGHTS_VERSION = 1


def save_weights(
    path: str | os.PathLike,
    model: DynamicsModel,
    dataset: dict[str, Any] | None = None,
    training: dict[str, Any] | None = None,
) -> pathlib.Path:
    """Write ``model`` (on any device; stored on the CPU) with its config and provenance."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": WEIGHTS_FORMAT,
        "version": WEIGHTS_VERSION,
        "config": model.config.to_dict(),
        "state_dict": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
        "dataset": dict(dataset or {}),
        "training": dict(training or {}),
    }
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)  # a reader never sees half a file
    return path


def load_weights(
    path: str | os.PathLike,
    model: str | None = None,
    nq: int | None = None,
    device: str | torch.device = "cpu",
) -> tuple[DynamicsModel, dict[str, Any]]:
    """Load a weights file; returns (model in eval mode on ``device``, the file's dict less state_dict).

    ``model`` / ``nq``, when given, must match the file. Raises FileNotFoundError when missing and
    WeightsError (naming the file) when corrupt, foreign, or inconsistent with its config.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(2, "weights file not found", str(path))
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types (UnpicklingError, RuntimeError, EOFError...)
        # one line: torch's weights_only message runs to a page and advises weights_only=False
        lines = str(exc).strip().splitlines()
        detail = "not a torch weights file" if isinstance(exc, pickle.UnpicklingError) or not lines else lines[0]
        raise WeightsError(f"{path}: not a readable weights file ({type(exc).__name__}: {detail})") from exc
    if not isinstance(payload, dict) or payload.get("format") != WEIGHTS_FORMAT:
        raise WeightsError(
            f"{path}: not a riskmppi dynamics weights file (format {WEIGHTS_FORMAT!r} expected)"
        )
    if payload.get("version") != WEIGHTS_VERSION:
        raise WeightsError(f"{path}: weights version {payload.get('version')!r}, expected {WEIGHTS_VERSION}")
    try:
        config = ModelConfig.from_dict(payload["config"])
        net = build_model(config)
    except (KeyError, TypeError, ValueError) as exc:
        raise WeightsError(f"{path}: invalid model config ({exc})") from exc
    if model is not None and config.name != model.strip().lower():
        raise WeightsError(f"{path}: holds a {config.name!r} model, expected {model!r}")
    if nq is not None and config.nq != nq:
        raise WeightsError(f"{path}: model is for nq = {config.nq} joints, expected {nq}")
    state = payload.get("state_dict")
    if not isinstance(state, dict):
        raise WeightsError(f"{path}: missing state_dict")
    try:
        net.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()
        raise WeightsError(
            f"{path}: parameters do not match the {config.name!r} architecture in its config ({' '.join(first[:3])})"
        ) from exc
    for name, value in net.state_dict().items():
        if value.is_floating_point() and not torch.isfinite(value).all():
            raise WeightsError(f"{path}: parameter {name} holds NaN or infinite values")
    info = {k: v for k, v in payload.items() if k != "state_dict"}
    return net.to(device).eval(), info

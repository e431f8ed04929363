"""Errors for unusable datasets and weight files (the CLI turns them into one ``error:`` line)."""

from __future__ import annotations

__all__ = ["DatasetError", "WeightsError"]


class DatasetError(ValueError):
    """A dataset file or array is unusable. The message names the file and the field at fault."""


class WeightsError(ValueError):
    """A weights file is corrupt, not ours, or does not match the model asked for."""

"""One module per ``riskmppi`` subcommand; shared argument helpers here."""

from __future__ import annotations

__all__ = ["delta_argument", "non_negative_int", "positive_int", "positive_seconds", "seed"]


def delta_argument(scene, value: float | None, flag: str = "--risk") -> float:
    """The risk tolerance a command uses: ``value`` if given (checked to lie in (0, 1)), else the
    scene's. Raises InputError naming ``flag``."""
    import scenes
    from planner.errors import InputError
    from scenes.scene import check_delta

    if value is None:
        return scene.delta
    try:
        return check_delta(value, flag)
    except scenes.SceneError as exc:
        raise InputError(str(exc)) from None


def _int_at_least(text: str, low: int, what: str) -> int:
    """An argparse ``type`` body: ``text`` as an integer >= ``low``, else ArgumentTypeError."""
    import argparse

    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if value < low:
        raise argparse.ArgumentTypeError(f"expected {what}, got {value}")
    return value


def positive_int(text: str) -> int:
    """argparse ``type`` for counts (samples, horizon, steps, ...): an integer >= 1."""
    return _int_at_least(text, 1, "a positive integer")


def non_negative_int(text: str) -> int:
    """argparse ``type`` for counts that may be 0 (an optional part's size): an integer >= 0."""
    return _int_at_least(text, 0, "a non-negative integer")


def seed(text: str) -> int:
    """argparse ``type`` for seeds: an integer >= 0 (NumPy's generators refuse negative seeds)."""
    return _int_at_least(text, 0, "a non-negative integer")


def positive_seconds(text: str) -> float:
    """argparse ``type`` for durations: a finite number of seconds > 0."""
    import argparse
    import math

    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a number of seconds > 0, got {text!r}")
    return value

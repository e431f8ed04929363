"""Errors that reach the user as one clear line (the CLI prints them without a traceback)."""

from __future__ import annotations

__all__ = ["InputError", "user_errors"]


class InputError(ValueError):
    """Bad input from the user: a file, an argument or a value. The message names it."""


def user_errors() -> tuple[type[BaseException], ...]:
    """Every exception type that means "the input is wrong", not "riskmppi is broken"."""
    from scenes.errors import SceneError

    return (InputError, SceneError, FileNotFoundError, IsADirectoryError, PermissionError)

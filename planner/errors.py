"""Errors that reach the user as one clear line (the CLI prints them without a traceback)."""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import NoReturn

__all__ = ["InputError", "RunInterrupted", "exit_with_user_errors", "user_error_text", "user_errors"]


class InputError(ValueError):
    """Bad input from the user: a file, an argument or a value. The message names it."""


class RunInterrupted(Exception):
    """A closed-loop run stopped between two steps on request, its checkpoint saved
    (planner/loop/checkpoint.py): ``step`` is the next step, ``path`` the checkpoint file."""

    def __init__(self, step: int, path):
        super().__init__(f"run stopped before step {step}; checkpoint {path}")
        self.step, self.path = int(step), path


def user_errors() -> tuple[type[BaseException], ...]:
    """Every exception type that means "the input is wrong", not "riskmppi is broken"."""
    from scenes.errors import SceneError

    return (InputError, SceneError, FileNotFoundError, IsADirectoryError, PermissionError)


def user_error_text(exc: BaseException) -> str:
    """The one line a user error prints: its message, with the file an OSError names."""
    text = str(exc)
    if isinstance(exc, OSError) and exc.filename and str(exc.filename) not in text:
        text = f"{exc.filename}: {text}"
    return text


def exit_with_user_errors(main: Callable[[], int | None], prog: str | None = None) -> NoReturn:
    """Run a script's ``main()`` and exit with its status (None: 0). A user error
    (``user_errors``) prints ``PROG: error: MESSAGE`` on stderr and exits 2, Ctrl-C exits 130;
    anything else is a bug and keeps its traceback. For the scripts under benchmarks/:
    ``if __name__ == "__main__": exit_with_user_errors(main)``."""
    import pathlib

    prog = prog or pathlib.Path(sys.argv[0]).name
    try:
        status = main()
    except user_errors() as exc:
        print(f"{prog}: error: {user_error_text(exc)}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        sys.exit(130)
    sys.exit(int(status or 0))

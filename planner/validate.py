"""One checker for the values of settings (the ClosedLoopConfig components, experiment specs):
every error names the setting, shows the value and says what was expected, as

    select.alternatives = -1: expected an integer >= 0
    experiments/specs/x.toml: runs = 0: expected an integer >= 1

Booleans are not numbers here (``True`` is an ``int`` to Python, never a count to a user).
"""

from __future__ import annotations

import math
import numbers

from planner.errors import InputError

__all__ = ["require", "check_integer", "check_real"]


def _fail(name: str, value, expected: str, where: str | None) -> InputError:
    return InputError(f"{where + ': ' if where else ''}{name} = {value!r}: expected {expected}")


def require(ok: bool, name: str, value, expected: str, *, where: str | None = None) -> None:
    """InputError "name = value: expected ..." unless ok."""
    if not ok:
        raise _fail(name, value, expected, where)


def check_integer(name: str, value, low: int = 0, *, where: str | None = None) -> int:
    """value as an int >= low (Python or NumPy integers; not a bool, a float or a string)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low:
        raise _fail(name, value, f"an integer >= {low}", where)
    return int(value)


def check_real(
    name: str,
    value,
    low: float = -math.inf,
    high: float = math.inf,
    *,
    low_open: bool = False,
    unit: str = "",
    where: str | None = None,
) -> float:
    """value as a finite float in [low, high] ((low, high] with ``low_open``); unit: appended to
    the expectation (e.g. " [m]")."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise _fail(name, value, f"a number{unit}", where)
    if (value <= low if low_open else value < low) or value > high:
        if high < math.inf:
            bound = f"a value in {'(' if low_open else '['}{low}, {high}]"
        else:
            bound = f"a value {'>' if low_open else '>='} {low}"
        raise _fail(name, value, bound + unit, where)
    return float(value)

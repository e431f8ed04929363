"""Choosing the compute device once, and passing it explicitly everywhere after."""

from __future__ import annotations

import warp as wp

import kernels
from planner.errors import InputError

__all__ = ["resolve_device"]


def resolve_device(name: str | None = "cpu") -> str:
    """Map a user's device name (``cpu``, ``cuda``, ``cuda:1``) to a Warp/torch device string.

    Raises InputError when CUDA is asked for and Warp sees no CUDA device.
    """
    kernels.init_warp()
    name = (name or "cpu").strip().lower()
    if name == "cpu":
        return "cpu"
    if name == "cuda" or name.startswith("cuda:"):
        count = wp.get_cuda_device_count()
        index = 0 if name == "cuda" else name.split(":", 1)[1]
        try:
            index = int(index)
        except ValueError:
            raise InputError(f"--device {name!r}: expected cpu, cuda or cuda:N") from None
        if count == 0:
            why = "".join(f"; Warp: {note.split(': ', 1)[-1]}" for note in kernels.init_notes())
            raise InputError(f"--device {name}: no CUDA device is available{why} (use --device cpu)")
        if not 0 <= index < count:
            raise InputError(f"--device {name}: only {count} CUDA device(s) present")
        return f"cuda:{index}"
    raise InputError(f"--device {name!r}: expected cpu, cuda or cuda:N")

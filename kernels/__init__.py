"""Warp kernels of riskmppi, one module per pipeline stage. No torch here."""

import warp as wp

# No banner or per-module load lines on stdout (``--json`` output must stay one object);
# warnings and errors still show.
wp.config.log_level = wp.LOG_WARNING

_DRIVER_MISSING = "Could not find or load the NVIDIA CUDA driver"
_init_notes: list[str] = []
_initialised: list[bool] = []  # [True] once init_warp has run (no private Warp state is read)


def init_warp() -> None:
    """``wp.init()``, without the native line a CPU-only machine prints on every start ("Warp CUDA
    warning: Could not find or load the NVIDIA CUDA driver ..."): that case is normal here (the
    CPU device is the default). Warp's C code writes it to file descriptor 2, so the descriptor is
    captured for the call; every other line it wrote goes to stderr as it would have. The lines
    held back are kept for ``--device cuda``'s error (``init_notes()``)."""
    import os
    import sys
    import tempfile

    if _initialised:  # wp.init() would do nothing: no descriptor juggling
        return
    sys.stderr.flush()
    with tempfile.TemporaryFile() as captured:
        saved = os.dup(2)
        os.dup2(captured.fileno(), 2)
        try:
            wp.init()
        finally:
            flush_c_stdio()
            os.dup2(saved, 2)
            os.close(saved)
            captured.seek(0)
            shown, held = split_init_output(captured.read().decode("utf-8", "replace"))
            _init_notes.extend(held)
            sys.stderr.write(shown)
            sys.stderr.flush()
    _initialised.append(True)


def flush_c_stdio() -> None:
    """Flush the C library's stdio buffers (what native code printed), before a file descriptor
    it writes to is redirected back."""
    import ctypes

    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):  # no C library to flush (not on Linux or macOS)
        pass


def split_init_output(text: str) -> tuple[str, list[str]]:
    """What ``wp.init()`` wrote to stderr, split into the text to show and the missing-driver
    lines held back."""
    shown, held = [], []
    for line in text.splitlines(keepends=True):
        (held.append(line.strip()) if _DRIVER_MISSING in line else shown.append(line))
    return "".join(shown), held


def init_notes() -> list[str]:
    """What ``init_warp`` held back (the missing-driver line, on a machine without one)."""
    return list(_init_notes)

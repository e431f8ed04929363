"""Saving and restoring torch generators across a run checkpoint (planner/loop/checkpoint.py).

A CPU generator's state is saved and set back, so a resumed CPU run is the uninterrupted one bit
for bit. A CUDA generator that a captured CUDA graph advances (MPPI's samples, the speculating
spare's) is not read: its host-side state does not follow the graph's replays. It starts again
from a seed of the run's seed and the step instead, as does a state saved on another device.
"""

from __future__ import annotations

import torch

__all__ = ["generator_state", "restore_generator"]


def generator_state(generator: torch.Generator) -> torch.Tensor | None:
    """What to save of ``generator``: its state on the CPU; None for a CUDA one (module doc)."""
    return generator.get_state() if generator.device.type == "cpu" else None


def restore_generator(generator: torch.Generator, saved: torch.Tensor | None, resume_seed: int) -> None:
    """Set ``generator`` to the state ``get_state`` saved, or seed it with ``resume_seed`` where
    none was saved (a CUDA generator a captured graph advances) or the state is of another
    device's generator (a checkpoint of a GPU run resumed on the CPU, or back)."""
    if saved is not None:
        try:
            generator.set_state(saved)
            return
        except (RuntimeError, TypeError):  # another kind of generator's state (CPU: 5056 bytes, CUDA: 16)
            pass
    generator.manual_seed(int(resume_seed))

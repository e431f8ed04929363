"""The certifier's host refinement (``kernels.bounds.refine_bound``) continued on a torch device.

A search that opens more than ``handoff`` boxes (a pair near tangency with an obstacle's contour:
up to the whole 4000-box budget, ~80 ms on a 2-core CPU core) moves its boxes to the device once
and runs its de Casteljau splits there as batched float64 matrix products; the small searches,
most of them, stay on the host, where a device's launch latency would cost more than the work.
The arithmetic is the host's (the same products and comparisons), so the soundness argument of
``refine_bound`` holds unchanged (the rounding bound holds for any order of a sum); results may
differ from the host's in the last bits of a bound, as two BLAS libraries do.

Used by ``BoundStage`` when ``CertifyConfig.refine_device`` names a device (``GateConfig.
refine_on_device``); off by default until benchmarks/refine.py has measured it on a GPU.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["TorchOps"]


class TorchOps:
    """``kernels.bounds.HostOps`` on a torch device (float64 throughout)."""

    def __init__(self, device: str):
        self.device = torch.device(device)

    def put(self, array):
        array = np.asarray(array)
        dtype = torch.bool if array.dtype == bool else (torch.int64 if array.dtype.kind in "iu" else torch.float64)
        return torch.as_tensor(array, dtype=dtype, device=self.device)

    @staticmethod
    def nearest_to_origin(lo, hi):
        return torch.clamp(torch.zeros_like(lo), min=lo, max=hi)

    @staticmethod
    def farthest_from_origin(lo, hi):
        return torch.maximum(lo.abs(), hi.abs())

    @staticmethod
    def nonzero(mask):
        return torch.nonzero(mask).flatten()

    def ball_multiplier_bound(self, lo, width, bern, allowance: float, degree: int):
        """``kernels.bounds.ball_multiplier_bound`` on the host: the few boxes on the sphere go
        there and back (the same arithmetic as a host search, so the same verdicts)."""
        from kernels.bounds import ball_multiplier_bound

        out = ball_multiplier_bound(lo.cpu().numpy(), np.asarray(width), bern.cpu().numpy(), allowance, degree)
        return self.put(out)

    @staticmethod
    def row_norm(x):
        return torch.linalg.vector_norm(x, dim=-1)

    @staticmethod
    def row_min(x):
        return x.min(dim=1).values

    @staticmethod
    def moveaxis(x, source: int, destination: int):
        return torch.movedim(x, source, destination)

    @staticmethod
    def stack(arrays, axis: int):
        return torch.stack(arrays, dim=axis)

    @staticmethod
    def copy(x):
        return x.clone()

    @staticmethod
    def count(x) -> int:
        return int(x.shape[0])

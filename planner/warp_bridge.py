"""The one place where torch tensors and Warp arrays meet (zero-copy, same device, same stream).

- ``to_warp(tensor, dtype)``: a Warp view of a contiguous torch tensor (``wp.from_torch``); no
  copy, writes through either side are visible to the other. Raises ``BridgeError`` instead of
  copying when the tensor is non-contiguous, of the wrong dtype or on another device.
- ``to_torch(array)``: a torch view of a Warp array (``wp.to_torch``), no copy.
- ``warp_device(tensor)`` / ``torch_device(device)``: the device names on each side.
- ``torch_stream(device)``: context manager that makes Warp launch on torch's current CUDA stream,
  so a Warp kernel is ordered with the torch work around it (and can be captured in the same
  CUDA graph). On the CPU it does nothing.

Typical use (no host round trip)::

    q_wp = to_warp(q_torch, wp.float32)            # (N, H, nq) float32
    with torch_stream(device):
        kinematics.forward(q_wp)
    poses = to_torch(kinematics.link_poses)         # (N, H, L, 7) float32, shares memory
"""

from __future__ import annotations

import contextlib
import warnings

import torch
import warp as wp

from planner.errors import InputError

__all__ = ["BridgeError", "CapturedCall", "to_torch", "to_warp", "torch_device", "torch_stream", "warp_device"]


class BridgeError(InputError):
    """A tensor cannot be shared with Warp without a copy (layout, dtype or device)."""


_TORCH_TO_WARP = {
    "torch.float32": wp.float32,
    "torch.float64": wp.float64,
    "torch.int32": wp.int32,
    "torch.int64": wp.int64,
    "torch.uint8": wp.uint8,
    "torch.bool": wp.bool,
}


def warp_device(tensor: torch.Tensor) -> str:
    """Warp device string of a tensor: ``cpu`` or ``cuda:K``."""
    dev = tensor.device
    if dev.type == "cpu":
        return "cpu"
    if dev.type == "cuda":
        return f"cuda:{dev.index if dev.index is not None else 0}"
    raise BridgeError(f"tensor on device {dev}: only cpu and cuda tensors can be shared with Warp")


def _normalise(device) -> str:
    name = str(device)
    return "cuda:0" if name == "cuda" else name


def torch_device(device: str) -> str:
    """torch device string for a Warp device string (identical names for cpu and cuda:K)."""
    return _normalise(device)


def to_warp(tensor: torch.Tensor, dtype=None, name: str = "tensor", device: str | None = None) -> wp.array:
    """Zero-copy Warp view of ``tensor``.

    dtype: a Warp scalar type (shape kept) or a Warp vector/matrix/transform type (the trailing
    dimension(s) are absorbed, e.g. (N, H, 7) float32 -> (N, H) wp.transform). None keeps the
    tensor's scalar type. device: if given, the tensor must already live there.
    Raises BridgeError naming ``name`` when sharing would need a copy.
    """
    if not tensor.is_contiguous():
        raise BridgeError(
            f"{name}: tensor must be contiguous to be shared with Warp (call .contiguous() once)"
        )
    scalar = _TORCH_TO_WARP.get(str(tensor.dtype))
    if scalar is None:
        raise BridgeError(f"{name}: dtype {tensor.dtype} cannot be shared with Warp")
    if device is not None and warp_device(tensor) != _normalise(device):
        raise BridgeError(f"{name}: tensor is on {warp_device(tensor)}, expected {device}")
    target = dtype if dtype is not None else scalar
    wanted = getattr(target, "_wp_scalar_type_", target)
    if wanted != scalar:
        raise BridgeError(f"{name}: tensor dtype {tensor.dtype} does not match Warp type {target.__name__}")
    return wp.from_torch(tensor, dtype=target)


def to_torch(array: wp.array) -> torch.Tensor:
    """Zero-copy torch view of a Warp array (vector types become a trailing dimension)."""
    return wp.to_torch(array)


@contextlib.contextmanager
def torch_stream(device: str):
    """Launch Warp work on torch's current stream of ``device`` (CUDA); a no-op on the CPU."""
    if not str(device).startswith("cuda"):
        yield
        return
    torch_device = torch.device(device)
    stream = wp.stream_from_torch(torch.cuda.current_stream(torch_device))
    # While torch captures a CUDA graph, the stream synchronisation that ScopedStream does on
    # entry and exit (an event recorded on Warp's own stream, waited on by the capturing one, and
    # back) would join a stream that is not being captured and invalidate the capture. Work on the
    # one torch stream is ordered anyway, so skip those syncs then.
    with torch.cuda.device(torch_device):
        capturing = torch.cuda.is_current_stream_capturing()
    with wp.ScopedStream(stream, sync_enter=not capturing, sync_exit=not capturing):
        yield


class CapturedCall:
    """``function()`` (torch and Warp work on torch's stream, no host sync, fixed buffers) replayed
    as one captured CUDA graph: the first ``warm_calls`` calls run it directly (kernels load,
    buffers size), the next one captures it, later ones replay. A capture that fails (a part that
    syncs or allocates outside torch) warns and runs directly from then on. ``enabled`` False
    (e.g. on the CPU): always direct. generator: a torch Generator whose draws advance on every
    replay. Used by the MPPI iteration and the Newton rollout."""

    def __init__(self, function, *, enabled: bool, name: str, warm_calls: int = 2, generator=None):
        self.function, self.enabled, self.name = function, bool(enabled), name
        self.warm_calls, self.generator = int(warm_calls), generator
        self.graph = None  # torch.cuda.CUDAGraph, once captured
        self._calls = 0

    def __call__(self) -> None:
        if not self.enabled:
            self.function()
            return
        if self.graph is None:
            self._calls += 1
            if self._calls <= self.warm_calls:
                self.function()
                return
            graph = torch.cuda.CUDAGraph()
            if self.generator is not None and hasattr(graph, "register_generator_state"):
                graph.register_generator_state(self.generator)
            try:
                with torch.cuda.graph(graph):
                    self.function()
            except Exception as error:
                warnings.warn(f"{self.name}: CUDA graph capture failed ({error}); launching directly", stacklevel=3)
                self.enabled = False
                self.function()
                return
            self.graph = graph
        self.graph.replay()

    def invalidate(self) -> None:
        """Capture again at the next call (a part reallocated its buffers)."""
        self.graph = None
        self._calls = self.warm_calls

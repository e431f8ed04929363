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

__all__ = [
    "BridgeError",
    "CapturedCall",
    "to_torch",
    "to_warp",
    "torch_device",
    "torch_stream",
    "warp_device",
]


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
    buffers size), the next one captures it, later ones replay. The warm calls and the capture run
    on one side stream of their own (torch's rule for capture: cuBLAS and cuDNN make their
    per-stream workspaces on first use, which a capture cannot do), ordered with the caller's
    stream both ways. A capture that fails (a part that syncs or allocates outside torch) warns
    and runs directly from then on. ``enabled`` False (e.g. on the CPU): always direct.
    generator: a torch Generator whose draws advance on every replay; after a failed capture its
    state is put back (a failed capture leaves it marked as capturing: every later draw raises)
    through ``renew_generator(state)``, which must give the owner a fresh generator with that
    state. Used by the MPPI iteration and the Newton rollout."""

    def __init__(self, function, *, enabled: bool, name: str, warm_calls: int = 2, generator=None,
                 renew_generator=None):  # fmt: skip
        if generator is not None and renew_generator is None:
            raise ValueError(f"{name}: a generator needs renew_generator (for a failed capture)")
        self.function, self.enabled, self.name = function, bool(enabled), name
        self.warm_calls, self.generator, self.renew_generator = int(warm_calls), generator, renew_generator
        self.graph = None  # torch.cuda.CUDAGraph, once captured
        self.stream = None  # the side stream of the warm calls and the capture
        self._calls = 0

    def _on_side_stream(self, run) -> None:
        caller = torch.cuda.current_stream()
        if self.stream is None:
            self.stream = torch.cuda.Stream(device=caller.device)
        self.stream.wait_stream(caller)
        with torch.cuda.stream(self.stream):
            run()
        caller.wait_stream(self.stream)

    def _capture(self) -> None:
        graph = torch.cuda.CUDAGraph()
        if self.generator is not None and hasattr(graph, "register_generator_state"):
            graph.register_generator_state(self.generator)
        with torch.cuda.graph(graph, stream=self.stream):
            self.function()
        self.graph = graph

    def __call__(self) -> None:
        if not self.enabled:
            self.function()
            return
        if self.graph is None:
            self._calls += 1
            if self._calls <= self.warm_calls:
                self._on_side_stream(self.function)
                return
            saved = None if self.generator is None else self.generator.get_state()
            try:
                self._on_side_stream(self._capture)
            except Exception as error:
                warnings.warn(
                    f"{self.name}: CUDA graph capture failed ({error}); launching directly", stacklevel=3
                )
                self.enabled, self.graph = False, None
                if self.generator is not None:
                    self.generator = self.renew_generator(saved)
                self.function()
                return
        self.graph.replay()

    def invalidate(self) -> None:
        """Capture again at the next call (a part reallocated its buffers)."""
        self.graph = None
        self._calls = self.warm_calls

"""Moving a stage's data between host and device in one copy each way, and replaying its launches.

``HostMirror`` pairs a device buffer with a (pinned) host buffer so that a stage's packed inputs go
up in one copy and its packed outputs come back in one; ``LaunchGraphs`` replays a stage's kernel
launches as one captured graph per launch size; ``launch_dim`` rounds launch sizes on CUDA so that
a few graphs serve every batch. Used by the certifier's stages (``falsify.py``, ``bounds.py``).
"""

from __future__ import annotations

import numpy as np
import warp as wp

__all__ = ["HostMirror", "LaunchGraphs", "launch_dim"]


def launch_dim(count: int, device: str) -> int:
    """Launch size for ``count`` items: exact on the CPU; on CUDA rounded up to a power of two
    (>= 16) so that a few captured graphs serve every batch size (extra rows are ignored)."""
    if not str(device).startswith("cuda"):
        return max(int(count), 1)
    return max(16, 1 << max(int(count) - 1, 0).bit_length())


class HostMirror:
    """A host view of one device buffer (or of its first ``rows`` rows), moved in one copy each way.

    On the CPU device the host array is the buffer itself (no copy); on CUDA it is a pinned host
    buffer of the same row shape, so an upload or a download of the first ``rows`` rows is a single
    transfer (``download`` waits for it).
    """

    def __init__(self, array: wp.array, rows: int | None = None):
        self.array = array
        self.cuda = array.device.is_cuda
        rows = array.shape[0] if rows is None else int(rows)
        if not 0 < rows <= array.shape[0]:
            raise ValueError(f"rows must be in 1..{array.shape[0]}, got {rows}")
        if self.cuda:
            host = wp.empty((rows, *array.shape[1:]), dtype=array.dtype, device="cpu", pinned=True)
            self.host = host.numpy()  # a view: writes go to the pinned buffer
        else:
            host = array
            self.host = array.numpy()[:rows]  # the buffer's own rows
        self.host_array = host
        self.row_size = int(np.prod(array.shape[1:])) if array.ndim > 1 else 1

    def upload(self, rows: int) -> None:
        if self.cuda and rows > 0:
            wp.copy(self.array, self.host_array, count=rows * self.row_size)

    def download(self, rows: int) -> np.ndarray:
        if self.cuda and rows > 0:
            wp.copy(self.host_array, self.array, count=rows * self.row_size)
            wp.synchronize_stream(self.array.device.stream)
        return self.host[:rows]


class LaunchGraphs:
    """Replay a stage's launches as one captured graph per key (e.g. the launch size).

    ``run(key, launch)``: the first call with a key launches directly (so the kernels are loaded),
    the second captures ``launch()`` into a graph and replays it, later ones only replay (one
    native call instead of one Python launch per kernel). ``clear()`` when buffers are
    reallocated; a failed capture falls back to direct launches for good. At most ``limit``
    graphs are kept (on the CPU the launch size is exact, so keys vary with the batch).
    """

    limit = 32

    def __init__(self, device: str):
        self.device = device
        self.graphs: dict = {}
        self.seen: set = set()
        self.enabled = True

    def clear(self) -> None:
        self.graphs.clear()
        self.seen.clear()

    def run(self, key, launch) -> None:
        graph = self.graphs.get(key)
        if graph is None:
            if not self.enabled or key not in self.seen:
                self.seen.add(key)
                launch()
                return
            if len(self.graphs) >= self.limit:
                self.graphs.clear()
            try:
                with wp.ScopedCapture(device=self.device) as capture:
                    launch()
                graph = self.graphs[key] = capture.graph
            except Exception:  # capture unsupported here (e.g. inside another capture)
                self.enabled = False
                launch()
                return
        wp.capture_launch(graph)

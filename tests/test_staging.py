"""Host mirrors (one copy each way) and replayed launch graphs of the certifier's stages."""

from __future__ import annotations

import numpy as np
import warp as wp

from kernels.staging import HostMirror, LaunchGraphs, launch_dim


@wp.kernel
def _scale_kernel(factor: wp.float64, values: wp.array2d(dtype=wp.float64)):
    i, j = wp.tid()
    values[i, j] = values[i, j] * factor


def test_host_mirror_round_trip_of_the_first_rows(device, rng):
    array = wp.zeros((8, 3), dtype=wp.float64, device=device)
    mirror = HostMirror(array)
    data = rng.normal(size=(5, 3))
    mirror.host[:5] = data
    mirror.upload(5)
    np.testing.assert_array_equal(array.numpy()[:5], data)
    wp.launch(_scale_kernel, dim=(5, 3), inputs=[wp.float64(2.0), array], device=device)
    np.testing.assert_array_equal(mirror.download(5), 2.0 * data)


def test_launch_graphs_launch_then_capture_then_replay_fresh_inputs(device, rng):
    array = wp.zeros((4, 2), dtype=wp.float64, device=device)
    mirror = HostMirror(array)
    graphs = LaunchGraphs(device)
    for step in range(4):  # direct, captured, replayed, replayed
        data = rng.normal(size=(4, 2))
        mirror.host[:] = data
        mirror.upload(4)
        graphs.run(
            4, lambda: wp.launch(_scale_kernel, dim=(4, 2), inputs=[wp.float64(3.0), array], device=device)
        )
        np.testing.assert_array_equal(mirror.download(4), 3.0 * data)
        assert (4 in graphs.graphs) == (step >= 1)
    graphs.clear()
    assert not graphs.graphs


def test_launch_dim_rounds_only_on_cuda():
    assert launch_dim(72, "cpu") == 72 and launch_dim(0, "cpu") == 1
    assert (
        launch_dim(72, "cuda:0") == 128 and launch_dim(3, "cuda:0") == 16 and launch_dim(16, "cuda:0") == 16
    )

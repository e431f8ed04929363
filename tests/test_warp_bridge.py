"""Zero-copy torch <-> Warp sharing: same memory, writes visible both ways, refusal instead of copies."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import warp as wp

from planner.warp_bridge import BridgeError, to_torch, to_warp, torch_stream, warp_device


@wp.kernel
def _double_kernel(x: wp.array(dtype=wp.float32)):
    i = wp.tid()
    x[i] = 2.0 * x[i]


def test_to_warp_shares_memory_both_ways(device):
    t = torch.arange(6, dtype=torch.float32, device=device)
    a = to_warp(t, wp.float32, name="t")
    assert a.ptr == t.data_ptr() and warp_device(t) == str(a.device)
    wp.launch(_double_kernel, dim=6, inputs=[a], device=device)  # Warp writes, torch sees
    wp.synchronize_device(device)
    np.testing.assert_array_equal(t.cpu().numpy(), 2 * np.arange(6))
    t[0] = 100.0  # torch writes, Warp sees
    assert a.numpy()[0] == 100.0


def test_vector_dtype_absorbs_trailing_dimension(device):
    t = torch.zeros((4, 5, 7), dtype=torch.float32, device=device)
    a = to_warp(t, wp.transform, name="poses")
    assert a.shape == (4, 5) and a.dtype == wp.transform and a.ptr == t.data_ptr()
    back = to_torch(a)
    assert back.shape == (4, 5, 7) and back.data_ptr() == t.data_ptr()


def test_to_torch_of_warp_array_is_a_view(device):
    a = wp.zeros((3, 2), dtype=wp.vec3, device=device)
    t = to_torch(a)
    assert t.shape == (3, 2, 3) and t.data_ptr() == a.ptr
    t += 1.5
    np.testing.assert_array_equal(a.numpy(), 1.5)


def test_refuses_to_copy(device):
    t = torch.zeros((4, 6), dtype=torch.float32, device=device)
    with pytest.raises(BridgeError, match="q: tensor must be contiguous"):
        to_warp(t.T, wp.float32, name="q")
    with pytest.raises(BridgeError, match="does not match Warp type float32"):
        to_warp(t.double(), wp.float32, name="q")
    with pytest.raises(BridgeError, match="float16 cannot be shared"):
        to_warp(t.half(), name="q")
    other = "cpu" if device.startswith("cuda") else "cuda:0"
    with pytest.raises(BridgeError, match=f"expected {other}"):
        to_warp(t, wp.float32, name="q", device=other)


def test_torch_stream_orders_warp_after_torch(device):
    t = torch.ones(1 << 16, dtype=torch.float32, device=device)
    with torch_stream(device):
        t.mul_(3.0)  # torch work queued first on the current stream
        wp.launch(_double_kernel, dim=t.numel(), inputs=[to_warp(t, wp.float32)], device=device)
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    assert float(t.min()) == 6.0 and float(t.max()) == 6.0

"""Zero-copy torch <-> Warp sharing: same memory, writes visible both ways, refusal instead of copies."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
import warp as wp

from planner.warp_bridge import BridgeError, CapturedCall, to_torch, to_warp, torch_stream, warp_device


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


class _Drawer:
    """A function that draws from its own generator into a fixed buffer (and optionally syncs
    with the host, which no CUDA graph capture can contain)."""

    def __init__(self, device: str, seed: int, sync: bool):
        self.device, self.sync = device, sync
        self.generator = torch.Generator(device=device).manual_seed(seed)
        self.out = torch.zeros(5, device=device)

    def renew(self, state: torch.Tensor) -> torch.Generator:
        self.generator = torch.Generator(device=self.device)
        self.generator.set_state(state)
        return self.generator

    def __call__(self) -> None:
        self.out.uniform_(generator=self.generator)
        if self.sync:
            float(self.out.sum())  # a host sync


def _reference_draws(device: str, seed: int, count: int) -> list[torch.Tensor]:
    generator = torch.Generator(device=device).manual_seed(seed)
    return [torch.zeros(5, device=device).uniform_(generator=generator) for _ in range(count)]


@pytest.mark.parametrize("sync", [False, True], ids=["capturable", "syncs"])
def test_captured_call_draws_what_direct_calls_draw(device, sync):
    """CapturedCall: two warm calls, a capture at the third, replays after; each call's draws
    equal direct draws from the same seed. A function that syncs with the host cannot be
    captured: the capture fails with a warning, the generator (left marked as capturing) is
    renewed at its state before the capture, and the calls go on directly with the same draws
    (before the fix every later draw raised 'Offset increment outside graph capture')."""
    cuda = device.startswith("cuda")
    drawer = _Drawer(device, seed=11, sync=sync)
    call = CapturedCall(drawer, enabled=cuda, name="drawer", generator=drawer.generator,
                        renew_generator=drawer.renew)  # fmt: skip
    draws = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for _ in range(6):
            call()
            draws.append(drawer.out.clone())
    failed = [w for w in caught if "capture failed" in str(w.message)]
    assert len(failed) == (1 if cuda and sync else 0)
    assert (call.graph is not None) == (cuda and not sync) and call.enabled == (cuda and not sync)
    for got, expected in zip(draws, _reference_draws(device, 11, 6)):
        torch.testing.assert_close(got, expected, rtol=0, atol=0)


def test_captured_call_needs_a_way_to_renew_its_generator():
    with pytest.raises(ValueError, match="renew_generator"):
        CapturedCall(lambda: None, enabled=False, name="x", generator=torch.Generator())

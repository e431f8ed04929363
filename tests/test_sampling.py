"""Halton points, B-spline basis and the smooth control sampler against independent references."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.interpolate import BSpline
from scipy.stats import qmc

from planner.mpc.sampling import HaltonSplineSampler, bspline_basis, halton


def test_halton_radical_inverse_values():
    points = halton(6, 2)
    np.testing.assert_allclose(points[:, 0], [1 / 2, 1 / 4, 3 / 4, 1 / 8, 5 / 8, 3 / 8])
    np.testing.assert_allclose(points[:, 1], [1 / 3, 2 / 3, 1 / 9, 4 / 9, 7 / 9, 2 / 9])


def test_halton_matches_scipy_unscrambled():
    ours = halton(100, 6, skip=0)
    ref = qmc.Halton(d=6, scramble=False).random(100)
    np.testing.assert_allclose(ours, ref, atol=1e-12)


def test_halton_has_lower_discrepancy_than_random():
    ours = qmc.discrepancy(halton(512, 6))
    randoms = [qmc.discrepancy(np.random.default_rng(s).random((512, 6))) for s in range(5)]
    assert ours < 0.2 * min(randoms)


@pytest.mark.parametrize("knots,steps", [(4, 15), (5, 15), (8, 30)])
def test_bspline_basis_matches_scipy_and_is_clamped(knots, steps):
    basis = bspline_basis(knots, steps)
    inner = knots - 4
    t = np.concatenate([np.zeros(3), np.linspace(0, 1, inner + 2), np.ones(3)])
    ref = BSpline.design_matrix(np.linspace(0, 1, steps), t, 3).toarray()
    np.testing.assert_allclose(basis, ref, atol=1e-12)
    np.testing.assert_allclose(basis.sum(axis=1), 1.0, atol=1e-12)  # constants are reproduced
    np.testing.assert_allclose(basis[0], np.eye(knots)[0])  # starts at the first knot
    np.testing.assert_allclose(basis[-1], np.eye(knots)[-1])  # ends at the last knot


def test_bspline_basis_rejects_too_few_knots():
    with pytest.raises(ValueError, match="knots"):
        bspline_basis(3, 15)


def test_sampler_rows_statistics_and_smoothness(device):
    mean = torch.linspace(-1, 1, 15 * 7, device=device).view(15, 7)
    std = torch.full((7,), 0.3, device=device)
    sampler = HaltonSplineSampler(4000, 15, 7, device=device, seed=3)
    controls = sampler.sample(mean, std)
    assert controls.shape == (4000, 15, 7) and controls.device.type == torch.device(device).type
    torch.testing.assert_close(controls[0], mean)
    assert torch.count_nonzero(controls[1]) == 0
    noise = ((controls[2:] - mean) / std).double().cpu().numpy()
    assert abs(noise.mean()) < 0.02
    np.testing.assert_allclose(noise.std(axis=0), 1.0, atol=0.06)  # unit variance at every step
    # smooth in time: white noise would give E|e[h+1] - e[h]| = 2/sqrt(pi) ~ 1.13
    assert np.abs(np.diff(noise, axis=1)).mean() < 0.35
    # joints are uncorrelated
    corr = np.corrcoef(noise[:, 7, :].T)
    assert np.abs(corr - np.eye(7)).max() < 0.1


def test_sampler_fresh_draws_are_deterministic_by_seed(device):
    mean = torch.zeros(15, 7, device=device)
    std = torch.ones(15, 7, device=device)
    a = HaltonSplineSampler(64, 15, 7, device=device, seed=1)
    b = HaltonSplineSampler(64, 15, 7, device=device, seed=1)
    first = a.sample(mean, std).clone()
    torch.testing.assert_close(first, b.sample(mean, std))
    second = a.sample(mean, std).clone()
    assert (first[2:] - second[2:]).abs().mean() > 0.1
    torch.testing.assert_close(a.sample(mean, std, draw=False), second)


def test_sampler_rejects_bad_sizes():
    with pytest.raises(ValueError, match="sample_count"):
        HaltonSplineSampler(2, 15, 7)


@pytest.mark.cuda
def test_sampler_cuda_graph_capture(device):
    if not device.startswith("cuda"):
        pytest.skip("CUDA graph capture needs a CUDA device")
    mean = torch.zeros(15, 7, device=device)
    std = torch.ones(7, device=device)
    sampler = HaltonSplineSampler(256, 15, 7, device=device)
    stream = torch.cuda.Stream()
    with torch.cuda.stream(stream):
        sampler.sample(mean, std)  # warm up outside the graph
    torch.cuda.synchronize()
    graph = torch.cuda.CUDAGraph()
    graph.register_generator_state(sampler.generator)  # a non-default generator must be registered
    with torch.cuda.graph(graph):
        sampler.sample(mean, std)
    graph.replay()
    first = sampler.controls.clone()
    graph.replay()
    torch.cuda.synchronize()
    assert (first[2:] - sampler.controls[2:]).abs().mean() > 0.1  # the rotation is redrawn
    assert torch.isfinite(sampler.controls).all()

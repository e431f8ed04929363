"""The closed loop's simulated robot: exactness without noise, noise statistics, limits, errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy import stats

from planner.dynamics.simulation import ArmSimulation, NoiseSampler, SimulationConfig
from planner.errors import InputError


def test_integrator_without_noise_is_exact(device, rng):
    sim = ArmSimulation(7, 4, SimulationConfig(dt=0.05, motion_noise=None), device=device)
    q0 = rng.uniform(-1, 1, size=(4, 7))
    sim.reset(torch.tensor(q0, dtype=torch.float32))
    ref = q0.copy()
    for _ in range(10):
        u = rng.uniform(-1, 1, size=(4, 7))
        q, qd = sim.step(torch.tensor(u, dtype=torch.float32))
        ref = ref + 0.05 * u
        np.testing.assert_allclose(qd.cpu().numpy(), u, atol=1e-6)
    np.testing.assert_allclose(q.cpu().numpy(), ref, atol=1e-5)
    assert sim.time == pytest.approx(0.5)


def test_default_motion_noise_statistics(device):
    """Realised increments (q' - q) / dt - u are iid normal(0.2, 0.2) [rad/s], as documented."""
    sim = ArmSimulation(7, 500, SimulationConfig(dt=0.05, seed=4), device=device)
    sim.reset(torch.zeros(7))
    u = torch.linspace(-0.5, 0.5, 7)
    increments = []
    for _ in range(20):
        before = sim.q.clone()
        q, qd = sim.step(u)
        increments.append(((q - before) / 0.05 - u.to(q.device)).cpu().double().numpy())
        torch.testing.assert_close(qd, u.to(q.device) + sim.noise)
    w = np.stack(increments)  # (20, 500, 7)
    n = w.size
    assert abs(w.mean() - 0.2) < 4 * 0.2 / np.sqrt(n)
    assert abs(w.std() - 0.2) < 0.005
    assert stats.kstest(w.ravel()[:5000], stats.norm(loc=0.2, scale=0.2).cdf).pvalue > 1e-3
    # independent across steps and joints
    assert abs(np.corrcoef(w[:-1].ravel(), w[1:].ravel())[0, 1]) < 0.03
    assert abs(np.corrcoef(w[..., 0].ravel(), w[..., 1].ravel())[0, 1]) < 0.03


@pytest.mark.parametrize(
    "text,mean,std",
    [("uniform(-0.1, 0.3)", 0.1, 0.4 / np.sqrt(12)), ("beta(2, 5, 0, 1)", 2 / 7, np.sqrt(10 / (49 * 8)))],
)
def test_other_noise_distributions(text, mean, std):
    sampler = NoiseSampler(text, (4000, 3), seed=1)
    draws = sampler.draw().double().numpy()
    assert abs(draws.mean() - mean) < 0.01 and abs(draws.std() - std) < 0.01
    assert sampler.mean == pytest.approx(mean) and sampler.std == pytest.approx(std)


def test_observation_noise_only_affects_what_is_observed():
    cfg = SimulationConfig(motion_noise=None, observation_noise="normal(0, 0.01)", seed=2)
    sim = ArmSimulation(3, 2000, cfg)
    sim.reset(torch.full((3,), 0.5))
    sim.step(torch.zeros(3))
    q_obs, qd_obs = sim.observe()
    torch.testing.assert_close(sim.q, torch.full((2000, 3), 0.5))
    err = (q_obs - sim.q).double().numpy()
    assert abs(err.mean()) < 0.001 and abs(err.std() - 0.01) < 0.001
    torch.testing.assert_close(qd_obs, sim.qd)


def test_position_limits_clip_and_stop():
    cfg = SimulationConfig(dt=0.1, motion_noise=None)
    sim = ArmSimulation(2, 1, cfg, lower=[-1.0, -1.0], upper=[1.0, 1.0])
    sim.reset(torch.tensor([0.95, 0.0]))
    q, qd = sim.step(torch.tensor([1.0, 1.0]))
    torch.testing.assert_close(q, torch.tensor([[1.0, 0.1]]))
    torch.testing.assert_close(qd, torch.tensor([[0.0, 1.0]]))


def test_bad_input_is_reported():
    with pytest.raises(InputError, match="motion noise"):
        ArmSimulation(7, 1, SimulationConfig(motion_noise="gauss(0, 1)"))
    sim = ArmSimulation(7, 2)
    with pytest.raises(InputError, match="expected shape"):
        sim.reset(torch.zeros(3))
    sim.reset(torch.zeros(7))
    with pytest.raises(InputError, match="finite"):
        sim.step(torch.full((7,), float("nan")))
    with pytest.raises(InputError, match="backend"):
        ArmSimulation(7, 1, SimulationConfig(backend="bullet"))


@pytest.mark.slow
def test_newton_simulation_applies_the_noise_like_the_integrator():
    """With the same seed the Newton arm realises q close to the integrator's q + dt (u + w)."""
    from scenes.robots import load_robot

    robot = load_robot("panda")
    q0 = torch.tensor([0, -0.785398, 0, -2.356194, 0, 1.570796, 0.785398])
    sims = [
        ArmSimulation(7, 3, SimulationConfig(backend=b, seed=9), robot=robot)
        for b in ("integrator", "newton")
    ]
    for sim in sims:
        sim.reset(q0)
    for _ in range(10):
        for sim in sims:
            sim.step(torch.full((7,), 0.2))
    torch.testing.assert_close(sims[0].noise, sims[1].noise)
    assert (sims[0].q - sims[1].q).abs().max().item() < 0.05

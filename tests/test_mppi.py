"""MPPI: Eq. (10) against a float64 reference, convergence on quadratic problems, shift, warm start."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from planner.dynamics.rollout import IntegratorRollout
from planner.errors import InputError
from planner.mpc.mppi import MPPI, MPPIConfig


class IdentityRollout:
    """A toy model whose 'state' is the command itself: X = (U, U)."""

    spread = None

    def __init__(self, dof, device):
        self.dof, self.dt, self.device = dof, 1.0, torch.device(device)

    def __call__(self, state, controls):
        return torch.cat([controls, controls], dim=-1)

    def predict(self, state, command):
        return torch.cat([command, command]), None


def _integrator_mppi(device, goal, **overrides):
    cfg = MPPIConfig(sample_count=128, horizon=15, temperature=0.1, **overrides)
    rollout = IntegratorRollout(
        goal.numel(), cfg.dt, sample_count=cfg.sample_count, horizon=cfg.horizon, device=device
    )

    def cost(states, controls):
        return (states[..., : goal.numel()] - goal).square().sum(-1)

    return MPPI(cfg, rollout, cost), cfg


def test_update_matches_float64_reference(rng):
    cfg = MPPIConfig(
        sample_count=50,
        horizon=6,
        gamma=0.9,
        temperature=0.7,
        alpha_mu=0.6,
        alpha_sigma=0.3,
        covariance="joint_step",
        min_std=1e-3,
        max_std=10.0,
    )
    mppi = MPPI(cfg, IdentityRollout(3, "cpu"), lambda x, u: u.square().sum(-1))
    mean0 = rng.normal(size=(6, 3))
    mppi.reset(torch.tensor(mean0, dtype=torch.float32))
    var0 = mppi.variance.double().numpy().copy()
    controls = rng.normal(size=(50, 6, 3))
    costs = rng.uniform(0, 5, size=(50, 6))
    mppi.update(torch.tensor(controls, dtype=torch.float32), torch.tensor(costs, dtype=torch.float32))
    total = costs @ (0.9 ** np.arange(6))
    w = np.exp(-(total - total.min()) / 0.7)
    w /= w.sum()
    mean_ref = 0.4 * mean0 + 0.6 * np.einsum("n,nhj->hj", w, controls)
    var_ref = 0.7 * var0 + 0.3 * np.einsum("n,nhj->hj", w, (controls - mean0) ** 2)
    np.testing.assert_allclose(mppi.mean.numpy(), mean_ref, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(mppi.variance.numpy(), var_ref, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(mppi.weights.numpy(), w, rtol=1e-4, atol=1e-7)


def test_joint_covariance_is_shared_over_the_horizon(rng):
    cfg = MPPIConfig(sample_count=40, horizon=5, min_std=1e-3, max_std=10.0)
    mppi = MPPI(cfg, IdentityRollout(2, "cpu"), lambda x, u: u.square().sum(-1))
    controls = torch.tensor(rng.normal(size=(40, 5, 2)), dtype=torch.float32)
    mppi.update(controls, torch.tensor(rng.uniform(size=(40, 5)), dtype=torch.float32))
    torch.testing.assert_close(mppi.variance, mppi.variance[:1].expand(5, 2))


def test_converges_on_toy_quadratic(device):
    target = torch.tensor([0.3, -0.2, 0.5], device=device)
    cfg = MPPIConfig(sample_count=256, horizon=8, temperature=0.05, iterations=60, min_std=0.01)
    mppi = MPPI(cfg, IdentityRollout(3, device), lambda x, u: (u - target).square().sum(-1))
    mppi.optimize(torch.zeros(6, device=device))
    # from an error of 0.5 to a few hundredths: each step's mean averages a few good samples
    assert (mppi.mean - target).abs().max().item() < 0.06
    assert (mppi.mean.mean(dim=0) - target).abs().max().item() < 0.02
    assert mppi.std.max().item() < cfg.init_std  # the policy contracts around the optimum


def test_closed_loop_integrator_reaches_goal(device):
    goal = torch.linspace(-0.5, 0.5, 7, device=device)
    mppi, cfg = _integrator_mppi(device, goal)
    state = torch.zeros(14, device=device)
    for _ in range(60):
        u = mppi.optimize(state).clone()
        state = torch.cat([state[:7] + cfg.dt * u, u])
        mppi.shift()
    assert (state[:7] - goal).norm().item() < 0.05


def test_shift_moves_plan_forward_and_fills():
    for fill in ("zero", "last"):
        cfg = MPPIConfig(sample_count=8, horizon=4, shift_fill=fill, covariance="joint_step")
        mppi = MPPI(cfg, IdentityRollout(2, "cpu"), lambda x, u: u.square().sum(-1))
        plan = torch.arange(8, dtype=torch.float32).view(4, 2)
        mppi.reset(plan)
        mppi.variance.copy_(torch.arange(1, 9, dtype=torch.float32).view(4, 2) / 100)
        mppi.shift()
        torch.testing.assert_close(mppi.mean[:3], plan[1:])
        torch.testing.assert_close(mppi.mean[3], plan[3] if fill == "last" else torch.zeros(2))
        torch.testing.assert_close(
            mppi.variance[:3], torch.arange(3, 9, dtype=torch.float32).view(3, 2) / 100
        )
        torch.testing.assert_close(mppi.variance[3], torch.full((2,), cfg.init_std**2))
        torch.testing.assert_close(mppi.std, mppi.variance.sqrt())


def test_warm_start_beats_cold_start():
    goal = torch.linspace(-0.5, 0.5, 7)
    mppi, _ = _integrator_mppi("cpu", goal)
    state = torch.zeros(14)
    mppi.optimize(state, iterations=30)
    plan = mppi.mean.clone()
    warm_cost = mppi.total_costs[0].item()  # the mean row's cost
    cold, _ = _integrator_mppi("cpu", goal)
    cold.optimize(state, iterations=1)
    mppi.reset(plan)
    mppi.optimize(state, iterations=1)
    assert mppi.total_costs[0].item() <= warm_cost * 1.05
    assert mppi.total_costs.min().item() < cold.total_costs.min().item()
    torch.testing.assert_close(mppi.controls[0], plan)  # the mean row is the warm-started plan


def test_velocity_limit_clamps_every_sample():
    goal = torch.full((3,), 10.0)
    cfg = MPPIConfig(sample_count=64, horizon=5, init_std=1.0)
    rollout = IntegratorRollout(3, cfg.dt, sample_count=64, horizon=5)
    limit = torch.tensor([0.2, 0.5, 1.0])
    mppi = MPPI(cfg, rollout, lambda x, u: (x[..., :3] - goal).square().sum(-1), velocity_limit=limit)
    for _ in range(5):
        mppi.optimize(torch.zeros(6))
        assert bool((mppi.controls.abs() <= limit + 1e-6).all())
    assert bool((mppi.command.abs() <= limit + 1e-6).all())


def test_non_finite_costs_get_zero_weight():
    cfg = MPPIConfig(sample_count=10, horizon=3)
    mppi = MPPI(cfg, IdentityRollout(1, "cpu"), lambda x, u: u.square().sum(-1))
    costs = torch.ones(10, 3)
    costs[3] = float("nan")
    costs[4, 1] = float("inf")
    mppi.update(torch.randn(10, 3, 1), costs)
    assert torch.isfinite(mppi.mean).all()
    assert mppi.weights[3].item() == 0.0 and mppi.weights[4].item() == 0.0


def test_config_rejects_bad_values():
    with pytest.raises(InputError, match="temperature"):
        MPPIConfig(temperature=0.0)
    with pytest.raises(InputError, match="MPPIConfig.covariance = 'full': expected one of joint, joint_step"):
        MPPIConfig(covariance="full")
    with pytest.raises(InputError, match="MPPIConfig.shift_fill = 'mean': expected one of zero, last"):
        MPPIConfig(shift_fill="mean")
    with pytest.raises(InputError, match="knot_count"):
        MPPIConfig(knot_count=3)


@pytest.mark.cuda
def test_iteration_cuda_graph_capture(device):
    if not device.startswith("cuda"):
        pytest.skip("CUDA graph capture needs a CUDA device")
    goal = torch.linspace(-0.5, 0.5, 7, device=device)
    mppi, _ = _integrator_mppi(device, goal)
    mppi.state.zero_()
    stream = torch.cuda.Stream()
    stream.wait_stream(torch.cuda.current_stream())
    with torch.cuda.stream(stream):
        for _ in range(2):
            mppi.iterate()  # warm up outside the graph
    torch.cuda.current_stream().wait_stream(stream)
    graph = torch.cuda.CUDAGraph()
    if hasattr(graph, "register_generator_state"):
        graph.register_generator_state(mppi.sampler.generator)
    with torch.cuda.graph(graph):
        mppi.iterate()
    before = (mppi.mean - goal).abs().sum().item()
    for _ in range(20):
        graph.replay()
    torch.cuda.synchronize()
    assert torch.isfinite(mppi.mean).all()
    assert mppi.mean.abs().sum().item() > 0 and before > 0


def _graphed_and_direct(device, rollout):
    """The Panda's ready pose and two MPPIs (N = 64, H = 8, one seed) on a goal-reaching cost, with
    MPPIConfig.graph on and off; rollout(dt, robot) builds each one's rollout."""
    from planner.costs.terms import PlannerCost, WarpEndEffector
    from planner.costs.weights import CostWeights
    from scenes.robots import load_robot

    robot = load_robot("panda")
    mppis = []
    for graph in (True, False):
        cfg = MPPIConfig(sample_count=64, horizon=8, graph=graph)
        cost = PlannerCost(CostWeights(), WarpEndEffector(robot, device=device), [0.5, 0.1, 0.4], dof=7,
                           lower=robot.lower, upper=robot.upper, device=device)  # fmt: skip
        mppis.append(MPPI(cfg, rollout(cfg.dt, robot), cost))
    return torch.tensor([0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398]), mppis


def test_graph_option_replays_the_direct_iterations(device):
    """MPPIConfig.graph: on CUDA the iteration is captured (third call) and replayed; with the
    same seed every plan equals the directly launched MPPI's while the command choice changes the
    cost between calls (a rejected command, a joint goal, a moved goal); on the CPU nothing is
    captured and the option changes nothing."""
    ready, mppis = _graphed_and_direct(device, lambda dt, robot: IntegratorRollout(7, dt, sample_count=64, horizon=8,
                                                                                  device=device))  # fmt: skip
    state = torch.cat([ready, torch.zeros(7)]).to(device)
    for step in range(7):
        for mppi in mppis:
            if step == 4:
                mppi.cost.rejection.reject(mppi.command.clone())
            if step == 5:
                mppi.cost.joint_goal, mppi.cost.joint_weight = ready.to(device) + 0.2, 10.0
            if step == 6:
                mppi.cost.goal_position.copy_(torch.tensor([0.4, -0.2, 0.5], device=device))
            mppi.optimize(state)
        torch.testing.assert_close(mppis[0].mean, mppis[1].mean, atol=1e-5, rtol=0)
    assert (mppis[0]._graph is not None) == device.startswith("cuda") and mppis[1]._graph is None


@pytest.mark.cuda
@pytest.mark.parametrize("backend", ["rmdesko", "transformer", "lstm", "newton"])
def test_graph_option_with_every_rollout_backend(device, backend):
    """MPPIConfig.graph with the learned and Newton rollouts on CUDA: each iteration is captured
    (or, where a backend cannot be captured, falls back to direct launches) and the plans equal
    the directly launched MPPI's, with a rejected command changing the cost between calls."""
    if not device.startswith("cuda"):
        pytest.skip("CUDA graph capture needs a CUDA device")
    from planner.dynamics.rollout import make_rollout

    ready, mppis = _graphed_and_direct(device, lambda dt, robot: make_rollout(backend, dof=7, dt=dt, sample_count=64,
                                       horizon=8, device=device, robot=robot))  # fmt: skip
    state = torch.cat([ready, torch.zeros(7)]).to(device)
    for step in range(6):
        for mppi in mppis:
            if step == 4:
                mppi.cost.rejection.reject(mppi.command.clone())
            mppi.optimize(state)
        torch.testing.assert_close(mppis[0].mean, mppis[1].mean, atol=1e-4, rtol=0)

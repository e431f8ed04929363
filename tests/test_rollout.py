"""Rollout backends: the integrator against a step-by-step float64 loop, the Protocol, the factory."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from planner.dynamics.rollout import IntegratorRollout, Rollout, make_rollout
from planner.errors import InputError


def test_integrator_matches_stepwise_reference(device, rng):
    n, h, nq, dt = 9, 6, 7, 0.05
    rollout = IntegratorRollout(nq, dt, sample_count=n, horizon=h, device=device)
    assert isinstance(rollout, Rollout)
    state = rng.normal(size=2 * nq)
    controls = rng.normal(size=(n, h, nq))
    states = rollout(
        torch.tensor(state, dtype=torch.float32, device=device),
        torch.tensor(controls, dtype=torch.float32, device=device),
    )
    assert states.shape == (n, h, 2 * nq) and states.device.type == torch.device(device).type
    ref = np.zeros((n, h, 2 * nq))
    q = np.repeat(state[None, :nq], n, axis=0)
    for k in range(h):
        q = q + dt * controls[:, k]
        ref[:, k, :nq], ref[:, k, nq:] = q, controls[:, k]
    np.testing.assert_allclose(states.cpu().numpy(), ref, rtol=1e-5, atol=1e-5)
    assert rollout.spread is None


def test_integrator_predict_is_the_first_rollout_step(rng):
    rollout = IntegratorRollout(3, 0.1, sample_count=4, horizon=5)
    state = torch.tensor(rng.normal(size=6), dtype=torch.float32)
    controls = torch.tensor(rng.normal(size=(4, 5, 3)), dtype=torch.float32)
    states = rollout(state, controls)
    nxt, spread = rollout.predict(state, controls[2, 0])
    torch.testing.assert_close(nxt, states[2, 0])
    assert spread is None


def test_integrator_other_shapes_do_not_touch_the_buffer():
    rollout = IntegratorRollout(2, 0.1, sample_count=4, horizon=3)
    buffered = rollout(torch.zeros(4), torch.ones(4, 3, 2))
    kept = buffered.clone()
    other = rollout(torch.zeros(4), torch.full((1, 2, 2), 2.0))
    assert other.shape == (1, 2, 4)
    torch.testing.assert_close(rollout.states, kept)


def test_factory_and_bad_names():
    assert isinstance(
        make_rollout("integrator", dof=7, dt=0.05, sample_count=4, horizon=3), IntegratorRollout
    )
    with pytest.raises(InputError, match="dynamics"):
        make_rollout("magic", dof=7, dt=0.05, sample_count=4, horizon=3)
    with pytest.raises(ValueError, match="dt"):
        IntegratorRollout(7, 0.0, sample_count=4, horizon=3)


@pytest.mark.slow
def test_newton_rollout_tracks_the_commands():
    """Newton's velocity servo follows constant commands closely and smooth ones within ~0.1 rad."""
    from planner.dynamics.newton import NewtonRollout
    from scenes.robots import load_robot

    robot = load_robot("panda")
    rollout = NewtonRollout(robot, 0.05, sample_count=8, horizon=15)
    q0 = torch.tensor([0, -0.785398, 0, -2.356194, 0, 1.570796, 0.785398], dtype=torch.float32)
    state = torch.cat([q0, torch.zeros(7)])
    controls = torch.full((8, 15, 7), 0.3)
    controls[4:] = -0.3
    states = rollout(state, controls)
    reference = IntegratorRollout(7, 0.05, sample_count=8, horizon=15)(state, controls)
    # the servo starts from rest: a lag of a few mrad that stays bounded
    assert (states[..., :7] - reference[..., :7]).abs().max().item() < 0.05
    torch.testing.assert_close(states[:, -1, 7:], controls[:, -1], atol=0.05, rtol=0)
    nxt, spread = rollout.predict(state, controls[5, 0])
    torch.testing.assert_close(nxt, states[5, 0], atol=1e-5, rtol=0)
    assert spread is None


def test_newton_rollout_mass_matrix_once_per_step_is_close_to_exact_featherstone(rng):
    """The rollout forms Featherstone's mass matrix once per control step (not every substep) and
    integrates at the newton simulator's 4 substeps (not 10): against exact Featherstone at 10
    substeps, on random commands over 15 steps, the joints stay within 0.002 rad with the matrix
    once per step at 10 substeps and within 0.02 rad at the default 4 (measured 1.5e-4 and 4.5e-3),
    far inside both models' distance to the commanded motion (0.05 rad: the servo's lag); an
    interval that does not divide the substeps is refused."""
    from planner.dynamics.newton import NewtonRollout
    from planner.errors import InputError
    from scenes.robots import load_robot

    robot = load_robot("panda")
    fast = NewtonRollout(robot, 0.02, sample_count=6, horizon=15)
    ten = NewtonRollout(robot, 0.02, sample_count=6, horizon=15, substeps=10)
    exact = NewtonRollout(robot, 0.02, sample_count=6, horizon=15, substeps=10, mass_matrix_interval=1)
    assert (fast.arm.substeps, fast.arm.mass_matrix_interval) == (4, 4)
    assert ten.arm.mass_matrix_interval == 10 and exact.arm.mass_matrix_interval == 1
    q0 = torch.tensor([0, -0.785398, 0, -2.356194, 0, 1.570796, 0.785398], dtype=torch.float32)
    state = torch.cat([q0, torch.zeros(7)])
    controls = torch.as_tensor(rng.normal(0, 0.5, (6, 15, 7)), dtype=torch.float32)
    one, two, reference = (
        fast(state, controls).clone(),
        ten(state, controls).clone(),
        exact(state, controls).clone(),
    )
    commanded = IntegratorRollout(7, 0.02, sample_count=6, horizon=15)(state, controls)
    lag = (reference[..., :7] - commanded[..., :7]).abs().max().item()
    assert lag > 0.02  # the servo's lag: what the tolerances below are measured against
    assert (two[..., :7] - reference[..., :7]).abs().max().item() < min(0.002, 0.05 * lag)
    assert (one[..., :7] - reference[..., :7]).abs().max().item() < min(0.02, 0.3 * lag)
    assert torch.isfinite(one).all()
    with pytest.raises(InputError, match="mass_matrix_interval must divide substeps"):
        NewtonRollout(robot, 0.02, sample_count=2, horizon=2, mass_matrix_interval=3)


@pytest.mark.slow
def test_newton_rollout_tile_gemm_gives_the_same_rollouts(rng):
    """tile_gemm forms Featherstone's mass matrix with Warp's tile API: the same rollouts (float32
    rounding) as the plain kernels."""
    from planner.dynamics.newton import NewtonRollout
    from scenes.robots import load_robot

    robot = load_robot("panda")
    q0 = torch.tensor([0, -0.785398, 0, -2.356194, 0, 1.570796, 0.785398], dtype=torch.float32)
    state = torch.cat([q0, torch.zeros(7)])
    controls = torch.as_tensor(rng.normal(0, 0.5, (4, 15, 7)), dtype=torch.float32)
    plain, tiled = (
        NewtonRollout(robot, 0.02, sample_count=4, horizon=15, tile_gemm=t) for t in (False, True)
    )
    torch.testing.assert_close(tiled(state, controls), plain(state, controls), atol=1e-4, rtol=0)


def test_newton_rollout_graph_replays_the_direct_rollouts(device, rng):
    """On CUDA the Newton rollout is captured once as a CUDA graph (its third call) and replayed:
    on fresh states and controls every call equals the rollout launched directly (on the CPU
    there is no graph and the option changes nothing)."""
    from planner.dynamics.newton import NewtonRollout
    from scenes.robots import load_robot

    robot = load_robot("panda")
    graphed, direct = (
        NewtonRollout(robot, 0.05, sample_count=6, horizon=4, device=device, graph=g) for g in (True, False)
    )
    q0 = torch.tensor([0, -0.785398, 0, -2.356194, 0, 1.570796, 0.785398], dtype=torch.float32)
    for _ in range(5):
        state = torch.cat([q0 + torch.as_tensor(rng.normal(0, 0.1, 7), dtype=torch.float32), torch.zeros(7)])
        controls = torch.as_tensor(rng.uniform(-0.5, 0.5, (6, 4, 7)), dtype=torch.float32)
        one = graphed(state.to(device), controls.to(device)).clone()
        two = direct(state.to(device), controls.to(device))
        torch.testing.assert_close(one, two, atol=1e-5, rtol=0)
    assert (graphed.graph is not None) == device.startswith("cuda") and direct.graph is None

"""Learned rollout backends: Rollout protocol, exact spread, shipped weights vs the integrator."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import scenes
from planner.dynamics.collect import CollectConfig, collect
from planner.dynamics.learned import LEARNED_MODELS, WEIGHTS_DIR, LearnedRollout, make_learned_rollout
from planner.dynamics.rollout import IntegratorRollout, Rollout
from planner.errors import InputError
from rmdesko.models import build_model, default_config
from tests.rmdesko_systems import one_thread  # noqa: F401

N, H, NQ = 6, 5, 7


def _rollout(name: str, device: str, seed: int = 0, sampled: bool = True) -> LearnedRollout:
    torch.manual_seed(seed)
    model = build_model(default_config(name, NQ, dt=0.05))
    return LearnedRollout(
        model,
        0.05,
        sample_count=N,
        horizon=H,
        device=device,
        spread_samples=8,
        sampled_rollout_spread=sampled,
    )


@pytest.mark.parametrize("name", ["rmdesko", "rmdesko-a", "lstm", "transformer"])
def test_protocol_and_rows_equal_model_prediction(name, device):
    rollout = _rollout(name, device)
    assert isinstance(rollout, Rollout)
    state = torch.randn(2 * NQ, device=device)
    U = torch.randn(N, H, NQ, device=device)
    X = rollout(state, U)
    assert X.shape == (N, H, 2 * NQ) and X.device == torch.device(device)
    assert X.data_ptr() == rollout.states.data_ptr()  # the preallocated buffer
    with torch.no_grad():
        for n in (0, 3):
            expected = rollout.model.predict(state[None], U[n : n + 1])[0]
            assert torch.allclose(X[n], expected, atol=1e-5)
        nxt, spread = rollout.predict(state, U[2, 0])
    assert torch.allclose(nxt, X[2, 0], atol=1e-5)
    if rollout.model.stochastic:
        assert rollout.spread.shape == (N, H, NQ) and (rollout.spread > 0).all()
        assert spread.shape == (NQ,)
    else:
        assert rollout.spread is None and spread is None
    if name == "rmdesko-a":  # by default the sampled variants skip the (N, H, nq) spread
        lazy = _rollout(name, device, sampled=False)
        lazy(state, U)
        assert lazy.spread is None and lazy.predict(state, U[2, 0])[1].shape == (NQ,)


def test_exact_spread_matches_monte_carlo(device):
    rollout = _rollout("rmdesko", device, seed=2)
    state = torch.randn(2 * NQ, device=device)
    U = torch.randn(N, H, NQ, device=device)
    rollout(state, U)
    with torch.no_grad():
        samples = rollout.model.sample(
            state[None].expand(N, -1), U, 4000, torch.Generator(device).manual_seed(0)
        )
    empirical = samples[..., :NQ].std(0)
    assert torch.allclose(rollout.spread, empirical, rtol=0.06)


def test_bad_configuration_is_refused(tmp_path):
    model = build_model(default_config("rmdesko", NQ, dt=0.05))
    with pytest.raises(InputError, match="dt = 0.05"):
        LearnedRollout(model, 0.1, sample_count=N, horizon=H)
    with pytest.raises(InputError, match="expected one of"):
        make_learned_rollout("gru", dof=NQ, dt=0.05, sample_count=N, horizon=H, robot="panda")
    with pytest.raises(InputError, match="no shipped weights"):
        make_learned_rollout("rmdesko", dof=NQ, dt=0.05, sample_count=N, horizon=H, robot="nosuchrobot")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"garbage")
    with pytest.raises(InputError, match="bad.pt"):
        make_learned_rollout("rmdesko", dof=NQ, dt=0.05, sample_count=N, horizon=H, weights=bad)


def test_weights_of_another_robot_with_as_many_joints_are_flagged(capsys):
    """The UR5e's shipped weights (6 joints) on a 6-joint arm that is not a UR5e (Unitree Z1, a
    URDF): loaded (the gate certifies the declared motion), with a warning naming both robots; on
    the UR5e itself (its description or its name), none."""
    from scenes.robots import example_robot_data_share, load_robot

    z1_urdf = example_robot_data_share() / "example-robot-data/robots/z1_description/urdf/z1.urdf"
    z1 = load_robot(z1_urdf, end_effector="link06")  # the arm without its gripper
    assert z1.nq == 6
    weights = WEIGHTS_DIR / "ur5e_rmdesko.pt"
    make_learned_rollout("rmdesko", dof=6, dt=0.02, sample_count=4, horizon=3, robot=z1, weights=weights)
    err = capsys.readouterr().err
    assert "trained on robot 'ur5e'" in err and repr(z1.name) in err and "ur5e_rmdesko.pt" in err
    for robot in (load_robot("ur5e"), "ur5e"):
        make_learned_rollout(
            "rmdesko", dof=6, dt=0.02, sample_count=4, horizon=3, robot=robot, weights=weights
        )
        assert capsys.readouterr().err == ""
    # a dataset's robot is the scene's string (a URDF path as written): matched by file name
    from planner.dynamics.learned import foreign_weights_note

    trained = {"config": {"robot": "arms/tx2_60.urdf"}}
    assert foreign_weights_note(trained, "/home/me/robots/tx2_60.urdf", whose="the data's") is None
    note = foreign_weights_note(
        {"config": {"robot": "ur5e"}}, "/home/me/robots/tx2_60.urdf", whose="the data's"
    )
    assert note.startswith("trained on robot 'ur5e', not on the data's '/home/me/robots/tx2_60.urdf'")
    assert foreign_weights_note({"config": {"robot": ""}}, "panda") is None  # an older file: unknown


def test_every_model_has_shipped_panda_weights():
    for name in LEARNED_MODELS:
        assert (WEIGHTS_DIR / f"panda_{name}.pt").is_file(), name


@pytest.fixture(scope="module")
def held_out(scenes_dir):
    """Fresh noisy rollouts (a seed the weights never saw) from the real collector and simulator."""
    scene = scenes.load(scenes_dir / "franka_hearts.usda")
    return collect(scene, CollectConfig(waypoint_count=100, samples_per_waypoint=4, seed=12345), log=None)


@pytest.mark.parametrize("name", ["rmdesko", "lstm", "transformer"])
def test_shipped_weights_beat_the_integrator_on_held_out_data(name, held_out):
    dt = float(held_out.metadata["dt"])
    rollout = make_learned_rollout(name, dof=7, dt=dt, sample_count=1, horizon=15, robot="panda")
    integrator = IntegratorRollout(7, dt, sample_count=1, horizon=15)
    learned_err, nominal_err = [], []
    for i in range(0, held_out.trajectory_count, 10):  # start states differ per rollout
        x = torch.as_tensor(held_out.states[i])
        u = torch.as_tensor(held_out.actions[i : i + 1])
        learned_err.append((rollout(x[0], u)[0, :, :7] - x[1:, :7]).abs().mean())
        nominal_err.append((integrator(x[0], u)[0, :, :7] - x[1:, :7]).abs().mean())
    learned, nominal = float(np.mean(learned_err)), float(np.mean(nominal_err))
    # joint positions: the integrator misses the noise's drift E[w] dt per step
    assert learned < 0.8 * nominal, (name, learned, nominal)


@pytest.mark.cuda
def test_rmdesko_rollout_cuda_graph_capture(device):
    if not device.startswith("cuda"):
        pytest.skip("CUDA graph capture needs a CUDA device")
    rollout = _rollout("rmdesko", device)
    state = torch.randn(2 * NQ, device=device)
    U = torch.randn(N, H, NQ, device=device)
    stream = torch.cuda.Stream()
    stream.wait_stream(torch.cuda.current_stream())
    with torch.cuda.stream(stream):
        for _ in range(2):
            rollout(state, U)  # warm up outside the graph
    torch.cuda.current_stream().wait_stream(stream)
    graph = torch.cuda.CUDAGraph()
    with torch.cuda.graph(graph):
        rollout(state, U)
    U.copy_(torch.randn_like(U))
    graph.replay()
    torch.cuda.synchronize()
    captured = rollout.states.clone()
    assert torch.allclose(captured, _rollout("rmdesko", device)(state, U), atol=1e-5)

"""Data collection on a shipped scene with the real simulator, and the ``collect`` command."""

from __future__ import annotations

import numpy as np
import pytest

import scenes
from planner.cli import main
from planner.dynamics.collect import CollectConfig, collect, goal_configuration
from planner.errors import InputError
from planner.mpc.mppi import MPPIConfig
from rmdesko.dataset import load_dataset
from scenes.robots import load_robot


@pytest.fixture(scope="module")
def scene(scenes_dir):
    return scenes.load(scenes_dir / "franka_hearts.usda")


def test_goal_configuration_reaches_goal_without_ik(scene):
    robot = load_robot(scene.robot)
    q = goal_configuration(robot, scene.start, scene.goal_position, seed=0, count=4000)
    chain = robot.kinematic_chain()
    p = chain.forward_numpy(q)[chain.link_index(robot.end_effector_link), :3, 3]
    assert np.linalg.norm(p - scene.goal_position) < scene.goal_radius
    assert np.all(q >= robot.lower) and np.all(q <= robot.upper)


def test_collected_rollouts_follow_the_noisy_simulator(scene):
    cfg = CollectConfig(waypoint_count=60, samples_per_waypoint=4, horizon=6, seed=3)
    data = collect(scene, cfg, log=None)
    n, h, nq = 60 * 4, 6, 7
    assert data.states.shape == (n, h + 1, 2 * nq) and data.actions.shape == (n, h, nq)
    meta = data.metadata
    dt = MPPIConfig().dt  # the planner's step, so that trained weights fit `riskmppi plan`
    assert meta["noise"] == "normal(0.2, 0.2)" and meta["control"] == "joint_velocity" and meta["dt"] == dt
    nominal = np.asarray(meta["nominal_path"])
    assert nominal.shape == (61, nq) and np.allclose(nominal[0], scene.start)
    # starts lie within the configured offsets of their waypoint
    waypoints = np.repeat(nominal[:-1], 4, axis=0)
    velocities = np.repeat(np.diff(nominal, axis=0) / dt, 4, axis=0)
    assert np.all(np.abs(data.states[:, 0, :nq] - waypoints) <= 0.2 + 1e-5)
    assert np.all(np.abs(data.states[:, 0, nq:] - velocities) <= 0.05 + 1e-5)
    # the realised velocity is command + w_d, w_d ~ N(0.2, 0.2): check its moments (Monte Carlo)
    dq = (data.states[:, 1:, :nq] - data.states[:, :-1, :nq]) / dt
    w = (dq - data.actions).ravel()
    assert np.allclose(data.states[:, 1:, nq:], dq, atol=1e-3)  # stored qdot is the realised velocity
    assert abs(w.mean() - 0.2) < 0.02 and abs(w.std() - 0.2) < 0.02
    # each waypoint's first command row is the nominal velocity ahead (the sampler's mean row)
    assert np.allclose(data.actions[0], np.diff(nominal, axis=0)[:6] / dt, atol=1e-5)


def test_collect_command_and_bad_input(scene, tmp_path, capsys):
    out = tmp_path / "d.npz"
    argv = [
        "collect",
        str(scene.path),
        "--out",
        str(out),
        "--waypoints",
        "60",
        "--samples",
        "3",
        "--horizon",
        "3",
    ]
    assert main(argv) == 0
    data = load_dataset(out)
    assert data.trajectory_count == 180 and data.horizon == 3
    assert main(["collect", str(scene.path), "--out", str(out), "--samples", "2"]) == 2
    assert "samples_per_waypoint" in capsys.readouterr().err
    assert main(["collect", str(tmp_path / "nope.usda"), "--out", str(out)]) == 2
    with pytest.raises(InputError, match="dt"):
        CollectConfig(dt=0.0)


@pytest.mark.slow
def test_mppi_nominal_trajectory_reaches_the_goal(scene):
    """The paper's nominal: the baseline planner in the obstacle-free scene (about 5-20 s on a CPU)."""
    from planner.dynamics.collect import nominal_trajectory

    robot = load_robot(scene.robot)
    path = nominal_trajectory(scene, robot, CollectConfig(nominal="mppi", waypoint_count=60))
    chain = robot.kinematic_chain()
    p = chain.forward_numpy(path[-1])[chain.link_index(robot.end_effector_link), :3, 3]
    assert np.allclose(path[0], scene.start, atol=1e-5)
    assert np.linalg.norm(p - scene.goal_position) < scene.goal_radius


def test_a_bad_collect_setting_says_what_it_must_be(scenes_dir, tmp_path, capsys):
    out = tmp_path / "data.npz"
    assert main(["collect", str(scenes_dir / "sphere_radius.usda"), "--out", str(out), "--samples", "2"]) == 2
    err = capsys.readouterr().err.strip()
    assert "samples_per_waypoint=2 (must be >= 3)" in err and "\n" not in err and not out.exists()
    with pytest.raises(InputError, match=r"horizon=0 \(must be >= 1\), dt=0.0 \(must be > 0\)"):
        CollectConfig(horizon=0, dt=0.0)

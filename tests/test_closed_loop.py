"""The closed loop: a short run reaches the goal, the record round-trips, the audit measures."""

from __future__ import annotations

import json

import numpy as np
import pytest

from planner.closed_loop import ClosedLoop, ClosedLoopConfig
from planner.metrics import audit_collisions, path_length
from planner.mppi import MPPIConfig
from planner.run_record import load_run, save_run


@pytest.fixture(scope="module")
def sphere_scene(scenes_dir):
    import scenes

    return scenes.load(scenes_dir / "sphere_radius.usda")


def test_short_run_without_gate_reaches_goal_and_record_round_trips(sphere_scene, tmp_path):
    cfg = ClosedLoopConfig(mppi=MPPIConfig(sample_count=64), gate=False, max_steps=60, audit_draws=50)
    result = ClosedLoop(sphere_scene, cfg).run()
    out = result.outcome
    assert out["success"] and out["steps"] <= 60
    a = result.arrays
    T = out["steps"]
    assert a["q_true"].shape == (T + 1, 7) and a["u"].shape == (T, 7) and a["ee"].shape == (T + 1, 3)
    assert a["rollouts_ee"].shape == (T, 8, 15, 3)
    assert np.linalg.norm(a["ee"][-1] - sphere_scene.goal_position) <= sphere_scene.goal_radius
    assert out["path_length_m"] == pytest.approx(path_length(a["ee"]))
    # the simulator really added the motion noise: realised steps differ from dt * u
    increments = np.diff(a["q_true"], axis=0) / cfg.mppi.dt - a["u"]
    assert abs(increments.mean() - 0.2) < 0.1
    np.testing.assert_allclose(a["q_observed"], a["q_true"], atol=1e-6)  # no observation noise by default
    assert out["risk"]["total"] <= sphere_scene.delta
    save_run(tmp_path / "RUN", result, scene_path="sphere_radius.usda", robot="panda")
    arrays, doc = load_run(tmp_path / "RUN")
    np.testing.assert_array_equal(arrays["q_true"], a["q_true"])
    assert doc["outcome"]["success"] and doc["robot"] == "panda"
    assert doc["config"]["closed_loop"]["mppi"]["sample_count"] == 64
    json.dumps(doc)


def test_audit_counts_collisions_of_a_path_through_an_obstacle(sphere_scene):
    """A path whose end effector sits at the sphere's centre collides in every draw; one far away in none."""
    from scenes.robots import load_robot

    robot = load_robot("panda")
    chain = robot.kinematic_chain()
    ee = chain.link_index(robot.end_effector_link)
    start = sphere_scene.start
    far = audit_collisions(sphere_scene, robot, start[None], draws=100)
    assert far["collision_frequency"] == 0.0
    centre = sphere_scene.obstacles[0].local_to_world[:3, 3]
    # a crude IK by random search is enough to put the hand inside a 10 cm sphere
    rng = np.random.default_rng(0)
    qs = rng.uniform(robot.lower, robot.upper, size=(20000, 7))
    d = np.linalg.norm(chain.forward_numpy(qs)[:, ee, :3, 3] - centre, axis=1)
    inside = qs[np.argmin(d)]
    assert d.min() < 0.05
    hit = audit_collisions(sphere_scene, robot, np.stack([start, inside]), draws=100)
    assert hit["collision_frequency"] == 1.0 and hit["per_obstacle"]["/World/Obstacles/Sphere"] == 1.0

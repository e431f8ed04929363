"""The shipped Panda RM-DeSKO weights (rmdesko/weights/panda_rmdesko.pt, docs/learned_dynamics.md)
predict the noisy arm's mean motion better than the integrator, also off the path they were
trained around (~20 s)."""

from __future__ import annotations

import scenes
from planner.dynamics.collect import CollectConfig, collect
from planner.dynamics.rollout import IntegratorRollout, make_rollout
from scenes.robots import load_robot
from tests.rmdesko_systems import mean_q_errors


def test_shipped_panda_rmdesko_beats_the_integrator_off_its_training_path(scenes_dir):
    scene = scenes.load(scenes_dir / "franka_hearts.usda")
    robot = load_robot(scene.robot)
    rollout = make_rollout("rmdesko", dof=7, dt=0.02, sample_count=1, horizon=15, robot=robot)
    assert (rollout.model.config.robot, rollout.model.config.nq) == ("panda", 7)
    # the weights were trained around the straight joint-space path of the scene's task (seed 0);
    # these rollouts follow the baseline planner's path instead (another part of joint space), seed 4243
    data = collect(scene, CollectConfig(waypoint_count=30, samples_per_waypoint=3, nominal="mppi", seed=4243),
                   log=None)  # fmt: skip
    integrator = IntegratorRollout(7, 0.02, sample_count=1, horizon=15)
    learned, nominal, _ = mean_q_errors(data, rollout, integrator)
    # w_d ~ N(0.2, 0.2) drifts every joint by dt E[w] = 4 mrad a step, which the integrator misses
    # and a model of the noisy arm must have learned (the earlier weights were worse than it here)
    print(f"q error [rad]: learned {learned:.4f}, integrator {nominal:.4f}")
    assert learned < 0.6 * nominal, (learned, nominal)

"""The shipped UR5e RM-DeSKO weights (rmdesko/weights/ur5e_rmdesko.pt, docs/learned_dynamics.md):
picked by ``--dynamics rmdesko`` for the UR5e, and a real model of its motion on fresh data (~30 s)."""

from __future__ import annotations

import scenes
from planner.dynamics.collect import CollectConfig, collect
from planner.dynamics.learned import WEIGHTS_DIR
from planner.dynamics.rollout import IntegratorRollout, make_rollout
from scenes.robots import load_robot
from tests.rmdesko_systems import mean_q_errors


def test_rmdesko_on_the_ur5e_uses_the_shipped_ur5e_weights_and_predicts_its_motion(scenes_dir):
    scene = scenes.load(scenes_dir / "ur5e_rebar.usda")
    robot = load_robot(scene.robot)
    rollout = make_rollout("rmdesko", dof=robot.nq, dt=0.02, sample_count=1, horizon=15, robot=robot)
    config = rollout.model.config
    assert (WEIGHTS_DIR / "ur5e_rmdesko.pt").is_file()
    assert (config.robot, config.nq, config.dt, config.hidden) == ("ur5e", 6, 0.02, (64, 128, 64))
    # fresh rollouts of the real collector on the paper's UR5e protocol, a seed the weights never saw
    # (the first 40 steps of the baseline's nominal path, as the training data's, other seed)
    data = collect(scene, CollectConfig(waypoint_count=40, samples_per_waypoint=3, q_offset=0.1, qd_offset=0.1,
                                        nominal="mppi", seed=4242), log=None)  # fmt: skip
    integrator = IntegratorRollout(6, 0.02, sample_count=1, horizon=15)
    learned, nominal, still = mean_q_errors(data, rollout, integrator)
    # the scene's noise N(0, 0.15) has zero mean, so the integrator is the best mean predictor of q
    # here (the learned model cannot beat it, unlike the Panda's drifting N(0.2, 0.2)); the model
    # must still have learned the motion: far better than "the arm stays", near the integrator
    print(f"q error [rad]: learned {learned:.4f}, integrator {nominal:.4f}, standing still {still:.4f}")
    assert learned < 0.3 * still, (learned, still)
    assert learned < 1.5 * nominal, (learned, nominal)

"""Task generator: deterministic by seed, every task satisfies its documented conditions."""

from __future__ import annotations

import numpy as np

from planner.metrics import ellipsoid_probe_points
from planner.tasks import generate_tasks


def test_tasks_are_deterministic_and_valid(scenes_dir):
    import scenes
    from planner.link_ellipsoids import LinkEllipsoids
    from scenes.robots import load_robot

    scene = scenes.load(scenes_dir / "franka_hearts.usda")
    tasks = generate_tasks(scene, 10, seed=5)
    again = generate_tasks(scene, 10, seed=5)
    other = generate_tasks(scene, 10, seed=6)
    assert len(tasks) == 10
    for a, b in zip(tasks, again):
        np.testing.assert_array_equal(a.start, b.start)
        np.testing.assert_array_equal(a.goal_position, b.goal_position)
    assert not np.allclose(tasks[0].start, other[0].start)
    robot = load_robot("panda")
    chain = robot.kinematic_chain()
    ee = chain.link_index(robot.end_effector_link)
    links = LinkEllipsoids(robot)
    probe = ellipsoid_probe_points()
    for task in tasks:
        assert np.all(task.start >= robot.lower) and np.all(task.start <= robot.upper)
        np.testing.assert_allclose(
            chain.forward_numpy(task.goal_configuration)[ee, :3, 3], task.goal_position
        )
        p_start = chain.forward_numpy(task.start)[ee, :3, 3]
        assert np.linalg.norm(p_start - task.goal_position) >= 0.3
        for q in (task.start, task.goal_configuration):
            centres, axes = links.nominal(q)
            points = (centres[:, None] + np.einsum("eij,pj->epi", axes, probe)).reshape(-1, 3)
            assert scene.safe(points).all()

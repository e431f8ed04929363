"""Task generator: deterministic by seed, every task satisfies its documented conditions."""

from __future__ import annotations

import numpy as np
import pytest

from planner.loop.metrics import ellipsoid_probe_points
from planner.loop.tasks import generate_tasks


def test_tasks_are_deterministic_and_valid(scenes_dir):
    import scenes
    from planner.safety.link_ellipsoids import LinkEllipsoids, inflate_axes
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
            grown = inflate_axes(axes, np.full(len(axes), 0.05))  # the default clearance
            points = (centres[:, None] + np.einsum("eij,pj->epi", grown, probe)).reshape(-1, 3)
            assert np.all(scene.risk(points) <= 0.5 * scene.delta)


def test_tasks_through_obstacles_cross_an_unsafe_set(scenes_dir):
    """through_obstacles=True: the straight end-effector path of every task meets an obstacle's
    unsafe set (checked on a 4x denser segment than the generator's); the default tasks of the same
    seed mostly do not, which is why the option exists."""
    import scenes
    from scenes.robots import load_robot

    scene = scenes.load(scenes_dir / "franka_hearts.usda")
    robot = load_robot("panda")
    chain = robot.kinematic_chain()
    ee = chain.link_index(robot.end_effector_link)

    def crosses(task) -> bool:
        p_start = chain.forward_numpy(task.start)[ee, :3, 3]
        segment = p_start + np.linspace(0.0, 1.0, 256)[:, None] * (task.goal_position - p_start)
        return bool(np.any(scene.risk(segment) > scene.delta))

    crossing = generate_tasks(scene, 3, seed=1, through_obstacles=True, max_draws=100_000)
    assert all(crosses(t) for t in crossing)
    default = generate_tasks(scene, 10, seed=1)
    assert sum(crosses(t) for t in default) < 5


def test_tasks_redraw_starts_the_predicate_refuses(scenes_dir):
    """holdable: a refused start is redrawn; the tasks before the first refusal are unchanged
    (the predicate draws no random numbers) and every start satisfies the predicate."""
    import scenes

    scene = scenes.load(scenes_dir / "franka_hearts.usda")
    plain = generate_tasks(scene, 6, seed=3)
    refused = plain[2].start
    calls = []

    def holdable(q):
        calls.append(q.copy())
        return not np.array_equal(q, refused)

    tasks = generate_tasks(scene, 6, seed=3, holdable=holdable)
    assert len(tasks) == 6 and len(calls) == 7
    for a, b in zip(tasks[:2], plain[:2]):
        np.testing.assert_array_equal(a.start, b.start)
    assert not any(np.array_equal(t.start, refused) for t in tasks)
    np.testing.assert_array_equal(tasks[2].start, plain[3].start)  # the next accepted draw


def test_tasks_refusing_every_start_name_the_cause(scenes_dir):
    import scenes
    from planner.errors import InputError

    scene = scenes.load(scenes_dir / "franka_hearts.usda")
    with pytest.raises(InputError, match="not certifiable for holding"):
        generate_tasks(scene, 2, seed=0, max_draws=50, holdable=lambda q: False)


@pytest.mark.slow  # ~1 min on the 2-core CPU: two gates and a through-obstacles draw
def test_narrow_scene_tasks_start_where_the_gate_can_hold(scenes_dir):
    """On franka_hearts_narrow the probe screen alone accepts starts the gate cannot certify for
    holding (the loop refused 2 of 3, docs/benchmarks.md); with the gate's own hold check as the
    predicate every start is certified, re-checked here by a separate closed loop's selector."""
    import scenes
    from planner.loop.closed_loop import ClosedLoop
    from planner.loop.config import ClosedLoopConfig, CollisionConfig
    from planner.mpc.mppi import MPPIConfig

    scene = scenes.load(scenes_dir / "franka_hearts_narrow.usda")
    config = ClosedLoopConfig(mppi=MPPIConfig(sample_count=8, horizon=2),
                              collision=CollisionConfig(enabled=False))  # fmt: skip
    gate_loop = ClosedLoop(scene, config)
    plain = generate_tasks(scene, 3, seed=0, through_obstacles=True, max_draws=200_000)
    tasks = generate_tasks(scene, 3, seed=0, through_obstacles=True, max_draws=200_000,
                           holdable=gate_loop.selector.holdable)  # fmt: skip
    checker = ClosedLoop(scene, config)
    assert [checker.selector.holdable(t.start) for t in plain] != [True] * 3  # the screen lets some through
    for task in tasks:
        decision = checker.selector.reset(task.start)  # raises StartNotHoldable if not certified
        assert decision.certified


def _one_draw_at_a_time(scene, count, seed, through_obstacles):
    """The generator as it was before the draws were screened in batches (commit 5b0d90c):
    one start/goal pair per draw, each screened alone; the reference for the batched one."""
    from planner.loop.metrics import ellipsoid_probe_points
    from planner.safety.gate import risk_budget
    from planner.safety.link_ellipsoids import LinkEllipsoids, inflate_axes
    from scenes.robots import load_scene_robot

    robot = load_scene_robot(scene)
    links, chain = LinkEllipsoids(robot), robot.kinematic_chain()
    ee = chain.link_index(robot.end_effector_link)
    lower, upper = robot.lower + 0.2, robot.upper - 0.2
    probe, rng = ellipsoid_probe_points(), np.random.default_rng(seed)
    delta_o = risk_budget(scene.delta, 1).delta_o

    def acceptable(q):
        position = chain.forward_numpy(q)[ee, :3, 3]
        if position[2] < 0.1:
            return False, position
        centres, axes = links.nominal(q)
        axes = inflate_axes(axes, np.full(len(axes), 0.05))
        points = (centres[:, None, :] + np.einsum("eij,pj->epi", axes, probe)).reshape(-1, 3)
        return not (scene.obstacles and np.any(scene.risk(points) > delta_o)), position

    out = []
    while len(out) < count:
        q_start, q_goal = rng.uniform(lower, upper), rng.uniform(lower, upper)
        (ok_s, p_s), (ok_g, p_g) = acceptable(q_start), acceptable(q_goal)
        if not (ok_s and ok_g and np.linalg.norm(p_s - p_g) >= 0.3):
            continue
        if through_obstacles:
            segment = p_s + np.linspace(0.0, 1.0, 64)[:, None] * (p_g - p_s)
            if not (scene.obstacles and np.any(scene.risk(segment) > scene.delta)):
                continue
        out.append((q_start, p_g, q_goal))
    return out


@pytest.mark.parametrize(
    "name",  # the one-at-a-time reference takes ~25 s per scene on the 2-core CPU: two are slow
    [
        "franka_hearts",
        pytest.param("ur5e_rebar", marks=pytest.mark.slow),
        pytest.param("sphere_radius", marks=pytest.mark.slow),
    ],
)
def test_batched_screening_draws_the_one_at_a_time_tasks(scenes_dir, name):
    """The draws are screened 256 at a time, in the order they were drawn one at a time: the task
    lists (random and through the obstacles, two seeds) equal the one-at-a-time generator's, so
    task k of a seed is the same task as in earlier results."""
    import scenes

    scene = scenes.load(scenes_dir / f"{name}.usda")
    for seed in (0, 7):
        for through in (False, True):
            tasks = generate_tasks(scene, 3, seed=seed, through_obstacles=through, max_draws=200_000)
            reference = _one_draw_at_a_time(scene, 3, seed, through)
            for task, (q_start, p_goal, q_goal) in zip(tasks, reference, strict=True):
                np.testing.assert_array_equal(task.start, q_start)
                np.testing.assert_array_equal(task.goal_position, p_goal)
                np.testing.assert_array_equal(task.goal_configuration, q_goal)

"""planner/loop/ik_goal.py: the ``configuration`` recovery's IK goal configuration reaches the goal
(checked with pytorch-kinematics), its straight joint path keeps the links out of the risk contour
(checked on a dense path), and the command choice pulls the joints toward it."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_kinematics import _pk_link_matrices

from planner.errors import InputError
from planner.loop.ik_goal import find_goal_configuration, find_goal_path, joint_path_clear, solve_positions
from planner.loop.select import Recovery, SelectConfig
from planner.safety.link_ellipsoids import LinkEllipsoids
from scenes.robots import load_robot


def _ball_risk(centre, radius):
    """A ball's Cantelli-like risk: 1 inside, decaying as (r / d)^4 outside."""

    def risk(points):
        d = np.linalg.norm(np.asarray(points) - centre, axis=-1)
        return np.where(d <= radius, 1.0, (radius / np.maximum(d, 1e-9)) ** 4)

    return risk


def _random_q(robot, rng, count):
    return rng.uniform(
        np.maximum(robot.lower, -np.pi), np.minimum(robot.upper, np.pi), size=(count, robot.nq)
    )


@pytest.mark.parametrize("name", ["panda", "ur5e"])
def test_damped_least_squares_reaches_reachable_goals(name):
    """Goals are the end effector of random configurations (so reachable); from other random
    seeds the solution's end effector, by pytorch-kinematics, is within 1 mm for most seeds, and
    every solution is inside the joint limits."""
    robot = load_robot(name)
    links = LinkEllipsoids(robot)
    rng = np.random.default_rng(3)
    hits = 0
    for target in _random_q(robot, rng, 4):
        goal = _pk_link_matrices(robot, target[None])[robot.end_effector_link][0, :3, 3]
        seeds = _random_q(robot, rng, 8)
        q, error = solve_positions(links, goal, seeds, robot.lower, robot.upper, iterations=150)
        assert np.all(q >= robot.lower - 1e-12) and np.all(q <= robot.upper + 1e-12)
        reached = _pk_link_matrices(robot, q)[robot.end_effector_link][:, :3, 3]
        np.testing.assert_allclose(np.linalg.norm(reached - goal, axis=1), error, atol=1e-6)
        hits += int(np.sum(error <= 1e-3))
    assert hits >= 24  # of 32 solves


def test_a_path_through_a_ball_is_not_clear_and_one_beside_it_is():
    """The straight joint path swings a link through a ball placed at that link's centre halfway
    along: not clear. The same ball 1 m away from every link on the path: clear. Checked against a
    dense path (200 points, centre and semi-axis ends) by brute force."""
    robot = load_robot("panda")
    links = LinkEllipsoids(robot)
    a = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    b = a + np.array([1.2, 0.3, 0.0, 0.4, 0.0, -0.2, 0.0])
    centres, _ = links.nominal(0.5 * (a + b))
    ball = _ball_risk(centres[-1], 0.05)
    threshold = 0.1
    assert not joint_path_clear(links, ball, a, b[None], threshold)[0]
    far = _ball_risk(np.array([2.0, 2.0, 2.0]), 0.05)
    assert joint_path_clear(links, far, a, b[None], threshold)[0]

    def brute(risk):
        q = a + np.linspace(0, 1, 201)[1:, None] * (b - a)
        c, L = links.nominal(q)
        ends = np.swapaxes(L, -1, -2)
        probes = np.concatenate([c[..., None, :], c[..., None, :] + ends, c[..., None, :] - ends], axis=-2)
        return risk(probes.reshape(-1, 3)).max() <= threshold

    assert not brute(ball) and brute(far)


def test_the_goal_configuration_reaches_the_goal_on_a_clear_path_or_is_none():
    """Around a ball beside the arm: the returned configuration's end effector is within the
    tolerance of the goal (pytorch-kinematics) and a dense check of its straight path from q_now
    finds no probe above the threshold; a goal inside the ball gives None."""
    robot = load_robot("panda")
    links = LinkEllipsoids(robot)
    q_now = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    ee = _pk_link_matrices(robot, q_now[None])[robot.end_effector_link][0, :3, 3]
    goal = ee + np.array([0.0, 0.35, -0.1])
    ball = _ball_risk(ee + np.array([0.0, 0.3, 0.3]), 0.08)  # blocks most straight paths to the IK solutions
    threshold = 0.05
    q = find_goal_configuration(links, ball, goal, q_now, robot.lower, robot.upper, threshold,
                                np.random.default_rng(0))  # fmt: skip
    assert q is not None
    reached = _pk_link_matrices(robot, q[None])[robot.end_effector_link][0, :3, 3]
    assert np.linalg.norm(reached - goal) <= 0.01
    dense = q_now + np.linspace(0, 1, 100)[1:, None] * (q - q_now)
    c, L = links.nominal(dense)
    ends = np.swapaxes(L, -1, -2)
    probes = np.concatenate([c[..., None, :], c[..., None, :] + ends, c[..., None, :] - ends], axis=-2)
    assert ball(probes.reshape(-1, 3)).max() <= threshold * 1.5  # 12 checked points, 99 here
    inside = _ball_risk(goal, 0.08)
    assert find_goal_configuration(links, inside, goal, q_now, robot.lower, robot.upper, threshold,
                                   np.random.default_rng(0)) is None  # fmt: skip


def _dense_clear(links, risk, a, b, threshold):
    """Brute force: 100 points of the straight joint path a -> b, centre and semi-axis ends."""
    q = a + np.linspace(0, 1, 100)[:, None] * (b - a)
    c, L = links.nominal(q)
    ends = np.swapaxes(L, -1, -2)
    probes = np.concatenate([c[..., None, :], c[..., None, :] + ends, c[..., None, :] - ends], axis=-2)
    return risk(probes.reshape(-1, 3)).max() <= threshold


def test_a_blocked_straight_path_is_replaced_by_a_clear_path_through_a_via():
    """One IK seed (q_now), a ball at the hand's place halfway along its straight joint path: that
    path is not clear (no straight answer with vias=0), and ``find_goal_path`` returns [q_v, q]
    whose two segments a dense check finds clear and whose end reaches the goal
    (pytorch-kinematics)."""
    robot = load_robot("panda")
    links = LinkEllipsoids(robot)
    q_now = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    ee = _pk_link_matrices(robot, q_now[None])[robot.end_effector_link][0, :3, 3]
    goal = ee + np.array([0.0, 0.4, -0.1])
    q, _ = solve_positions(links, goal, q_now[None], robot.lower, robot.upper)
    centres, _ = links.nominal(0.5 * (q[0] + q_now))
    ball, threshold = _ball_risk(centres[-1], 0.03), 0.05
    assert _dense_clear(links, ball, q_now, q_now, threshold)  # the start is clear
    assert not _dense_clear(links, ball, q_now, q[0], threshold)
    args = (links, ball, goal, q_now, robot.lower, robot.upper, threshold)
    assert find_goal_path(*args, np.random.default_rng(0), seeds=1, vias=0) is None
    path = find_goal_path(*args, np.random.default_rng(0), seeds=1)
    assert path is not None and len(path) == 2
    via, end = path
    assert _dense_clear(links, ball, q_now, via, threshold)
    assert _dense_clear(links, ball, via, end, threshold)
    reached = _pk_link_matrices(robot, end[None])[robot.end_effector_link][0, :3, 3]
    assert np.linalg.norm(reached - goal) <= 0.01
    assert np.all(via >= robot.lower) and np.all(via <= robot.upper)
    inside = _ball_risk(goal, 0.08)  # the goal itself in the risk: no path at all
    assert find_goal_path(links, inside, goal, q_now, robot.lower, robot.upper, threshold,
                          np.random.default_rng(0)) is None  # fmt: skip


def test_a_goal_target_the_gate_cannot_hold_is_passed_over_for_one_it_can(scenes_dir):
    """franka_hearts' through-obstacles task 3 (the goal 0.83 m from the shoulder), where a run held
    0.12 m short of the goal for 150 steps: from its configuration at step 300 the probe-only
    search's target is clear at the probes but the gate cannot certify it for holding; with the
    gate's hold check the target and three interior points of each straight segment are held by
    the gate, and the target's end effector is at the goal (pytorch-kinematics)."""
    pytest.importorskip("planner.safety.certify")
    import scenes
    from planner.loop.closed_loop import ClosedLoop
    from planner.loop.config import ClosedLoopConfig
    from planner.mpc.mppi import MPPIConfig

    scene = scenes.load(scenes_dir / "franka_hearts.usda")
    q_now = np.array([-0.6702, 1.4495, -0.9456, -1.2004, -1.7869, 2.0061, -0.2489])
    goal = np.array([0.24606158, -0.79449641, 0.29663848])
    loop = ClosedLoop(scene, ClosedLoopConfig(mppi=MPPIConfig(sample_count=16)), start=q_now, goal=goal)
    selector, gate = loop.selector, loop.selector.gate
    robot = gate.links.robot
    args = (gate.links, selector.risk, goal, q_now, robot.lower, robot.upper, gate.budget.delta_o)
    probes_only = find_goal_path(*args, np.random.default_rng(0))
    assert probes_only is not None and not selector.holdable(probes_only[-1])
    path = find_goal_path(*args, np.random.default_rng(0), holdable=selector.holdable)
    assert path is not None
    reached = _pk_link_matrices(robot, path[-1][None])[robot.end_effector_link][0, :3, 3]
    assert np.linalg.norm(reached - goal) <= 0.01
    for a, b in zip([q_now, *path[:-1]], path):
        assert selector.holdable(b)
        for t in (0.25, 0.5, 0.75):
            assert selector.holdable(a + t * (b - a)), t


def test_where_every_candidate_is_rejected_the_arm_walks_toward_its_target_on_a_certified_step(scenes_dir):
    """The task-3 wedge configuration above with the configuration recovery's target aimed at and
    the plan's command rejected (no re-optimisation, no alternatives): instead of holding, the
    selector takes a step straight toward the target in joint space (its expected motion parallel
    to target - q_t, the fastest joint at most ``configuration_walk`` of its velocity limit),
    certified: an independent check of the same command agrees and its hold set contains the
    expected landing. With ``configuration_walk = 0`` the same state holds at the park."""
    pytest.importorskip("planner.safety.certify")
    import scenes
    from planner.loop.closed_loop import ClosedLoop
    from planner.loop.config import ClosedLoopConfig
    from planner.loop.select import DecisionKind
    from planner.mpc.mppi import MPPIConfig
    from planner.timing import StageTimer

    scene = scenes.load(scenes_dir / "franka_hearts.usda")
    q_now = np.array([-0.6702, 1.4495, -0.9456, -1.2004, -1.7869, 2.0061, -0.2489])
    goal = np.array([0.24606158, -0.79449641, 0.29663848])
    select = SelectConfig(max_reoptimizations=0, alternatives=0)
    loop = ClosedLoop(
        scene, ClosedLoopConfig(mppi=MPPIConfig(sample_count=16), select=select), start=q_now, goal=goal
    )
    selector, mppi = loop.selector, loop.mppi
    state = torch.cat([torch.tensor(q_now, dtype=torch.float32), torch.zeros(7)])
    limit, dt, mean = selector.velocity_limit, selector.model.dt, selector.model.noise_mean
    rejected = None
    for signs in np.random.default_rng(0).choice([-1.0, 1.0], size=(20, 7)):  # full-speed steps
        command = torch.tensor(signs * limit, dtype=mppi.command.dtype)
        if not selector.check_command(state, q_now, command, StageTimer())[0].certified:
            rejected = command
            break
    assert rejected is not None
    decisions = {}
    for walk in (0.25, 0.0):
        selector.config.configuration_walk = walk
        selector.reset(q_now)
        assert selector._aim_configuration(q_now)
        target = selector.configuration.copy()
        mppi.mean[0] = rejected
        decisions[walk] = (selector.select(state, q_now), target, selector.walks)
    held, _, walks = decisions[0.0]
    assert held.kind is DecisionKind.HOLD and walks == 0
    decision, target, walks = decisions[0.25]
    assert decision.kind is DecisionKind.PLAN and decision.certified and walks == 1
    step = dt * (decision.command.double().numpy() + mean)  # the expected motion of the walk
    way = target - q_now
    assert step @ way / (np.linalg.norm(step) * np.linalg.norm(way)) > 0.999
    assert np.all(np.abs(step / dt) <= 0.25 * limit + 1e-6) and np.linalg.norm(step) > 0
    again, hold = selector.check_command(state, q_now, decision.command, StageTimer())
    assert again.certified and hold.contains(q_now + step)


@pytest.mark.parametrize(
    "field, value, needle",
    [("configuration_weight", 0.0, "configuration_weight"), ("configuration_spread", float("nan"), "configuration_spread"),
     ("configuration_collision_scale", 0.0, "configuration_collision_scale"),
     ("configuration_collision_scale", 1.5, "configuration_collision_scale"), ("configuration_seeds", 0, "configuration_seeds"),
     ("configuration_steps", -1, "configuration_steps"), ("configuration_speed", 1.5, "configuration_speed"),
     ("configuration_vias", -1, "configuration_vias"), ("configuration_via_radius", 0.0, "configuration_via_radius"),
     ("configuration_hold_tries", -1, "configuration_hold_tries"), ("configuration_hold_points", 1.5, "configuration_hold_points"),
     ("configuration_walk", 1.5, "configuration_walk"), ("configuration_walk", -0.1, "configuration_walk"),
     ("configuration_hold_limit", "a", "select.configuration_hold_limit = 'a': expected an integer"),
     ("stall_configuration", "yes", "select.stall_configuration = 'yes': expected true or false")],
)  # fmt: skip
def test_bad_configuration_settings_are_refused(field, value, needle):
    with pytest.raises(InputError, match=needle):
        SelectConfig(**{field: value})
    assert SelectConfig(recovery="configuration").recovery is Recovery.CONFIGURATION


def _ball_selector(select: SelectConfig):
    """A closed loop (N = 16, H = 4) on a ball scene beside the Panda's ready pose whose goal is
    0.3 m beside the hand; its selector reset at the start: (loop, selector, start, goal)."""
    from test_loop_select import READY, _ball_scene

    from planner.loop.closed_loop import ClosedLoop
    from planner.loop.config import ClosedLoopConfig
    from planner.mpc.mppi import MPPIConfig

    hand = np.array([0.31, 0.0, 0.49])
    goal = hand + [0.0, 0.3, -0.1]
    scene = _ball_scene([hand + [0.0, 0.6, 0.3]], [0.05], "normal(0.2, 0.2)", goal)
    loop = ClosedLoop(scene, ClosedLoopConfig(mppi=MPPIConfig(sample_count=16, horizon=4), select=select))
    start = np.array(READY)
    loop.selector.reset(start)
    return loop, loop.selector, start, goal


def test_the_selector_pulls_the_joints_toward_the_goal_configuration_for_its_steps():
    """A held stall with ``configuration``: the cost gains the joint-target term toward an IK
    solution of the goal, the collision weight drops to ``configuration_collision_scale`` while it
    is aimed at, the plan is warm-started toward it within the speed limit, and after
    ``configuration_steps`` steps the term is gone and the collision weight is back."""
    select = SelectConfig(recovery="configuration")
    loop, selector, start, goal = _ball_selector(select)
    selector.hold_streak = select.recover_after
    assert loop.cost.collision_scale == 1.0
    selector._recover(start)
    assert selector.configurations == 1 and loop.cost.joint_goal is not None
    assert loop.cost.collision_scale == pytest.approx(select.configuration_collision_scale)
    target = selector.configuration
    np.testing.assert_allclose(loop.cost.joint_goal.double().numpy(), target, atol=1e-6)
    reached = _pk_link_matrices(loop.robot, target[None])[loop.robot.end_effector_link][0, :3, 3]
    assert np.linalg.norm(reached - goal) <= 0.01
    limit = select.configuration_speed * selector.velocity_limit
    assert np.all(np.abs(loop.mppi.mean.double().numpy()) <= limit + 1e-6)
    # the term is in the cost: states at the target cost less than states at the start by ~w |dq|
    states = torch.zeros(16, 4, 2 * loop.robot.nq)  # the planner's (N, H): the risk cost's buffers
    states[:, :, :7] = torch.as_tensor(start)
    states[1, :, :7] = torch.as_tensor(target)
    loop.cost(states, torch.zeros(16, 4, 7))
    term = loop.cost.terms["joint_goal"][:, 0]
    assert float(term[1]) == pytest.approx(0.0, abs=1e-5)
    assert float(term[0]) == pytest.approx(
        select.configuration_weight * np.linalg.norm(target - start), rel=1e-4
    )
    selector._watch_progress(start)  # not there yet
    selector._watch_progress(target)  # there: the target stays (the goal term alone drifts off)
    assert loop.cost.joint_goal is not None and selector.configuration is not None
    for _ in range(select.configuration_steps - 1):
        selector.begin_step()
    assert loop.cost.joint_goal is not None
    selector.begin_step()
    assert selector.configuration is None and loop.cost.joint_goal is None
    assert loop.cost.collision_scale == pytest.approx(1.0)
    loop.cost(states, torch.zeros(16, 4, 7))
    assert "joint_goal" not in loop.cost.terms


def test_the_selector_aims_at_the_goal_configuration_once_the_via_is_reached():
    """A two-segment path [q_v, q]: the joint target is q_v until every joint is within
    ``configuration_via_radius`` of it, then q with a fresh ``configuration_steps``; the collision
    weight stays scaled until the path ends."""
    select = SelectConfig(recovery="configuration")
    loop, selector, start, _ = _ball_selector(select)
    selector.hold_streak = select.recover_after
    selector._recover(start)
    final = selector.configuration.copy()
    via = 0.5 * (start + final)
    selector._pull_toward(via, start)  # as _aim_configuration does for [q_v, q]
    selector._configuration_next = [final]
    for _ in range(5):
        selector.begin_step()
    selector._watch_progress(via + 2 * select.configuration_via_radius)  # not there yet
    np.testing.assert_allclose(loop.cost.joint_goal.double().numpy(), via, atol=1e-6)
    selector._watch_progress(via + 0.5 * select.configuration_via_radius)
    np.testing.assert_allclose(loop.cost.joint_goal.double().numpy(), final, atol=1e-6)
    assert selector._subgoal_left == select.configuration_steps and not selector._configuration_next
    assert loop.cost.collision_scale == pytest.approx(select.configuration_collision_scale)
    for _ in range(select.configuration_steps):
        selector.begin_step()
    assert selector.configuration is None and loop.cost.collision_scale == pytest.approx(1.0)


def test_stall_configuration_gives_the_default_recovery_a_joint_target_on_a_stall_without_holding():
    """``detour`` with ``stall_configuration`` (the default): a stall while nothing is held aims at an IK goal
    configuration (the goal reached, by pytorch-kinematics) instead of weakening the collision term
    for good; a held stall after the target ended still detours."""
    select = SelectConfig(recovery="detour", stall_steps=5, configuration_steps=3)
    assert select.stall_configuration  # the default
    loop, selector, start, goal = _ball_selector(select)
    for _ in range(6):  # no progress, no hold
        selector._watch_progress(start)
    assert selector.stalls == 1 and selector.configurations == 1 and loop.cost.joint_goal is not None
    reached = _pk_link_matrices(loop.robot, selector.configuration[None])[loop.robot.end_effector_link][
        0, :3, 3
    ]
    assert np.linalg.norm(reached - goal) <= 0.01
    assert loop.cost.collision_scale == pytest.approx(select.configuration_collision_scale)
    for _ in range(3):
        selector.begin_step()
    assert selector.configuration is None and loop.cost.collision_scale == pytest.approx(1.0)
    selector.hold_streak = 1
    for _ in range(6):
        selector._watch_progress(start)
    assert selector.stalls == 2 and selector.configurations == 1  # the held stall: a detour
    ee = loop.fk(torch.tensor(start[None], dtype=torch.float32))[0][0].double().numpy()
    assert np.linalg.norm(loop.cost.goal_position.double().numpy() - ee) == pytest.approx(
        select.detour_distance, abs=1e-5
    )


def test_alternate_aims_at_a_goal_configuration_then_detours_on_the_next_wedge():
    """``alternate``: the first held-wedge action pulls toward an IK goal configuration (its end
    effector at the goal, pytorch-kinematics), the next one, after it ended, aims beside the hand
    (the detour), the third at a configuration again."""
    select = SelectConfig(recovery="alternate", configuration_steps=2, subgoal_steps=2)
    loop, selector, start, goal = _ball_selector(select)
    selector.hold_streak = select.recover_after
    selector._recover(start)
    assert selector.configurations == 1 and selector.configuration is not None
    reached = _pk_link_matrices(loop.robot, selector.configuration[None])[loop.robot.end_effector_link][
        0, :3, 3
    ]
    assert np.linalg.norm(reached - goal) <= 0.01
    for _ in range(2):
        selector.begin_step()
    assert selector.configuration is None
    selector._recover(start)
    assert selector.configurations == 1 and selector.configuration is None
    ee = loop.fk(torch.tensor(start[None], dtype=torch.float32))[0][0].double().numpy()
    assert np.linalg.norm(loop.cost.goal_position.double().numpy() - ee) == pytest.approx(
        select.detour_distance, abs=1e-5
    )
    for _ in range(2):
        selector.begin_step()
    selector._recover(start)
    assert selector.configurations == 2 and selector.configuration is not None


def test_configuration_drops_a_target_the_gate_keeps_blocking_for_a_detour():
    """``configuration``: ``configuration_hold_limit`` holds in a row while the goal configuration
    is aimed at drop it (the collision weight back) and aim beside the hand instead."""
    select = SelectConfig(recovery="configuration", configuration_hold_limit=6)
    loop, selector, start, _ = _ball_selector(select)
    selector.hold_streak = select.recover_after
    selector._recover(start)
    assert selector.configuration is not None
    selector.hold_streak = 2 * select.recover_after - 1
    selector._recover(start)  # not a multiple of recover_after: nothing
    assert selector.configuration is not None
    selector.hold_streak = select.configuration_hold_limit
    selector._recover(start)
    assert selector.configuration is None and loop.cost.joint_goal is None
    assert loop.cost.collision_scale == pytest.approx(1.0)
    ee = loop.fk(torch.tensor(start[None], dtype=torch.float32))[0][0].double().numpy()
    assert np.linalg.norm(loop.cost.goal_position.double().numpy() - ee) == pytest.approx(
        select.detour_distance, abs=1e-5
    )
    with pytest.raises(InputError, match="configuration_hold_limit"):
        SelectConfig(configuration_hold_limit=0)


def _ur5e_with_forearms_at(y: float, tmp_path):
    """ur5e_rebar with its forearms' centres at y = +-y [m] (the shipped scene has +-0.28)."""
    import pathlib

    text = pathlib.Path("scenes/ur5e_rebar.usda").read_text()
    assert "(0.68, 0.28, 0.35, 1)" in text and "(0.68, -0.28, 0.35, 1)" in text
    text = text.replace("(0.68, 0.28, 0.35, 1)", f"(0.68, {y}, 0.35, 1)")
    text = text.replace("(0.68, -0.28, 0.35, 1)", f"(0.68, {-y}, 0.35, 1)")
    path = tmp_path / f"ur5e_forearms_{y}.usda"
    path.write_text(text)
    return path


@pytest.mark.parametrize("name", ["franka_hearts", "franka_hearts_narrow", "sphere_radius", "ur5e_rebar"])
def test_every_shipped_goal_has_a_configuration_the_gate_certifies_for_holding(name):
    """Each shipped scene's own task can end at its goal: the selector finds a configuration
    whose end effector (by pytorch-kinematics) is in the goal sphere and whose hold set an
    independent certifier (a fresh one, poses only, no candidate shortcut) certifies against
    every obstacle."""
    import scenes
    from planner.loop.closed_loop import ClosedLoop
    from planner.safety.certify import CERTIFIED, Certifier, CertifyConfig

    scene = scenes.load(f"scenes/{name}.usda")
    loop = ClosedLoop(scene, device="cpu")
    q, found, clear = loop.selector.goal_configuration(loop.start, scene.goal_radius)
    assert q is not None, (found, clear)
    robot = loop.selector.gate.links.robot
    reached = _pk_link_matrices(robot, q[None])[robot.end_effector_link][0, :3, 3]
    assert np.linalg.norm(reached - scene.goal_position) <= scene.goal_radius
    hold = loop.selector.hold_set(q)
    reference = Certifier(
        scene.obstacles, loop.selector.gate.budget.delta_o, config=CertifyConfig(use_sos=False)
    )
    assert np.all(reference.certify(hold.centres, hold.axes).verdict == CERTIFIED)


def test_a_goal_between_obstacles_too_close_for_the_certified_hand_is_reported(tmp_path, capsys):
    """ur5e_rebar's earlier layout (forearms at +-0.2 m): no configuration at the goal can be
    certified for holding (each one tried is refused by the gate, so no run could end there),
    and ``riskmppi plan`` says so on stderr and in its JSON (goal_certifiable false); the
    shipped layout reports true."""
    import json

    import scenes
    from planner.cli import main
    from planner.loop.closed_loop import ClosedLoop

    path = _ur5e_with_forearms_at(0.2, tmp_path)
    loop = ClosedLoop(scenes.load(str(path)), device="cpu")
    q, found, clear = loop.selector.goal_configuration(loop.start, loop.scene.goal_radius, limit=64)
    assert q is None and found > 0 and clear > 0
    assert main(["plan", str(path), "--samples", "20", "--steps", "2", "--json"]) == 0
    captured = capsys.readouterr()
    assert "could be certified for holding" in captured.err
    assert json.loads(captured.out.strip().splitlines()[-1])["goal_certifiable"] is False
    assert main(["plan", "scenes/ur5e_rebar.usda", "--samples", "20", "--steps", "2", "--json"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["goal_certifiable"] is True

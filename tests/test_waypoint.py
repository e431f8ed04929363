"""planner/loop/waypoint.py: the ``waypoint`` recovery's target has clear straight ways around an
obstacle, and the command choice aims at it and back at the goal once it is reached."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from planner.errors import InputError
from planner.loop.select import Recovery, SelectConfig
from planner.loop.waypoint import find_waypoint, segments_clear

CENTRE, RADIUS = np.array([0.0, 0.0, 0.5]), 0.2


def ball_risk(points: np.ndarray) -> np.ndarray:
    """A ball's Cantelli-like risk: 1 inside, decaying as (r / d)^4 outside."""
    d = np.linalg.norm(np.asarray(points) - CENTRE, axis=-1)
    return np.where(d <= RADIUS, 1.0, (RADIUS / np.maximum(d, 1e-9)) ** 4)


def _distance_to_segment(p, a, b):
    t = np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0, 1)
    return np.linalg.norm(a + t * (b - a) - p)


def test_the_waypoint_leads_around_the_ball_with_the_clearance():
    """ee and goal on either side of the ball: both segments via the waypoint keep the threshold
    contour (d = r threshold^(-1/4)) plus the clearance away, at least length; None when clear."""
    threshold, clearance = 0.3, 0.05
    contour = RADIUS * threshold**-0.25
    ee, goal = np.array([-0.5, 0.0, 0.5]), np.array([0.5, 0.0, 0.5])
    assert not segments_clear(ball_risk, ee, goal, threshold, clearance, 16)[0]
    w = find_waypoint(
        ball_risk, ee, goal, threshold, np.random.default_rng(0), reach=0.8, clearance=clearance
    )
    assert w is not None and w[2] >= 0.1
    for a, b in ((ee, w), (w, goal)):
        samples = a + np.linspace(0, 1, 200)[:, None] * (b - a)
        assert ball_risk(samples).max() <= threshold
        assert _distance_to_segment(CENTRE, a, b) >= contour + clearance - 0.02  # 16 points per segment
    # about the shortest way round: two segments tangent to the contour + clearance at the apex h
    r = contour + clearance
    h = r * 0.5 / np.sqrt(0.25 - r**2)
    around = 2 * np.sqrt(0.25 + h**2)
    assert (
        0.97 * around <= np.linalg.norm(w - ee) + np.linalg.norm(goal - w) <= 1.1 * around
    )  # 16 points a segment
    # the ball off the straight way: nothing to go around
    assert (
        find_waypoint(ball_risk, ee + [0, 0.6, 0], goal + [0, 0.6, 0], threshold, np.random.default_rng(0))
        is None
    )
    # same seed, same waypoint
    again = find_waypoint(
        ball_risk, ee, goal, threshold, np.random.default_rng(0), reach=0.8, clearance=clearance
    )
    np.testing.assert_array_equal(w, again)


def test_a_way_clear_only_at_the_small_clearance_is_widened():
    """The straight way passes 0.08 m outside the contour: clear at clearance 0.05, so only the
    widened search (0.1, 0.15) finds a waypoint; with widen=1 there is none."""
    threshold, clearance = 0.3, 0.05
    contour = RADIUS * threshold**-0.25
    offset = np.array([0.0, contour + 0.08, 0.0])
    ee, goal = np.array([-0.5, 0.0, 0.5]) + offset, np.array([0.5, 0.0, 0.5]) + offset
    assert segments_clear(ball_risk, ee, goal, threshold, clearance, 16)[0]
    assert (
        find_waypoint(ball_risk, ee, goal, threshold, np.random.default_rng(1), clearance=clearance, widen=1)
        is None
    )
    w = find_waypoint(
        ball_risk, ee, goal, threshold, np.random.default_rng(1), reach=0.8, clearance=clearance
    )
    assert w is not None
    assert min(_distance_to_segment(CENTRE, ee, w), _distance_to_segment(CENTRE, w, goal)) >= contour + 0.08


def test_the_clearance_tapers_at_the_ends():
    """An end effector next to the contour still has a clear way out (the taper), not with the
    full clearance at its start."""
    threshold = 0.3
    contour = RADIUS * threshold**-0.25
    ee = CENTRE + [0, 0, contour + 0.01]  # 1 cm above the contour
    up = ee + [0, 0, 0.3]
    assert segments_clear(ball_risk, ee, up, threshold, 0.05, 16)[0]
    assert not segments_clear(ball_risk, ee, up, threshold, 0.05, 16, taper_start=False)[0]


@pytest.mark.parametrize(
    "field, value, needle",
    [("waypoint_reach", 0.0, "waypoint_reach"), ("waypoint_radius", float("nan"), "waypoint_radius"),
     ("waypoint_clearance", -0.1, "waypoint_clearance"), ("waypoint_candidates", 0, "waypoint_candidates"),
     ("waypoint_steps", -1, "waypoint_steps")],
)  # fmt: skip
def test_bad_waypoint_settings_are_refused(field, value, needle):
    with pytest.raises(InputError, match=needle):
        SelectConfig(**{field: value})
    assert SelectConfig(recovery="waypoint").recovery is Recovery.WAYPOINT


def test_the_selector_aims_at_the_waypoint_until_it_is_reached():
    """A held stall with ``waypoint``: the goal term aims at a waypoint whose ways around the ball
    in front of the hand are clear; the task's goal is back once the hand is within
    ``waypoint_radius`` of it (or after ``waypoint_steps``); no obstacle in the way: the detour."""
    from test_loop_select import READY, _ball_scene

    from planner.loop.closed_loop import ClosedLoop
    from planner.loop.config import ClosedLoopConfig
    from planner.mpc.mppi import MPPIConfig

    hand = np.array([0.31, 0.0, 0.49])
    goal = hand + [0.6, 0, 0]
    scene = _ball_scene([hand + [0.3, 0.0, 0.0]], [0.08], "normal(0.2, 0.2)", goal)
    config = ClosedLoopConfig(
        mppi=MPPIConfig(sample_count=16, horizon=4), select=SelectConfig(recovery="waypoint")
    )
    loop = ClosedLoop(scene, config)
    selector, start = loop.selector, np.array(READY)
    selector.reset(start)
    selector.hold_streak = selector.config.recover_after
    selector._recover(start)
    w = loop.cost.goal_position.double().numpy()
    assert selector.waypoints == 1 and np.allclose(selector.waypoint, w, atol=1e-6)  # float32 goal
    assert selector._subgoal_left == selector.config.waypoint_steps
    ee = loop.fk(torch.tensor(start[None], dtype=torch.float32))[0][0].double().numpy()
    delta_o = loop.budget.delta_o
    risk = lambda p: scene.risk(p).max(axis=-1)  # noqa: E731
    for a, b in ((ee, w), (w, goal)):
        assert risk(a + np.linspace(0, 1, 100)[:, None] * (b - a)).max() <= delta_o
    assert risk(ee + np.linspace(0, 1, 100)[:, None] * (goal - ee)).max() > delta_o  # the ball is in the way
    selector._watch_progress(start)  # not there yet
    np.testing.assert_allclose(loop.cost.goal_position.double().numpy(), w)
    # the hand at the waypoint (IK steps): the goal term aims at the goal again
    chain = loop.robot.kinematic_chain()
    link = chain.link_index(loop.robot.end_effector_link)
    q = start.copy()
    for _ in range(60):
        e = chain.forward_numpy(q)[link, :3, 3] - w
        jac = np.stack([(chain.forward_numpy(q + 1e-6 * np.eye(7)[j])[link, :3, 3]
                         - chain.forward_numpy(q)[link, :3, 3]) / 1e-6 for j in range(7)], 1)  # fmt: skip
        q = q - np.linalg.pinv(jac) @ (0.5 * e)
    selector._watch_progress(q)
    assert selector.waypoint is None
    np.testing.assert_allclose(loop.cost.goal_position.double().numpy(), goal, atol=1e-6)
    # without an obstacle in the way the recovery is the detour: 0.2 m beside the hand
    clear = ClosedLoop(_ball_scene([hand + [0.0, 0.6, 0.3]], [0.05], "normal(0.2, 0.2)", goal), config)
    clear.selector.reset(start)
    clear.selector.hold_streak = clear.selector.config.recover_after
    clear.selector._recover(start)
    assert clear.selector.waypoints == 0
    assert np.linalg.norm(clear.cost.goal_position.double().numpy() - ee) == pytest.approx(0.2, abs=1e-5)

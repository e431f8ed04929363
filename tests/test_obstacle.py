"""Moments P2 = E[o], P1 = E[o^2] and the Cantelli bound, against closed forms and Monte Carlo."""

import numpy as np
import pytest

import scenes
from scenes.distributions import parse_distribution
from scenes.obstacle import UncertainObstacle, cantelli_bound
from scenes.polynomial import parse_polynomial


def make(expression, params, dists, pose=None):
    return UncertainObstacle(
        name="/World/Obstacles/T",
        polynomial=parse_polynomial(expression, ("x", "y", "z", *params)),
        parameters=tuple(params),
        distributions=tuple(parse_distribution(d) for d in dists),
        local_to_world=np.eye(4) if pose is None else pose,
    )


def mc_moments(ob, local_points, rng, draws=400_000):
    o = ob.evaluate(local_points, ob.sample_parameters(rng, draws))
    return o.mean(1), (o**2).mean(1), o.std(1) / np.sqrt(draws), (o**2).std(1) / np.sqrt(draws)


def test_sphere_uncertain_radius_closed_form(rng):
    a, b = 0.10, 0.12
    ob = make("x**2 + y**2 + z**2 - w**2", ["w"], [f"uniform({a}, {b})"])
    m2 = (b**3 - a**3) / (3 * (b - a))
    m4 = (b**5 - a**5) / (5 * (b - a))
    pts = rng.uniform(-0.3, 0.3, (50, 3))
    r2 = (pts**2).sum(1)
    np.testing.assert_allclose(ob.mean_polynomial(pts), r2 - m2, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(
        ob.second_moment_polynomial(pts), r2**2 - 2 * r2 * m2 + m4, rtol=1e-12, atol=1e-15
    )


CASES = [
    (
        "heart_uniform",
        "(25*x**2 + 225/4*y**2 + 25*z**2 - 1)**3 - 3125*x**2*z**3 - 5625/16*y**2*z**3 - w",
        ["w"],
        ["uniform(-0.1, 0.1)"],
    ),
    (
        "uncertain_centre",
        "((x - cx)/0.13)**2 + ((y - cy)/0.045)**2 + ((z - cz)/0.045)**2 - 1",
        ["cx", "cy", "cz"],
        ["normal(0, 0.02)", "normal(0.01, 0.02)", "uniform(-0.02, 0.03)"],
    ),
    (
        "mixed",
        "(x - a)**2*b + y**2 + (z*c)**2 - 0.04*b",
        ["a", "b", "c"],
        [
            "beta(2, 3, -0.05, 0.05)",
            "discrete([0.5, 1, 2], [0.2, 0.5, 0.3])",
            "truncnormal(1, 0.3, 0.5, 1.5)",
        ],
    ),
]


@pytest.mark.parametrize("name,expression,params,dists", CASES, ids=[c[0] for c in CASES])
def test_moments_match_monte_carlo(name, expression, params, dists, rng):
    ob = make(expression, params, dists)
    pts = rng.uniform(-0.25, 0.25, (6, 3))
    m1, m2, se1, se2 = mc_moments(ob, pts, rng)
    p2 = ob.mean_polynomial(pts)
    p1 = ob.second_moment_polynomial(pts)
    assert np.all(np.abs(p2 - m1) < 5 * se1 + 1e-12), (p2, m1)
    assert np.all(np.abs(p1 - m2) < 5 * se2 + 1e-12), (p1, m2)


def test_cantelli_sign_convention():
    # P2 <= 0 (inside the mean obstacle) is never safe, whatever the variance
    assert cantelli_bound(np.array([1.0]), np.array([-0.5]))[0] == 1.0
    assert cantelli_bound(np.array([1.0]), np.array([0.0]))[0] == 1.0
    assert cantelli_bound(np.array([1.0]), np.array([0.9]))[0] == pytest.approx(0.19)


def test_inside_mean_obstacle_is_never_safe(rng):
    # q = P2^2 - (1-Delta) P1 >= 0 also holds deep inside some obstacles: the P2 > 0 test must decide
    ob = make("x**2 + y**2 + z**2 - w**2", ["w"], ["uniform(0.5, 0.50001)"])
    centre = np.zeros((1, 3))
    p1, p2 = ob.moments_at(centre)
    assert p2[0] < 0 and p2[0] ** 2 - 0.7 * p1[0] >= 0  # the variance condition alone says "safe"
    assert ob.risk(centre)[0] == 1.0


@pytest.mark.parametrize("scene_name", ["franka_hearts", "ur5e_rebar", "sphere_radius"])
def test_bound_dominates_collision_frequency_in_shipped_scenes(scene_name, scenes_dir, rng):
    scene = scenes.load(scenes_dir / f"{scene_name}.usda")
    draws = 100_000
    for ob in scene.obstacles:
        # points near the obstacle (where the probability is neither 0 nor 1) and further out
        lo, hi = ob.bounds if ob.bounds is not None else (-np.full(3, 0.3), np.full(3, 0.3))
        local = rng.uniform(lo, hi, (150, 3))
        pts = ob.to_world(local)
        bound = ob.risk(pts)
        freq = ob.collision_frequency(pts, rng, draws)
        tolerance = 4 * np.sqrt(np.maximum(freq * (1 - freq), 1.0 / draws) / draws)
        assert np.all(freq <= bound + tolerance), np.max(freq - bound)
        inside = ob.mean_polynomial(local) <= 0
        assert np.all(bound[inside] == 1.0)


def test_declared_safe_points_collide_at_most_delta(rng):
    # Monte Carlo audit of the safe set C(Delta), several Deltas, the uniform heart
    ob = make(CASES[0][1], ["w"], ["uniform(-0.1, 0.1)"])
    pts = rng.uniform(-0.28, 0.28, (4000, 3))
    for delta in (0.05, 0.3, 0.6):
        risk = ob.risk(pts)
        # the points closest to the contour are where a wrong bound would show
        near = np.flatnonzero(risk <= delta)[np.argsort(-risk[risk <= delta])[:150]]
        assert len(near) > 50
        freq = ob.collision_frequency(pts[near], rng, 20_000)
        assert freq.max() <= delta + 4 * np.sqrt(delta / 20_000)


def test_world_transform_moves_the_obstacle():
    pose = np.eye(4)
    pose[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    pose[:3, 3] = [1.0, 2.0, 3.0]
    ob = make("x**2/4 + y**2 + z**2 - w", ["w"], ["uniform(0.9, 1.1)"], pose)
    # local x axis (long, semi-axis 2) maps to world y
    assert ob.risk(np.array([[1.0, 3.9, 3.0]]))[0] == 1.0
    assert ob.risk(np.array([[2.9, 2.0, 3.0]]))[0] < 0.5


def test_evaluate_pairs_matches_direct_evaluation(rng):
    ob = make(CASES[2][1], CASES[2][2], CASES[2][3])
    pts = rng.normal(size=(7, 3)) * 0.2
    w = ob.sample_parameters(rng, 5)
    direct = np.array([[ob.polynomial(np.concatenate([p, ww]))[()] for ww in w] for p in pts])
    np.testing.assert_allclose(ob.evaluate(pts, w), direct, rtol=1e-12, atol=1e-14)

"""Stage 1: falsification on a fixed point set, against a NumPy float64 reference."""

from __future__ import annotations

import numpy as np
import pytest

from kernels.falsify import Falsifier, ball_points
from scenes.distributions import parse_distribution
from scenes.obstacle import UncertainObstacle
from scenes.polynomial import parse_polynomial


def random_ball_obstacle(rng, name: str) -> UncertainObstacle:
    transform = np.eye(4)
    rotation = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    transform[:3, :3] = rotation * np.sign(np.linalg.det(rotation))
    transform[:3, 3] = rng.uniform(-0.5, 0.5, size=3)
    a, b, c = rng.uniform(0.08, 0.2, size=3)
    return UncertainObstacle(
        name,
        parse_polynomial(f"(x/{a})**2 + (y/{b})**2 + (z/{c})**2 - r", ("x", "y", "z", "r")),
        ("r",),
        (parse_distribution("uniform(0.8, 1.2)"),),
        local_to_world=transform,
    )


def test_ball_points_are_spread_in_the_ball():
    pts = ball_points(64, (0.5,))
    assert np.allclose(pts[0], 0.0)
    radii = np.linalg.norm(pts, axis=1)
    assert np.all(radii <= 1.0 + 1e-12) and np.sum(np.isclose(radii, 1.0)) == 64
    assert np.abs(pts[radii > 0.99].mean(axis=0)).max() < 0.05  # no lopsided boundary set


def two_parameter_obstacle(rng, name: str) -> UncertainObstacle:
    """A ball with uncertain centre offset a and radius r (o has 4 parameter monomials)."""
    transform = np.eye(4)
    transform[:3, 3] = rng.uniform(-0.5, 0.5, size=3)
    r0 = rng.uniform(0.1, 0.2)
    return UncertainObstacle(
        name,
        parse_polynomial("(x - a)**2 + y**2 + z**2 - r**2", ("x", "y", "z", "a", "r")),
        ("a", "r"),
        (parse_distribution("normal(0.02, 0.03)"), parse_distribution(f"uniform({r0}, {1.3 * r0})")),
        local_to_world=transform,
    )


@pytest.mark.parametrize("factored", [False, True])
def test_falsifier_matches_numpy_reference(device, rng, factored):
    """Expanded P1, or P1 = h^T gram h from o's parameter monomials (``moment_factors``)."""
    from planner.safety.certify import moment_factors

    obstacles = [random_ball_obstacle(rng, f"/o{i}") for i in range(2)] + [two_parameter_obstacle(rng, "/o2")]
    delta = 0.2
    falsifier = Falsifier(
        [(o.mean_polynomial.to_arrays(), o.second_moment_polynomial.to_arrays()) for o in obstacles],
        np.stack([o.world_to_local for o in obstacles]),
        capacity=16,
        device=device,
        # obstacle 1 keeps its expanded P1: a mixed set
        factors=[moment_factors(o) if k != 1 else None for k, o in enumerate(obstacles)]
        if factored
        else None,
    )
    if factored:
        assert falsifier.factor_count.numpy().tolist() == [2, 0, 4]
    centres = rng.uniform(-0.6, 0.6, size=(10, 3))
    shapes = rng.normal(size=(10, 3, 3)) * 0.05
    out = falsifier.evaluate(centres, shapes, delta)
    u = ball_points()
    for e in range(10):
        pts = centres[e] + u @ shapes[e].T
        for k, ob in enumerate(obstacles):
            local = ob.to_local(pts)
            p2 = ob.mean_polynomial(local)
            q = ob.safety_polynomial(delta)(local)
            assert out["min_q"][e, k] == pytest.approx(q.min(), rel=1e-9, abs=1e-12)
            assert out["min_p2"][e, k] == pytest.approx(p2.min(), rel=1e-9, abs=1e-12)
            assert out["centre_p2"][e, k] == pytest.approx(p2[0], rel=1e-9, abs=1e-12)
            assert out["violated"][e, k] == bool(q.min() < 0 or p2.min() <= 0)


def test_overlapping_ellipsoid_is_falsified_and_far_one_is_not(device, rng):
    ob = random_ball_obstacle(rng, "/o")
    falsifier = Falsifier(
        [(ob.mean_polynomial.to_arrays(), ob.second_moment_polynomial.to_arrays())],
        ob.world_to_local[None],
        capacity=2,
        device=device,
    )
    origin = ob.local_to_world[:3, 3]
    centres = np.stack([origin, origin + 3.0])
    out = falsifier.evaluate(centres, np.stack([np.eye(3) * 0.05] * 2), 0.1)
    assert out["violated"].tolist() == [[True], [False]]
    # the violation is real: the centre of the obstacle has collision frequency > Delta
    assert ob.collision_frequency(origin[None], rng, 2000)[0] > 0.1


def test_bad_points_are_refused():
    ob = random_ball_obstacle(np.random.default_rng(0), "/o")
    moments = [(ob.mean_polynomial.to_arrays(), ob.second_moment_polynomial.to_arrays())]
    with pytest.raises(ValueError, match="unit ball"):
        Falsifier(moments, ob.world_to_local[None], 1, "cpu", points=np.array([[2.0, 0, 0]]))


@pytest.mark.cuda
def test_falsifier_graph_capture_and_replay(device, rng):
    import warp as wp

    if not device.startswith("cuda"):
        pytest.skip("graph capture needs CUDA")
    ob = random_ball_obstacle(rng, "/o")
    falsifier = Falsifier(
        [(ob.mean_polynomial.to_arrays(), ob.second_moment_polynomial.to_arrays())],
        ob.world_to_local[None],
        capacity=4,
        device=device,
    )
    expected = falsifier.evaluate(rng.uniform(-1, 1, size=(4, 3)), np.stack([np.eye(3) * 0.05] * 4), 0.1)
    with wp.ScopedCapture(device=device) as capture:
        falsifier.launch(4, 0.1)
    falsifier.results.zero_()
    wp.capture_launch(capture.graph)
    np.testing.assert_allclose(falsifier.results.numpy()[:4, :, 0], expected["min_q"])


def test_repeated_batches_replay_graphs_on_fresh_inputs_and_grow(device, rng):
    """Launch, capture, replay: every call falsifies its own inputs; larger batches grow the buffers."""
    obstacles = [random_ball_obstacle(rng, f"/o{i}") for i in range(2)]
    moments = [(o.mean_polynomial.to_arrays(), o.second_moment_polynomial.to_arrays()) for o in obstacles]
    transforms = np.stack([o.world_to_local for o in obstacles])
    falsifier = Falsifier(moments, transforms, capacity=2, device=device)
    for count in (6, 6, 6, 6, 13):
        centres = rng.uniform(-0.6, 0.6, size=(count, 3))
        centres[::2] = obstacles[0].local_to_world[:3, 3]  # inside the first obstacle
        centres[1::2] += 3.0  # far from both
        shapes = rng.normal(size=(count, 3, 3)) * 0.05
        out = falsifier.evaluate(centres, shapes, 0.2)
        fresh = Falsifier(moments, transforms, capacity=count, device=device).evaluate(centres, shapes, 0.2)
        for key in ("min_q", "min_p2", "centre_p2", "violated"):
            np.testing.assert_array_equal(out[key], fresh[key])
        assert out["violated"].any() and not out["violated"].all()
    assert falsifier.capacity >= 13


def test_fibonacci_sphere_is_on_the_unit_sphere_and_spread():
    from kernels.falsify import fibonacci_sphere

    points = fibonacci_sphere(200)
    np.testing.assert_allclose(np.linalg.norm(points, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(
        np.sort(points[:, 2])[::-1], 1.0 - 2.0 * (np.arange(200) + 0.5) / 200, atol=1e-12
    )
    # near-uniform: every point's nearest neighbour is within a small factor of the ideal spacing
    distances = np.linalg.norm(points[:, None] - points[None], axis=-1) + 10 * np.eye(200)
    nearest = distances.min(axis=1)
    ideal = np.sqrt(4 * np.pi / 200)
    assert 0.5 * ideal < nearest.min() and nearest.max() < 1.5 * ideal

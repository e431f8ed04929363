"""Link ellipsoids: MVEE vs an SDP reference, containment at random poses, Warp vs float64,
inflation geometry, reach soundness and Monte Carlo coverage of the probabilistic inflation."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from planner.errors import InputError
from planner.safety.link_ellipsoids import (
    LinkEllipsoids,
    contains,
    ellipsoid_table,
    inflate_axes,
    inflation_scale,
    joint_reach,
    minimum_volume_ellipsoid,
)
from scenes.robots import load_robot

ROBOTS = ["panda", "ur5e"]


def _random_q(robot, shape, rng):
    return rng.uniform(
        np.maximum(robot.lower, -np.pi), np.minimum(robot.upper, np.pi), size=shape + (robot.nq,)
    )


def _link_points_world(robot, chain, q, link, hull_only=False):
    """(..., V, 3) world positions of every collision vertex of an ellipsoid link at q (float64);
    with hull_only, of its convex-hull vertices (the same containment test for a convex set)."""
    v = robot.ellipsoid_hull_vertices(link)
    if hull_only:
        from scipy.spatial import ConvexHull

        v = v[ConvexHull(v).vertices]
    T = chain.forward_numpy(q)[..., chain.link_index(link), :, :]
    return np.einsum("...ij,vj->...vi", T[..., :3, :3], v) + T[..., None, :3, 3]


def test_mvee_cube_is_circumscribed_sphere():
    cube = np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)], float) + [1.0, 2.0, 3.0]
    centre, A = minimum_volume_ellipsoid(cube, tolerance=1e-8)
    np.testing.assert_allclose(centre, [1, 2, 3], atol=1e-9)
    np.testing.assert_allclose(A, np.eye(3) / 3, atol=1e-7)


def test_mvee_matches_log_det_sdp(rng):
    """Volume within 1 % of the cvxpy max-log-det solution; all points inside."""
    import cvxpy as cp

    points = rng.normal(size=(40, 3)) * [0.3, 0.1, 0.05] @ np.linalg.qr(rng.normal(size=(3, 3)))[0]
    centre, A = minimum_volume_ellipsoid(points)
    offsets = points - centre
    assert np.all(np.einsum("ij,jk,ik->i", offsets, A, offsets) <= 1 + 1e-12)
    B, b = cp.Variable((3, 3), PSD=True), cp.Variable(3)
    problem = cp.Problem(cp.Maximize(cp.log_det(B)), [cp.norm(B @ p + b) <= 1 for p in points])
    problem.solve(solver=cp.CLARABEL)
    volume_ours = 1 / np.sqrt(np.linalg.det(A))
    volume_sdp = 1 / np.linalg.det(B.value)  # E = {x : |B x + b| <= 1}
    assert volume_sdp <= volume_ours <= 1.01 * volume_sdp


@pytest.mark.parametrize("name", ROBOTS)
def test_every_vertex_inside_posed_ellipsoid(name, device, rng):
    robot = load_robot(name)
    N, H = 6, 4
    ellipsoids = LinkEllipsoids(robot, (N, H), device)
    q = _random_q(robot, (N, H), rng)
    centres, axes = ellipsoids.pose(wp.array(q.astype(np.float32), dtype=wp.float32, device=device))
    centres, axes = centres.numpy().astype(np.float64), axes.numpy().astype(np.float64)
    host_c, host_L = ellipsoids.nominal(q)
    np.testing.assert_allclose(centres, host_c, atol=3e-5)
    np.testing.assert_allclose(axes, host_L, atol=3e-5)
    for e, link in enumerate(ellipsoids.links):
        inside = contains(
            host_c[:, :, e], host_L[:, :, e], _link_points_world(robot, ellipsoids.chain, q, link)
        )
        assert inside.all(), link
        # The float32 pose is inside within float32 slack.
        assert contains(
            centres[:, :, e], axes[:, :, e], _link_points_world(robot, ellipsoids.chain, q, link), 1e-3
        ).all()


def test_fingers_belong_to_the_hand_ellipsoid():
    robot = load_robot("panda")
    chain = robot.kinematic_chain()
    hand = robot.ellipsoid_hull_vertices("panda_hand")
    finger = robot.collision_shapes("panda_leftfinger")[0].hull_vertices()
    T = (
        np.linalg.inv(chain.link_offset[chain.link_index("panda_hand")])
        @ chain.link_offset[chain.link_index("panda_leftfinger")]
    )
    finger_in_hand = finger @ T[:3, :3].T + T[:3, 3]
    assert all(np.min(np.linalg.norm(hand - p, axis=1)) < 1e-12 for p in finger_in_hand)
    link7 = robot.ellipsoid_hull_vertices("panda_link7")
    assert min(np.min(np.linalg.norm(link7 - p, axis=1)) for p in finger_in_hand) > 1e-6


def test_inflated_ellipsoid_contains_minkowski_sum(rng):
    """Support function check: h'(u) >= h(u) + r |u| for random directions."""
    axes = rng.normal(size=(5, 3, 3)) * 0.1
    radius = np.array([0.0, 0.01, 0.05, 0.2, 1.0])
    inflated = inflate_axes(axes, radius)
    u = rng.normal(size=(2000, 3))
    for e in range(5):
        h = np.linalg.norm(u @ axes[e], axis=1) + radius[e] * np.linalg.norm(u, axis=1)
        assert np.all(np.linalg.norm(u @ inflated[e], axis=1) >= h - 1e-12)
    np.testing.assert_allclose(inflated[0], axes[0])


def test_warp_inflation_matches_host(device, rng):
    robot = load_robot("ur5e")
    ellipsoids = LinkEllipsoids(robot, (3, 2), device)
    q = _random_q(robot, (3, 2), rng)
    std = rng.uniform(0.0, 0.05, size=(3, 2, robot.nq))
    scale = inflation_scale(0.05, robot.nq)
    centres, axes = ellipsoids.pose(
        wp.array(q.astype(np.float32), dtype=wp.float32, device=device),
        joint_std=wp.array(std.astype(np.float32), dtype=wp.float32, device=device),
        scale=scale,
    )
    for n in range(3):
        for h in range(2):
            c, L = ellipsoids.inflate(mean=q[n, h], std=std[n, h], delta_ell=0.05)
            np.testing.assert_allclose(centres.numpy()[n, h], c, atol=3e-5)
            Q_wp = axes.numpy()[n, h] @ np.swapaxes(axes.numpy()[n, h], -1, -2)
            np.testing.assert_allclose(Q_wp, L @ np.swapaxes(L, -1, -2), atol=1e-5)


@pytest.mark.parametrize("name", ROBOTS)
def test_reach_bounds_single_joint_motion(name, rng):
    robot = load_robot(name)
    chain = robot.kinematic_chain()
    reach = joint_reach(robot)
    q = _random_q(robot, (200,), rng)
    j = rng.integers(0, robot.nq, size=200)
    step = rng.normal(0, 0.3, size=200)
    moved = q.copy()
    moved[np.arange(200), j] += step
    for e, link in enumerate(robot.ellipsoid_links):
        displacement = np.linalg.norm(
            _link_points_world(robot, chain, moved, link) - _link_points_world(robot, chain, q, link), axis=-1
        ).max(-1)
        assert np.all(displacement <= reach[e, j] * np.abs(step) + 1e-9), link


@pytest.mark.parametrize("name,distribution", [("panda", "gaussian"), ("ur5e", "gaussian"), ("ur5e", "any")])
def test_inflation_coverage_monte_carlo(name, distribution, rng):
    """P(all links inside their inflated ellipsoids) >= 1 - Delta_ell, by 2000 joint samples;
    the nominal ellipsoids alone fail often (the inflation is needed)."""
    robot = load_robot(name)
    ellipsoids = LinkEllipsoids(robot)
    mean = _random_q(robot, (), rng)
    std = np.full(robot.nq, 0.03)
    delta_ell, S = 0.05, 2000
    if distribution == "gaussian":
        samples = mean + rng.normal(size=(S, robot.nq)) * std
    else:  # uniform noise with the same std: the distribution-free radius applies
        samples = mean + rng.uniform(-1, 1, size=(S, robot.nq)) * std * np.sqrt(3)
    centres, axes = ellipsoids.inflate(mean=mean, std=std, delta_ell=delta_ell, distribution=distribution)
    nominal_c, nominal_L = ellipsoids.nominal(mean)
    all_inside = np.ones(S, bool)
    nominal_inside = np.ones(S, bool)
    for e, link in enumerate(ellipsoids.links):
        points = _link_points_world(robot, ellipsoids.chain, samples, link, hull_only=True)
        all_inside &= contains(centres[e], axes[e], points).all(-1)
        nominal_inside &= contains(nominal_c[e], nominal_L[e], points).all(-1)
    assert all_inside.mean() >= 1 - delta_ell
    assert nominal_inside.mean() < 0.9


def test_inflation_from_samples_and_covariance(rng):
    robot = load_robot("panda")
    ellipsoids = LinkEllipsoids(robot)
    mean = _random_q(robot, (), rng)
    std = np.linspace(0.01, 0.04, robot.nq)
    from_std = ellipsoids.inflate(mean=mean, std=std, delta_ell=0.01)
    from_cov = ellipsoids.inflate(mean=mean, covariance=np.diag(std**2), delta_ell=0.01)
    np.testing.assert_allclose(from_std[1], from_cov[1], atol=1e-12)
    samples = mean + rng.normal(size=(20000, robot.nq)) * std
    from_samples = ellipsoids.inflate(samples=samples, delta_ell=0.01)
    np.testing.assert_allclose(from_samples[0], from_std[0], atol=2e-3)
    volume = lambda L: np.abs(np.linalg.det(L))  # noqa: E731
    np.testing.assert_allclose(volume(from_samples[1]), volume(from_std[1]), rtol=0.1)
    # Smaller Delta_ell or Markov's radius: larger ellipsoids.
    assert np.all(volume(ellipsoids.inflate(mean=mean, std=std, delta_ell=0.001)[1]) > volume(from_std[1]))
    assert np.all(
        volume(ellipsoids.inflate(mean=mean, std=std, delta_ell=0.01, distribution="any")[1])
        > volume(from_std[1])
    )


def test_inflation_bad_input():
    ellipsoids = LinkEllipsoids(load_robot("ur5e"))
    with pytest.raises(InputError, match=r"mean: expected \(6,\)"):
        ellipsoids.inflate(mean=np.zeros(7), std=np.ones(7))
    with pytest.raises(InputError, match="covariance: must be positive semi-definite"):
        ellipsoids.inflate(mean=np.zeros(6), covariance=-np.eye(6))
    with pytest.raises(InputError, match="delta_ell must lie in"):
        ellipsoids.inflate(mean=np.zeros(6), std=np.ones(6), delta_ell=1.5)
    with pytest.raises(InputError, match="samples: expected"):
        ellipsoids.inflate(samples=np.zeros((10, 3)))
    with pytest.raises(InputError, match="distribution must be"):
        inflation_scale(0.1, 6, "cauchy")


def assert_same_ellipsoid(a, b, tolerance: float = 1e-4):
    """The same ellipsoid {c + L u}: centres and L L^T within the MVEE's convergence tolerance
    relative to the ellipsoid's size. L itself is defined up to an orthogonal factor (column signs
    come from the eigen-solver, which differs between LAPACK builds)."""
    size = float(np.linalg.norm(b[1], 2))
    np.testing.assert_allclose(a[0], b[0], atol=tolerance * size)
    np.testing.assert_allclose(a[1] @ a[1].T, b[1] @ b[1].T, atol=tolerance * size**2)


def test_committed_tables_are_current(tmp_path):
    """The committed json matches a fresh computation (fingerprint and values)."""
    for name in ROBOTS:
        robot = load_robot(name)
        committed = ellipsoid_table(robot, cache_dir=tmp_path / name)
        assert not (tmp_path / name).exists(), "committed table was stale and got recomputed"
        fresh = ellipsoid_table(robot, cache_dir=tmp_path / name, refresh=True)
        for link in robot.ellipsoid_links:
            assert_same_ellipsoid(committed[link], fresh[link])


def _renamed_ur5e(tmp_path):
    """The UR5e as a URDF robot of another name (no committed table: the user cache is used)."""
    urdf = tmp_path / "arm.urdf"
    urdf.write_text(
        load_robot("ur5e").urdf_path.read_text().replace('<robot name="ur5e">', '<robot name="arm">')
    )
    return load_robot(urdf)


def test_custom_urdf_table_is_cached(tmp_path):
    robot = _renamed_ur5e(tmp_path)
    cache = tmp_path / "cache"
    table = ellipsoid_table(robot, cache_dir=cache)
    assert len(list(cache.glob("*.json"))) == 1
    again = ellipsoid_table(robot, cache_dir=cache)
    reference = ellipsoid_table(load_robot("ur5e"))
    for link in robot.ellipsoid_links:
        np.testing.assert_array_equal(table[link][1], again[link][1])
        assert_same_ellipsoid(table[link], reference[link])


def test_flat_and_line_geometry_gets_a_thin_finite_ellipsoid(rng):
    """A plate (a two-triangle square mesh) or a rod drawn as points on a line has no volume: the
    minimum-volume ellipsoid was singular (NaN axes, then "ellipsoid centres and shapes must be
    finite" at plan time). It now gets an ellipsoid about 1 mm thick that contains every point."""
    square = np.array([[0, 0, 0], [0.1, 0, 0], [0.1, 0.1, 0], [0, 0.1, 0], [0.05, 0.05, 0]], float)
    tilted = square @ np.linalg.qr(rng.normal(size=(3, 3)))[0].T + [0.3, -0.2, 0.1]
    line = np.linspace([0, 0, 0], [0.2, 0.1, 0.05], 7)
    for points, thin in ((tilted, 1), (line, 2)):
        centre, A = minimum_volume_ellipsoid(points)
        axes = np.linalg.eigvalsh(A) ** -0.5  # semi-axes
        assert np.all(np.isfinite(axes)) and contains(centre, np.linalg.cholesky(np.linalg.inv(A)), points).all()
        assert np.sum(axes < 0.005) == thin and np.all(axes > 5e-4), axes
    with pytest.raises(InputError, match="coincide"):
        minimum_volume_ellipsoid(np.zeros((5, 3)))


def test_a_bad_cached_table_is_computed_again(tmp_path):
    """A cache file with NaN (written from flat geometry by an older version) or cut short is not
    used: the table is computed again and rewritten."""
    import json

    robot = _renamed_ur5e(tmp_path)
    cache = tmp_path / "cache"
    good = ellipsoid_table(robot, cache_dir=cache)
    (path,) = cache.glob("*.json")
    stored = json.loads(path.read_text())
    link = robot.ellipsoid_links[0]
    stored["ellipsoids"][link]["axes"][0][0] = float("nan")
    for text in (json.dumps(stored), path.read_text()[:100]):
        path.write_text(text)
        again = ellipsoid_table(robot, cache_dir=cache)
        np.testing.assert_allclose(again[link][1], good[link][1])
        assert np.isfinite(json.loads(path.read_text())["ellipsoids"][link]["axes"]).all()


@pytest.mark.skipif(not wp.is_cuda_available(), reason="needs CUDA")
def test_pose_graph_capture_replays():
    device = "cuda:0"
    robot = load_robot("panda")
    ellipsoids = LinkEllipsoids(robot, (8, 4), device)
    q = wp.zeros((8, 4, robot.nq), dtype=wp.float32, device=device)
    std = wp.full((8, 4, robot.nq), 0.02, dtype=wp.float32, device=device)
    ellipsoids.pose(q, joint_std=std, scale=3.0)
    with wp.ScopedCapture(device) as capture:
        ellipsoids.pose(q, joint_std=std, scale=3.0)
    q_np = np.random.default_rng(1).uniform(-1, 1, (8, 4, robot.nq))
    q.assign(q_np.astype(np.float32))
    wp.capture_launch(capture.graph)
    c, _ = ellipsoids.nominal(q_np)
    np.testing.assert_allclose(ellipsoids.centres.numpy(), c, atol=3e-5)


def test_sampled_inflation_is_tighter_and_covers(rng):
    """The validated sampled ellipsoids: coverage >= 1 - Delta_ell on fresh Monte Carlo samples,
    and smaller than the Lipschitz (deterministic) ones."""
    robot = load_robot("ur5e")
    ellipsoids = LinkEllipsoids(robot)
    mean = _random_q(robot, (), rng)
    std = np.full(robot.nq, 0.03)
    delta_ell = 0.05
    centres, axes, info = ellipsoids.inflate_sampled(mean, std=std, delta_ell=delta_ell, seed=1)
    assert info["method"] == "sampled" and info["validation_count"] >= np.log(1e-6 / 7) / np.log(
        1 - delta_ell
    )
    samples = mean + rng.normal(size=(3000, robot.nq)) * std
    inside = np.ones(len(samples), bool)
    for e, link in enumerate(ellipsoids.links):
        inside &= contains(
            centres[e], axes[e], _link_points_world(robot, ellipsoids.chain, samples, link, True)
        ).all(-1)
    assert inside.mean() >= 1 - delta_ell
    _, lipschitz = ellipsoids.inflate(mean=mean, std=std, delta_ell=delta_ell)
    assert np.abs(np.linalg.det(axes)).sum() < 0.6 * np.abs(np.linalg.det(lipschitz)).sum()
    with pytest.raises(InputError, match="give covariance or std"):
        ellipsoids.inflate_sampled(mean)


@pytest.mark.parametrize("name", ROBOTS)
@pytest.mark.parametrize("distribution", ["gaussian", "any"])
def test_step_inflated_table_poses_to_the_gates_ellipsoids(name, distribution, rng):
    """The link-frame table the contact cost collides, posed at q, is the ellipsoid
    ``LinkEllipsoids.inflate`` gives the gate at mean q (same shape matrix A A^T); a margin grows
    every semi-axis by at least the margin."""
    from planner.safety.link_ellipsoids import step_inflated_table

    robot = load_robot(name)
    links = LinkEllipsoids(robot)
    chain = robot.kinematic_chain()
    std = np.full(robot.nq, 0.004)
    table = step_inflated_table(robot, std, 1e-3, distribution)
    wider = step_inflated_table(robot, std, 1e-3, distribution, margin=0.01)
    for q in _random_q(robot, (3,), rng):
        centres, axes = links.inflate(mean=q, std=std, delta_ell=1e-3, distribution=distribution)
        T = chain.forward_numpy(q)
        for e, link in enumerate(robot.ellipsoid_links):
            R, t = T[chain.link_index(link), :3, :3], T[chain.link_index(link), :3, 3]
            c, A = table[link]
            np.testing.assert_allclose(R @ c + t, centres[e], atol=1e-9)
            np.testing.assert_allclose((R @ A) @ (R @ A).T, axes[e] @ axes[e].T, atol=1e-9)
    nominal = ellipsoid_table(robot)
    for link in robot.ellipsoid_links:
        # the outer ellipsoid of E + ball(r) has semi-axes >= a_i + r (AM-GM on its Q)
        grown = np.linalg.svd(wider[link][1], compute_uv=False)
        assert np.all(grown >= np.linalg.svd(nominal[link][1], compute_uv=False) + 0.01 - 1e-9)
        assert np.all(grown >= np.linalg.svd(table[link][1], compute_uv=False) - 1e-9)
    with pytest.raises(InputError, match="margin >= 0"):
        step_inflated_table(robot, std, 1e-3, margin=-0.1)

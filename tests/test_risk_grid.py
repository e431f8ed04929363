"""The precomputed risk grid (kernels/risk_grid.py) against the exact Cantelli risk and a NumPy
float64 trilinear reference; the planner's risk cost with it (planner/costs/risk.py)."""

import numpy as np
import pytest
import torch

import scenes
from kernels.risk_grid import (
    Z_MAX,
    RiskGrid,
    build_risk_grid,
    polynomial_on_grid,
    risk_from_margin,
)

SCENES = ["franka_hearts", "ur5e_rebar", "sphere_radius"]


def grid_model(scene, floor=0.01, cells=48):
    moments = [(o.mean_polynomial.to_arrays(), o.variance_polynomial.to_arrays()) for o in scene.obstacles]
    transforms = np.array([o.world_to_local for o in scene.obstacles])
    return build_risk_grid(
        moments, transforms, floor=floor, cells=cells, bounds=[o.bounds for o in scene.obstacles]
    )


def box_points(model, i, rng, count, pad=0.0):
    """Uniform world points in obstacle i's grid box, grown by ``pad`` [m] on every side."""
    lo = model.lower[i] - pad
    hi = model.lower[i] + model.spacing[i] * (model.counts[i] - 1) + pad
    local = lo + (hi - lo) * rng.random((count, 3))
    local_to_world = np.linalg.inv(model.world_to_local[i])
    return local @ local_to_world[:3, :3].T + local_to_world[:3, 3], local


def trilinear_reference(model, i, local):
    """float64 trilinear interpolation of the stored margin at local points, clamped to the box."""
    counts = model.counts[i]
    z = model.margin[i, : counts[0], : counts[1], : counts[2]].astype(np.float64)
    u = np.clip((local - model.lower[i]) / model.spacing[i], 0.0, counts - 1.0)
    base = np.minimum(np.floor(u).astype(np.int64), counts - 2)
    t = u - base
    value = np.zeros(len(local))
    for corner in np.ndindex(2, 2, 2):
        weight = np.prod(np.where(np.array(corner) == 1, t, 1.0 - t), axis=1)
        index = base + np.array(corner)
        value += weight * z[index[:, 0], index[:, 1], index[:, 2]]
    return value


def test_polynomial_on_grid_matches_pointwise_evaluation(scenes_dir, rng):
    scene = scenes.load(scenes_dir / "franka_hearts.usda")
    poly = scene.obstacles[1].second_moment_polynomial  # degree 12
    axes = [np.sort(rng.uniform(-0.3, 0.3, size=n)) for n in (5, 6, 7)]
    nodes = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    expected = poly(nodes.reshape(-1, 3)).reshape(nodes.shape[:3])
    np.testing.assert_allclose(polynomial_on_grid(*poly.to_arrays(), axes), expected, rtol=1e-11, atol=1e-12)


@pytest.mark.parametrize("scene_name", SCENES)
def test_sampled_field_within_stated_bound_on_fresh_points(scene_name, scenes_dir, device, rng):
    scene = scenes.load(scenes_dir / f"{scene_name}.usda")
    model = grid_model(scene)
    grid = RiskGrid(model, device)
    for i, obstacle in enumerate(scene.obstacles):
        points, _ = box_points(model, i, rng, 20000, pad=0.05)
        exact = obstacle.risk(points)
        sampled = grid.evaluate(points)[:, i]
        error = np.abs(sampled - exact)
        bound = model.cell_bound_at(i, points)
        assert np.all(error <= bound), (obstacle.name, float((error - bound).max()))
        near = (exact > 0.03) & (exact < 0.5)
        assert near.sum() > 50  # the sample reaches the contours
        assert error[near].mean() < 0.05


@pytest.mark.parametrize("scene_name", SCENES)
def test_box_holds_every_risk_above_floor(scene_name, scenes_dir, rng):
    scene = scenes.load(scenes_dir / f"{scene_name}.usda")
    model = grid_model(scene, floor=0.02)
    grid = RiskGrid(model, "cpu")
    for i, obstacle in enumerate(scene.obstacles):
        nodes = model.node_points(i)
        faces = np.concatenate([nodes[[0, -1]].reshape(-1, 3), nodes[:, [0, -1]].reshape(-1, 3),
                                nodes[:, :, [0, -1]].reshape(-1, 3)])  # fmt: skip
        assert obstacle.risk(faces).max() <= 0.02
        points, local = box_points(model, i, rng, 4000, pad=0.2)
        size = model.spacing[i] * (model.counts[i] - 1)
        outside = np.any((local < model.lower[i]) | (local > model.lower[i] + size), axis=1)
        assert outside.sum() > 100
        assert grid.evaluate(points[outside])[:, i].max() <= 0.02 + 1e-6  # the boundary extension


@pytest.mark.parametrize("scene_name", ["franka_hearts", "ur5e_rebar"])
def test_exact_at_grid_nodes(scene_name, scenes_dir, device, rng):
    scene = scenes.load(scenes_dir / f"{scene_name}.usda")
    model = grid_model(scene)
    grid = RiskGrid(model, device)
    for i, obstacle in enumerate(scene.obstacles):
        nodes = model.node_points(i).reshape(-1, 3)
        pick = nodes[rng.choice(len(nodes), size=5000, replace=False)]
        exact = obstacle.risk(pick)
        assert 0 < (exact > 0.5).sum() < len(pick)  # inside and outside nodes
        np.testing.assert_allclose(grid.evaluate(pick)[:, i], exact, atol=2e-4)


def test_kernel_matches_float64_trilinear_reference(scenes_dir, device, rng):
    scene = scenes.load(scenes_dir / "franka_hearts.usda")
    model = grid_model(scene, cells=40)
    grid = RiskGrid(model, device)
    for i in range(model.obstacle_count):
        points, _ = box_points(model, i, rng, 5000, pad=0.1)  # some outside: clamped
        points = points.astype(np.float32).astype(np.float64)  # what the kernel reads
        local = points @ model.world_to_local[i, :3, :3].T + model.world_to_local[i, :3, 3]
        expected = risk_from_margin(trilinear_reference(model, i, local))
        # float32 arithmetic in the kernel: ~1e-7 m of position times the steepest margin (~1e4 / m)
        np.testing.assert_allclose(grid.evaluate(points)[:, i], expected, atol=1e-4)


@pytest.mark.parametrize("threshold", [0.075, 0.005])  # above the floor (boxes and blocks skipped), below
def test_ellipsoid_cost_kernel_matches_float64_reference(threshold, scenes_dir, device, rng):
    import warp as wp

    scene = scenes.load(scenes_dir / "franka_hearts.usda")
    model = grid_model(scene, cells=40)
    grid = RiskGrid(model, device)
    n, h, e, p = 6, 5, 4, 9
    centres = np.array([o.local_to_world[:3, 3] for o in scene.obstacles])
    c = centres[rng.integers(2, size=(n, h, e))] + rng.normal(0, 0.15, size=(n, h, e, 3))
    c[0, 0, 0] = [5.0, 5.0, 5.0]  # far from both boxes: skipped, cost 0
    axes = rng.normal(0, 0.04, size=(n, h, e, 3, 3))
    probes = rng.normal(size=(p, 3))
    probes /= np.maximum(1.0, np.linalg.norm(probes, axis=1, keepdims=True))  # in the unit ball
    out = wp.zeros((n, h, e), dtype=wp.float32, device=device)
    delta = 0.15
    grid.ellipsoid_cost(
        wp.array(c.astype(np.float32), dtype=wp.vec3, device=device),
        wp.array(axes.astype(np.float32), dtype=wp.mat33, device=device),
        wp.array(probes.astype(np.float32), dtype=wp.vec3, device=device),
        threshold, delta, out,
    )  # fmt: skip
    points = c[..., None, :] + np.einsum("nheij,pj->nhepi", axes, probes)  # (n, h, e, p, 3)
    reference = np.zeros((n, h, e))
    for i in range(model.obstacle_count):
        local = points.reshape(-1, 3) @ model.world_to_local[i, :3, :3].T + model.world_to_local[i, :3, 3]
        risk = risk_from_margin(trilinear_reference(model, i, local)).reshape(n, h, e, p)
        reference += (np.maximum(risk - threshold, 0.0) / delta).sum(axis=-1)
    assert reference.max() > 1.0 and (reference < 1e-3).any()
    np.testing.assert_allclose(out.numpy(), reference, rtol=1e-4, atol=1e-4)
    if threshold >= model.floor:
        assert out.numpy()[0, 0, 0] == 0.0


def test_margin_clip_and_certain_obstacle():
    """A deterministic obstacle (variance 0): z = +-Z_MAX, risk 1 inside, 1e-4 outside."""
    # o = x^2 + y^2 + z^2 - 0.01 with no parameter: P2 = o, V = 0
    e2 = np.array([[2, 0, 0], [0, 2, 0], [0, 0, 2], [0, 0, 0]])
    c2 = np.array([1.0, 1.0, 1.0, -0.01])
    no_variance = (np.zeros((0, 3), np.int32), np.zeros(0))
    model = build_risk_grid([((e2, c2), no_variance)], np.eye(4)[None], floor=0.01, cells=16)
    grid = RiskGrid(model, "cpu")
    risk = grid.evaluate(np.array([[0.0, 0.0, 0.0], [0.02, -0.03, 0.01], [0.3, 0.0, 0.0], [0.0, 0.2, 0.2]]))[
        :, 0
    ]
    np.testing.assert_allclose(risk, [1.0, 1.0, 1.0 / (1.0 + Z_MAX**2), 1.0 / (1.0 + Z_MAX**2)], rtol=1e-5)


def test_risk_cost_grid_matches_exact_field(scenes_dir, rng):
    """RiskContourCost with field="grid" against field="exact" on states near the hearts: the
    per-state cost differs by at most the grid's stated bound summed over the probes."""
    from planner.costs.risk import RiskContourCost
    from planner.safety.gate import MotionUncertainty
    from scenes.robots import load_robot

    scene = scenes.load(scenes_dir / "franka_hearts.usda")
    robot = load_robot("panda")
    n, h, delta_o = 64, 3, 0.15
    kwargs = dict(sample_count=n, horizon=h, probe_count=26, inflation="step")
    motion = MotionUncertainty(0.2, 0.2, True)
    grid = RiskContourCost(robot, scene.obstacles, delta_o, motion, 0.02, 3e-4, field="grid", **kwargs)
    exact = RiskContourCost(robot, scene.obstacles, delta_o, motion, 0.02, 3e-4, field="exact", **kwargs)
    q = np.asarray(scene.start) + rng.normal(0, 0.6, size=(n, h, 7))
    states = torch.tensor(np.concatenate([q, np.zeros_like(q)], axis=-1), dtype=torch.float32)
    value, reference = grid(states).double().numpy(), exact(states).double().numpy()
    assert reference.max() > 10.0 and (reference == 0).any()
    probes_per_state = 26 * grid.centres.shape[2] * len(scene.obstacles)
    bound = grid.grid.model.error_bound / delta_o * probes_per_state
    assert np.all(np.abs(value - reference) <= bound)
    assert np.abs(value - reference).mean() < 0.05 * np.abs(reference).mean()
    # the sample ranking that MPPI's weights see is kept
    assert np.corrcoef(value.sum(1), reference.sum(1))[0, 1] > 0.99
    with pytest.raises(ValueError, match="field"):
        RiskContourCost(robot, scene.obstacles, delta_o, motion, 0.02, 3e-4, field="volume", **kwargs)
    from planner.errors import InputError
    from planner.loop.config import CollisionConfig

    with pytest.raises(InputError, match="collision.risk_field = 'volume': expected one of grid, exact"):
        CollisionConfig(risk_field="volume")


def test_risk_cost_grid_cuda_graph_capture(scenes_dir, device):
    if not device.startswith("cuda"):
        pytest.skip("CUDA graph capture needs a CUDA device")
    from planner.costs.risk import RiskContourCost
    from planner.safety.gate import MotionUncertainty
    from scenes.robots import load_robot

    scene = scenes.load(scenes_dir / "franka_hearts.usda")
    robot = load_robot("panda")
    n, h = 128, 15
    cost = RiskContourCost(robot, scene.obstacles, 0.15, MotionUncertainty(0.2, 0.2, True), 0.02, 3e-4,
                           sample_count=n, horizon=h, probe_count=26, inflation="step", device=device)  # fmt: skip
    generator = torch.Generator(device=device).manual_seed(0)
    start = torch.tensor(scene.start, dtype=torch.float32, device=device)
    q = start + 0.6 * torch.randn(n, h, 7, generator=generator, device=device)
    states = torch.cat([q, torch.zeros_like(q)], dim=-1)
    stream = torch.cuda.Stream()
    stream.wait_stream(torch.cuda.current_stream())
    with torch.cuda.stream(stream):
        eager = cost(states).clone()
    torch.cuda.current_stream().wait_stream(stream)
    graph = torch.cuda.CUDAGraph()
    with torch.cuda.graph(graph):
        captured = cost(states)
    states.copy_(torch.cat([start.expand(n, h, 7), torch.zeros_like(q)], dim=-1))
    graph.replay()
    torch.cuda.synchronize()
    at_start = captured.clone()
    states.copy_(torch.cat([q, torch.zeros_like(q)], dim=-1))
    graph.replay()
    torch.cuda.synchronize()
    assert eager.max().item() > 0
    torch.testing.assert_close(captured, eager)
    assert not torch.equal(at_start, eager)  # the replay reads the new states


def test_planner_with_grid_field_reaches_the_goal(scenes_dir):
    """The README's main job at small N with the grid risk cost (the default): goal, gate clean."""
    from planner.loop.closed_loop import ClosedLoop
    from planner.loop.config import ClosedLoopConfig, RunConfig
    from planner.mpc.mppi import MPPIConfig

    scene = scenes.load(scenes_dir / "franka_hearts.usda")
    cfg = ClosedLoopConfig(mppi=MPPIConfig(sample_count=48), run=RunConfig(max_steps=60, audit_draws=20))
    loop = ClosedLoop(scene, cfg)
    assert loop.contact.field_mode == "grid"
    result = loop.run()
    assert result.outcome["success"], result.outcome
    assert result.outcome["uncertified_fallbacks"] == 0
    assert result.outcome["audit"]["collision_frequency"] == 0.0

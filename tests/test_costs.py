"""Per-step costs against closed forms on a planar two-link arm (independent FK reference)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from planner.costs.rejection import RejectionPenalty
from planner.costs.terms import PlannerCost, orientation_error
from planner.costs.weights import CostWeights
from planner.dynamics.rollout import IntegratorRollout
from planner.mpc.mppi import MPPI, MPPIConfig

L1, L2 = 0.5, 0.4


def planar_fk(q: torch.Tensor):
    """Two revolute joints about z: p = (L1 c1 + L2 c12, L1 s1 + L2 s12, 0), R = Rz(q1 + q2)."""
    a, b = q[:, 0], q[:, 0] + q[:, 1]
    position = torch.stack(
        [L1 * torch.cos(a) + L2 * torch.cos(b), L1 * torch.sin(a) + L2 * torch.sin(b), torch.zeros_like(a)],
        dim=-1,
    )
    c, s, z, o = torch.cos(b), torch.sin(b), torch.zeros_like(b), torch.ones_like(b)
    rotation = torch.stack([c, -s, z, s, c, z, z, z, o], dim=-1).view(-1, 3, 3)
    return position, rotation


def rz(angle):
    c, s = math.cos(angle), math.sin(angle)
    return torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_orientation_error_is_one_minus_cos_angle():
    for angle in (0.0, 0.3, 1.0, math.pi):
        err = orientation_error(rz(angle)[None], torch.eye(3))
        assert abs(err.item() - (1 - math.cos(angle))) < 1e-6


def test_composite_cost_matches_numpy_reference(rng):
    cfg = CostWeights(alpha_p=10.0, alpha_o=0.1, alpha_limits=100.0, alpha_c=10.0)
    goal = np.array([0.3, 0.6, 0.0])
    lower, upper, vmax = np.array([-2.0, -2.0]), np.array([2.0, 1.0]), np.array([1.0, 0.5])
    contact = lambda states: states[..., 0].abs()  # noqa: E731  a stand-in force field [N]
    cost = PlannerCost(
        cfg,
        planar_fk,
        goal,
        dof=2,
        goal_rotation=rz(0.5),
        lower=lower,
        upper=upper,
        velocity_limit=vmax,
        contact=contact,
        limit_margin=0.1,
    )
    q = rng.uniform(-2.5, 2.5, size=(6, 4, 2))
    u = rng.uniform(-1.5, 1.5, size=(6, 4, 2))
    states = torch.tensor(np.concatenate([q, u], axis=-1), dtype=torch.float32)
    c = cost(states, torch.tensor(u, dtype=torch.float32)).double().numpy()
    a, b = q[..., 0], q.sum(-1)
    p = np.stack([L1 * np.cos(a) + L2 * np.cos(b), L1 * np.sin(a) + L2 * np.sin(b), 0 * a], -1)
    ref = 10 * np.linalg.norm(p - goal, axis=-1) + 0.1 * (1 - np.cos(b - 0.5))
    ref += 100 * (np.maximum(q - (upper - 0.1), 0) + np.maximum((lower + 0.1) - q, 0)).sum(-1)
    ref += 100 * np.maximum(np.abs(u) - vmax, 0).sum(-1)
    ref += 10 * np.abs(q[..., 0])
    np.testing.assert_allclose(c, ref, rtol=1e-5, atol=1e-4)
    assert set(cost.terms) == {"goal", "orientation", "joint_limits", "velocity_limits", "contact"}
    np.testing.assert_allclose(
        cost.goal_distance(torch.tensor(q[:, 0], dtype=torch.float32)).numpy(),
        np.linalg.norm(p[:, 0] - goal, axis=-1),
        rtol=1e-5,
    )


def test_rejection_penalty_is_local_to_rejected_commands():
    penalty = RejectionPenalty(2, capacity=2, weight=100.0, radius=0.1)
    controls = torch.zeros(3, 4, 2)
    controls[1, 0] = torch.tensor([0.1, 0.0])
    controls[2, 0] = torch.tensor([1.0, 1.0])
    assert penalty(controls).abs().max().item() == 0.0
    penalty.reject(torch.zeros(2))
    values = penalty(controls)
    assert abs(values[0].item() - 100.0) < 1e-4
    assert abs(values[1].item() - 100.0 * math.exp(-0.5)) < 1e-3
    assert values[2].item() < 1e-10
    for _ in range(3):  # capacity 2: the oldest is overwritten, count saturates
        penalty.reject(torch.ones(2))
    assert penalty.count == 2
    penalty.clear()
    assert penalty.count == 0 and penalty(controls).abs().max().item() == 0.0


def test_rejection_moves_the_plan_away_from_a_rejected_command():
    """The gate's re-optimisation: after rejecting u*, MPPI's new u* is farther from it."""
    cfg, weights = (
        MPPIConfig(sample_count=256, horizon=10, temperature=0.05),
        CostWeights(rejection_radius=0.2),
    )
    goal = planar_fk(torch.tensor([[0.8, 0.4]]))[0][0]
    cost = PlannerCost(weights, planar_fk, goal, dof=2)
    mppi = MPPI(cfg, IntegratorRollout(2, cfg.dt, sample_count=256, horizon=10), cost)
    state = torch.zeros(4)
    u_star = mppi.optimize(state, iterations=10).clone()
    cost.rejection.reject(u_star)
    u_new = mppi.optimize(state, iterations=10).clone()
    assert (u_new - u_star).norm().item() > weights.rejection_radius
    assert "rejection" in cost.terms


def test_mppi_with_cost_reaches_a_cartesian_goal():
    cfg = MPPIConfig(sample_count=200, horizon=15, temperature=0.1)
    goal = planar_fk(torch.tensor([[1.0, -0.6]]))[0][0]
    cost = PlannerCost(CostWeights(), planar_fk, goal, dof=2, velocity_limit=[1.0, 1.0])
    mppi = MPPI(cfg, IntegratorRollout(2, cfg.dt, sample_count=200, horizon=15), cost)
    state = torch.zeros(4)
    for _ in range(80):
        u = mppi.optimize(state).clone()
        state = torch.cat([state[:2] + cfg.dt * u, u])
        mppi.shift()
    assert cost.goal_distance(state[:2]).item() < 0.02


def test_warp_end_effector_matches_float64_fk(device, rng):
    from scipy.spatial.transform import Rotation

    from planner.costs.terms import WarpEndEffector, quaternion_to_matrix
    from scenes.robots import load_robot

    robot = load_robot("panda")
    fk = WarpEndEffector(robot, device=device)
    q = rng.uniform(robot.lower, robot.upper, size=(5, 7))
    position, rotation = fk(torch.tensor(q, dtype=torch.float32, device=device))
    chain = robot.kinematic_chain()
    ref = chain.forward_numpy(q)[:, chain.link_index(robot.end_effector_link)]
    np.testing.assert_allclose(position.cpu().numpy(), ref[:, :3, 3], atol=1e-4)
    np.testing.assert_allclose(rotation.cpu().numpy(), ref[:, :3, :3], atol=1e-4)
    quat = Rotation.from_matrix(ref[:, :3, :3]).as_quat()
    np.testing.assert_allclose(quaternion_to_matrix(torch.tensor(quat)).numpy(), ref[:, :3, :3], atol=1e-12)


def test_position_only_kinematics_equals_the_full_call(device, rng):
    """WarpEndEffector.position (the loop's per-step checks: no rotation matrices) is the full
    call's position bit for bit; end_effector_position falls back to the call for a Kinematics
    without it (a user's own); PlannerCost.end_effector_position is end_effector's position."""
    from planner.costs.terms import PlannerCost, WarpEndEffector, end_effector_position
    from planner.costs.weights import CostWeights
    from scenes.robots import load_robot

    robot = load_robot("panda")
    fk = WarpEndEffector(robot, device=device)
    q = torch.tensor(rng.uniform(robot.lower, robot.upper, size=(6, 7)), dtype=torch.float32, device=device)
    full, _ = fk(q)
    assert torch.equal(fk.position(q), full)

    def own(qs):  # a user's Kinematics: a call only
        return fk(qs)

    assert torch.equal(end_effector_position(own, q), full) and torch.equal(
        end_effector_position(fk, q), full
    )
    cost = PlannerCost(CostWeights(), fk, [0.5, 0.1, 0.4], dof=7, device=device)
    states = torch.cat([q, torch.zeros_like(q)], dim=-1).reshape(2, 3, 14)
    torch.testing.assert_close(
        cost.end_effector_position(states), cost.end_effector(states)[0], rtol=0, atol=0
    )


@pytest.mark.cuda
def test_full_planner_iteration_cuda_graph_capture(device, scenes_dir):
    """Sample + integrator rollout + Warp FK + risk-contour cost + Eq. (10) update replay in a graph."""
    if not device.startswith("cuda"):
        pytest.skip("CUDA graph capture needs a CUDA device")
    import scenes
    from planner.costs.risk import RiskContourCost
    from planner.costs.terms import WarpEndEffector
    from planner.safety.gate import MotionUncertainty
    from scenes.robots import load_robot

    scene = scenes.load(scenes_dir / "sphere_radius.usda")
    robot = load_robot("panda")
    cfg = MPPIConfig(sample_count=128, horizon=15)
    contact = RiskContourCost(robot, scene.obstacles, 0.05, MotionUncertainty(0.2, 0.2, True), cfg.dt, 2.5e-4,
                              sample_count=128, horizon=15, device=device)  # fmt: skip
    cost = PlannerCost(CostWeights(), WarpEndEffector(robot, device=device), scene.goal_position, dof=7,
                       lower=robot.lower, upper=robot.upper, contact=contact, device=device)  # fmt: skip
    mppi = MPPI(cfg, IntegratorRollout(7, cfg.dt, sample_count=128, horizon=15, device=device), cost)
    mppi.state[:7] = torch.tensor(scene.start, dtype=torch.float32, device=device)
    stream = torch.cuda.Stream()
    stream.wait_stream(torch.cuda.current_stream())
    with torch.cuda.stream(stream):
        for _ in range(2):
            mppi.iterate()
    torch.cuda.current_stream().wait_stream(stream)
    eager_costs = mppi.total_costs.clone()
    graph = torch.cuda.CUDAGraph()
    if hasattr(graph, "register_generator_state"):
        graph.register_generator_state(mppi.sampler.generator)
    with torch.cuda.graph(graph):
        mppi.iterate()
    for _ in range(5):
        graph.replay()
    torch.cuda.synchronize()
    assert torch.isfinite(mppi.mean).all() and torch.isfinite(mppi.total_costs).all()
    assert mppi.total_costs.min().item() <= eager_costs.max().item() * 10


def test_risk_contour_cost_matches_float64_reference(scenes_dir, rng):
    import scenes
    from planner.costs.risk import RiskContourCost
    from planner.safety.gate import MotionUncertainty
    from planner.safety.link_ellipsoids import LinkEllipsoids, inflate_axes, inflation_scale
    from scenes.robots import load_robot

    scene = scenes.load(scenes_dir / "sphere_radius.usda")
    robot = load_robot("panda")
    n, h, dt, delta_o, delta_ell = 3, 4, 0.02, 0.05, 2.5e-4
    motion = MotionUncertainty(0.2, 0.2, True)
    cost = RiskContourCost(robot, scene.obstacles, delta_o, motion, dt, delta_ell, sample_count=n, horizon=h,
                           probe_count=7, inflation="accumulated")  # fmt: skip
    q = np.asarray(scene.start) + rng.normal(0, 0.4, size=(n, h, 7))
    q[0, 0] = scene.start  # near the sphere: a positive cost is expected somewhere
    states = torch.tensor(np.concatenate([q, np.zeros_like(q)], axis=-1), dtype=torch.float32)
    value = cost(states).double().numpy()
    links = LinkEllipsoids(robot)
    scale = inflation_scale(delta_ell, 7, "gaussian")
    probe = np.concatenate([np.zeros((1, 3)), np.eye(3), -np.eye(3)])
    ref = np.zeros((n, h))
    for k in range(h):
        std = dt * 0.2 * np.sqrt(k + 1)
        centres, axes = links.nominal(q[:, k] + dt * 0.2 * (k + 1))
        radius = scale * std * np.sqrt((links.reach**2).sum(axis=1))
        axes = inflate_axes(axes, np.broadcast_to(radius, axes.shape[:-2]))
        points = centres[..., None, :] + np.einsum("neij,pj->nepi", axes, probe)
        risk = scene.risk(points.reshape(-1, 3)).reshape(n, -1)
        ref[:, k] = (np.maximum(risk - 0.5 * delta_o, 0) / delta_o).sum(axis=1)
    assert ref.max() > 1.0  # the comparison is not 0 == 0
    np.testing.assert_allclose(value, ref, rtol=2e-3, atol=2e-3)
    far = states.clone()
    far[..., 0] = far[..., 0] + np.pi  # the arm turned away from the sphere
    assert cost(far).abs().max().item() == 0.0


def test_risk_contour_cost_step_inflation_is_the_gates_one_step_rule(scenes_dir, rng):
    """inflation="step": every horizon step is inflated by the gate's one-step std dt std(w), so the
    cost of a state no longer depends on its horizon index h beyond the drift offset."""
    import scenes
    from planner.costs.risk import RiskContourCost
    from planner.safety.gate import MotionUncertainty
    from planner.safety.link_ellipsoids import LinkEllipsoids, inflate_axes, inflation_scale
    from scenes.robots import load_robot

    scene = scenes.load(scenes_dir / "sphere_radius.usda")
    robot = load_robot("panda")
    n, h, dt, delta_o, delta_ell = 3, 4, 0.02, 0.05, 2.5e-4
    motion = MotionUncertainty(0.0, 0.2, True)  # no drift: h enters only through the inflation
    kwargs = dict(sample_count=n, horizon=h, probe_count=7)
    step = RiskContourCost(robot, scene.obstacles, delta_o, motion, dt, delta_ell, inflation="step", **kwargs)
    grown = RiskContourCost(
        robot, scene.obstacles, delta_o, motion, dt, delta_ell, inflation="accumulated", **kwargs
    )
    links = LinkEllipsoids(robot)
    radius = inflation_scale(delta_ell, 7, "gaussian") * dt * 0.2 * np.sqrt((links.reach**2).sum(axis=1))
    probe = np.concatenate([np.zeros((1, 3)), np.eye(3), -np.eye(3)])

    def reference(q_batch):  # (M, 7) -> (M,) cost of one state under the one-step inflation
        centres, axes = links.nominal(q_batch)
        axes = inflate_axes(axes, np.broadcast_to(radius, axes.shape[:-2]))
        points = centres[..., None, :] + np.einsum("neij,pj->nepi", axes, probe)
        risk = scene.risk(points.reshape(-1, 3)).reshape(len(q_batch), -1)
        return (np.maximum(risk - 0.5 * delta_o, 0) / delta_o).sum(axis=1)

    candidates = np.asarray(scene.start) + rng.normal(0, 0.4, size=(200, 7))
    pick = candidates[np.argsort(reference(candidates))[-n:]]  # the states nearest the sphere
    q = np.repeat(pick[:, None], h, axis=1)  # the same q at every horizon step
    states = torch.tensor(np.concatenate([q, np.zeros_like(q)], axis=-1), dtype=torch.float32)
    value, value_grown = step(states).double().numpy(), grown(states).double().numpy()
    ref = reference(pick)
    assert ref.max() > 1.0
    np.testing.assert_allclose(value, np.repeat(ref[:, None], h, axis=1), rtol=2e-3, atol=2e-3)
    # the two rules agree at h = 0 and the open-loop one differs further out
    np.testing.assert_allclose(value_grown[:, 0], value[:, 0], rtol=1e-5, atol=1e-5)
    assert np.abs(value_grown[:, -1] - value[:, -1]).max() > 1.0
    with pytest.raises(ValueError, match="inflation"):
        RiskContourCost(robot, scene.obstacles, delta_o, motion, dt, delta_ell, inflation="open", **kwargs)


def test_risk_contour_cost_defaults_are_the_closed_loops(scenes_dir):
    """One source of truth for the risk term's probes and inflation: a RiskContourCost built with
    no options probes 26 points per ellipsoid with the one-step inflation, the same as the closed
    loop's defaults (they used to be 7 and accumulated, the closed loop's 26 and step)."""
    import scenes
    from planner.costs.risk import INFLATION, PROBE_COUNT, RiskContourCost
    from planner.errors import InputError
    from planner.loop.config import CollisionConfig
    from planner.safety.gate import MotionUncertainty
    from scenes.robots import load_robot

    scene = scenes.load(scenes_dir / "sphere_radius.usda")
    motion = MotionUncertainty(0.0, 0.2, True)
    cost = RiskContourCost(load_robot("panda"), scene.obstacles, 0.05, motion, 0.02, 2.5e-4,
                           sample_count=2, horizon=3)  # fmt: skip
    assert (PROBE_COUNT, INFLATION) == (26, "step")
    assert cost.probe.shape == (PROBE_COUNT, 3) and cost.inflation == INFLATION
    # step inflation: the same std at every horizon step
    assert torch.equal(cost.joint_std[:, 0], cost.joint_std[:, -1])
    loop = CollisionConfig()
    assert (loop.risk_probe_points, loop.risk_inflation) == (PROBE_COUNT, INFLATION)
    with pytest.raises(InputError, match="probe_count"):
        RiskContourCost(load_robot("panda"), scene.obstacles, 0.05, motion, 0.02, 2.5e-4,
                        sample_count=2, horizon=3, probe_count=0)  # fmt: skip


def test_risk_contour_cost_on_an_endless_obstacle_uses_the_exact_field(scenes_dir, tmp_path, rng):
    """An endless pole (no finite grid box holds its risk) used to raise from the grid build;
    the cost now evaluates the exact field and agrees with field='exact'."""
    import scenes
    from planner.costs.risk import RiskContourCost
    from planner.safety.gate import MotionUncertainty
    from scenes.robots import load_robot

    text = (
        (scenes_dir / "sphere_radius.usda")
        .read_text()
        .replace("x**2 + y**2 + z**2 - w**2", "x**2 + y**2 - w**2")
    )
    (tmp_path / "pole.usda").write_text(text)
    scene = scenes.load(tmp_path / "pole.usda")
    robot = load_robot("panda")
    args = (robot, scene.obstacles, 0.05, MotionUncertainty(0.2, 0.2, True), 0.02, 2.5e-4)
    gridded = RiskContourCost(*args, sample_count=3, horizon=2)
    exact = RiskContourCost(*args, sample_count=3, horizon=2, field="exact")
    assert gridded.field_mode == "exact"
    q = np.asarray(scene.start) + rng.normal(0, 0.4, size=(3, 2, 7))
    states = torch.tensor(np.concatenate([q, np.zeros_like(q)], axis=-1), dtype=torch.float32)
    value = gridded(states)
    assert value.max().item() > 0.0
    torch.testing.assert_close(value, exact(states))


def test_risk_margin_sets_where_the_closed_loops_risk_cost_starts(scenes_dir, rng):
    """CollisionConfig.risk_margin reaches the closed loop's RiskContourCost: each probe adds
    relu(risk - margin Delta_o) / Delta_o, so the cost falls as the margin rises, the grid agrees
    with the exact field at every margin, and margin 1 leaves only risk beyond Delta_o."""
    import dataclasses

    import scenes
    from planner.costs.risk import RiskContourCost
    from planner.errors import InputError
    from planner.loop.closed_loop import ClosedLoop
    from planner.loop.config import ClosedLoopConfig, CollisionConfig
    from planner.mpc.mppi import MPPIConfig
    from planner.safety.gate import MotionUncertainty, risk_budget
    from scenes.robots import load_robot

    scene = scenes.load(scenes_dir / "sphere_radius.usda")
    robot = load_robot("panda")
    budget = risk_budget(scene.delta, 50)
    motion = MotionUncertainty(0.0, 0.2, True)
    q = np.asarray(scene.start) + rng.normal(0, 0.6, size=(64, 2, 7))
    states = torch.tensor(np.concatenate([q, np.zeros_like(q)], axis=-1), dtype=torch.float32)
    base = ClosedLoopConfig(mppi=MPPIConfig(sample_count=64, horizon=2))
    costs = {}
    for margin in (0.0, 0.5, 1.0):
        cfg = dataclasses.replace(
            base, collision=CollisionConfig(term="risk", risk_margin=margin, risk_probe_points=7)
        )
        cost = ClosedLoop.collision_cost(scene, cfg, robot, budget, motion, "cpu")
        assert isinstance(cost, RiskContourCost) and cost.margin == margin
        assert cost.field_mode == ("exact" if margin == 0 else "grid")  # no finite grid holds margin 0
        costs[margin] = cost(states).double().numpy().copy()
        exact = RiskContourCost(robot, scene.obstacles, budget.delta_o, motion, cfg.mppi.dt, budget.delta_ell,
                                sample_count=64, horizon=2, probe_count=7, field="exact", margin=margin)  # fmt: skip
        np.testing.assert_allclose(costs[margin], exact(states).double().numpy(), rtol=5e-3, atol=5e-3)
    assert np.all(costs[0.0] >= costs[0.5] - 1e-6) and np.all(costs[0.5] >= costs[1.0] - 1e-6)
    far = (costs[0.0] > 0.05) & (costs[1.0] == 0)  # the far field: counted from 0, not from Delta_o
    assert far.any() and (costs[0.0] > costs[0.5] + 1e-3).any()
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(InputError, match="margin"):
            RiskContourCost(
                robot, scene.obstacles, 0.05, motion, 0.02, 2.5e-4, sample_count=2, horizon=2, margin=bad
            )


def test_capturable_cost_adds_the_same_terms(device, rng):
    """PlannerCost.capturable (every term on every call, tensor weights: what a captured CUDA graph
    needs) gives exactly the direct cost under each setting the command choice changes: rejected
    commands and their radius, the collision scale, a joint goal set and unset, a moved goal."""
    weights = CostWeights(alpha_p=10.0, alpha_o=0.1)

    def contact(states):  # a stand-in collision term of the states (N, H)
        return states[..., 0].abs() + 0.1

    def kinematics(q):
        p, r = planar_fk(q[:, :2])
        return p, r

    def make():
        return PlannerCost(weights, kinematics, [0.3, 0.4, 0.0], dof=2, goal_rotation=rz(0.3),
                           lower=[-2.0, -2.0], upper=[2.0, 2.0], velocity_limit=[1.0, 1.0], contact=contact,
                           device=device)  # fmt: skip

    direct, captured = make(), make()
    captured.capturable = True
    states = torch.as_tensor(rng.normal(0.0, 1.0, (16, 5, 4)), dtype=torch.float32, device=device)
    controls = torch.as_tensor(rng.normal(0.0, 0.5, (16, 5, 2)), dtype=torch.float32, device=device)

    def same():
        assert torch.equal(direct(states, controls), captured(states, controls))

    same()
    for cost in (direct, captured):
        cost.rejection.reject(controls[3, 0])
        cost.rejection.reject(controls[7, 0] + 0.01)
    same()
    for cost in (direct, captured):
        cost.rejection.radius = 0.2
        cost.collision_scale = 0.1
    same()
    for cost in (direct, captured):
        cost.joint_goal = torch.tensor([0.5, -0.2], device=device)
        cost.joint_weight = 10.0
    same()
    assert captured.terms["joint_goal"].abs().sum() > 0
    for cost in (direct, captured):
        cost.joint_goal, cost.joint_weight = None, 0.0
        cost.rejection.clear()
        cost.goal_position.copy_(torch.tensor([0.1, 0.6, 0.0], device=device))
    same()
    assert captured.terms["joint_goal"].abs().sum() == 0 and captured.terms["rejection"].abs().sum() == 0

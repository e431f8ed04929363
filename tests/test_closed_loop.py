"""The closed loop: a short run reaches the goal, the record round-trips, the audit measures."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from planner.errors import InputError
from planner.loop.closed_loop import ClosedLoop
from planner.loop.config import ClosedLoopConfig, CollisionConfig, DynamicsConfig, GateConfig, RunConfig
from planner.loop.metrics import audit_collisions, path_length
from planner.loop.run_file import load_run, save_run
from planner.mpc.mppi import MPPIConfig


@pytest.fixture(scope="module")
def sphere_scene(scenes_dir):
    import scenes

    return scenes.load(scenes_dir / "sphere_radius.usda")


def test_short_run_without_gate_reaches_goal_and_record_round_trips(sphere_scene, tmp_path):
    cfg = ClosedLoopConfig(
        mppi=MPPIConfig(sample_count=64),
        gate=GateConfig(enabled=False),
        run=RunConfig(max_steps=60, audit_draws=50),
    )
    result = ClosedLoop(sphere_scene, cfg).run()
    out = result.outcome
    assert out["success"] and out["steps"] <= 60
    # the ablation is labelled unsafe and counts every command as uncertified
    assert "UNSAFE" in out["gate"] and out["uncertified_commands"] == out["steps"]
    a = result.arrays
    T = out["steps"]
    assert a["q_true"].shape == (T + 1, 7) and a["u"].shape == (T, 7) and a["ee"].shape == (T + 1, 3)
    assert a["rollouts_ee"].shape == (T, 8, 15, 3)
    assert np.linalg.norm(a["ee"][-1] - sphere_scene.goal_position) <= sphere_scene.goal_radius
    assert out["path_length_m"] == pytest.approx(path_length(a["ee"]))
    # the simulator really added the motion noise: realised steps differ from dt * u
    increments = np.diff(a["q_true"], axis=0) / cfg.mppi.dt - a["u"]
    assert abs(increments.mean() - 0.2) < 0.1
    np.testing.assert_allclose(a["q_observed"], a["q_true"], atol=1e-6)  # no observation noise by default
    assert out["risk"]["total"] <= sphere_scene.delta
    save_run(tmp_path / "RUN", result, scene_path="sphere_radius.usda", robot="panda")
    arrays, doc = load_run(tmp_path / "RUN")
    np.testing.assert_array_equal(arrays["q_true"], a["q_true"])
    assert doc["outcome"]["success"] and doc["robot"] == "panda"
    assert doc["config"]["closed_loop"]["mppi"]["sample_count"] == 64
    assert (
        doc["config"]["start"] == sphere_scene.start.tolist()
        and doc["config"]["closed_loop"]["gate"]["enabled"] is False
    )
    json.dumps(doc)


def test_audit_counts_collisions_of_a_path_through_an_obstacle(sphere_scene):
    """A path whose end effector sits at the sphere's centre collides in every draw; one far away in none."""
    from scenes.robots import load_robot

    robot = load_robot("panda")
    chain = robot.kinematic_chain()
    ee = chain.link_index(robot.end_effector_link)
    start = sphere_scene.start
    far = audit_collisions(sphere_scene, robot, start[None], draws=100)
    assert far["collision_frequency"] == 0.0
    centre = sphere_scene.obstacles[0].local_to_world[:3, 3]
    # a crude IK by random search is enough to put the hand inside a 10 cm sphere
    rng = np.random.default_rng(0)
    qs = rng.uniform(robot.lower, robot.upper, size=(20000, 7))
    d = np.linalg.norm(chain.forward_numpy(qs)[:, ee, :3, 3] - centre, axis=1)
    inside = qs[np.argmin(d)]
    assert d.min() < 0.05
    hit = audit_collisions(sphere_scene, robot, np.stack([start, inside]), draws=100)
    assert hit["collision_frequency"] == 1.0 and hit["per_obstacle"]["/World/Obstacles/Sphere"] == 1.0


def test_audit_matches_a_draw_by_draw_evaluation_of_an_obstacle_with_three_uncertain_parameters():
    """The audit (one matrix product per block of points, Obstacle.evaluate) against the obstacle
    polynomial evaluated draw by draw at every probe point: the same per-draw hits, on a ball of
    uncertain centre and radius that the arm passes under, so that some draws hit and some not."""
    from planner.loop.metrics import path_probe_points
    from scenes.distributions import parse_distribution
    from scenes.obstacle import UncertainObstacle
    from scenes.polynomial import parse_polynomial
    from scenes.robots import load_robot
    from scenes.scene import Scene

    robot = load_robot("panda")
    start = [0, -0.785398, 0, -2.356194, 0, 1.570796, 0.785398]
    q = np.array(start) + np.linspace(0.0, 1.0, 12)[:, None] * np.array([0.45, 0.3, 0, 0.4, 0, 0, 0])
    chain = robot.kinematic_chain()
    hand = chain.forward_numpy(q[6])[chain.link_index(robot.end_effector_link), :3, 3]
    pose = np.eye(4)
    pose[:3, 3] = hand + [0.0, 0.0, 0.35]  # above the arm mid-path
    ball = UncertainObstacle(
        name="/World/Obstacles/Ball",
        polynomial=parse_polynomial("(x - a)**2 + (y - b)**2 + z**2 - r**2", ("x", "y", "z", "a", "b", "r")),
        parameters=("a", "b", "r"),
        distributions=tuple(parse_distribution(d) for d in ("normal(0, 0.05)", "uniform(-0.1, 0.1)", "uniform(0.02, 0.12)")),
        local_to_world=pose,
    )  # fmt: skip
    scene = Scene(robot="panda", start=start, delta=0.1, goal_position=[0.6, 0.0, 0.4], goal_radius=0.05,
                  obstacles=[ball], max_planning_cycles=100, motion_noise="normal(0.2, 0.2)")  # fmt: skip
    audit = audit_collisions(scene, robot, q, draws=300, seed=4)
    w = ball.sample_parameters(np.random.default_rng(4), 300)
    points = path_probe_points(robot, q)
    local = ball.to_local(points)
    hits = [
        bool(np.any(ball.polynomial(np.concatenate([local, np.tile(d, (len(local), 1))], axis=1)) <= 0))
        for d in w
    ]
    assert 0.1 < np.mean(hits) < 0.9  # a fractional frequency: the comparison means something
    assert audit["collision_frequency"] == np.mean(hits) == audit["per_obstacle"]["/World/Obstacles/Ball"]


def _gate_scene():
    """Panda at its ready pose; an uncertain ball 0.22 m ahead of the hand; the goal 0.45 m ahead,
    straight behind the ball: the greedy (straight-line) motion is unsafe."""
    from scenes.distributions import parse_distribution
    from scenes.obstacle import UncertainObstacle
    from scenes.polynomial import parse_polynomial
    from scenes.scene import Scene

    pose = np.eye(4)
    pose[:3, 3] = [0.53, 0.0, 0.49]
    ball = UncertainObstacle(
        name="/World/Obstacles/Ball",
        polynomial=parse_polynomial("x**2 + y**2 + z**2 - w**2", ("x", "y", "z", "w")),
        parameters=("w",),
        distributions=(parse_distribution("uniform(0.05, 0.06)"),),
        local_to_world=pose,
    )
    return Scene(robot="panda", start=[0, -0.785398, 0, -2.356194, 0, 1.570796, 0.785398], delta=0.1,
                 goal_position=[0.76, 0.0, 0.49], goal_radius=0.05, obstacles=[ball], max_planning_cycles=100,
                 motion_noise="normal(0.2, 0.2)")  # fmt: skip


def _dense_ball(count: int, rng) -> np.ndarray:
    u = rng.normal(size=(count, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return np.concatenate([u, u * rng.uniform(0, 1, size=(count, 1)) ** (1 / 3)])


def test_gate_never_applies_an_uncertified_greedy_command():
    pytest.importorskip("planner.safety.certify")
    from planner.loop.park import hold_command

    scene = _gate_scene()
    cfg = ClosedLoopConfig(
        mppi=MPPIConfig(sample_count=64),
        collision=CollisionConfig(enabled=False),
        run=RunConfig(max_steps=40, audit_draws=20),
    )
    loop = ClosedLoop(scene, cfg)
    result = loop.run()
    a, out = result.arrays, result.outcome
    assert out["certification_failures"] > 0  # the greedy command was proposed and rejected
    assert a["certified"].all() and out["uncertified_commands"] == 0 and out["holds"] > 0
    assert set(a["applied"]) <= {"plan", "hold"} and out["holds"] == int(np.sum(a["applied"] == "hold"))
    # a hold is the backup policy toward the park committed before it: u = (park - q_t) / dt - E[w]
    parks = np.concatenate([a["q_observed"][:1], a["park"]])
    for t in np.nonzero(a["applied"] == "hold")[0]:
        expected, _ = hold_command(a["q_observed"][t], parks[t], cfg.mppi.dt, 0.2, None)
        np.testing.assert_allclose(a["u"][t], expected, atol=1e-4)
        np.testing.assert_array_equal(a["park"][t], parks[t])
    # Independent check of every applied plan command: dense points of the hold ellipsoids of the
    # park it committed (which contain the gate's inflated ellipsoids at the predicted next pose)
    # all lie in the Delta_o-safe set (Cantelli, NumPy).
    rng = np.random.default_rng(1)
    probe = _dense_ball(300, rng)
    delta_o = loop.budget.delta_o
    for t in np.nonzero(a["applied"] == "plan")[0]:
        q_next = a["q_observed"][t] + cfg.mppi.dt * a["u"][t]
        np.testing.assert_allclose(a["park"][t], q_next + cfg.mppi.dt * 0.2, atol=1e-5)
        centres, axes = loop.hold_model.at(a["park"][t], loop.gate.links).ellipsoids
        points = (centres[:, None] + np.einsum("eij,pj->epi", axes, probe)).reshape(-1, 3)
        assert scene.safe(points, delta_o).all(), f"step {t}: a certified ellipsoid leaves the safe set"
    # and the arm did not plough through the ball
    assert out["audit"]["collision_frequency"] == 0.0


def test_short_gated_run_on_sphere_radius_reaches_goal(sphere_scene):
    pytest.importorskip("planner.safety.certify")
    cfg = ClosedLoopConfig(mppi=MPPIConfig(sample_count=100), run=RunConfig(max_steps=80, audit_draws=50))
    result = ClosedLoop(sphere_scene, cfg).run()
    out = result.outcome
    assert out["success"], out
    assert out["certified_steps"] == out["steps"] and out["uncertified_commands"] == 0
    assert out["gate"] == "on" and not out["stalled"] and out["stopped"] is None
    assert out["risk"]["delta_o"] + out["risk"]["zbar"] * out["risk"]["delta_ell"] <= sphere_scene.delta


@pytest.mark.slow
def test_gated_run_on_franka_hearts_passes_between_the_hearts_to_the_goal(scenes_dir):
    """Issue 5 follow-up: the Panda reaches the goal behind the two hearts (N = 64, ~10-50 s here)."""
    pytest.importorskip("planner.safety.certify")
    import scenes

    scene = scenes.load(scenes_dir / "franka_hearts.usda")
    cfg = ClosedLoopConfig(mppi=MPPIConfig(sample_count=64), run=RunConfig(max_steps=120, audit_draws=100))
    result = ClosedLoop(scene, cfg).run()
    out, a = result.outcome, result.arrays
    assert out["success"], out
    assert out["uncertified_commands"] == 0 and out["audit"]["collision_frequency"] == 0.0
    assert np.all(a["certified"])
    # the end effector went between the hearts (|y| small where it crossed their x band), not around
    hearts_x = scene.obstacles[0].local_to_world[0, 3]
    crossing = np.argmin(np.abs(a["ee"][:, 0] - hearts_x))
    assert a["ee"][:, 0].max() >= hearts_x and abs(a["ee"][crossing, 1]) < 0.1


@pytest.mark.parametrize(
    "backend, mode",
    [("rmdesko", "declared"), ("rmdesko", "model"), ("lstm", "declared"), ("transformer", "declared")],
)
def test_gate_prediction_of_a_learned_backend(backend, mode, sphere_scene):
    """By default the gate certifies the nominal motion under the declared noise, not the learned
    model's prediction: neither its (uncalibrated) spread nor, for a deterministic model (LSTM,
    Transformer: no spread), its mean (the GPU Table II run of 2026-12-21 found 183-487 tube exits
    per 10 runs with those two when their mean was certified); ``model`` passes RM-DeSKO's mean
    and spread through."""
    cfg = ClosedLoopConfig(
        mppi=MPPIConfig(sample_count=16, horizon=5),
        dynamics=DynamicsConfig(backend=backend, gate_prediction=mode),
        run=RunConfig(max_steps=1),
    )
    loop = ClosedLoop(sphere_scene, cfg)
    state = torch.zeros(14)
    state[:7] = torch.tensor(sphere_scene.start, dtype=torch.float32)
    command = torch.full((7,), 0.1)
    q_next, spread = loop._predict(state, command)
    if mode == "declared":
        assert spread is None
        np.testing.assert_allclose(q_next, sphere_scene.start + cfg.mppi.dt * 0.1, atol=1e-6)
    else:
        assert spread is not None and spread.shape == (7,) and np.all(spread > 0)


def test_bad_gate_prediction_is_refused():
    with pytest.raises(
        InputError, match=r"dynamics.gate_prediction = 'guess': expected one of declared, model"
    ):
        DynamicsConfig(gate_prediction="guess")


def test_deterministic_learned_backend_stays_in_its_tube(sphere_scene):
    """Closed loop with the LSTM backend (no spread): the observed state stays inside the hold set
    the gate certified (a tube exit has probability <= Delta_ell per step, ~1e-4 here), where
    certifying the model's mean instead left it on most steps."""
    cfg = ClosedLoopConfig(
        mppi=MPPIConfig(sample_count=32, horizon=5),
        dynamics=DynamicsConfig(backend="lstm"),
        run=RunConfig(max_steps=25, audit_draws=0),
    )
    out = ClosedLoop(sphere_scene, cfg).run().outcome
    assert out["steps"] >= 10 and out["uncertified_commands"] == 0, out
    assert out["tube_exits"] == 0, out


def test_newton_rollouts_certify_the_simulated_robots_motion(sphere_scene):
    """With Newton rollouts and the (default) integrator robot the gate certifies q + dt u, the
    robot's nominal step, not Newton's velocity-drive response (which lags it: the H100 Table II
    run of 2026-12-21 had 3 tube exits in 28 steps that way); the observed state stays in its
    certified hold set."""
    cfg = ClosedLoopConfig(
        mppi=MPPIConfig(sample_count=16, horizon=4),
        dynamics=DynamicsConfig(backend="newton"),
        run=RunConfig(max_steps=12, audit_draws=0),
    )
    loop = ClosedLoop(sphere_scene, cfg)
    state = torch.zeros(14)
    state[:7] = torch.tensor(sphere_scene.start, dtype=torch.float32)
    command = torch.full((7,), 0.3)
    q_next, spread = loop._predict(state, command)
    assert spread is None
    np.testing.assert_allclose(q_next, sphere_scene.start + cfg.mppi.dt * 0.3, atol=1e-6)
    newton_q = loop.rollout.predict(state, command)[0][:7].double().numpy()
    assert np.abs(newton_q - q_next).max() > 1e-4  # the two models differ: the test can tell them apart
    out = loop.run().outcome
    assert out["uncertified_commands"] == 0 and out["tube_exits"] == 0, out


def test_observation_noise_with_the_gate_on_is_refused_with_the_reason(sphere_scene):
    """The certificates assume the planner sees the true q; observation noise made them miss the
    arm (tube exits on half the steps), so the combination is refused, naming the way to simulate
    it (the gate-off ablation), and "none" still means no noise."""
    from planner.dynamics.simulation import SimulationConfig

    def config(noise, gate=True):
        return ClosedLoopConfig(
            mppi=MPPIConfig(sample_count=8, horizon=3), gate=GateConfig(enabled=gate),
            run=RunConfig(max_steps=2, audit_draws=0, simulation=SimulationConfig(observation_noise=noise)),
        )  # fmt: skip

    with pytest.raises(
        InputError, match=r"observation noise 'normal\(0, 0.005\)' with the safety gate on.*--no-gate"
    ):
        ClosedLoop(sphere_scene, config("normal(0, 0.005)"))
    ClosedLoop(sphere_scene, config("none"))
    out = ClosedLoop(sphere_scene, config("normal(0, 0.005)", gate=False)).run().outcome
    assert out["gate"] != "on"


def test_a_contact_buffer_that_fills_grows_between_steps(scenes_dir):
    """Newton's contact term with one contact per state against a box around the start's hand
    (every sample touches it) fills its buffer; the loop doubles it after each step's optimisation
    (1 -> 2 -> 4 -> 8 here) and counts it; the gate certifies every command as ever."""
    import trimesh

    import scenes
    from planner.costs.contact import NewtonContactCost

    scene = scenes.load(scenes_dir / "franka_hearts.usda")
    cfg = ClosedLoopConfig(
        mppi=MPPIConfig(sample_count=16, horizon=4), run=RunConfig(max_steps=3, audit_draws=20)
    )
    robot = ClosedLoop(scene, cfg).robot
    chain = robot.kinematic_chain()
    hand = chain.forward_numpy(np.asarray(scene.start)[None])[
        0, chain.link_index(robot.end_effector_link), :3, 3
    ]
    box = trimesh.creation.box(extents=[0.3, 0.3, 0.3])
    box.apply_translation(hand)
    contact = NewtonContactCost(robot, [(np.asarray(box.vertices), np.asarray(box.faces))], sample_count=16,
                                horizon=4, device="cpu", contacts_per_state=1)  # fmt: skip
    out = ClosedLoop(scene, cfg, contact=contact).run().outcome
    assert out["steps"] == 3 and out["uncertified_commands"] == 0
    assert out["contact_buffer_growths"] == 3 and contact.contact.contacts_per_state == 8


@pytest.mark.parametrize("graph", [False, True], ids=["direct", "graph"])
def test_speculation_adopts_plans_and_every_command_stays_certified(scenes_dir, device, graph):
    """RunConfig.speculate (planner/loop/speculate.py): on franka_hearts' first through-obstacles
    task (rejections and holds) the next step's plan, optimised from the predicted state while
    the gate works, is adopted on clean steps and dropped after a rejection or a hold; every
    applied command is certified and the audit stays within Delta. With MPPIConfig.graph on CUDA
    too (the loop's stream then runs behind the host: the spare must not read memory the loop
    has reused, which once gave NaN plans)."""
    import scenes
    from planner.loop.tasks import generate_tasks

    if graph and not device.startswith("cuda"):
        pytest.skip("MPPIConfig.graph captures on CUDA only")
    scene = scenes.load(scenes_dir / "franka_hearts.usda")
    task = generate_tasks(scene, 1, seed=0, through_obstacles=True, max_draws=200_000)[0]
    cfg = ClosedLoopConfig(mppi=MPPIConfig(sample_count=48, graph=graph), collision=CollisionConfig(term="risk"),
                           run=RunConfig(max_steps=40, audit_draws=100, speculate=True))  # fmt: skip
    result = ClosedLoop(scene, cfg, device=device, start=task.start, goal=task.goal_position).run()
    out = result.outcome
    assert out["uncertified_commands"] == 0 and np.all(result.arrays["certified"])
    assert out["audit"]["collision_frequency"] <= scene.delta
    assert 0 < out["speculated_steps"] < out["steps"] and out["holds"] > 0, out


@pytest.mark.parametrize("backend", ["rmdesko", "transformer", "lstm"])
def test_speculation_with_learned_rollouts(scenes_dir, device, backend):
    """The spare MPPI with a learned rollout (its own model copy): plans are adopted, every
    command is certified. On CUDA with the device's defaults, MPPI's iteration is a CUDA graph too
    (the combination the experiment grids run there)."""
    import scenes

    scene = scenes.load(scenes_dir / "franka_hearts.usda")
    cfg = ClosedLoopConfig(mppi=MPPIConfig(sample_count=16, horizon=6), dynamics=DynamicsConfig(backend=backend),
                           collision=CollisionConfig(term="risk"),
                           run=RunConfig(max_steps=8, audit_draws=0, speculate=True))  # fmt: skip
    loop = ClosedLoop(scene, cfg, device=device)
    result = loop.run()
    out = result.outcome
    assert out["steps"] == 8 and out["uncertified_commands"] == 0 and np.all(result.arrays["certified"])
    assert out["speculated_steps"] > 0 and torch.isfinite(loop.mppi.mean).all()
    assert loop.speculation.spare.rollout is not loop.mppi.rollout


def test_graph_and_speculation_default_to_on_for_cuda_only(sphere_scene, device):
    """Unset, MPPIConfig.graph and RunConfig.speculate follow the device: on for CUDA (validated
    on an H100: the same through-obstacles outcomes, docs/benchmarks.md), off on the CPU; a custom
    collision term gives no spare unless asked for; set either way, they are what was set."""
    run = RunConfig()
    assert run.speculate is None and MPPIConfig().graph is None
    assert (
        run.speculates("cuda:0", True)
        and not run.speculates("cpu", True)
        and not run.speculates("cuda:0", False)
    )
    assert RunConfig(speculate=True).speculates("cpu", True) and not RunConfig(speculate=False).speculates(
        "cuda:0", True
    )
    cfg = ClosedLoopConfig(mppi=MPPIConfig(sample_count=16, horizon=4), collision=CollisionConfig(term="risk"),
                           run=RunConfig(max_steps=2, audit_draws=0))  # fmt: skip
    loop = ClosedLoop(sphere_scene, cfg, device=device)
    cuda = device.startswith("cuda")
    assert (loop.speculation is not None) == cuda and loop.mppi._captured.enabled == cuda
    off = ClosedLoopConfig(mppi=MPPIConfig(sample_count=16, horizon=4, graph=False), collision=CollisionConfig(term="risk"),
                           run=RunConfig(max_steps=2, audit_draws=0, speculate=False))  # fmt: skip
    loop = ClosedLoop(sphere_scene, off, device=device)
    assert loop.speculation is None and not loop.mppi._captured.enabled


def test_speculation_spare_draws_its_own_sample_sets(sphere_scene):
    """The spare MPPI samples from its own stream: its first sample sets differ from the loop's
    (with the loop's seed they were the same sets, so consecutive steps' plans shared one)."""
    cfg = ClosedLoopConfig(mppi=MPPIConfig(sample_count=16, seed=3), collision=CollisionConfig(term="risk"),
                           run=RunConfig(max_steps=2, audit_draws=0, speculate=True))  # fmt: skip
    loop = ClosedLoop(sphere_scene, cfg)
    main, spare = loop.mppi.sampler, loop.speculation.spare.sampler
    for _ in range(3):
        one, two = main.draw_noise().clone(), spare.draw_noise().clone()
        assert not torch.allclose(one[2:], two[2:])
    assert loop.speculation.spare.config.seed != loop.mppi.config.seed


def test_speculation_with_a_custom_collision_term_is_refused(sphere_scene):
    cfg = ClosedLoopConfig(mppi=MPPIConfig(sample_count=16), run=RunConfig(speculate=True))
    with pytest.raises(InputError, match="run.speculate"):
        ClosedLoop(sphere_scene, cfg, contact=lambda states: states[..., 0] * 0.0)
    with pytest.raises(InputError, match="run.speculate"):
        RunConfig(speculate="yes")

"""The command choice (planner/loop/): every applied command is certified, hold sets hold, a start
that cannot be held is refused, and the ablation says it is unsafe."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.stats import chi2

from planner.errors import InputError
from planner.loop.closed_loop import ClosedLoop
from planner.loop.config import ClosedLoopConfig, CollisionConfig, DynamicsConfig, GateConfig, RunConfig
from planner.loop.park import HoldModel, hold_command
from planner.loop.select import SelectConfig, StartNotHoldable
from planner.mpc.mppi import MPPIConfig

pytest.importorskip("planner.safety.certify")

READY = [0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398]


def _ball_scene(centres, radii, noise: str, goal, delta: float = 0.1, zbar: int = 100):
    """Panda at its ready pose among uncertain balls o = |p|^2 - w^2, w ~ uniform(r, 1.2 r)."""
    from scenes.distributions import parse_distribution
    from scenes.obstacle import UncertainObstacle
    from scenes.polynomial import parse_polynomial
    from scenes.scene import Scene

    obstacles = []
    for i, (centre, radius) in enumerate(zip(centres, radii)):
        pose = np.eye(4)
        pose[:3, 3] = centre
        obstacles.append(UncertainObstacle(
            name=f"/World/Obstacles/Ball{i}",
            polynomial=parse_polynomial("x**2 + y**2 + z**2 - w**2", ("x", "y", "z", "w")),
            parameters=("w",),
            distributions=(parse_distribution(f"uniform({radius}, {1.2 * radius})"),),
            local_to_world=pose,
        ))  # fmt: skip
    return Scene(robot="panda", start=READY, delta=delta, goal_position=list(goal), goal_radius=0.05,
                 obstacles=obstacles, max_planning_cycles=zbar, motion_noise=noise)  # fmt: skip


def _random_scene(rng):
    """One or two balls between the ready pose's hand (0.31, 0, 0.49) and a goal ahead of it,
    close enough to the straight path that greedy commands get rejected, random motion noise."""
    hand = np.array([0.31, 0.0, 0.49])
    goal = hand + np.array([rng.uniform(0.4, 0.5), rng.uniform(-0.1, 0.1), rng.uniform(-0.08, 0.08)])
    heading = (goal - hand) / np.linalg.norm(goal - hand)
    count = int(rng.integers(1, 3))
    centres = [hand + rng.uniform(0.2, 0.28) * heading + rng.normal(0.0, 0.02, 3) for _ in range(count)]
    radii = rng.uniform(0.04, 0.06, count)
    noise = (
        f"normal({rng.uniform(0.0, 0.25):.3f}, {rng.uniform(0.05, 0.25):.3f})"
        if rng.uniform() < 0.7
        else f"uniform({rng.uniform(-0.2, 0.0):.3f}, {rng.uniform(0.1, 0.4):.3f})"
    )
    return _ball_scene(centres, radii, noise, goal)


def _dense_ball(count: int, rng) -> np.ndarray:
    u = rng.normal(size=(count, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return np.concatenate([u, u * rng.uniform(0, 1, size=(count, 1)) ** (1 / 3)])


def _hold_radius(loop, std: float, margin: float = 0.0) -> np.ndarray:
    """R_e of the hold ellipsoids from the definition, written out again (planner/loop/park.py),
    for the set of radius (1 + margin) r."""
    from planner.safety.link_ellipsoids import joint_reach

    rho, nq = joint_reach(loop.robot), loop.robot.nq
    sigma = loop.config.mppi.dt * std
    if sigma == 0:
        scale = 0.0
    elif loop.motion.gaussian:
        scale = math.sqrt(chi2.ppf(1 - loop.budget.delta_ell, nq))
    else:
        scale = math.sqrt(nq / loop.budget.delta_ell)
    return (1 + margin) * scale * sigma * np.sqrt(
        (rho**2).sum(1)
    ) + loop.config.gate.hold_tolerance * rho.sum(1)


def _in_hold_set(q, park, loop, margin: float = 0.0) -> bool:
    """q in S(park): sum_j (max(|q_j - p_j| - eps, 0) / (dt s))^2 <= r^2 (own arithmetic); with a
    margin, in the set of radius (1 + margin) r that the park's certificate covers."""
    eps, sigma = loop.config.gate.hold_tolerance, loop.config.mppi.dt * loop.motion.std
    d = np.maximum(np.abs(q - park) - eps, 0.0)
    if sigma == 0:
        return not np.any(d > 0)
    r2 = (
        chi2.ppf(1 - loop.budget.delta_ell, len(q))
        if loop.motion.gaussian
        else len(q) / loop.budget.delta_ell
    )
    return float(np.sum((d / sigma) ** 2)) <= r2 * (1 + margin) ** 2


def _recertify(loop, scene, result, rng) -> int:
    """Independent re-certification of every applied command of a run: a fresh certifier on the
    hold ellipsoids of each park (recomputed here from the definition) and on each plan step's
    swept motion, plus a NumPy Cantelli check of dense points of those ellipsoids and of the links
    along the step. Returns the number of commands checked."""
    from planner.safety.adapter import scene_certifier
    from planner.safety.link_ellipsoids import inflate_axes

    a, dt = result.arrays, loop.config.mppi.dt
    mean, std = loop.motion.mean, loop.motion.std
    fresh = scene_certifier(scene, use_sos=False)
    delta_o = loop.budget.delta_o
    margin = loop.config.gate.hold_margin
    radius = _hold_radius(loop, std, margin)
    probe = _dense_ball(100, rng)
    links = loop.gate.links
    certified_parks: dict[bytes, bool] = {}

    def park_is_certified(park: np.ndarray) -> bool:
        key = park.tobytes()
        if key not in certified_parks:
            centres, axes = links.nominal(park)
            axes = inflate_axes(axes, radius)
            verdicts = fresh(centres, axes, None, delta_o)
            points = (centres[:, None] + np.einsum("eij,pj->epi", axes, probe)).reshape(-1, 3)
            certified_parks[key] = all(v == "certified" for v in verdicts) and bool(
                scene.safe(points, delta_o).all()
            )
        return certified_parks[key]

    parks = np.concatenate([a["q_observed"][:1], a["park"]])
    assert park_is_certified(parks[0]), "the start park is not certified for holding"
    for t, kind in enumerate(a["applied"]):
        q_t, u, park = a["q_observed"][t], a["u"][t], a["park"][t]
        assert a["certified"][t], f"step {t}: an uncertified command was applied"
        if kind == "hold" and _in_hold_set(q_t, parks[t], loop, margin):
            expected, _ = hold_command(q_t, parks[t], dt, mean, None)
            np.testing.assert_allclose(u, expected, atol=1e-4, err_msg=f"step {t}: not the hold command")
            np.testing.assert_array_equal(park, parks[t])
        else:  # a plan step (or a hold step from outside the hold set): certified step into S(park)
            np.testing.assert_allclose(park, q_t + dt * (u + mean), atol=1e-5, err_msg=f"step {t}: park")
            centres0, axes0 = links.nominal(q_t)
            centres1, axes1 = links.nominal(park)
            # the gate inflates the start pose like the step's end, without the eps of the hold set
            start = (
                centres0,
                inflate_axes(
                    axes0, _hold_radius(loop, std) - loop.config.gate.hold_tolerance * links.reach.sum(1)
                ),
            )
            verdicts = fresh(centres1, inflate_axes(axes1, radius), start, delta_o)
            assert all(v == "certified" for v in verdicts), f"step {t}: the swept step is not certified"
            # the links along the nominal step and at landing points in S(park) are in the safe set
            path = q_t + np.linspace(0, 1, 5)[:, None] * (park - q_t)
            c, L = links.nominal(path)
            points = (c[..., None, :] + np.einsum("teij,pj->tepi", L, probe[:20])).reshape(-1, 3)
            assert scene.safe(points, delta_o).all(), f"step {t}: the links along the step leave the safe set"
        assert park_is_certified(park), f"step {t}: the park is not certified for holding"
    return len(a["applied"])


def _property_runs(runs: int, steps: int, seed: int, margin: float = 0.0) -> tuple[int, int]:
    """``runs`` closed loops of ``steps`` steps on random scenes (N = 32, H = 8, integrator): random
    balls across the straight path, random normal/uniform motion noise, mostly without MPPI's
    collision term so that greedy commands run into the gate and the arm holds. Every applied
    command is re-certified independently (``_recertify``). Returns (commands checked, holds)."""
    rng = np.random.default_rng(seed)
    checked = holds = trial = 0
    while trial < runs:
        scene = _random_scene(rng)
        cfg = ClosedLoopConfig(
            mppi=MPPIConfig(sample_count=32, horizon=8, temperature=0.05, init_std=0.8),
            collision=CollisionConfig(enabled=trial % 3 == 2, risk_probe_points=7),
            select=SelectConfig(max_reoptimizations=1, alternatives=2),
            run=RunConfig(max_steps=steps, audit_draws=100),
            gate=GateConfig(hold_margin=margin),
        ).seeded(trial)
        loop = ClosedLoop(scene, cfg)
        try:
            result = loop.run()
        except StartNotHoldable:  # a ball drawn against the start: refused, as it must be
            continue
        trial += 1
        out = result.outcome
        assert out["uncertified_commands"] == 0 and out["stopped"] is None, out
        assert out["audit"]["collision_frequency"] <= scene.delta
        checked += _recertify(loop, scene, result, rng)
        holds += out["holds"]
    return checked, holds


def test_every_applied_command_is_certified_over_random_scenes_seeds_and_noise():
    """Property test, 6 runs x 30 steps (~40 s of CPU here)."""
    checked, holds = _property_runs(6, 30, 20261216)
    assert checked >= 120 and holds > 0  # the scenes did make the arm hold


def test_every_applied_command_is_certified_with_a_hold_margin():
    """The same property with hold margin 0.5 (every park certified for the set of radius 1.5 r;
    a hold from outside S(park) but inside that set goes by the park's certificate): 3 runs x 30
    steps, re-certified with the margin's radius written out again."""
    checked, holds = _property_runs(3, 30, 20261224, margin=0.5)
    assert checked >= 60 and holds > 0


@pytest.mark.slow
def test_every_applied_command_is_certified_over_thousands_of_steps():
    """The property test at issue 11's scale: 40 runs x 60 steps on other random scenes (2026-12-22:
    2,317 applied commands re-certified, 1,119 of them holds; ~3 min of CPU)."""
    checked, holds = _property_runs(40, 60, 20261222)
    assert checked >= 1500 and holds > 0


@pytest.mark.parametrize("margin", [0.0, 0.5])
def test_hold_ellipsoids_contain_the_links_everywhere_in_the_hold_set(rng, margin):
    """Configurations sampled on and near the boundary of S(park) (plus the eps box), of radius
    (1 + margin) r with a hold margin: every hull vertex of every link lies in its hold ellipsoid;
    beyond r they are tube exits (not in S(park)) that the margin's set covers."""
    from planner.safety.link_ellipsoids import LinkEllipsoids, contains, joint_reach
    from scenes.robots import load_robot

    robot = load_robot("panda")
    links = LinkEllipsoids(robot)
    model = HoldModel(0.02, 0.1, 0.2, 1e-3, "gaussian", robot.nq, joint_reach(robot), margin=margin)
    park = np.array(READY)
    hold = model.at(park, links)
    chain = robot.kinematic_chain()
    hulls = [robot.ellipsoid_hull_vertices(name) for name in links.links]
    direction = rng.normal(size=(400, robot.nq))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    q = park + (1 + margin) * model.sigma * model.scale * direction * rng.uniform(0.9, 1.0, (400, 1))
    q += model.tolerance * rng.choice([-1.0, 1.0], size=q.shape)
    assert all(hold.covers(x) for x in q)
    assert all(hold.contains(x) for x in q) == (margin == 0)
    poses = chain.forward_numpy(q)
    for e, name in enumerate(links.links):
        T = poses[:, chain.link_index(name)]
        world = np.einsum("sij,vj->svi", T[:, :3, :3], hulls[e]) + T[:, None, :3, 3]
        assert contains(hold.centres[e], hold.axes[e], world.reshape(-1, 3)).all(), name


@pytest.mark.parametrize("noise", ["normal(0.2, 0.2)", "uniform(-0.1, 0.3)"])
def test_one_hold_step_stays_in_the_hold_set_with_probability_at_least_1_minus_delta_ell(noise):
    """Monte Carlo through the simulator: from points sampled in S(park), one hold step under the
    sampled motion noise lands in S(park) with frequency >= 1 - Delta_ell (Delta_ell = 0.02 here
    to make the frequency measurable; exact for normal noise, Markov-conservative otherwise)."""
    from planner.dynamics.simulation import ArmSimulation, SimulationConfig
    from planner.safety.gate import MotionUncertainty
    from planner.safety.link_ellipsoids import LinkEllipsoids, joint_reach
    from scenes.robots import load_robot

    robot = load_robot("panda")
    motion = MotionUncertainty.from_text(noise)
    delta_ell, dt, count = 0.02, 0.02, 40_000
    model = HoldModel(
        dt, motion.mean, motion.std, delta_ell, motion.distribution, robot.nq, joint_reach(robot)
    )
    park = np.array(READY)
    hold = model.at(park, LinkEllipsoids(robot))
    rng = np.random.default_rng(7)
    # start points: uniform in the ellipsoid S(park) (direction x radius^(1/nq))
    direction = rng.normal(size=(count, robot.nq))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    start = park + model.sigma * model.scale * direction * rng.uniform(0, 1, (count, 1)) ** (1 / robot.nq)
    assert all(hold.contains(x) for x in start[:200])
    sim = ArmSimulation(robot.nq, count, SimulationConfig(dt=dt, motion_noise=noise, seed=3), robot=robot)
    sim.reset(start)
    u = np.array([hold_command(x, park, dt, motion.mean, robot.velocity_limits)[0] for x in start])
    sim.step(u)
    landed = sim.q.double().numpy()
    inside = np.mean([hold.contains(x) for x in landed])
    # one-sided binomial margin of 4 standard deviations around the bound
    assert inside >= 1 - delta_ell - 4 * math.sqrt(delta_ell * (1 - delta_ell) / count), inside
    if motion.gaussian:  # chi-square radius: the bound is attained, so the test has teeth
        assert inside <= 1 - delta_ell + 4 * math.sqrt(delta_ell * (1 - delta_ell) / count), inside


def test_a_plan_step_past_a_joint_limit_lands_in_the_clipped_park():
    """Monte Carlo through the simulator, which clips q to the limits: a command that would carry
    joint 4 past its upper limit lands at the limit; the park is clipped there too, so the landing
    points lie in its hold set with frequency >= 1 - Delta_ell (the unclipped park misses them:
    the test can tell the two apart). ClosedLoop builds its HoldModel with the limits."""
    from planner.dynamics.simulation import ArmSimulation, SimulationConfig
    from planner.safety.gate import MotionUncertainty
    from planner.safety.link_ellipsoids import LinkEllipsoids, joint_reach
    from scenes.robots import load_robot

    robot = load_robot("panda")
    noise, delta_ell, dt, count = "normal(0.2, 0.2)", 0.02, 0.02, 20_000
    motion = MotionUncertainty.from_text(noise)
    args = (dt, motion.mean, motion.std, delta_ell, motion.distribution, robot.nq, joint_reach(robot))
    clipped = HoldModel(*args, lower=np.asarray(robot.lower), upper=np.asarray(robot.upper))
    q = np.array(READY)
    q[3] = robot.upper[3] - 0.005
    u = np.zeros(robot.nq)
    u[3] = 1.5  # 0.03 rad in one step: 0.025 rad past the limit
    target = q + dt * (u + motion.mean)
    links = LinkEllipsoids(robot)
    hold, naive = clipped.at(target, links), HoldModel(*args).at(target, links)
    assert hold.park[3] == robot.upper[3] and naive.park[3] > robot.upper[3]
    sim = ArmSimulation(robot.nq, count, SimulationConfig(dt=dt, motion_noise=noise, seed=5), robot=robot)
    sim.reset(np.tile(q, (count, 1)))
    sim.step(np.tile(u, (count, 1)))
    landed = sim.q.double().numpy()
    inside = np.mean([hold.contains(x) for x in landed])
    assert inside >= 1 - delta_ell - 4 * math.sqrt(delta_ell * (1 - delta_ell) / count), inside
    assert np.mean([naive.contains(x) for x in landed]) < 0.01
    loop = ClosedLoop(_ball_scene([[0.5, 0.4, 0.3]], [0.05], noise, [0.4, 0.0, 0.5]),
                      ClosedLoopConfig(mppi=MPPIConfig(sample_count=8, horizon=3)))  # fmt: skip
    np.testing.assert_array_equal(loop.hold_model.upper, robot.upper)


def test_a_start_that_cannot_be_held_is_refused_naming_the_obstacle_and_margin():
    hand = np.array([0.31, 0.0, 0.49])  # the ready pose's hand: the ball grazes it
    scene = _ball_scene([hand + [0.08, 0.0, 0.0]], [0.05], "normal(0.2, 0.2)", hand + [0.4, 0, 0])
    loop = ClosedLoop(
        scene, ClosedLoopConfig(mppi=MPPIConfig(sample_count=16, horizon=4), run=RunConfig(max_steps=5))
    )
    with pytest.raises(StartNotHoldable, match=r"/World/Obstacles/Ball0 is unsafe \(risk up to [0-9.e+-]+ > Delta_o") as error:
        loop.run()
    assert isinstance(error.value, InputError) and "\n" not in str(error.value)


def test_bad_recovery_is_refused():
    with pytest.raises(InputError, match="recovery 'brake'"):
        SelectConfig(recovery="brake")


@pytest.mark.slow
@pytest.mark.parametrize("dynamics", ["integrator", "rmdesko"])
def test_wedge_case_of_docs_benchmarks_ends_without_uncertified_commands(scenes_dir, dynamics):
    """docs/benchmarks.md's wedge: franka_hearts, the first --through-obstacles task (seed 0),
    N = 100, 150 steps. Before the park invariant: 103 of 113 fallbacks uncertified (integrator)
    and, with RM-DeSKO, the audit found the path inside a heart in every draw. Minutes on a CPU."""
    if dynamics != "integrator":
        pytest.importorskip("planner.dynamics.learned")
    import scenes
    from planner.loop.tasks import generate_tasks

    scene = scenes.load(scenes_dir / "franka_hearts.usda")
    task = generate_tasks(scene, 1, seed=0, through_obstacles=True, max_draws=200_000)[0]
    cfg = ClosedLoopConfig(
        mppi=MPPIConfig(sample_count=100),
        dynamics=DynamicsConfig(backend=dynamics),
        run=RunConfig(max_steps=150, audit_draws=200),
    )
    result = ClosedLoop(scene, cfg, start=task.start, goal=task.goal_position).run()
    out = result.outcome
    assert out["uncertified_commands"] == 0 and result.arrays["certified"].all(), out
    assert out["audit"]["collision_frequency"] <= scene.delta, out


def test_a_tube_exit_reparks_where_the_arm_is_and_stops_when_nothing_can_be_certified():
    """The selector driven directly: the observed state jumps out of the park's hold set (a noise
    outlier). Near the start it certifies a new park there and goes on; with the hand inside the
    ball nothing is certified and it stops instead of moving."""
    import torch

    from planner.loop.select import DecisionKind

    hand = np.array([0.31, 0.0, 0.49])
    scene = _ball_scene([hand + [0.22, 0.0, 0.0]], [0.05], "normal(0.2, 0.2)", hand + [0.45, 0, 0])
    loop = ClosedLoop(
        scene,
        ClosedLoopConfig(
            mppi=MPPIConfig(sample_count=16, horizon=4), collision=CollisionConfig(enabled=False)
        ),
    )
    selector, start = loop.selector, np.array(READY)

    def select(q):
        state = torch.cat([torch.tensor(q, dtype=torch.float32), torch.zeros(7)])
        loop.mppi.optimize(state)
        return selector.select(state, q)

    selector.reset(start)
    jumped = start + np.array([0.05, 0, 0, 0, 0, 0, 0])  # 12 sigma of one step's noise
    assert not selector.hold.contains(jumped)
    decision = select(jumped)
    assert decision.tube_exit and decision.certified and selector.tube_exits == 1
    assert decision.kind in (DecisionKind.PLAN, DecisionKind.HOLD)
    # a configuration with the hand in the ball (crude IK by random search)
    chain, robot = loop.robot.kinematic_chain(), loop.robot
    ee = chain.link_index(robot.end_effector_link)
    rng = np.random.default_rng(0)
    qs = rng.uniform(robot.lower, robot.upper, size=(20000, 7))
    distance = np.linalg.norm(chain.forward_numpy(qs)[:, ee, :3, 3] - (hand + [0.22, 0.0, 0.0]), axis=1)
    inside = qs[np.argmin(distance)]
    assert distance.min() < 0.04
    decision = select(inside)
    assert decision.kind is DecisionKind.STOP and decision.command is None and not decision.certified
    assert decision.tube_exit and selector.tube_exits == 2 and "no certified command" in decision.reason
    assert "nor a step toward an earlier park" in decision.reason and selector.retreats == 0


def test_a_tube_exit_inside_the_margin_is_held_by_the_parks_certificate(rng):
    """Hold margin 0.5: the arm observed 1.3 r out of its park's landing set (a tube exit) is still
    in the set the park is certified for, so the hold command is applied on the park's
    certificate, without a new check; brute force: along straight joint paths from there to
    points of S(park) every hull vertex of every link lies in the park's hold ellipsoids. Without
    the margin the same state is not covered."""
    from planner.loop.select import DecisionKind
    from planner.safety.link_ellipsoids import contains
    from planner.timing import StageTimer

    hand = np.array([0.31, 0.0, 0.49])
    scene = _ball_scene([hand + [0.22, 0.0, 0.0]], [0.05], "normal(0.2, 0.2)", hand + [0.45, 0, 0])
    for margin in (0.5, 0.0):
        loop = ClosedLoop(scene, ClosedLoopConfig(mppi=MPPIConfig(sample_count=16, horizon=4),
                                                  collision=CollisionConfig(enabled=False),
                                                  gate=GateConfig(hold_margin=margin)))  # fmt: skip
        selector, start = loop.selector, np.array(READY)
        selector.reset(start)
        model = selector.model
        way = rng.normal(size=7)
        way /= np.linalg.norm(way)
        q = start + (model.tolerance + 1.3 * model.scale * model.sigma) * way
        assert not selector.hold.contains(q)
        assert selector.hold.covers(q) == (margin > 0)
        if margin == 0:
            break
        state = torch.cat([torch.tensor(q, dtype=torch.float32), torch.zeros(7)])
        decision = selector._hold(state, q, 0, True, selector.hold.covers(q), StageTimer())
        assert decision.kind is DecisionKind.HOLD and decision.certified
        assert decision.verdict is selector.hold_verdict and np.array_equal(decision.park, start)
        u, unclipped = hold_command(q, start, loop.mppi.config.dt, model.noise_mean, selector.velocity_limit)
        assert unclipped
        np.testing.assert_allclose(decision.command.double().numpy(), u, atol=1e-6)
        # brute force: straight paths from q to landing points of S(park), links in the hold ellipsoids
        links, chain, robot = loop.gate.links, loop.robot.kinematic_chain(), loop.robot
        hulls = [robot.ellipsoid_hull_vertices(name) for name in links.links]
        direction = rng.normal(size=(50, 7))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        landing = start + model.scale * model.sigma * direction * rng.uniform(0, 1, (50, 1))
        assert all(selector.hold.contains(x) for x in landing)
        path = (q + np.linspace(0, 1, 9)[:, None, None] * (landing - q)).reshape(-1, 7)
        poses = chain.forward_numpy(path)
        centres, axes = selector.hold.ellipsoids
        for e, name in enumerate(links.links):
            T = poses[:, chain.link_index(name)]
            world = np.einsum("sij,vj->svi", T[:, :3, :3], hulls[e]) + T[:, None, :3, 3]
            assert contains(centres[e], axes[e], world.reshape(-1, 3)).all(), name


def test_a_retreat_steps_toward_an_earlier_park_with_its_own_certificate():
    """``SelectConfig.retreat_before_stop``'s step: toward the latest earlier committed park other
    than the current one, certified (the swept step and the park it lands in) like any command:
    its hold set contains where the nominal step lands, and an independent certification of the
    same step agrees."""
    import torch

    from planner.timing import StageTimer

    hand = np.array([0.31, 0.0, 0.49])
    scene = _ball_scene([hand + [0.22, 0.0, 0.0]], [0.05], "normal(0.2, 0.2)", hand + [0.45, 0, 0])
    loop = ClosedLoop(
        scene,
        ClosedLoopConfig(
            mppi=MPPIConfig(sample_count=16, horizon=4), collision=CollisionConfig(enabled=False)
        ),
    )
    selector, start = loop.selector, np.array(READY)
    selector.reset(start)
    moved = start + np.array([0.0, 0.0, 0.0, 0.0, 0.04, 0.0, 0.0])
    later = selector.hold_set(moved)
    verdict = selector.certify_hold(later)
    assert verdict.certified
    selector._commit(later, verdict)  # the loop moved on: its park is now ``moved``
    q_now = start + np.array([0.0, 0.0, 0.0, 0.0, 0.02, 0.0, 0.0])
    state = torch.cat([torch.tensor(q_now, dtype=torch.float32), torch.zeros(7)])
    command, verdict, hold = selector._retreat(state, q_now, StageTimer())
    u, _ = hold_command(q_now, start, loop.mppi.config.dt, selector.model.noise_mean, selector.velocity_limit)
    np.testing.assert_allclose(command.double().numpy(), u, atol=1e-6)  # toward the start, not ``moved``
    assert verdict.certified and hold.contains(q_now + loop.mppi.config.dt * (u + selector.model.noise_mean))
    again, _ = selector.check_command(state, q_now, command, StageTimer())
    assert again.certified
    selector.parks.clear()
    selector.parks.append(later.park)  # no earlier park: nothing to retreat to
    assert selector._retreat(state, q_now, StageTimer()) is None


def test_detour_aims_beside_the_wedge_for_a_while_then_restores_the_goal():
    """After ``recover_after`` holds the goal term aims 0.2 m from the hand, across the goal line,
    for ``subgoal_steps`` control steps; then the task's goal is back."""
    hand = np.array([0.31, 0.0, 0.49])
    goal = hand + [0.45, 0, 0]
    scene = _ball_scene([hand + [0.22, 0.0, 0.0]], [0.05], "normal(0.2, 0.2)", goal)
    loop = ClosedLoop(
        scene,
        ClosedLoopConfig(mppi=MPPIConfig(sample_count=16, horizon=4), select=SelectConfig(recovery="detour")),
    )
    selector, start = loop.selector, np.array(READY)
    selector.reset(start)
    selector.hold_streak = selector.config.recover_after
    selector._recover(start)
    target = loop.cost.goal_position.double().numpy()
    ee = loop.fk(torch.tensor(start[None], dtype=torch.float32))[0][0].double().numpy()
    assert np.linalg.norm(target - ee) == pytest.approx(0.2, abs=1e-5)
    assert abs(np.dot(target - ee, goal - ee)) < 1e-5  # across the goal line
    for _ in range(selector.config.subgoal_steps):
        selector.begin_step()
    np.testing.assert_allclose(loop.cost.goal_position.double().numpy(), goal, atol=1e-6)


def test_a_stall_without_holding_weakens_the_collision_term_and_a_held_stall_detours():
    """The goal distance has not dropped by ``stall_progress`` over ``stall_steps`` steps: while
    every command is certified (no hold; without ``stall_configuration``'s IK target, which
    tests/test_ik_goal.py covers) the collision weight is multiplied by
    ``stall_collision_scale`` (the cost's contact term with it); while holding the recovery aims
    beside the wedge instead. Steps that make progress never count as a stall."""
    hand = np.array([0.31, 0.0, 0.49])
    goal = hand + [0.45, 0, 0]
    scene = _ball_scene([hand + [0.22, 0.0, 0.0]], [0.05], "normal(0.2, 0.2)", goal)
    select_config = SelectConfig(
        recovery="detour",
        stall_steps=5,
        stall_progress=0.02,
        stall_collision_scale=0.1,
        stall_configuration=False,
    )
    loop = ClosedLoop(
        scene, ClosedLoopConfig(mppi=MPPIConfig(sample_count=16, horizon=4), select=select_config)
    )
    selector, start = loop.selector, np.array(READY)
    chain = loop.robot.kinematic_chain()
    link = chain.link_index(loop.robot.end_effector_link)

    def toward(q, target, step):  # one pseudo-inverse IK step of ``step`` m toward target
        e = chain.forward_numpy(q)[link, :3, 3] - target
        jac = np.stack([(chain.forward_numpy(q + 1e-6 * np.eye(7)[j])[link, :3, 3]
                         - chain.forward_numpy(q)[link, :3, 3]) / 1e-6 for j in range(7)], 1)  # fmt: skip
        return q - np.linalg.pinv(jac) @ (step * e / np.linalg.norm(e))

    state = torch.cat([torch.tensor(start, dtype=torch.float32), torch.zeros(7)])
    near = start.copy()
    for _ in range(5):  # the hand 15 cm closer to the ball, where the collision term is on
        near = toward(near, hand + [0.22, 0.0, 0.0], 0.03)
    states = torch.cat([torch.tensor(near, dtype=torch.float32), torch.zeros(7)]).expand(16, 4, 14).clone()
    selector.reset(start)
    loop.mppi.optimize(state)
    for step in range(5):  # five observations: not yet a window of stall_steps steps
        selector.select(state, start)
        assert loop.cost.collision_scale == 1.0 and selector.stalls == 0, step
    loop.cost(states, torch.zeros(16, 4, 7))
    before = loop.cost.terms["contact"].clone()
    assert before.abs().sum() > 0
    selector.select(state, start)
    assert selector.stalls == 1 and loop.cost.collision_scale == pytest.approx(0.1)
    loop.cost(states, torch.zeros(16, 4, 7))
    torch.testing.assert_close(loop.cost.terms["contact"], 0.1 * before)
    # a held stall: the detour aims 0.2 m beside the hand, the collision weight stays
    selector.hold_streak = 1  # what a step after a hold sees before its own choice
    for _ in range(6):
        selector._watch_progress(start)
    assert selector.stalls == 2 and loop.cost.collision_scale == pytest.approx(0.1)
    ee = loop.fk(torch.tensor(start[None], dtype=torch.float32))[0][0].double().numpy()
    assert np.linalg.norm(loop.cost.goal_position.double().numpy() - ee) == pytest.approx(0.2, abs=1e-5)
    # progress toward the goal: no stall, whatever the window
    selector.reset(start)
    assert loop.cost.collision_scale == 1.0
    q = start.copy()
    for _ in range(12):
        q = toward(q, goal, 0.03)  # 3 cm closer per step
        selector.select(torch.cat([torch.tensor(q, dtype=torch.float32), torch.zeros(7)]), q)
    assert selector.stalls == 0 and loop.cost.collision_scale == 1.0


def test_bad_stall_settings_are_refused():
    with pytest.raises(InputError, match="stall_collision_scale"):
        SelectConfig(stall_collision_scale=0.0)
    with pytest.raises(InputError, match="stall_progress"):
        SelectConfig(stall_progress=-1.0)


def test_joints_too_slow_to_cancel_the_noise_mean_are_named():
    """A joint whose velocity limit does not exceed |E[w]| is clipped by the hold command even at
    the park (u = -E[w]), so no park can be held: plan refuses the start naming exactly those
    joints (the Panda's joints 1-4 at 2.175 rad/s against a mean of 2.4; 5-7 are at 2.61)."""
    from scenes.robots import load_robot

    hand = np.array([0.31, 0.0, 0.49])
    scene = _ball_scene([hand + [0.0, 0.6, 0.0]], [0.05], "normal(2.4, 0.1)", hand + [0.2, 0, 0])
    limits = np.asarray(load_robot(scene.robot).velocity_limits)
    names = load_robot(scene.robot).joint_names
    weak = [n for n, v in zip(names, limits) if v <= 2.4]
    assert 0 < len(weak) < len(names)  # the case has both kinds
    loop = ClosedLoop(
        scene, ClosedLoopConfig(mppi=MPPIConfig(sample_count=16, horizon=4), run=RunConfig(max_steps=5))
    )
    with pytest.raises(StartNotHoldable, match="velocity limit of") as error:
        loop.run()
    message = str(error.value)
    assert all(n in message for n in weak) and not any(n in message for n in names if n not in weak)
    assert not loop.selector.holdable(np.array(READY))


def test_plan_names_too_slow_joints_before_any_goal_warning(tmp_path, capsys):
    """`riskmppi plan` refused such a scene only after a goal search had warned that obstacles
    might keep the goal from being held (TIAGo's torso at 0.07 m/s against the default noise):
    the joints are now named first, and alone."""
    import scenes
    from planner.cli import main

    hand = np.array([0.31, 0.0, 0.49])
    path = tmp_path / "slow.usda"
    scenes.save(_ball_scene([hand + [0.0, 0.6, 0.0]], [0.05], "normal(2.4, 0.1)", hand + [0.2, 0, 0]), path)
    assert main(["plan", str(path), "--samples", "8", "--horizon", "4", "--steps", "2"]) == 2
    err = capsys.readouterr().err
    assert "velocity limit of panda_joint1" in err and "WARNING" not in err, err


def test_held_reoptimizations_shortens_the_cascade_only_after_a_hold():
    """SelectConfig.held_reoptimizations = 0: a step that follows a hold checks u* once (no
    re-optimisations; alternatives off here), the other steps up to 1 + max_reoptimizations
    times, and every applied command is still certified (random ball scenes where the arm holds,
    as in the property test above)."""
    rng = np.random.default_rng(20261216)
    calls, after_hold, other = [], [], []
    seen_hold = 0
    trial = 0
    while trial < 3:
        scene = _random_scene(rng)
        cfg = ClosedLoopConfig(
            mppi=MPPIConfig(sample_count=32, horizon=8, temperature=0.05, init_std=0.8),
            collision=CollisionConfig(enabled=False),
            select=SelectConfig(max_reoptimizations=3, alternatives=0, held_reoptimizations=0),
            run=RunConfig(max_steps=30, audit_draws=50),
        ).seeded(trial)
        loop = ClosedLoop(scene, cfg)
        selector = loop.selector
        check, select = selector.check_command, selector.select

        def counting_check(*args, _check=check, **kwargs):
            calls[-1] += 1
            return _check(*args, **kwargs)

        def counting_select(*args, _selector=selector, _select=select, **kwargs):
            streak = _selector.hold_streak
            calls.append(0)
            decision = _select(*args, **kwargs)
            (after_hold if streak > 0 else other).append(calls[-1])
            return decision

        selector.check_command, selector.select = counting_check, counting_select
        try:
            result = loop.run()
        except StartNotHoldable:
            continue
        trial += 1
        assert result.outcome["uncertified_commands"] == 0
        seen_hold += result.outcome["holds"]
    assert seen_hold > 0 and after_hold and max(after_hold) <= 1
    assert max(other) <= 4 and max(other) > 1  # the full cascade still runs when not held
    with pytest.raises(InputError, match="select.held_reoptimizations = -1"):
        SelectConfig(held_reoptimizations=-1)

"""Risk budget (Eq. (19)) and the gate's inflation of the predicted link ellipsoids."""

from __future__ import annotations

import numpy as np
import pytest

from planner.errors import InputError
from planner.safety.certify import CERTIFIED, Certifier
from planner.safety.gate import CertificationGate, MotionUncertainty, risk_budget


@pytest.mark.parametrize(
    "delta,zbar,share", [(0.1, 200, 0.5), (0.05, 1, 0.1), (0.3, 500, 0.9), (1e-3, 10**6, 0.5)]
)
def test_risk_budget_splits_delta(delta, zbar, share):
    budget = risk_budget(delta, zbar, share)
    assert budget.delta_o + budget.zbar * budget.delta_ell <= delta
    assert budget.total == pytest.approx(delta, rel=1e-9)
    assert budget.delta_o == pytest.approx((1 - share) * delta)
    assert budget.to_dict()["total"] <= delta


def test_risk_budget_rejects_bad_values():
    for args in ((0.0, 10), (1.0, 10), (0.1, 0), (0.1, 10, 1.0)):
        with pytest.raises(InputError):
            risk_budget(*args)


def test_motion_uncertainty_from_scene_text():
    m = MotionUncertainty.from_text("normal(0.2, 0.2)")
    assert (m.mean, m.std, m.gaussian) == (0.2, 0.2, True)
    u = MotionUncertainty.from_text("uniform(0, 0.4)")
    assert u.mean == pytest.approx(0.2) and u.std == pytest.approx(0.4 / np.sqrt(12)) and not u.gaussian
    assert MotionUncertainty.from_text(None).std == 0.0


def test_gate_ellipsoids_contain_the_noisy_next_links(rng):
    """Monte Carlo: under q' = q + dt (u + w), w ~ N(0.2, 0.2), every link ellipsoid point of the
    realised q' lies in the gate's inflated ellipsoids in >= 1 - Delta_ell of the draws."""
    from planner.safety.link_ellipsoids import LinkEllipsoids, contains
    from scenes.robots import load_robot

    robot = load_robot("panda")
    links = LinkEllipsoids(robot)
    budget = risk_budget(0.2, 10, 0.5)  # Delta_ell = 0.01: a checkable level
    gate = CertificationGate(links, None, budget, MotionUncertainty(0.2, 0.2, True), 0.05)
    q_now = np.array([0, -0.785398, 0, -2.356194, 0, 1.570796, 0.785398])
    u = rng.uniform(-0.5, 0.5, size=7)
    q_nominal = q_now + 0.05 * u
    centres, axes = gate.ellipsoids(q_nominal, None)
    draws = 2000
    q_true = q_nominal + 0.05 * rng.normal(0.2, 0.2, size=(draws, 7))
    true_centres, true_axes = links.nominal(q_true)  # (S, E, 3), (S, E, 3, 3)
    probe = np.concatenate([np.zeros((1, 3)), np.eye(3), -np.eye(3)])
    points = true_centres[..., None, :] + np.einsum("seij,pj->sepi", true_axes, probe)  # (S, E, P, 3)
    inside = np.stack([contains(centres[e], axes[e], points[:, e]) for e in range(len(centres))], axis=1)
    coverage = inside.all(axis=(1, 2)).mean()
    assert coverage >= 1 - budget.delta_ell - 3 * np.sqrt(budget.delta_ell / draws)


def test_refine_budget_only_trades_certificates_for_rejections(rng):
    """The loop's GateConfig.refine_budget: over moves near franka_hearts' hearts, the commands certified
    with a budget of 0 boxes are a subset of those with 250, which are a subset of those with 4000
    (a smaller budget never certifies more), and the refinement decides some checks."""
    import scenes
    from planner.safety.adapter import scene_certifier
    from planner.safety.link_ellipsoids import LinkEllipsoids
    from scenes.robots import load_robot

    scene = scenes.load("scenes/franka_hearts.usda")
    robot = load_robot(scene.robot)
    budget, motion = risk_budget(scene.delta, 400), MotionUncertainty.from_text(scene.motion_noise)
    links = LinkEllipsoids(robot)
    gates = {
        boxes: CertificationGate(
            links, scene_certifier(scene, use_sos=False, refine_budget=boxes), budget, motion, 0.02
        )
        for boxes in (0, 250, 4000)
    }
    certified = {boxes: [] for boxes in gates}
    for _ in range(40):
        q_now = scene.start + rng.normal(0.0, 0.25, robot.nq)
        q_next = q_now + 0.02 * rng.uniform(-1.0, 1.0, robot.nq)
        for boxes, gate in gates.items():
            certified[boxes].append(gate.check(q_now, q_next).certified)
    none, some, many = (np.array(certified[b]) for b in (0, 250, 4000))
    assert np.all(some[none]) and np.all(many[some])
    assert many.sum() > none.sum() and 0 < none.sum() < len(none)
    with pytest.raises(InputError, match="gate.refine_budget = -1"):
        from planner.loop.config import GateConfig

        GateConfig(refine_budget=-1)


def _first(verdicts) -> int | None:
    return next((i for i, v in enumerate(verdicts) if v.certified), None)


@pytest.mark.parametrize("use_sos", [False, True])
def test_check_many_certifies_what_one_at_a_time_checks_certify(rng, use_sos, monkeypatch):
    """CertificationGate.check_many (the command choice's batch of alternatives, issues 11 and
    16): over sets of candidate steps near franka_hearts' hearts, a candidate is certified in
    the batch exactly when check(q_now, None, end=...) on a fresh gate certifies it, up to the
    first certified one (``first=True``, what the choice takes) and for all of them with
    ``first=False``. The gate's certificates are the full certifier's: a reference that works
    out every (ellipsoid, obstacle) pair without the candidate shortcut (no SOS) certifies every
    pair the gate does, and rejects a candidate exactly when the gate does, with no more
    host refinements spent by the gate. The sets mix certified and rejected candidates."""
    import planner.safety.bound_stage as bound_stage
    import scenes
    from planner.safety.adapter import scene_certifier
    from planner.safety.certify import CertifyConfig
    from planner.safety.link_ellipsoids import LinkEllipsoids
    from scenes.robots import load_robot

    refinements = [0]
    original = bound_stage.refine_bound

    def counted(*args, **kwargs):
        refinements[0] += 1
        return original(*args, **kwargs)

    monkeypatch.setattr(bound_stage, "refine_bound", counted)
    scene = scenes.load("scenes/franka_hearts.usda")
    robot = load_robot(scene.robot)
    budget, motion = risk_budget(scene.delta, 400), MotionUncertainty.from_text(scene.motion_noise)
    links = LinkEllipsoids(robot)

    def gate():
        return CertificationGate(links, scene_certifier(scene, use_sos=use_sos), budget, motion, 0.02)

    batched, single = gate(), gate()
    reference = Certifier(scene.obstacles, budget.delta_o, capacity=64, config=CertifyConfig(use_sos=False))
    outcomes, spent = [], {"gate": 0, "reference": 0}
    for _ in range(4 if use_sos else 12):
        q_now = scene.start + rng.normal(0.0, 0.3, robot.nq)
        ends = [batched.ellipsoids(q_now + 0.02 * rng.uniform(-1.5, 1.5, robot.nq), None) for _ in range(4)]
        many = batched.check_many(q_now, ends)
        every = batched.check_many(q_now, ends, first=False)
        refinements[0] = 0
        alone = [single.check(q_now, None, end=end) for end in ends]
        spent["gate"] += refinements[0]
        assert [v.certified for v in every] == [v.certified for v in alone]
        first = _first(alone)
        assert _first(many) == first
        upto = len(ends) if first is None else first + 1
        assert [v.certified for v in many[:upto]] == [v.certified for v in alone[:upto]]
        outcomes += [v.certified for v in alone]
        if use_sos:
            continue
        start = batched._start_pose(q_now, None)
        for end, verdict in zip(ends, alone):
            refinements[0] = 0
            full = reference.certify_swept(start[0], start[1], end[0], end[1])
            spent["reference"] += refinements[0]
            assert verdict.certified == bool(np.all(full.verdict == CERTIFIED))
            gate_pairs = np.array([v == "certified" for v in verdict.verdicts]).reshape(full.verdict.shape)
            assert not np.any(gate_pairs & (full.verdict != CERTIFIED))
    assert 0 < sum(outcomes) < len(outcomes)
    if not use_sos:
        assert 0 < spent["gate"] < spent["reference"], spent


def test_refinement_on_a_device_gives_the_host_verdicts(device, rng, monkeypatch):
    """CertifyConfig.refine_device (kernels/refine.py): the refinement's searches in waves on a
    Warp device give the host's verdicts, margins to 1e-8, on swept arm motions near
    franka_hearts' hearts (degree 12); the device really searched, in waves of 3, and the batch
    mixes verdicts. (Its speed is measured by benchmarks/refine.py and benchmarks/plan.py.)"""
    import kernels.refine
    import scenes
    from planner.safety.certify import CertifyConfig
    from planner.safety.link_ellipsoids import LinkEllipsoids
    from scenes.robots import load_robot

    waves = []
    original = kernels.refine.WarpRefiner._wave

    def counted(self, checks):
        waves.append(len(checks))
        return original(self, checks)

    monkeypatch.setattr(kernels.refine.WarpRefiner, "_wave", counted)
    scene = scenes.load("scenes/franka_hearts.usda")
    robot = load_robot(scene.robot)
    budget, motion = risk_budget(scene.delta, 400), MotionUncertainty.from_text(scene.motion_noise)
    gate = CertificationGate(LinkEllipsoids(robot), None, budget, motion, 0.02)
    host, on_device = (
        Certifier(scene.obstacles, budget.delta_o, capacity=64, device=device,
                  config=CertifyConfig(use_sos=False, refine_device=where, refine_wave=3, refine_budget=1000))
        for where in (None, device)
    )  # fmt: skip
    verdicts = set()
    for _ in range(8):
        q_now = scene.start + rng.normal(0.0, 0.3, robot.nq)
        start = gate._start_pose(q_now, None)
        ends = [gate.ellipsoids(q_now + 0.02 * rng.uniform(-1.5, 1.5, robot.nq), None) for _ in range(4)]
        sweeps = (np.tile(start[0], (4, 1)), np.tile(start[1], (4, 1, 1)),
                  np.concatenate([e[0] for e in ends]), np.concatenate([e[1] for e in ends]))  # fmt: skip
        one, two = (c.certify_swept(*sweeps) for c in (host, on_device))
        np.testing.assert_array_equal(one.verdict, two.verdict)
        finite = np.isfinite(one.margin)
        np.testing.assert_allclose(one.margin[finite], two.margin[finite], rtol=1e-8, atol=1e-15)
        verdicts |= set(one.verdict.ravel().tolist())
    assert waves and max(waves) <= 3 and CERTIFIED in verdicts and len(verdicts) > 1


def test_a_run_with_the_device_search_is_the_host_run(monkeypatch):
    """GateConfig.refine_on_device: the closed loop on franka_hearts' first through-obstacles task
    (it wedges: the refinement certifies, finds witnesses and runs out of its 1000 boxes) takes the same
    decisions step for step with the searches on the host and in Warp (here the CPU device)."""
    import kernels.refine
    import scenes
    from planner.loop.closed_loop import ClosedLoop
    from planner.loop.config import ClosedLoopConfig, GateConfig, RunConfig
    from planner.loop.tasks import generate_tasks
    from planner.mpc.mppi import MPPIConfig

    waves = []
    original = kernels.refine.WarpRefiner._wave
    monkeypatch.setattr(
        kernels.refine.WarpRefiner, "_wave", lambda self, c: waves.append(len(c)) or original(self, c)
    )
    scene = scenes.load("scenes/franka_hearts.usda")
    task = generate_tasks(scene, 1, seed=0, through_obstacles=True, max_draws=200_000)[0]
    runs = []
    for on_device in (False, True):
        cfg = ClosedLoopConfig(mppi=MPPIConfig(sample_count=32), gate=GateConfig(refine_on_device=on_device, refine_budget=1000),
                               run=RunConfig(max_steps=20, audit_draws=0))  # fmt: skip
        runs.append(ClosedLoop(scene, cfg, start=task.start, goal=task.goal_position).run())
    host, device = runs
    for key in ("q_true", "u", "certified"):
        np.testing.assert_array_equal(host.arrays[key], device.arrays[key])
    assert host.outcome["holds"] == device.outcome["holds"] > 0 and waves

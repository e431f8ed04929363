"""The certification hierarchy: Monte Carlo audits, power, stage-wise soundness, swept tubes, CLI."""

from __future__ import annotations

import functools
import json
import math

import numpy as np
import pytest

import scenes
from planner.cli import main
from planner.errors import InputError
from planner.safety.certify import CERTIFIED, UNSAFE, Certifier, CertifyConfig, ellipsoid_shapes
from planner.safety.sos import SosConfig
from scenes.distributions import parse_distribution
from scenes.obstacle import UncertainObstacle
from scenes.polynomial import parse_polynomial


def ellipsoid_samples(rng, centre, shape, count: int) -> np.ndarray:
    u = rng.normal(size=(count, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    radius = rng.uniform(size=(count, 1)) ** (1 / 3)
    radius[: count // 3] = 1.0
    return centre + (u * radius) @ shape.T


def random_rotations(rng, count: int) -> np.ndarray:
    q = np.linalg.qr(rng.normal(size=(count, 3, 3)))[0]
    return q * np.sign(np.linalg.det(q))[:, None, None]


def random_scene(rng, count: int = 2) -> list[UncertainObstacle]:
    """Balls with uncertain radius and uncertain centre offset, at random poses."""
    obstacles = []
    for i in range(count):
        transform = np.eye(4)
        transform[:3, :3] = random_rotations(rng, 1)[0]
        transform[:3, 3] = rng.uniform(-0.4, 0.4, size=3)
        r0 = rng.uniform(0.08, 0.15)
        obstacles.append(
            UncertainObstacle(
                f"/World/Obstacles/Ball{i}",
                parse_polynomial("(x - a)**2 + y**2 + z**2 - r**2", ("x", "y", "z", "a", "r")),
                ("a", "r"),
                (parse_distribution("normal(0, 0.01)"), parse_distribution(f"uniform({r0}, {r0 * 1.2})")),
                local_to_world=transform,
            )
        )
    return obstacles


def assert_sound(result, certifier, centres, shapes, rng, count: int = 1500):
    """Every certified (ellipsoid, obstacle) pair: q >= 0 and P2 > 0 at dense samples."""
    for e, k in zip(*np.nonzero(result.verdict == CERTIFIED)):
        ob = certifier.obstacles[k]
        local = ob.to_local(ellipsoid_samples(rng, centres[e], shapes[e], count))
        assert ob.safety_polynomial(certifier.delta)(local).min() >= 0.0
        assert ob.mean_polynomial(local).min() > 0.0


def monte_carlo_audit(result, certifier, centres, shapes, rng, points: int = 60, draws: int = 4000):
    """Collision frequency <= Delta (+ 4 sigma) and Cantelli <= Delta at points of certified ellipsoids."""
    delta = certifier.delta
    tolerance = 4.0 * np.sqrt(delta * (1 - delta) / draws) + 1e-3
    audited = 0
    for e, k in zip(*np.nonzero(result.verdict == CERTIFIED)):
        ob = certifier.obstacles[k]
        pts = ellipsoid_samples(rng, centres[e], shapes[e], points)
        assert ob.collision_frequency(pts, rng, draws).max() <= delta + tolerance
        assert ob.risk(pts).max() <= delta + 1e-12
        audited += 1
    return audited


def test_random_scenes_monte_carlo_audit_and_power(device, rng):
    obstacles = random_scene(rng)
    delta = 0.1
    certifier = Certifier(obstacles, delta, capacity=64, device=device)
    count = 60
    centres = rng.uniform(-0.7, 0.7, size=(count, 3))
    shapes = ellipsoid_shapes(rng.uniform(0.03, 0.1, size=(count, 3)), random_rotations(rng, count))
    result = certifier.certify(centres, shapes)
    assert monte_carlo_audit(result, certifier, centres, shapes, rng) > 20
    assert_sound(result, certifier, centres, shapes, rng)
    # power: clearly safe ellipsoids (risk below Delta/2 at dense samples) are certified
    clearly_safe, overlapping = [], []
    for e in range(count):
        pts = ellipsoid_samples(rng, centres[e], shapes[e], 800)
        for k, ob in enumerate(obstacles):
            if ob.risk(pts).max() < delta / 2:
                clearly_safe.append(result.verdict[e, k] == CERTIFIED)
            if ob.mean_polynomial(ob.to_local(centres[e : e + 1]))[0] < 0:
                overlapping.append(result.verdict[e, k])
    assert len(clearly_safe) > 30 and np.mean(clearly_safe) >= 0.9
    assert all(v == UNSAFE for v in overlapping)


def test_overlapping_the_mean_is_never_certified(rng):
    obstacles = random_scene(rng, 1)
    certifier = Certifier(obstacles, 0.2)
    origin = obstacles[0].local_to_world[:3, 3]
    centres = origin + rng.normal(size=(5, 3)) * 0.03
    result = certifier.certify(centres, ellipsoid_shapes(np.full((5, 3), 0.05)))
    assert np.all(result.verdict == UNSAFE) and np.all(result.margin < 0)


def test_each_stage_alone_is_sound(rng):
    obstacles = random_scene(rng)
    centres = rng.uniform(-0.6, 0.6, size=(16, 3))
    shapes = ellipsoid_shapes(rng.uniform(0.03, 0.08, size=(16, 3)), random_rotations(rng, 16))
    for config in [CertifyConfig(use_sos=False), CertifyConfig(use_bounds=False)]:
        certifier = Certifier(obstacles, 0.1, config=config)
        result = certifier.certify(centres, shapes)
        stage = 1 if not config.use_sos else 2
        certified = result.verdict == CERTIFIED
        assert certified.sum() > 5 and np.all(result.stage[certified] == stage)
        assert np.all(result.margin[certified] > 0)
        assert_sound(result, certifier, centres, shapes, rng)


def test_forced_solver_failure_is_not_certified(rng):
    obstacles = random_scene(rng)
    config = CertifyConfig(use_bounds=False, sos=SosConfig(max_iters=2))
    certifier = Certifier(obstacles, 0.1, config=config)
    centres = rng.uniform(-0.6, 0.6, size=(8, 3))
    result = certifier.certify(centres, ellipsoid_shapes(np.full((8, 3), 0.04)))
    assert not np.any(result.verdict == CERTIFIED)
    assert all(s != "optimal" for s in result.sos_status.values())


def test_shipped_scenes_audit(device, rng, scenes_dir):
    for name, count in [("sphere_radius", 12), ("ur5e_rebar", 12), ("franka_hearts", 10)]:
        scene = scenes.load(scenes_dir / f"{name}.usda")
        certifier = Certifier(scene.obstacles, scene.delta, device=device)
        anchors = np.stack([o.local_to_world[:3, 3] for o in scene.obstacles])
        centres = anchors[rng.integers(0, len(anchors), size=count)] + rng.uniform(
            -0.35, 0.35, size=(count, 3)
        )
        shapes = ellipsoid_shapes(rng.uniform(0.04, 0.09, size=(count, 3)), random_rotations(rng, count))
        result = certifier.certify(centres, shapes)
        assert result.verdict.shape == (count, len(scene.obstacles))
        assert monte_carlo_audit(result, certifier, centres, shapes, rng, points=30, draws=2000) > 0, name
        assert_sound(result, certifier, centres, shapes, rng, count=800)


def test_swept_tubes(rng):
    scene = scenes.load(scenes.__path__[0] + "/sphere_radius.usda")
    certifier = Certifier(scene.obstacles, scene.delta)
    centre = scene.obstacles[0].local_to_world[:3, 3]
    shape = ellipsoid_shapes(np.array([[0.04, 0.05, 0.06]]))
    start = np.stack([centre + [0.0, -0.3, 0.0], centre + [-0.3, 0.0, 0.0]])
    end = np.stack([centre + [0.0, 0.3, 0.0], centre + [0.3, 0.0, 0.0]])
    starts = np.concatenate([start + [0.0, 0.0, 0.35], start])  # passes above / passes through
    ends = np.concatenate([end + [0.0, 0.0, 0.35], end])
    shapes = np.repeat(shape, 4, axis=0)
    result = certifier.certify_swept(starts, shapes, ends, shapes * 1.1)
    assert result.verdict[:2, 0].tolist() == [CERTIFIED, CERTIFIED]
    assert result.verdict[2:, 0].tolist() == [UNSAFE, UNSAFE]
    ob = scene.obstacles[0]
    for e in range(2):  # dense samples of the interpolated tube are safe
        for tau in np.linspace(0, 1, 21):
            c = (1 - tau) * starts[e] + tau * ends[e]
            s = (1 - tau) * shapes[e] + tau * shapes[e] * 1.1
            local = ob.to_local(ellipsoid_samples(rng, c, s, 300))
            assert ob.safety_polynomial(scene.delta)(local).min() >= 0


def test_bad_inputs_are_refused(rng):
    certifier = Certifier(random_scene(rng, 1), 0.1)
    with pytest.raises(InputError, match="centres"):
        certifier.certify(np.zeros((2, 2)), np.zeros((2, 3, 3)))
    with pytest.raises(InputError, match="finite"):
        certifier.certify(np.full((1, 3), np.nan), np.eye(3)[None])
    with pytest.raises(InputError, match="non-singular"):
        certifier.certify(np.zeros((1, 3)), np.zeros((1, 3, 3)))
    with pytest.raises(InputError, match="positive"):
        ellipsoid_shapes(np.array([[0.1, -0.1, 0.1]]))
    with pytest.raises(InputError, match="delta"):
        Certifier(random_scene(rng, 1), 1.5)


def test_cli_json_shape(capsys, scenes_dir):
    scene = str(scenes_dir / "sphere_radius.usda")
    code = main(
        [
            "certify",
            scene,
            "--ellipsoid",
            "0.56,0,0.9,0.05,0.05,0.05",
            "--ellipsoid",
            "0.56,0,0.62,0.05,0.05,0.05",
            "--json",
        ]
    )
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"delta", "seconds", "ellipsoids"} and out["delta"] == pytest.approx(0.1)
    first, second = out["ellipsoids"]
    assert set(first) == {"center", "radii", "certified", "obstacles"}
    assert first["certified"] is True and second["certified"] is False
    ob = first["obstacles"][0]
    assert set(ob) == {"name", "verdict", "stage", "margin", "sampled_max_risk"}
    assert ob["name"] == "/World/Obstacles/Sphere"
    assert ob["verdict"] == "certified" and ob["stage"] in ("bound", "sos") and ob["margin"] > 0
    assert second["obstacles"][0]["verdict"] == "unsafe" and second["obstacles"][0]["stage"] == "falsify"
    # the readable figure agrees with the verdicts: below Delta on the certified ellipsoid, above
    # it somewhere on the falsified one (the scene's own risk at the ellipsoid's centre, at least)
    sphere = scenes.load(scene).obstacles[0]
    assert 0 <= ob["sampled_max_risk"] <= out["delta"]
    unsafe = second["obstacles"][0]["sampled_max_risk"]
    assert unsafe > out["delta"] and unsafe >= float(sphere.risk(np.array([[0.56, 0, 0.62]]))[0])


@pytest.mark.parametrize(
    "args, message",
    [
        (["--ellipsoid", "0,0,1,0.1,0.1"], "six comma-separated"),
        (["--ellipsoid", "0,0,1,0.1,0,0.1"], "positive"),
        (["--ellipsoid", "0,0,nan,0.1,0.1,0.1"], "finite"),
        (["--ellipsoid", "0,0,1,0.1,0.1,0.1", "--risk", "1.5"], "risk"),
        (
            [
                "--ellipsoid",
                "0,0,1,0.1,0.1,0.1",
                "--swept",
                "0,0,1,0.1,0.1,0.1",
                "--swept",
                "0,0,1,0.1,0.1,0.1",
            ],
            "end poses",
        ),
    ],
)
def test_cli_refuses_bad_arguments(capsys, scenes_dir, args, message):
    code = main(["certify", str(scenes_dir / "sphere_radius.usda"), *args])
    err = capsys.readouterr().err
    assert code == 2 and message in err and "Traceback" not in err


def test_oversized_sos_programs_are_skipped_not_certified(scenes_dir):
    scene = scenes.load(scenes_dir / "franka_hearts.usda")
    certifier = Certifier(scene.obstacles[:1], scene.delta, config=CertifyConfig(use_bounds=False))
    shape = ellipsoid_shapes(np.array([[0.05, 0.05, 0.05]]))
    result = certifier.certify_swept(
        np.array([[0.5, 0.36, 0.85]]), shape, np.array([[0.5, 0.2, 0.85]]), shape
    )
    assert result.verdict[0, 0] == 0 and result.stage[0, 0] == 2
    assert result.sos_status[(0, 0)].startswith("skipped")


# ------------------------------------------------------------------ optimised path vs a reference


@functools.cache
def _symmetric_powers(degree: int):
    from planner.safety.sos import SymmetricPowers

    return SymmetricPowers(3, degree)


def _reference_compose(model, offset: np.ndarray, matrix: np.ndarray) -> tuple[np.ndarray, float]:
    """The pre-optimisation composition, written out for one check: q(offset + W M u) by a Taylor
    shift one axis at a time on the dense cube (Pascal matrices), then S_j(M) S_j(W) per degree,
    and its error bound (gamma_K q_abs(point) doubled + the input-error majorant)."""
    from kernels.bounds import graded_exponents
    from planner.safety.sos import dense_coefficients

    comp = model.composition(3, None)
    d = model.degree
    old = graded_exponents(3, d)
    dense = dense_coefficients(model.exponents, model.coefficients, d)
    cube = np.zeros((d + 1,) * 3)
    cube[old[:, 0], old[:, 1], old[:, 2]] = dense
    for axis in range(3):
        shift = np.array(
            [
                [math.comb(a, b) * offset[axis] ** (a - b) if a >= b else 0.0 for a in range(d + 1)]
                for b in range(d + 1)
            ]
        )
        cube = np.moveaxis(np.tensordot(shift, np.moveaxis(cube, axis, 0), axes=1), 0, axis)
    translated = cube[old[:, 0], old[:, 1], old[:, 2]]
    tables = _symmetric_powers(d)
    pre = tables.compute(model.world_to_local[:3, :3][None])
    powers = tables.compute(matrix[None])
    out = np.zeros(len(old))
    degrees = old.sum(axis=1)
    out[0] = translated[0]
    for j in range(1, d + 1):
        block = degrees == j
        out[block] = powers[j][0] @ (pre[j][0] @ translated[block])
    point = np.abs(offset) + np.abs(model.world_to_local[:3, :3]) @ np.abs(matrix).sum(axis=1)
    monomials = np.prod(point[None, :] ** old, axis=1)
    error = (
        2.0 * comp.gamma * monomials @ comp.abs_coefficients + 1.01 * monomials @ comp.input_error_majorant
    )
    return out, float(error)


def _reference_certify_swept(certifier, centres0, shapes0, centres1, shapes1):
    """certify_swept's stages 1-2 one check at a time: NumPy float64 falsification of the
    interpolated poses, each cover ellipsoid composed alone (``_reference_compose``) and bounded
    alone (one-row ``BernsteinBounds``, then ``refine_bound``). Returns verdicts, margins."""
    from kernels.bounds import BernsteinBounds, refine_bound
    from kernels.falsify import ball_points
    from planner.safety.certify import INFLATE

    cfg, delta = certifier.config, certifier.delta
    count, k_obs = len(centres0), len(certifier.obstacles)
    verdict = np.zeros((count, k_obs), np.int8)
    margin = np.full((count, k_obs), -np.inf)
    u = ball_points(cfg.boundary_points, tuple(cfg.shells))
    taus = np.linspace(0.0, 1.0, cfg.swept_falsify_steps)
    todo = np.zeros((count, k_obs), bool)
    tolerance = certifier._p2_tolerance(centres0)
    for k, ob in enumerate(certifier.obstacles):
        q, p2 = ob.safety_polynomial(delta), ob.mean_polynomial
        # (tau, e, point) of the interpolated poses
        c = centres0[None] + taus[:, None, None] * (centres1 - centres0)[None]
        s = (1 - taus)[:, None, None, None] * shapes0[None] + taus[:, None, None, None] * shapes1[None]
        points = c[:, :, None, :] + np.einsum("tejk,pk->tepj", s, u)
        local = ob.to_local(points.reshape(-1, 3))
        q_mins = q(local).reshape(len(taus), count, -1).min(axis=(0, 2))
        p2_mins = p2(local).reshape(len(taus), count, -1).min(axis=(0, 2))
        for e in range(count):
            q_min, p2_min = q_mins[e], p2_mins[e]
            if q_min < 0 or p2_min <= 0:
                verdict[e, k] = UNSAFE
                margin[e, k] = q_min if q_min < 0 else p2_min
            else:
                todo[e, k] = ob.mean_polynomial(ob.to_local(centres0[e][None]))[0] > tolerance[e, k]
    bounders = {}
    for e in range(count):
        rel = np.linalg.inv(shapes0[e]) @ shapes1[e]
        scale = np.sqrt(np.linalg.eigvalsh(rel @ rel.T)[-1]) * (1.0 + 1e-12)
        shape = shapes0[e] * max(scale, 1.0)
        motion = centres1[e] - centres0[e]
        travel = np.linalg.norm(np.linalg.solve(shape, motion))
        segments = int(
            np.clip(np.ceil(travel / (2 * cfg.swept_stretch)), cfg.swept_segments, cfg.swept_max_segments)
        )
        stretch = (1.0 + travel / (2.0 * segments)) * (1.0 + 1e-12)
        for k, model in enumerate(certifier.models):
            if not todo[e, k]:
                continue
            bound = np.inf
            for i in range(segments):
                centre = centres0[e] + (i + 0.5) / segments * motion
                coefs, error = _reference_compose(
                    model, model.local_offsets(centre[None])[0], shape * stretch * INFLATE
                )
                if model.degree not in bounders:
                    bounders[model.degree] = BernsteinBounds(model.degree, 1, "cpu", cfg.bound_levels)
                value = bounders[model.degree].evaluate(coefs[None], [error])[0]
                if value <= 0:
                    flag, refined = refine_bound(coefs, error, model.degree, cfg.refine_budget)
                    value = refined if flag != 0 else value
                bound = min(bound, value)
            verdict[e, k] = CERTIFIED if bound > 0 else 0
            margin[e, k] = bound
    return verdict, margin


def test_swept_gate_path_matches_a_one_check_at_a_time_reference(device, rng):
    """The batched path (packed transfers, graphs, shared S_j per tube, batched composition)
    returns the verdicts of the straightforward one-check-at-a-time computation, and the same
    margins to float tolerance, on random tubes near balls and a degree-12 heart."""
    heart = UncertainObstacle(
        "/World/Obstacles/Heart",
        parse_polynomial(
            "(25*x**2 + 225/4*y**2 + 25*z**2 - 1)**3 - 3125*x**2*z**3 - 5625/16*y**2*z**3 - w",
            ("x", "y", "z", "w"),
        ),
        ("w",),
        (parse_distribution("uniform(-0.02, 0.02)"),),
        local_to_world=np.array([[0, -1, 0, 0.1], [1, 0, 0, 0.05], [0, 0, 1, 0.0], [0, 0, 0, 1.0]]),
    )
    obstacles = random_scene(rng, 2) + [heart]
    certifier = Certifier(obstacles, 0.1, capacity=4, device=device, config=CertifyConfig(use_sos=False))
    count = 10
    centres0 = rng.uniform(-0.45, 0.45, size=(count, 3))
    centres1 = centres0 + rng.normal(0.0, 0.08, size=(count, 3))
    shapes0 = ellipsoid_shapes(rng.uniform(0.02, 0.05, size=(count, 3)), random_rotations(rng, count))
    shapes1 = shapes0 @ random_rotations(rng, count) * rng.uniform(0.9, 1.1, size=(count, 1, 1))
    verdict, margin = _reference_certify_swept(certifier, centres0, shapes0, centres1, shapes1)
    assert {UNSAFE, CERTIFIED} <= set(verdict.ravel().tolist())
    for order in (slice(None), slice(None, None, -1), slice(None)):
        # a direct launch, a captured graph, a replay: new inputs, same batch size (the graphs
        # must read them)
        result = certifier.certify_swept(centres0[order], shapes0[order], centres1[order], shapes1[order])
        np.testing.assert_array_equal(result.verdict, verdict[order])
        np.testing.assert_allclose(result.margin, margin[order], rtol=1e-9, atol=0)


def test_moment_factors_reproduce_the_moment_polynomials(rng, scenes_dir):
    """P2 = mean . h and P1 = h^T gram h (the falsifier's factored form) equal E[o] and E[o^2]."""
    from planner.safety.certify import moment_factors
    from scenes.polynomial import Polynomial

    obstacles = random_scene(rng, 2) + list(scenes.load(scenes_dir / "franka_hearts.usda").obstacles)
    for ob in obstacles:
        parts, mean, gram = moment_factors(ob)
        local = rng.uniform(-0.3, 0.3, size=(200, 3))
        h = np.stack(
            [
                Polynomial(("x", "y", "z"), {tuple(int(v) for v in e): c for e, c in zip(*part)})(local)
                for part in parts
            ]
        )
        p2, p1 = ob.mean_polynomial(local), ob.second_moment_polynomial(local)
        np.testing.assert_allclose(mean @ h, p2, rtol=1e-11, atol=1e-11 * np.abs(p2).max())
        np.testing.assert_allclose(
            np.einsum("mp,mn,np->p", h, gram, h), p1, rtol=1e-10, atol=1e-11 * np.abs(p1).max()
        )


def test_one_batch_of_poses_and_sweeps_gives_the_separate_verdicts(device, rng):
    from planner.safety.certify import Verdict

    obstacles = random_scene(rng)
    certifier = Certifier(obstacles, 0.1, capacity=32, device=device)
    count = 12
    centres = rng.uniform(-0.6, 0.6, size=(count, 3))
    shapes = ellipsoid_shapes(rng.uniform(0.03, 0.08, size=(count, 3)), random_rotations(rng, count))
    ends = centres + rng.normal(scale=0.05, size=(count, 3))
    poses = certifier.certify(centres, shapes)
    sweeps = certifier.certify_swept(centres, shapes, ends, shapes)
    both = certifier.certify_checks(poses=(centres, shapes), sweeps=(centres, shapes, ends, shapes))
    np.testing.assert_array_equal(both.verdict, np.concatenate([poses.verdict, sweeps.verdict]))
    np.testing.assert_array_equal(both.rows(count, 2 * count).verdict, sweeps.verdict)
    np.testing.assert_allclose(both.margin[:count], poses.margin)
    assert {(e + count, k): v for (e, k), v in sweeps.sos_status.items()} == {
        key: v for key, v in both.sos_status.items() if key[0] >= count
    }
    # verdicts are one enum from the arrays to the outputs, and print as their names
    names = both.verdicts()
    assert all(isinstance(v, Verdict) for v in names)
    assert {str(v) for v in names} <= {"certified", "unsafe", "undecided"}
    assert [v.code for v in names] == both.verdict.ravel().tolist()
    assert (both.verdict == CERTIFIED).any() and (both.verdict != CERTIFIED).any()


def test_candidates_are_certified_in_full_as_alone(device, rng):
    """``certify_checks(candidates=G)`` (the gate's batches): candidate g is certified in full
    exactly when its checks alone are, every pair it certifies is certified alone, and with
    ``first_certified`` the first candidate certified in full is the same; a count that does not
    split the checks evenly is refused by name."""
    obstacles = random_scene(rng, 3)
    certifier = Certifier(obstacles, 0.1, capacity=64, device=device, config=CertifyConfig(use_sos=False))
    per, groups = 3, 6
    alone_full, seen = [], set()
    for _ in range(4):
        centres = rng.uniform(-0.5, 0.5, size=(per * groups, 3))
        shapes = ellipsoid_shapes(
            rng.uniform(0.03, 0.1, size=(per * groups, 3)), random_rotations(rng, per * groups)
        )
        alone = [certifier.certify(centres[g * per : (g + 1) * per], shapes[g * per : (g + 1) * per])
                 for g in range(groups)]  # fmt: skip
        full = [bool(np.all(a.verdict == CERTIFIED)) for a in alone]
        both = certifier.certify_checks(poses=(centres, shapes), candidates=groups)
        first = certifier.certify_checks(poses=(centres, shapes), candidates=groups, first_certified=True)
        rows = both.verdict.reshape(groups, -1)
        assert [bool(np.all(r == CERTIFIED)) for r in rows] == full
        reference = np.concatenate([a.verdict for a in alone])
        assert not np.any((both.verdict == CERTIFIED) & (reference != CERTIFIED))
        assert not np.any((both.verdict == UNSAFE) & (reference != UNSAFE))
        done = [bool(np.all(r == CERTIFIED)) for r in first.verdict.reshape(groups, -1)]
        assert (done.index(True) if True in done else None) == (full.index(True) if True in full else None)
        alone_full += full
        seen |= set(both.verdict.ravel().tolist())
    assert 0 < sum(alone_full) < len(alone_full) and UNSAFE in seen
    with pytest.raises(InputError, match="candidates of equal size"):
        certifier.certify_checks(poses=(centres, shapes), candidates=5)

"""Stage 2: Bernstein lower bounds over the unit ball are sound (dense sampling) and useful."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kernels.bounds import BernsteinBounds, bernstein_matrix, box_cells, graded_exponents
from planner.safety.sos import AffineComposition, dense_coefficients
from scenes.distributions import parse_distribution
from scenes.obstacle import UncertainObstacle
from scenes.polynomial import Polynomial, parse_polynomial

HEART = "(25*x**2 + 225/4*y**2 + 25*z**2 - 1)**3 - 3125*x**2*z**3 - 5625/16*y**2*z**3 - w"


def ball_samples(rng, count: int) -> np.ndarray:
    u = rng.normal(size=(count, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    radius = rng.uniform(size=(count, 1)) ** (1 / 3)
    radius[: count // 4] = 1.0  # a quarter on the sphere, where minima of growing functions sit
    return u * radius


def values(coefs: np.ndarray, degree: int, u: np.ndarray) -> np.ndarray:
    exps = graded_exponents(3, degree)
    return Polynomial(("a", "b", "c"), {tuple(int(x) for x in e): c for e, c in zip(exps, coefs)})(u)


def test_graded_exponents_order_and_count():
    exps = graded_exponents(3, 4)
    assert len(exps) == math.comb(7, 3)
    assert exps[0].tolist() == [0, 0, 0] and exps[1:4].tolist() == [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
    assert np.all(np.diff(exps.sum(axis=1)) >= 0)


def test_bernstein_matrix_reproduces_monomials(rng):
    d, lo, width = 5, -0.7, 0.9
    m, _ = bernstein_matrix(lo, width, d)
    t = rng.uniform(size=50)
    basis = np.stack([math.comb(d, i) * t**i * (1 - t) ** (d - i) for i in range(d + 1)])  # (d+1, T)
    for a in range(d + 1):
        np.testing.assert_allclose(m[:, a] @ basis, (lo + width * t) ** a, rtol=1e-12, atol=1e-13)


def test_cells_cover_the_ball_and_drop_only_outside_boxes():
    (level,) = box_cells((8,))
    assert 8**3 > len(level) > 0.5 * 8**3
    for lo, width in level:
        assert np.linalg.norm(np.clip(0.0, lo, lo + width)) <= 1.0
    with pytest.raises(ValueError):
        box_cells((3,))


@pytest.mark.parametrize("host", [False, True])
def test_bounds_are_sound_on_random_polynomials(host, device, rng):
    degree, count = 4, 24
    n = math.comb(degree + 3, 3)
    coefs = rng.normal(size=(count, n)) * 0.3
    coefs[:, 0] += rng.uniform(0.0, 3.0, size=count)  # a mix of positive and indefinite ones
    bounder = BernsteinBounds(degree, count, device, host=host)
    bound = bounder.evaluate(coefs)
    u = ball_samples(rng, 20000)
    for i in range(count):
        assert bound[i] <= values(coefs[i], degree, u).min()
    # a clearly positive polynomial is certified
    easy = np.zeros((1, n))
    easy[0, 0], easy[0, 1:4] = 1.0, [0.2, -0.1, 0.3]
    assert bounder.evaluate(easy)[0] > 0.3


@pytest.mark.parametrize("host", [False, True])
def test_bounds_subtract_the_coefficient_error_and_skip_inactive_rows(host, device):
    n = math.comb(2 + 3, 3)
    coefs = np.zeros((3, n))
    coefs[:, 0] = 1.0  # g = 1
    bounder = BernsteinBounds(2, 3, device, host=host)
    bound = bounder.evaluate(coefs, np.array([0.0, 0.25, 0.0]), np.array([1, 1, 0]))
    assert bound[0] == pytest.approx(1.0, abs=1e-12)
    assert bound[1] == pytest.approx(0.75, abs=1e-12)
    assert bound[2] < -1e299


@pytest.mark.parametrize("host", [False, True])
def test_heart_bounds_are_sound_and_certify_far_ellipsoids(host, device, rng):
    ob = UncertainObstacle(
        "heart",
        parse_polynomial(HEART, ("x", "y", "z", "w")),
        ("w",),
        (parse_distribution("uniform(-0.1, 0.1)"),),
    )
    q = ob.safety_polynomial(0.3)
    e, c = q.to_arrays()
    comp = AffineComposition(e, c, 12)
    centres = rng.normal(size=(12, 3)) * 0.25
    shapes = rng.normal(size=(12, 3, 3)) * 0.03
    coefs, error = comp.compose(centres, shapes)
    bound = BernsteinBounds(12, 12, device, host=host).evaluate(coefs, error)
    u = ball_samples(rng, 4000)
    mins = np.array([q(centres[i] + u @ shapes[i].T).min() for i in range(12)])
    assert np.all(bound <= mins)
    assert np.mean(bound[mins > 0.05] > 0) >= 0.75
    # the composed polynomial itself agrees with the exact substitution
    exact = q.substitute_affine(shapes[0], centres[0], ("a", "b", "c")).to_arrays()
    np.testing.assert_allclose(coefs[0], dense_coefficients(*exact, 12), rtol=1e-9, atol=1e-9)


@pytest.mark.cuda
def test_bounds_launch_graph_capture_and_replay(device):
    import warp as wp

    if not device.startswith("cuda"):
        pytest.skip("graph capture needs CUDA")
    n = math.comb(4 + 3, 3)
    bounder = BernsteinBounds(4, 8, device)
    coefs = np.zeros((8, n))
    coefs[:, 0] = np.arange(8) - 3.0
    packed = np.zeros((8, n + 2))
    packed[:, :n] = coefs
    packed[:, n + 1] = 1.0  # active
    bounder.inputs.assign(packed)
    bounder.launch(8)  # compile outside the capture
    with wp.ScopedCapture(device=device) as capture:
        bounder.launch(8)
    wp.capture_launch(capture.graph)
    np.testing.assert_allclose(bounder.bound.numpy(), coefs[:, 0], atol=1e-9)


def test_de_casteljau_children_match_direct_conversion(rng):
    import itertools

    from kernels.bounds import _split_all

    d = 4
    cube = np.zeros((d + 1,) * 3)
    e = graded_exponents(3, d)
    cube[e[:, 0], e[:, 1], e[:, 2]] = rng.normal(size=len(e))
    m, _ = bernstein_matrix(-1.0, 2.0, d)
    children = _split_all(np.einsum("ia,jb,kc,abc->ijk", m, m, m, cube)[None])
    for index, halves in enumerate(itertools.product((0, 1), repeat=3)):
        ms = [bernstein_matrix(-1.0 + h, 1.0, d)[0] for h in halves]
        direct = np.einsum("ia,jb,kc,abc->ijk", ms[0], ms[1], ms[2], cube)
        np.testing.assert_allclose(children[index], direct, rtol=1e-12, atol=1e-12)


def test_refinement_is_sound_and_finds_witnesses(rng):
    from kernels.bounds import refine_bound

    degree = 4
    n = math.comb(degree + 3, 3)
    u = ball_samples(rng, 20000)
    outcomes = set()
    for _ in range(30):
        coefs = rng.normal(size=n) * 0.3
        coefs[0] += rng.uniform(0.0, 2.5)
        verdict, value = refine_bound(coefs, 1e-12, degree, budget=3000)
        true_min = values(coefs, degree, u).min()
        outcomes.add(verdict)
        if verdict == 1:
            assert 0 < value <= true_min
        elif verdict == -1:  # a real point of the ball where g < 0
            assert true_min < 0 and value < 0
    assert {1, -1} <= outcomes


def _coefficients(poly, degree: int) -> np.ndarray:
    """A scenes.polynomial.Polynomial in (a, b, c) as coefficients in graded_exponents(3, degree)."""
    exps = graded_exponents(3, degree)
    index = {tuple(int(x) for x in e): i for i, e in enumerate(exps)}
    out = np.zeros(len(exps))
    for e, c in poly.terms.items():
        out[index[tuple(e)]] += c
    return out


def _tangent_from_outside(offset: float, rng, degree: int = 4) -> np.ndarray:
    """offset + (1 - |u|^2) p(u), p >= 0.4 on the ball: min over the ball = offset, on the sphere,
    and negative just outside it (an ellipsoid touching an obstacle's contour from outside)."""
    from scenes.polynomial import parse_polynomial

    tilt = rng.uniform(-0.2, 0.2, size=3)
    text = f"{offset} + (1 - a**2 - b**2 - c**2) * (1 + {tilt[0]} * a + {tilt[1]} * b + {tilt[2]} * c**2)"
    return _coefficients(parse_polynomial(text, ("a", "b", "c")), degree)


def test_refinement_certifies_minima_on_the_sphere_and_stays_sound(rng, monkeypatch):
    """A pair tangent from outside (positive on the ball, its minimum on the sphere, negative just
    beyond): the ball multiplier (``ball_multiplier_bound``) certifies it with a bound below the
    brute-force minimum, where the plain box bounds run out of budget; the same shape dipping
    below zero on the sphere is never certified; random such polynomials stay sound."""
    import kernels.bounds as kb

    u = ball_samples(rng, 40000)
    for _ in range(5):
        coefs = _tangent_from_outside(0.01, rng)
        verdict, value = kb.refine_bound(coefs, 1e-12, 4, budget=3000)
        assert verdict == 1 and 0 < value <= values(coefs, 4, u).min() + 1e-12
        below = _tangent_from_outside(-0.01, rng)
        assert kb.refine_bound(below, 1e-12, 4, budget=3000)[0] != 1
    outcomes = set()
    for _ in range(40):
        coefs = _tangent_from_outside(rng.uniform(-0.05, 0.05), rng) + rng.normal(size=35) * 0.003
        verdict, value = kb.refine_bound(coefs, 1e-12, 4, budget=3000)
        true_min = values(coefs, 4, u).min()
        outcomes.add(verdict)
        if verdict == 1:
            assert 0 < value <= true_min + 1e-12
        elif verdict == -1:
            assert true_min < 0 and value < 0
    assert 1 in outcomes
    # without the multiplier the tangent case is left undecided: the test can tell the two apart
    monkeypatch.setattr(kb, "ball_multiplier_bound", lambda lo, *_: np.full(len(lo), -np.inf))
    assert kb.refine_bound(_tangent_from_outside(0.01, rng), 1e-12, 4, budget=3000)[0] == 0


@pytest.mark.parametrize("variable_count", [3, 4])
def test_warp_symmetric_powers_match_numpy(device, rng, variable_count):
    from kernels.bounds import WarpSymmetricPowers
    from planner.safety.sos import SymmetricPowers

    tables = SymmetricPowers(variable_count, 6)
    warp_powers = WarpSymmetricPowers(tables, 4, device)
    matrices = rng.normal(size=(7, 3, variable_count))  # more than the capacity: chunked
    for a, b in zip(tables.compute(matrices), warp_powers.compute(matrices)):
        np.testing.assert_allclose(b, a, rtol=1e-13, atol=1e-13)


def test_repeated_batches_replay_graphs_on_fresh_inputs_and_grow(device, rng):
    """evaluate/compute launch, then capture, then replay: each call must read its own inputs
    (the same as a fresh one-shot object), and a larger batch reallocates and stays right."""
    from kernels.bounds import WarpSymmetricPowers, refine_bound
    from planner.safety.sos import SymmetricPowers

    degree = 4
    n = math.comb(degree + 3, 3)
    bounder = BernsteinBounds(degree, 2, device, (1, 2), host=False)  # the kernels, on every device
    tables = SymmetricPowers(3, 5)
    powers = WarpSymmetricPowers(tables, 2, device)
    for count in (5, 5, 5, 5, 11):  # > capacity: grows; then a new size
        coefs = rng.normal(size=(count, n)) * 0.3
        coefs[:, 0] += rng.uniform(0.0, 2.0, size=count)
        active = rng.uniform(size=count) < 0.8
        bound = bounder.evaluate(coefs, np.full(count, 1e-12), active)
        fresh = BernsteinBounds(degree, count, device, (1, 2), host=True).evaluate(
            coefs, np.full(count, 1e-12), active
        )
        np.testing.assert_allclose(bound, fresh, rtol=1e-12, atol=1e-12)
        assert np.all(bound[~active] == -1e300)
        for i in np.nonzero(active & (bound > 0))[0]:  # certified rows agree with the host refinement
            assert refine_bound(coefs[i], 1e-12, degree, 20000)[0] == 1
        matrices = rng.normal(size=(count, 3, 3))
        for a, b in zip(tables.compute(matrices), powers.compute(matrices)):
            np.testing.assert_allclose(b, a, rtol=1e-13, atol=1e-13)
    assert bounder.capacity >= 11 and powers.capacity >= 11


def test_host_bounds_equal_the_kernels(device, rng):
    """NumPy evaluation (the CPU default) and the Warp kernels: the same bounds to rounding, over
    three levels (later levels only for checks not yet certified) and inactive rows."""
    degree, count = 6, 40
    n = math.comb(degree + 3, 3)
    coefs = rng.normal(size=(count, n)) * 0.3
    coefs[:, 0] += rng.uniform(-0.5, 3.0, size=count)
    error = rng.uniform(0.0, 1e-3, size=count)
    active = rng.uniform(size=count) < 0.85
    kernel = BernsteinBounds(degree, count, device, (1, 2, 4), host=False).evaluate(coefs, error, active)
    host = BernsteinBounds(degree, count, device, (1, 2, 4), host=True).evaluate(coefs, error, active)
    np.testing.assert_allclose(host, kernel, rtol=1e-12, atol=1e-12)
    assert np.all(host[~active] == -1e300)
    assert 0 < np.sum(host[active] > 0) < np.sum(active)  # some certified, some not

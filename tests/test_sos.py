"""Stage 3 and the coefficient composition: exactness against Polynomial algebra, sound SOS checks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kernels.bounds import graded_exponents
from planner.safety.sos import (
    AffineComposition,
    SosConfig,
    SosProgram,
    SymmetricPowers,
    check_certificate,
    compose_batch,
    dense_coefficients,
    solve_fresh,
)
from scenes.distributions import parse_distribution
from scenes.obstacle import UncertainObstacle
from scenes.polynomial import Polynomial, parse_polynomial

HEART = "(25*x**2 + 225/4*y**2 + 25*z**2 - 1)**3 - 3125*x**2*z**3 - 5625/16*y**2*z**3 - w"
NEW = ("t", "u", "v", "s")


def sphere_q(delta: float = 0.1) -> Polynomial:
    """q of a ball of radius r ~ U[0.2, 0.25] at the origin: o = x^2 + y^2 + z^2 - r^2 (degree 4)."""
    ob = UncertainObstacle(
        "ball",
        parse_polynomial("x**2 + y**2 + z**2 - r**2", ("x", "y", "z", "r")),
        ("r",),
        (parse_distribution("uniform(0.2, 0.25)"),),
    )
    return ob.safety_polynomial(delta)


def heart_q(delta: float = 0.3) -> Polynomial:
    ob = UncertainObstacle(
        "heart",
        parse_polynomial(HEART, ("x", "y", "z", "w")),
        ("w",),
        (parse_distribution("uniform(-0.1, 0.1)"),),
    )
    return ob.safety_polynomial(delta)


def reference(q: Polynomial, offset, matrix, variable_count: int) -> np.ndarray:
    composed = q.substitute_affine(matrix, offset, NEW[:variable_count])
    e, c = composed.to_arrays()
    return dense_coefficients(e, c, q.degree)


@pytest.mark.parametrize("variable_count", [3, 4])
def test_composition_matches_polynomial_algebra(rng, variable_count):
    terms = {tuple(rng.integers(0, 3, size=3)): rng.normal() for _ in range(15)}
    q = Polynomial(("x", "y", "z"), {e: c for e, c in terms.items() if sum(e) <= 5})
    e, c = q.to_arrays()
    comp = AffineComposition(e, c, q.degree, variable_count)
    offsets = rng.normal(size=(4, 3))
    matrices = rng.normal(size=(4, 3, variable_count)) * 0.3
    coefs, error = comp.compose(offsets, matrices)
    for i in range(4):
        exact = reference(q, offsets[i], matrices[i], variable_count)
        assert np.abs(coefs[i] - exact).sum() <= error[i]
        np.testing.assert_allclose(coefs[i], exact, rtol=1e-10, atol=1e-12)


def test_composition_heart_degree_12_with_pre_map_and_error_bound(rng):
    q = heart_q()
    e, c = q.to_arrays()
    rotation = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    comp = AffineComposition(e, c, 12, 3, pre_map=rotation, majorant=(e, np.abs(c)))
    offset = np.array([[0.1, -0.05, 0.2]])
    shape = rng.normal(size=(1, 3, 3)) * 0.05
    coefs, error = comp.compose(offset, shape)
    exact = reference(q, offset[0], rotation @ shape[0], 3)
    assert np.abs(coefs[0] - exact).sum() <= error[0]
    assert error[0] < 1e-6 * np.abs(exact).max()  # the bound is sound and still useful


@pytest.mark.parametrize("variable_count", [3, 4])
def test_batched_composition_equals_polynomial_algebra_per_check(rng, variable_count):
    """compose_batch over several polynomials (with and without a pre-map) and shared shapes
    (``shape_index``): every (polynomial, check) is the exact substitution within its error bound."""
    polys, comps = [], []
    for i in range(3):
        terms = {tuple(rng.integers(0, 4, size=3)): rng.normal() for _ in range(20)}
        q = Polynomial(("x", "y", "z"), {e: c for e, c in terms.items() if sum(e) <= 6})
        q = q + Polynomial(("x", "y", "z"), {(6, 0, 0): 1.0})  # every one of degree 6
        e, c = q.to_arrays()
        pre_map = None if i == 1 else np.linalg.qr(rng.normal(size=(3, 3)))[0]
        polys.append((q, pre_map))
        comps.append(AffineComposition(e, c, 6, variable_count, majorant=(e, np.abs(c)), pre_map=pre_map))
    matrices = rng.normal(size=(3, 3, variable_count)) * 0.3
    shape_index = np.array([2, 0, 0, 2, 1, 2, 0])  # unsorted, repeated
    offsets = rng.normal(size=(3, len(shape_index), 3)) * 0.5
    coefs, error = compose_batch(comps, offsets, matrices, shape_index=shape_index)
    assert coefs.shape == (3, 7, math.comb(6 + variable_count, variable_count)) and error.shape == (3, 7)
    for k, (q, pre_map) in enumerate(polys):
        for e, s in enumerate(shape_index):
            matrix = matrices[s] if pre_map is None else pre_map @ matrices[s]
            exact = reference(q, offsets[k, e], matrix, variable_count)
            assert np.abs(coefs[k, e] - exact).sum() <= error[k, e]
            np.testing.assert_allclose(coefs[k, e], exact, rtol=1e-10, atol=1e-12)
            single, single_error = comps[k].compose(offsets[k, e][None], matrices[s][None])
            np.testing.assert_allclose(coefs[k, e], single[0], rtol=1e-13, atol=1e-15)
            assert error[k, e] == pytest.approx(single_error[0], rel=1e-12)


def test_symmetric_powers_are_multiplicative(rng):
    powers = SymmetricPowers(3, 4)
    a, b = rng.normal(size=(2, 3, 3))
    sa, sb, sab = powers.compute(a[None]), powers.compute(b[None]), powers.compute((a @ b)[None])
    for j in range(5):
        np.testing.assert_allclose(sab[j][0], sb[j][0] @ sa[j][0], rtol=1e-9, atol=1e-12)


def _grams_identity(program: SosProgram, g: np.ndarray, gamma: float, grams) -> float:
    """Independent re-check: rebuild s0 + s1 (1 - |u|^2) with Polynomial algebra; max |difference|."""
    names = NEW[: program.variable_count]
    exps_half = graded_exponents(program.variable_count, program.degree // 2)
    exps_low = graded_exponents(program.variable_count, program.degree // 2 - 1)

    def gram_poly(G, exps):
        terms = {}
        for i, ei in enumerate(exps):
            for j, ej in enumerate(exps):
                key = tuple(int(a + b) for a, b in zip(ei, ej))
                terms[key] = terms.get(key, 0.0) + G[i, j]
        return Polynomial(names, terms)

    ball = [v for v in names if v != "t"] if program.swept else list(names)
    one_minus = Polynomial.constant(names, 1.0)
    for v in ball:
        one_minus = one_minus - Polynomial.variable(names, v) ** 2
    total = gram_poly(grams[0], exps_half) + gram_poly(grams[1], exps_low) * one_minus
    if program.swept:
        t = Polynomial.variable(names, "t")
        total = total + gram_poly(grams[2], exps_low) * (t - t * t)
    target = Polynomial(names, {tuple(int(x) for x in e): c for e, c in zip(program.exponents, g)}) - gamma
    diff = target - total
    return max([0.0] + [abs(v) for v in diff.terms.values()])


def test_sos_certifies_a_safe_ball_and_the_certificate_checks_out(rng):
    q = sphere_q()
    e, c = q.to_arrays()
    comp = AffineComposition(e, c, 4, 3)
    centre = np.array([[0.45, 0.1, 0.0]])
    shape = np.diag([0.05, 0.08, 0.06])[None]
    coefs, error = comp.compose(centre, shape)
    program = SosProgram(4, config=SosConfig(solver="CLARABEL"))
    result = program.solve(coefs[0], error[0])
    assert result.status == "optimal" and result.certified
    # independent re-check: identity and PSD Gram matrices
    scale = np.abs(program.embed(coefs[0])).max()
    g = program.embed(coefs[0]) / scale
    grams = tuple(G / scale for G in result.grams)
    assert _grams_identity(program, g, result.gamma / scale, grams) < 1e-6
    assert all(np.linalg.eigvalsh(0.5 * (G + G.T))[0] > -1e-7 for G in grams)
    # the proved bound is below the true minimum over the ellipsoid (dense samples)
    u = rng.normal(size=(20000, 3))
    u *= (rng.uniform(size=(20000, 1)) ** (1 / 3)) / np.linalg.norm(u, axis=1, keepdims=True)
    true_min = q(centre[0] + u @ shape[0].T).min()
    assert 0 < result.lower_bound <= true_min + 1e-12


def test_sos_refuses_an_ellipsoid_overlapping_the_obstacle():
    q = sphere_q()
    e, c = q.to_arrays()
    coefs, error = AffineComposition(e, c, 4, 3).compose(np.array([[0.2, 0.0, 0.0]]), np.eye(3)[None] * 0.1)
    result = SosProgram(4).solve(coefs[0], error[0])
    assert not result.certified and result.lower_bound <= 0


def test_check_never_proves_more_than_the_truth_for_tampered_certificates(rng):
    q = sphere_q()
    e, c = q.to_arrays()
    centre, shape = np.array([0.45, 0.0, 0.0]), np.eye(3) * 0.05
    coefs, error = AffineComposition(e, c, 4, 3).compose(centre[None], shape[None])
    program = SosProgram(4, config=SosConfig(solver="CLARABEL"))
    result = program.solve(coefs[0], error[0])
    assert result.certified
    scale = np.abs(program.embed(coefs[0])).max()
    g = program.embed(coefs[0]) / scale
    gamma = result.gamma / scale
    grams = tuple(G / scale for G in result.grams)
    u = rng.normal(size=(20000, 3))
    u *= (rng.uniform(size=(20000, 1)) ** (1 / 3)) / np.linalg.norm(u, axis=1, keepdims=True)
    true_min = q(centre + u @ shape.T).min() / scale
    honest = check_certificate(program, g, 0.0, gamma, grams)
    assert 0 < honest <= true_min
    tampered = [
        (gamma + 1.0, grams),  # claims more than it proves
        (gamma, (grams[0] - 10.0 * np.eye(len(grams[0])), grams[1])),  # not PSD
        (gamma, (grams[0] + 1e-3 * rng.normal(size=grams[0].shape), grams[1])),  # identity broken
        (gamma, (grams[0], grams[1] * 3.0)),
    ]
    for claimed, gs in tampered:
        assert check_certificate(program, g, 0.0, claimed, gs) <= true_min
    assert check_certificate(program, g, 0.0, gamma, tampered[1][1]) < 0
    assert check_certificate(program, g, 0.0, gamma, (grams[0] * np.nan, grams[1])) == -math.inf


def test_forced_solver_failures_are_never_certified():
    q = sphere_q()
    e, c = q.to_arrays()
    coefs, error = AffineComposition(e, c, 4, 3).compose(np.array([[0.45, 0.0, 0.0]]), np.eye(3)[None] * 0.05)
    for config in [SosConfig(max_iters=2), SosConfig(time_limit=1e-9)]:
        result = SosProgram(4, config=config).solve(coefs[0], error[0])
        assert not result.certified, result.status
    result = SosProgram(4).solve(coefs[0] * np.nan, 0.0)
    assert not result.certified
    with pytest.raises(ValueError, match="SCS"):
        SosProgram(4, config=SosConfig(solver="MOSEK")).solve(coefs[0], 0.0)


def test_swept_sos_certifies_a_safe_motion_and_refuses_one_through_the_obstacle():
    q = sphere_q()
    e, c = q.to_arrays()
    comp = AffineComposition(e, c, 4, 4)
    program = SosProgram(4, swept=True, config=SosConfig(solver="CLARABEL"))
    shape = np.eye(3) * 0.05
    safe = np.concatenate([np.array([[0.0], [0.3], [0.0]]), shape], axis=1)  # moves along y at x = 0.5
    coefs, error = comp.compose(np.array([[0.5, -0.15, 0.0]]), safe[None])
    result = program.solve(coefs[0], error[0])
    assert result.certified
    scale = np.abs(program.embed(coefs[0])).max()
    grams = tuple(G / scale for G in result.grams)
    assert _grams_identity(program, program.embed(coefs[0]) / scale, result.gamma / scale, grams) < 1e-6
    through = np.concatenate([np.array([[-1.0], [0.0], [0.0]]), shape], axis=1)  # x from 0.5 to -0.5
    coefs, error = comp.compose(np.array([[0.5, 0.0, 0.0]]), through[None])
    assert not program.solve(coefs[0], error[0]).certified


def test_fresh_program_agrees_with_the_parametrised_one():
    q = sphere_q()
    e, c = q.to_arrays()
    coefs, error = AffineComposition(e, c, 4, 3).compose(np.array([[0.0, 0.4, 0.1]]), np.eye(3)[None] * 0.06)
    a = SosProgram(4).solve(coefs[0], error[0])
    b = solve_fresh(coefs[0], 4)
    assert a.certified and b.certified
    assert abs(a.gamma - b.gamma) <= 1e-3 * abs(b.gamma)


@pytest.mark.slow
def test_heart_degree_12_sos_scs():
    q = heart_q()
    e, c = q.to_arrays()
    coefs, error = AffineComposition(e, c, 12, 3).compose(np.array([[0.0, 0.0, 0.4]]), np.eye(3)[None] * 0.04)
    result = SosProgram(12).solve(coefs[0], error[0])
    assert result.certified

"""Polynomial algebra and the whitelist parser, against direct float evaluation."""

import numpy as np
import pytest

from scenes.polynomial import MAX_DEGREE, Polynomial, PolynomialSyntaxError, parse_polynomial

V = ("x", "y", "z", "w")


def heart(x, y, z, w):
    return (
        (25 * x**2 + 225 / 4 * y**2 + 25 * z**2 - 1) ** 3 - 3125 * x**2 * z**3 - 5625 / 16 * y**2 * z**3 - w
    )


CASES = [
    ("(25*x**2 + 225/4*y**2 + 25*z**2 - 1)**3 - 3125*x**2*z**3 - 5625/16*y**2*z**3 - w", heart),
    ("x**2 + y**2 + z**2 - w**2", lambda x, y, z, w: x**2 + y**2 + z**2 - w**2),
    ("-x**2", lambda x, y, z, w: -(x**2)),
    ("2**3*x - (y - 1)*(y + 1)/4", lambda x, y, z, w: 8 * x - (y - 1) * (y + 1) / 4),
    ("((x - w)/0.13)**2 + 1e-3*z", lambda x, y, z, w: ((x - w) / 0.13) ** 2 + 1e-3 * z),
    ("+x - -y * .5 + 3.", lambda x, y, z, w: x + y * 0.5 + 3.0),
    ("x**2**2", lambda x, y, z, w: x**4),
]


@pytest.mark.parametrize("text,reference", CASES)
def test_parse_matches_direct_evaluation(text, reference, rng):
    poly = parse_polynomial(text, V)
    pts = rng.uniform(-1.2, 1.2, (200, 4))
    expected = reference(*pts.T)
    np.testing.assert_allclose(poly(pts), expected, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize(
    "text,fragment",
    [
        ("sin(x)", "function calls"),
        ("x**0.5", "not a non-negative integer"),
        ("x**-1", "not a non-negative integer"),
        ("x**y", "constant"),
        ("1/x", "division by a non-constant"),
        ("x/0", "division by zero"),
        ("x + q", "unknown name 'q'"),
        ("__import__('os').system('true')", "unexpected character"),
        ("x^2", "use ** for powers"),
        ("lambda: 1", "unexpected character ':'"),
        ("", "empty"),
        ("x +", "ends unexpectedly"),
        ("(x + y", "missing ')'"),
        ("2 x", "missing operator"),
        ("x**100", "exceeds the limit"),
        ("(x*y*z)**9", "exceeds the limit"),
        ("x; y", "unexpected character"),
        ("x.real", "unexpected character"),
    ],
)
def test_parser_refuses_non_polynomials(text, fragment):
    with pytest.raises(PolynomialSyntaxError, match=None) as info:
        parse_polynomial(text, V)
    assert fragment in str(info.value), str(info.value)


def test_error_columns_count_from_one():
    """The column names the character as an editor does: the first one is column 1."""
    for text, column in (("$x", 1), ("x + $", 5), ("x**0.5", 4), ("(x + y", 7), ("x ^ 2", 3)):
        with pytest.raises(PolynomialSyntaxError, match=f"at column {column}\\b"):
            parse_polynomial(text, V)


def test_max_degree_is_allowed():
    assert parse_polynomial(f"x**{MAX_DEGREE}", V).degree == MAX_DEGREE


def test_algebra_identities(rng):
    p = parse_polynomial("x**2 - 3*y*z + w", V)
    q = parse_polynomial("y - 2*x*w + 1", V)
    pts = rng.normal(size=(50, 4))
    np.testing.assert_allclose((p * q)(pts), p(pts) * q(pts), rtol=1e-12)
    np.testing.assert_allclose((p - q)(pts), p(pts) - q(pts), rtol=1e-12)
    np.testing.assert_allclose((p**3)(pts), p(pts) ** 3, rtol=1e-10)
    assert (p - p).terms == {}


def test_expectation_replaces_powers_by_moments():
    p = parse_polynomial("x*w**2 + 3*w - y", V)
    e = p.expectation("w", [1.0, 0.5, 2.0])
    assert e.variables == ("x", "y", "z")
    assert e.almost_equal(parse_polynomial("2*x + 1.5 - y", ("x", "y", "z")))
    with pytest.raises(ValueError, match="order 2"):
        p.expectation("w", [1.0, 0.5])


def test_substitute_affine_matches_composition(rng):
    p = parse_polynomial("(25*x**2 + 225/4*y**2 + 25*z**2 - 1)**3 - 3125*x**2*z**3", ("x", "y", "z"))
    A = rng.normal(size=(3, 4)) * 0.1
    b = rng.normal(size=3) * 0.1
    composed = p.substitute_affine(A, b, ("u1", "u2", "u3", "t"))
    u = rng.uniform(-1, 1, (100, 4))
    np.testing.assert_allclose(composed(u), p(u @ A.T + b), rtol=1e-9, atol=1e-9)


def test_polynomial_string_round_trips(rng):
    p = parse_polynomial(CASES[0][0], V)
    again = parse_polynomial(str(p), V)
    pts = rng.uniform(-1, 1, (100, 4))
    np.testing.assert_allclose(again(pts), p(pts), rtol=1e-9, atol=1e-9)


def test_to_arrays_shapes():
    exps, coefs = Polynomial(("x", "y", "z")).to_arrays()
    assert exps.shape == (0, 3) and coefs.shape == (0,)


def test_evaluation_at_few_and_many_points_is_the_term_by_term_sum(rng):
    """``Polynomial.__call__`` takes all terms at once up to FEW_POINTS points and goes term by
    term beyond: both equal, bit for bit, a plain left-to-right sum of c x^a y^b z^c (the terms in
    their order), so a run's decisions do not depend on how many points were asked at once."""
    from scenes.polynomial import FEW_POINTS

    terms = {tuple(int(k) for k in rng.integers(0, 5, 3)): float(c) for c in rng.normal(size=60)}
    terms[(0, 0, 0)] = 0.25
    poly = Polynomial(("x", "y", "z"), terms)
    exps, coefs = poly.to_arrays()

    def reference(point) -> float:  # plain Python floats: x^k as ((1 x) x) x, then c x^a y^b z^c
        total = 0.0
        for e, c in zip(exps, coefs):
            term = float(c)
            for value, k in zip(point, e):
                if k:
                    power = 1.0
                    for _ in range(int(k)):
                        power = power * float(value)
                    term = term * power
            total = total + term
        return total

    for count in (1, 7, FEW_POINTS, FEW_POINTS + 1, 600):
        points = rng.normal(size=(count, 3))
        values = poly(points)
        assert values.shape == (count,)
        assert np.array_equal(values, [reference(p) for p in points])
    few = rng.normal(size=(FEW_POINTS, 3))
    many = np.concatenate([few, rng.normal(size=(10, 3))])
    assert np.array_equal(poly(few), poly(many)[:FEW_POINTS])  # either path, the same bits
    assert poly(np.zeros((2, 0, 3))).shape == (2, 0) and Polynomial(("x", "y", "z"), {})(few).shape == (
        FEW_POINTS,
    )

"""Moments that stay exact: every family against 50-digit mpmath quadrature, moment sequences
validated before use, the risk never below the Cantelli bound of exact moments, and certificates
that stay sound where float64 moments had made them unsound (narrow truncated normals)."""

from __future__ import annotations

import functools
import math
from fractions import Fraction

import mpmath
import numpy as np
import pytest
from test_certify import ellipsoid_samples, monte_carlo_audit

from kernels.risk_field import RiskField, risk_polynomials
from planner.safety.certify import CERTIFIED, Certifier, ellipsoid_shapes
from scenes.distributions import (
    MOMENT_RELATIVE_ERROR,
    DistributionError,
    TruncNormal,
    parse_distribution,
    validate_moments,
)
from scenes.obstacle import COEFFICIENT_RELATIVE_ERROR, UncertainObstacle, cantelli_bound
from scenes.polynomial import Polynomial, parse_polynomial

ORDER = 24  # the degree cap of the parser (scenes.polynomial.MAX_DEGREE)


def quadrature_moments(dist, orders, digits: int = 50) -> list:
    """E[w^n] by mpmath tanh-sinh quadrature of the density (an independent method)."""
    with mpmath.workdps(digits):
        if dist.__class__.__name__ == "Uniform":
            lo, hi = mpmath.mpf(dist.low), mpmath.mpf(dist.high)

            def density(u):
                return 1 / (hi - lo)

            interval = [lo, hi]
        elif dist.__class__.__name__ == "Normal":
            mu, s = mpmath.mpf(dist.mean_), mpmath.mpf(dist.std_)

            def density(u):
                return mpmath.npdf(u, mu, s)

            interval = [-mpmath.inf, mu, mpmath.inf]
        elif dist.__class__.__name__ == "Beta":
            a, b = mpmath.mpf(dist.alpha), mpmath.mpf(dist.beta)
            lo, hi = mpmath.mpf(dist.low), mpmath.mpf(dist.high)
            norm = mpmath.beta(a, b) * (hi - lo)

            def density(u):
                t = (u - lo) / (hi - lo)
                return t ** (a - 1) * (1 - t) ** (b - 1) / norm

            interval = [lo, (lo + hi) / 2, hi]
        else:  # TruncNormal: normalised by its own quadrature, centred for conditioning
            mu, s = mpmath.mpf(dist.mean_), mpmath.mpf(dist.std_)
            lo, hi = mpmath.mpf(dist.low), mpmath.mpf(dist.high)
            mid = min(max(mu, lo), hi)

            def density(u):
                return mpmath.exp(-((u - mu) ** 2 - (mid - mu) ** 2) / (2 * s**2))

            interval = list(mpmath.linspace(lo, hi, 5))
        # Gauss-Legendre where the integrand is smooth on a finite window (tanh-sinh misjudges
        # its error on u^24 over a narrow window), tanh-sinh for the beta's endpoint singularities
        # and the normal's infinite range
        smooth = dist.__class__.__name__ in ("Uniform", "TruncNormal")
        method = "gauss-legendre" if smooth else "tanh-sinh"
        # mpmath's tolerance is absolute: integrate (u / S)^n, which is O(1), not u^n
        scale = mpmath.mpf(dist._scale())
        mass = mpmath.quad(density, interval, method=method)
        return [
            mpmath.quad(lambda u, n=n: (u / scale) ** n * density(u), interval, method=method)
            / mass
            * scale**n
            for n in orders
        ]


def random_distributions(seed: int) -> list:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(2):
        lo = rng.uniform(-2, 2)
        out.append(parse_distribution(f"uniform({lo!r}, {lo + 10 ** rng.uniform(-4, 0)!r})"))
        out.append(parse_distribution(f"normal({rng.uniform(-1, 1)!r}, {10 ** rng.uniform(-3, 0)!r})"))
        low = rng.uniform(-1.5, 0.5)
        out.append(
            parse_distribution(
                f"beta({rng.uniform(0.5, 5)!r}, {rng.uniform(0.5, 5)!r}, {low!r}, {low + rng.uniform(0.1, 2)!r})"
            )
        )
        mu, sd = rng.uniform(-1, 1), 10 ** rng.uniform(-1.5, 0)
        width = sd * 10 ** rng.uniform(-3, 0.5)  # narrow to wide against the std
        centre = mu + sd * rng.uniform(-12, 12)  # inside to far in a tail
        out.append(parse_distribution(f"truncnormal({mu!r}, {sd!r}, {centre - width!r}, {centre + width!r})"))
    return out


FIXED = [
    "truncnormal(0, 0.5, -0.01, 0.01)",  # the soundness report's parameter
    "truncnormal(0, 1, -1e-6, 1e-6)",
    "truncnormal(0, 1, 25, 25.5)",
    "truncnormal(0.3, 0.05, -0.2, -0.19)",
    "beta(2, 5, -1, 3)",
    "beta(0.5, 0.5, -3, 3.0001)",
    "uniform(1, 1.000001)",
    "normal(-1, 2)",
]


def check_against_quadrature(dist, orders):
    values = dist.raw_moments(ORDER)
    errors = dist.moment_errors(ORDER)
    exact = quadrature_moments(dist, orders)
    for n, ref in zip(orders, exact):
        # the stated bound holds, and it is about one unit in the last place
        scale = float(mpmath.mpf(dist._scale()) ** n)
        assert abs(mpmath.mpf(values[n]) - ref) <= errors[n] + 1e-40 * scale + abs(ref) * 1e-30, (
            n,
            values[n],
        )
        assert errors[n] <= 2 * MOMENT_RELATIVE_ERROR * abs(values[n]) + 1e-29 * scale, (n, errors[n])


@pytest.mark.parametrize("text", FIXED)
def test_moments_match_50_digit_quadrature(text):
    check_against_quadrature(parse_distribution(text), (1, 8, 17, ORDER))


@pytest.mark.parametrize("seed", [1, 2])
def test_random_moments_match_50_digit_quadrature(seed):
    for dist in random_distributions(seed):
        check_against_quadrature(dist, (7, ORDER))


def test_discrete_moments_are_exact_fractions():
    values, probabilities = [-1.5, 0.1, 2.0, 0.25], [0.1, 0.2, 0.3, 0.4]
    dist = parse_distribution(f"discrete({values}, {probabilities})")
    weights = [Fraction(p) for p in probabilities]
    for n in range(ORDER + 1):
        exact = sum(w * Fraction(v) ** n for v, w in zip(values, weights)) / sum(weights)
        assert abs(Fraction(dist.raw_moment(n)) - exact) <= Fraction(dist.moment_errors(n)[n])


def test_the_reported_truncated_normal_moments():
    moments = parse_distribution("truncnormal(0, 0.5, -0.01, 0.01)").raw_moments(16)
    assert moments[8] == pytest.approx(1.1110033707606e-17, rel=1e-12)
    assert moments[16] == pytest.approx(5.8816924941371e-34, rel=1e-12)
    assert all(m > 0 for m in moments[::2])


# ------------------------------------------------------------------------ validation
def test_validation_refuses_impossible_sequences():
    dist = parse_distribution("uniform(-1, 1)")
    good = dist.raw_moments(8)
    validate_moments(dist, good)
    negative_even = list(good)
    negative_even[4] = -1e-3
    with pytest.raises(DistributionError, match="even moment"):
        validate_moments(dist, negative_even)
    outside = list(good)
    outside[3] = 1.5
    with pytest.raises(DistributionError, match="support"):
        validate_moments(dist, outside)
    not_psd = list(good)  # E[w^2]^2 > E[w^4]: the 3x3 Hankel matrix is indefinite
    not_psd[4] = 0.5 * good[2] ** 2
    with pytest.raises(DistributionError, match="Hankel"):
        validate_moments(dist, not_psd)
    with pytest.raises(DistributionError, match="not finite"):
        validate_moments(dist, [1.0, math.nan, 0.3])


class Float64TruncNormal(TruncNormal):
    """The defect this suite guards against: the forward recurrence and binomial shift in
    float64 (the code before the fix), so that its moments cancel."""

    def _moments_mp(self, n_max):
        a, b = self._standard_limits()
        z = self._mass(a, b)
        pa = math.exp(-0.5 * a * a) / math.sqrt(2 * math.pi)
        pb = math.exp(-0.5 * b * b) / math.sqrt(2 * math.pi)
        standard, previous = [1.0], 0.0
        for k in range(1, n_max + 1):
            mk = (k - 1) * previous - (b ** (k - 1) * pb - a ** (k - 1) * pa) / z
            previous = standard[-1]
            standard.append(mk)
        shifted = [
            sum(math.comb(n, k) * self.mean_ ** (n - k) * self.std_**k * standard[k] for k in range(n + 1))
            for n in range(n_max + 1)
        ]
        return [mpmath.mpf(v) for v in shifted]


def test_an_obstacle_with_a_cancelling_moment_sequence_is_refused():
    broken = Float64TruncNormal(0.0, 0.5, -0.01, 0.01)
    with pytest.raises(DistributionError) as info:
        box_obstacle(broken)
    text = str(info.value)
    assert "/World/Obstacles/Box" in text and "'u'" in text, text


# ------------------------------------------------------------------------ the report's case
def box_obstacle(dist, level: str | None = None) -> UncertainObstacle:
    names = ("u",) if level is None else ("u", "v")
    expression = "((x - u)/0.1)**8 + (y/0.1)**8 + (z/0.1)**8 - 1" + ("" if level is None else " - v")
    dists = (dist,) if level is None else (dist, parse_distribution(level))
    transform = np.eye(4)
    transform[:3, 3] = (0.6, 0.0, 0.5)
    return UncertainObstacle(
        "/World/Obstacles/Box",
        parse_polynomial(expression, ("x", "y", "z", *names)),
        names,
        dists,
        local_to_world=transform,
    )


@pytest.mark.parametrize(
    "text",
    [
        "truncnormal(0, 0.5, -0.01, 0.01)",
        "truncnormal(0, 0.2, -0.005, 0.005)",
        "truncnormal(0, 1, -0.02, 0.02)",
    ],
)
def test_the_reported_ellipsoid_is_not_certified(text, rng):
    obstacle = box_obstacle(parse_distribution(text))
    certifier = Certifier([obstacle], 0.1, capacity=8)
    centres = np.array([[0.705, 0.0, 0.5], [0.703, 0.0, 0.5], [0.707, 0.0, 0.5]])
    shapes = ellipsoid_shapes(np.full((3, 3), 0.003))
    result = certifier.certify(centres, shapes)
    frequency = obstacle.collision_frequency(centres, rng, 40_000)
    risk = obstacle.risk(centres)
    for e in range(len(centres)):
        if frequency[e] > 0.1 or risk[e] > 0.1:
            assert result.verdict[e, 0] != CERTIFIED, (e, frequency[e], risk[e])
    if text == "truncnormal(0, 0.5, -0.01, 0.01)":
        assert risk[0] > 0.5  # the exact bound at the report's centre is 0.56


def test_risk_and_safe_fail_closed_where_moments_are_inconsistent():
    # P1 <= 0, P1 < P2^2 or non-finite: risk 1, never "safe"
    p1 = np.array([-1e-9, 0.0, 0.5, np.nan, 1.0, np.inf])
    p2 = np.array([0.5, 0.5, 0.9, 0.5, np.nan, 0.5])
    np.testing.assert_array_equal(cantelli_bound(p1, p2), np.ones(6))
    obstacle = box_obstacle(parse_distribution("truncnormal(0, 0.5, -0.01, 0.01)"))
    field = RiskField(
        [risk_polynomials(obstacle)], obstacle.world_to_local[None], 4, "cpu", eps=COEFFICIENT_RELATIVE_ERROR
    )
    out = field.evaluate(np.array([[0.705, 0.0, 0.5], [np.nan, 0.0, 0.5], [0.6, 0.0, 0.5]]), 0.1)
    assert out["risk"][0, 0] == pytest.approx(0.5620232756, rel=1e-8) and not out["safe"][0]
    assert out["risk"][1, 0] == 1.0 and not out["safe"][1]
    assert out["risk"][2, 0] == 1.0 and not out["safe"][2]


# ------------------------------------------------------------------------ risk >= exact Cantelli
@functools.cache
def exact_moment_table(text: str, order: int) -> tuple:
    return tuple(quadrature_moments(parse_distribution(text), range(order + 1), digits=40))


def exact_cantelli(obstacle: UncertainObstacle, texts, local: np.ndarray) -> list:
    """Cantelli bound at local points from quadrature moments, in 40-digit arithmetic."""
    order = max(2 * obstacle.polynomial.degree_in(n) for n in obstacle.parameters)
    tables = [exact_moment_table(t, order) for t in texts]
    out = []
    with mpmath.workdps(40):
        terms = [(e, mpmath.mpf(c)) for e, c in obstacle.polynomial.terms.items()]
        for point in local:
            x, y, z = (mpmath.mpf(float(v)) for v in point)
            # o at the point as a polynomial in the parameters, then E[o] and E[o^2]
            coefficients: dict[tuple, mpmath.mpf] = {}
            for e, c in terms:
                key = tuple(e[3:])
                coefficients[key] = coefficients.get(key, 0) + c * x ** e[0] * y ** e[1] * z ** e[2]

            def moment(key):
                return mpmath.fprod(tables[j][key[j]] for j in range(len(key)))

            mean = mpmath.fsum(c * moment(k) for k, c in coefficients.items())
            second = mpmath.fsum(
                c * d * moment(tuple(a + b for a, b in zip(k, l)))
                for k, c in coefficients.items()
                for l, d in coefficients.items()
            )
            out.append(mpmath.mpf(1) if mean <= 0 else (second - mean**2) / second)
    return out


def random_obstacle(rng, degree: int) -> tuple[UncertainObstacle, list[str]]:
    """o = (random dense polynomial of the given degree in x, y, z, scaled) + level terms in w."""
    texts = [
        "truncnormal(0.05, 0.3, 0.0, 0.02)",
        f"beta({rng.uniform(0.5, 4)!r}, {rng.uniform(0.5, 4)!r}, -0.3, 0.1)",
    ]
    variables = ("x", "y", "z", "u", "v")
    terms = {}
    for _ in range(25):
        e = rng.multinomial(degree, np.ones(4) / 4)[:3]
        terms[(*e, 0, 0)] = rng.normal() * 3.0 ** -int(sum(e))
    terms[(2 * (degree // 2), 0, 0, 0, 0)] = 1.0
    terms[(0, 0, 0, 0, 0)] = -0.3
    terms[(1, 0, 0, 1, 0)] = rng.normal()  # a shifted parameter: x u
    terms[(0, 0, 0, 2, 0)] = 1.0
    terms[(0, 1, 0, 0, 1)] = rng.normal()  # y v
    terms[(0, 0, 0, 0, 3)] = rng.normal()
    polynomial = Polynomial(variables, terms)
    dists = tuple(parse_distribution(t) for t in texts)
    return UncertainObstacle("/World/Obstacles/Random", polynomial, ("u", "v"), dists), texts


@pytest.mark.parametrize("degree", [2, 5, 8, 12])
def test_risk_is_never_below_the_exact_cantelli_bound(degree, rng):
    obstacle, texts = random_obstacle(rng, degree)
    local = rng.uniform(-1.2, 1.2, size=(150, 3))
    exact = exact_cantelli(obstacle, texts, local)
    host = obstacle.risk_local(local)
    field = RiskField(
        [risk_polynomials(obstacle)], np.eye(4)[None], len(local), "cpu", eps=COEFFICIENT_RELATIVE_ERROR
    )
    kernel = field.evaluate(local, 0.1)["risk"][:, 0]
    for i, ref in enumerate(exact):
        assert mpmath.mpf(host[i]) >= ref, (i, host[i], ref)
        assert mpmath.mpf(kernel[i]) >= ref, (i, kernel[i], ref)
    # and not loosely: within the allowance of the exact value where the bound is informative
    informative = [i for i, ref in enumerate(exact) if ref < 0.5]
    assert informative
    assert max(abs(float(host[i] - exact[i])) for i in informative) < 1e-6


# ------------------------------------------------------------------------ Monte Carlo soundness
@pytest.mark.parametrize(
    "centre_text,level_text",
    [
        ("truncnormal(0, 0.5, -0.01, 0.01)", "uniform(-0.2, 0.2)"),
        ("truncnormal(0.02, 0.03, 0.0, 0.05)", "normal(0, 0.1)"),
        ("beta(2, 3, -0.04, 0.03)", "truncnormal(0, 0.3, -0.5, 0.2)"),
        ("beta(0.7, 0.7, -0.05, 0.05)", "beta(2, 2, -0.3, 0.3)"),
    ],
)
def test_degree_8_certificates_pass_a_monte_carlo_audit(centre_text, level_text, rng):
    obstacle = box_obstacle(parse_distribution(centre_text), level_text)
    delta = 0.1
    certifier = Certifier([obstacle], delta, capacity=64)
    count = 48
    centres = np.array([0.6, 0.0, 0.5]) + rng.uniform(-0.2, 0.2, size=(count, 3))
    shapes = ellipsoid_shapes(rng.uniform(0.005, 0.03, size=(count, 3)))
    result = certifier.certify(centres, shapes)
    assert monte_carlo_audit(result, certifier, centres, shapes, rng, points=40, draws=4000) >= 5
    for e in np.nonzero(result.verdict[:, 0] == CERTIFIED)[0]:
        pts = ellipsoid_samples(rng, centres[e], shapes[e], 400)
        assert obstacle.risk(pts).max() <= delta

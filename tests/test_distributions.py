"""Exact raw moments against scipy's closed forms and Monte Carlo; malformed texts refused."""

import numpy as np
import pytest
from scipy import stats

from scenes.distributions import DistributionError, parse_distribution

CASES = [
    ("uniform(-0.1, 0.1)", stats.uniform(loc=-0.1, scale=0.2)),
    ("uniform(1, 2)", stats.uniform(loc=1, scale=1)),
    ("normal(0.05, 0.01)", stats.norm(loc=0.05, scale=0.01)),
    ("normal(-1, 2)", stats.norm(loc=-1, scale=2)),
    ("beta(2, 5, -1, 3)", stats.beta(2, 5, loc=-1, scale=4)),
    ("truncnormal(0.1, 0.2, -0.1, 0.5)", stats.truncnorm(-1.0, 2.0, loc=0.1, scale=0.2)),
    ("truncnormal(0, 1, 2, 4)", stats.truncnorm(2, 4, loc=0, scale=1)),
]


@pytest.mark.parametrize("text,reference", CASES)
def test_raw_moments_match_scipy(text, reference):
    dist = parse_distribution(text)
    for n in range(0, 9):
        expected = reference.moment(n)
        assert dist.raw_moment(n) == pytest.approx(expected, rel=1e-7, abs=1e-12), n


def test_discrete_moments_closed_form():
    dist = parse_distribution("discrete([-1, 0.5, 2], [0.2, 0.5, 0.3])")
    for n in range(6):
        assert dist.raw_moment(n) == pytest.approx(0.2 * (-1) ** n + 0.5 * 0.5**n + 0.3 * 2**n)


@pytest.mark.parametrize("text", [c[0] for c in CASES] + ["discrete([0, 1, 3], [0.25, 0.25, 0.5])"])
def test_sampling_agrees_with_moments(text, rng):
    dist = parse_distribution(text)
    draws = dist.sample(rng, 200_000)
    for n in (1, 2, 3):
        mc = np.mean(draws**n)
        se = np.std(draws**n) / np.sqrt(len(draws))
        assert abs(mc - dist.raw_moment(n)) < 5 * se + 1e-12, (n, mc, dist.raw_moment(n))


@pytest.mark.parametrize(
    "text,fragment",
    [
        ("uniform(1, 1)", "a < b"),
        ("uniform(2, 1)", "a < b"),
        ("normal(0, 0)", "std > 0"),
        ("normal(0, -1)", "std > 0"),
        ("beta(0, 1, 0, 1)", "alpha, beta > 0"),
        ("beta(1, 1, 1, 0)", "low < high"),
        ("truncnormal(0, 1, 1, 1)", "low < high"),
        ("truncnormal(0, 1, 50, 60)", "no probability mass"),
        ("discrete([1, 2], [0.5, 0.6])", "sum to"),
        ("discrete([1, 2], [1.5, -0.5])", "non-negative"),
        ("discrete([1, 2], [1])", "equal length"),
        ("gamma(1, 2)", "unknown distribution"),
        ("Normal(0, 1)", "unknown distribution 'Normal'"),  # was: "not of the form name(arguments)"
        ("log_normal(0, 1)", "unknown distribution 'log_normal'"),
        ("normal(0)", "takes 2 arguments"),
        ("normal(0, nan)", "not a number"),
        ("normal(0, 1e999)", "not finite"),
        ("uniform(__import__('os'), 1)", "not a number"),
        ("normal 0 1", "name(arguments)"),
    ],
)
def test_bad_distributions_are_refused(text, fragment):
    with pytest.raises(DistributionError) as info:
        parse_distribution(text)
    assert fragment in str(info.value), str(info.value)


@pytest.mark.parametrize(
    "text",
    [
        "uniform(0.05, 0.05000001)",
        "normal(1, 0.123456789)",
        "beta(2.000000001, 3, -0.0512345678, 0.05)",
        "truncnormal(0.03, 0.0100000001, 0.01, 0.05)",
        "discrete([0, 0.0123456789, 0.02], [0.3333333333333333, 0.3333333333333333, 0.3333333333333334])",
        "normal(0.05, 0.01)",
    ],
)
def test_text_parses_back_to_the_same_distribution(text):
    """scenes.save writes Distribution.text: rounding it to 6 digits changed parameters on every
    save (fit --into rewrote normal(1, 0.123456789) as normal(1, 0.123457)) and could turn
    uniform(0.05, 0.05000001) into the invalid uniform(0.05, 0.05)."""
    first = parse_distribution(text)
    again = parse_distribution(first.text)
    assert again.text == first.text
    np.testing.assert_array_equal(again.raw_moments(6), first.raw_moments(6))
    assert parse_distribution("normal(0.05, 0.01)").text == "normal(0.05, 0.01)"  # short where exact


def test_no_noise_has_one_reading():
    from planner.safety.gate import MotionUncertainty
    from scenes.distributions import parse_noise

    for text in (None, "", "  ", "none", "None", "NONE"):
        assert parse_noise(text) is None
        assert MotionUncertainty.from_text(text).std == 0.0
    assert parse_noise("normal(0.2, 0.2)").std == pytest.approx(0.2)
    with pytest.raises(DistributionError):
        parse_noise("nothing")

"""kernels/refine.py: the device search (``WarpRefiner``) against the host's ``refine_bound``."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_bounds import _tangent_from_outside, ball_samples, values

from kernels.bounds import refine_bound
from kernels.refine import WarpRefiner


def _cases(rng, degree: int, count: int) -> list[np.ndarray]:
    """Random polynomials whose minimum over the ball sits near 0 (every verdict occurs)."""
    n = math.comb(degree + 3, 3)
    out = []
    for _ in range(count):
        coefs = rng.normal(size=n) * 0.3
        coefs[0] += rng.uniform(0.0, 2.5)
        out.append(coefs)
    if degree == 4:  # tangent from outside: minima on the sphere, the ball multiplier's case
        out += [
            _tangent_from_outside(rng.uniform(-0.05, 0.05), rng) + rng.normal(size=n) * 0.003
            for _ in range(count)
        ]
    return out


def _agree(host, device) -> None:
    assert [v for v, _ in device] == [v for v, _ in host]
    for (_, a), (_, b) in zip(host, device):
        assert a == b or abs(a - b) <= 1e-9 * max(1.0, abs(a)), (a, b)


@pytest.mark.parametrize("ball", [True, False])
def test_device_search_gives_the_host_verdicts_in_waves_and_replays(device, rng, ball):
    """Every check's (verdict, value) is refine_bound's (values to rounding), for waves of 7 (one
    partial), on a second call with fresh inputs (a replayed graph), and every verdict occurs."""
    degree, budget = 4, 600
    refiner = WarpRefiner(degree, device, budget=budget, pairs=7, ball_multiplier=ball)
    seen = set()
    for _ in range(2):
        cases = _cases(rng, degree, 12)
        host = [refine_bound(c, 1e-12, degree, budget, ball_multiplier=ball) for c in cases]
        _agree(host, refiner.refine([(c, 1e-12) for c in cases]))
        seen |= {v for v, _ in host}
    assert seen == {1, -1, 0}


@pytest.mark.parametrize("degree", [1, 2, 6])
def test_device_search_other_degrees(device, rng, degree):
    """Planes (no ball multiplier in degree 1), quadrics and a degree-6 shape: the host's verdicts."""
    cases = _cases(rng, degree, 10)
    host = [refine_bound(c, 1e-12, degree, 400) for c in cases]
    _agree(host, WarpRefiner(degree, device, budget=400, pairs=4).refine([(c, 1e-12) for c in cases]))


def test_device_search_is_sound(device, rng):
    """A certified bound is below g's minimum over the ball (dense sampling); a witness is a real
    negative value of g in the ball; the coefficient error is subtracted (a huge one certifies nothing)."""
    degree = 4
    u = ball_samples(rng, 40000)
    cases = _cases(rng, degree, 15)
    results = WarpRefiner(degree, device, budget=1500, pairs=8).refine([(c, 1e-12) for c in cases])
    for coefs, (verdict, value) in zip(cases, results):
        true_min = values(coefs, degree, u).min()
        if verdict == 1:
            assert 0 < value <= true_min + 1e-12
        elif verdict == -1:
            assert true_min < 0 and value < 0
    assert {1, -1} <= {v for v, _ in results}
    loose = WarpRefiner(degree, device, budget=200, pairs=8).refine([(c, 1e3) for c in cases])
    assert all(v != 1 for v, _ in loose)


def test_bad_degree_is_refused():
    with pytest.raises(ValueError, match="degree"):
        WarpRefiner(0, "cpu")

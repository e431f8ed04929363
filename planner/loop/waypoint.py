"""A waypoint around the obstacles for the end effector: the ``waypoint`` recovery's target.

When the arm is wedged in front of an obstacle (or settled in a cost minimum before it), the goal
term pulls the end effector straight on, into the obstacle, and MPPI's horizon (15 x 0.02 s) does
not see a way around. ``find_waypoint`` looks for a point w such that both straight segments
ee -> w and w -> goal keep ``clearance`` from every obstacle's Delta_o contour::

    candidates  w = ee + r d       d uniform on the sphere, r uniform in [min_reach, reach],
                                   w_z >= min_height
    clear       risk(x + c e) <= threshold at ``points`` points x of each segment and the six
                offsets c e (e = +-x, +-y, +-z); c = clearance, tapered to 0 within clearance
                of ee and of the goal (the end effector starts next to the contour it is wedged at,
                and the goal may lie next to one)
    waypoint    the clear candidate of least |ee - w| + |w - goal|

The search is repeated at 2 and 3 times the clearance while the direct segment ee -> goal is clear
at the smaller one (what holds the arm is wider than the end effector's probe). It returns None
when the direct segment is clear at every clearance (the obstacle blocks another link, not the
end effector's way) or no candidate is clear: the caller then falls back to the ``detour``. The search only steers the goal term (planner/loop/select.py); the gate still
certifies every command.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = ["find_waypoint", "segments_clear"]

#: (n, 3) world points [m] -> (n,) the largest Cantelli risk bound over the obstacles
RiskField = Callable[[np.ndarray], np.ndarray]

_OFFSETS = np.concatenate([np.zeros((1, 3)), np.eye(3), -np.eye(3)])  # centre and six axis offsets


def segments_clear(
    risk: RiskField, a: np.ndarray, b: np.ndarray, threshold: float, clearance: float, points: int,
    *, taper_start: bool = True, taper_end: bool = True,
) -> np.ndarray:  # fmt: skip
    """(M,) bool: segment a[m] -> b[m] ((M, 3) each, or (3,) broadcast) keeps ``clearance`` [m]
    from the ``threshold`` contour at ``points`` points (module docstring); the taper drops the
    clearance within ``clearance`` of a (``taper_start``) and of b (``taper_end``)."""
    a, b = np.broadcast_arrays(np.atleast_2d(np.asarray(a, float)), np.atleast_2d(np.asarray(b, float)))
    t = np.linspace(0.0, 1.0, int(points))  # (P,)
    x = a[:, None, :] + t[None, :, None] * (b - a)[:, None, :]  # (M, P, 3)
    length = np.linalg.norm(b - a, axis=-1)[:, None]  # (M, 1)
    c = np.full((len(a), len(t)), float(clearance))
    if clearance > 0:
        if taper_start:
            c = np.minimum(c, t[None, :] * length)
        if taper_end:
            c = np.minimum(c, (1.0 - t[None, :]) * length)
    probes = x[:, :, None, :] + c[:, :, None, None] * _OFFSETS[None, None]  # (M, P, 7, 3)
    values = np.asarray(risk(probes.reshape(-1, 3)), dtype=np.float64).reshape(len(a), -1)
    return np.all(values <= threshold, axis=1)


def find_waypoint(
    risk: RiskField,
    ee: np.ndarray,
    goal: np.ndarray,
    threshold: float,
    rng: np.random.Generator,
    *,
    candidates: int = 256,
    min_reach: float = 0.1,
    reach: float = 0.6,
    clearance: float = 0.05,
    min_height: float = 0.1,
    points: int = 16,
    widen: int = 3,
) -> np.ndarray | None:
    """The waypoint (3,) [m] of the module docstring, or None (direct segment clear, or nothing
    clear among ``candidates`` draws). The search runs at clearance k ``clearance`` for
    k = 1..``widen``, skipping a k at which the direct segment is clear: a wedged arm whose end
    effector's straight way looks clear is held by something wider than its probe (the Panda hand's
    ellipsoid against a heart)."""
    ee, goal = np.asarray(ee, float).reshape(3), np.asarray(goal, float).reshape(3)
    for scale in range(1, int(widen) + 1):
        c = scale * clearance
        if clearance > 0 and segments_clear(risk, ee, goal, threshold, c, points)[0]:
            continue  # clear at this clearance: what blocks is wider than the end effector's probe
        found = _search(risk, ee, goal, threshold, rng, candidates, min_reach, reach, c, min_height, points)
        if found is not None or clearance == 0:
            return found
    return None


def _search(risk, ee, goal, threshold, rng, candidates, min_reach, reach, clearance, min_height, points):
    d = rng.normal(size=(int(candidates), 3))
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    w = ee + rng.uniform(min_reach, reach, size=(len(d), 1)) * d
    w = w[w[:, 2] >= min_height]
    if not len(w):
        return None
    ok = segments_clear(risk, ee, w, threshold, clearance, points, taper_end=False)
    w = w[ok]
    if not len(w):
        return None
    ok = segments_clear(risk, w, goal, threshold, clearance, points, taper_start=False)
    w = w[ok]
    if not len(w):
        return None
    length = np.linalg.norm(w - ee, axis=1) + np.linalg.norm(goal - w, axis=1)
    return w[int(np.argmin(length))].copy()

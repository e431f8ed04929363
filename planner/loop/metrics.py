"""Outcome metrics of a closed-loop run and the Monte Carlo collision audit of the executed path.

Audit: draw D realisations w_1..w_D of every obstacle's parameters; the executed trajectory
collides with realisation m if some robot point at some executed step lies in O(w_m), i.e.
o(p, w_m) <= 0. The robot points are a fixed set of points of each nominal link ellipsoid at the
TRUE joint positions (centre, semi-axis ends, 20 points on the surface and at half radius); the
ellipsoids contain the links, so this over-counts rather than misses contact with the link's
volume between those points only as far as the sampling allows. The reported collision frequency
is (1/D) #{m : collides}, per obstacle and for the union (one independent draw per obstacle).

Points outside an obstacle's local ``bounds`` box grown by ``margin`` (50 % of its size per side)
are not evaluated; without bounds every point is.
"""

from __future__ import annotations

import numpy as np

from kernels.falsify import fibonacci_sphere

# The loop's record (torch, through the selector) and the link ellipsoids (scipy.stats) are
# imported where used: ``riskmppi certify`` needs only ``ellipsoid_probe_points`` (3.5 -> 1.0 s on a 2-core CPU)

__all__ = ["outcome_metrics", "audit_collisions", "ellipsoid_probe_points", "path_length"]


def ellipsoid_probe_points() -> np.ndarray:
    """(P, 3) points of the unit ball: centre, 6 axis ends, a 20-point Fibonacci sphere at radii 1 and 0.5."""
    sphere = fibonacci_sphere(20)
    axes = np.concatenate([np.eye(3), -np.eye(3)])
    return np.concatenate([np.zeros((1, 3)), axes, sphere, 0.5 * sphere])


def path_probe_points(robot, q: np.ndarray) -> np.ndarray:
    """(T x E x P, 3) world probe points of the link ellipsoids along the joint path q (T, nq)."""
    from planner.safety.link_ellipsoids import LinkEllipsoids

    centres, axes = LinkEllipsoids(robot).nominal(np.asarray(q, dtype=np.float64))  # (T, E, 3), (T, E, 3, 3)
    return (centres[..., None, :] + np.einsum("teij,pj->tepi", axes, ellipsoid_probe_points())).reshape(-1, 3)


def near_obstacle(obstacle, points: np.ndarray, margin: float) -> np.ndarray:
    """``points`` (world) in ``obstacle``'s local frame, those within its box grown by ``margin``
    of its size on every side (all of them where it declares no box)."""
    local = obstacle.to_local(points)
    if obstacle.bounds is None:
        return local
    lo, hi = (np.asarray(b, dtype=np.float64) for b in obstacle.bounds)
    grow = margin * (hi - lo)
    return local[np.all((local >= lo - grow) & (local <= hi + grow), axis=1)]


def path_length(points: np.ndarray) -> float:
    """Length of a polyline (T, 3) [m]."""
    points = np.asarray(points, dtype=np.float64)
    if len(points) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


def audit_collisions(
    scene,
    robot,
    q_true: np.ndarray,
    *,
    draws: int = 200,
    seed: int = 0,
    margin: float = 0.5,
    chunk: int = 2_000_000,
) -> dict:
    """Collision frequency of the executed joint path q_true (T+1, nq) [rad]; see the module doc.

    Returns {"draws", "collision_frequency" (union), "per_obstacle": {name: frequency}, "points"}.
    """
    result = {"draws": int(draws), "collision_frequency": 0.0, "per_obstacle": {}, "points": 0}
    if draws <= 0 or not scene.obstacles or len(q_true) == 0:
        return result
    points = path_probe_points(robot, q_true)
    result["points"] = int(len(points))
    rng = np.random.default_rng(seed)
    union = np.zeros(draws, dtype=bool)
    for obstacle in scene.obstacles:
        local = near_obstacle(obstacle, points, margin)
        w = obstacle.sample_parameters(rng, draws)  # (D, k)
        hit = np.zeros(draws, dtype=bool)
        step = max(1, chunk // max(draws, 1))
        for start in range(0, len(local), step):
            # every point against every draw as one matrix product (Obstacle.evaluate)
            hit |= np.any(obstacle.evaluate(local[start : start + step], w) <= 0, axis=0)
        result["per_obstacle"][obstacle.name] = float(hit.mean())
        union |= hit
    result["collision_frequency"] = float(union.mean())
    return result


def outcome_metrics(
    arrays: dict, success_step: int | None, goal_radius: float, wall_seconds: float, budget, audit: dict
) -> dict:
    """The run's outcome object (the ``--json`` output); keys are stable (docs/cli.md)."""
    from planner.loop.record import STAGES

    steps = int(len(arrays["u"]))
    stage_ms = arrays["stage_ms"]

    dt = float(arrays["time"][1] - arrays["time"][0]) if len(arrays["time"]) > 1 else 0.0
    planning_s = float(stage_ms[:, :3].sum()) / 1000.0 if steps else 0.0
    success = success_step is not None
    return {
        "success": success,
        "time_to_goal_s": float(success_step * dt) if success else None,
        "wall_time_s": float(wall_seconds),
        "path_length_m": path_length(arrays["ee"]),
        "steps": steps,
        "final_goal_distance_m": float(arrays["goal_distance"][-1]),
        "goal_radius_m": float(goal_radius),
        "certification_failures": int(np.sum(arrays["gate_attempts"])),
        "fallbacks": int(np.sum(arrays["fallback"])),
        "uncertified_fallbacks": int(np.sum(arrays["uncertified_fallback"])),
        "uncertified_commands": int(np.sum(~np.asarray(arrays["certified"], dtype=bool))),
        "holds": int(np.sum(np.asarray(arrays["applied"]) == "hold")) if "applied" in arrays else 0,
        "certified_steps": int(np.sum(arrays["certified"])),
        "replan_hz": float(steps / planning_s) if planning_s > 0 else None,
        "stage_ms": {name: float(stage_ms[:, i].mean()) if steps else 0.0 for i, name in enumerate(STAGES)},
        "risk": budget.to_dict(),
        "audit": audit,
    }

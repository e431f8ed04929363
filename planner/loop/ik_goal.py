"""A goal configuration from inverse kinematics: the ``configuration`` recovery's joint target.

The goal term alpha_p |p_ee(q) - g| pulls on the joints through the position Jacobian J(q). Near
a singularity (ur5e_rebar: the folded elbow, q3 = 2.92 rad, smallest singular value 0.069) the
pull in the direction the arm must move is weak, and MPPI's short horizon of small noisy samples
does not find the large joint motion the goal needs: the run stalls in front of the goal with
nothing rejected. A joint-space target does not have that problem. ``find_goal_configuration``
looks for one::

    seeds       q_now, and q_now + N(0, spread^2) per joint, clipped to the limits
    solve       damped least squares on the position, S seeds at once (float64, host):
                q <- clip(q + J^T (J J^T + lambda^2 I)^-1 (g - p(q)), lower, upper)
    keep        |p(q) - g| <= tolerance and the straight joint path q_now -> q clear: at
                ``points`` points of it (more on a long path: at most 0.05 rad apart), the risk
                at every link ellipsoid's centre and the ends of its three semi-axes is
                <= threshold (planner/loop/waypoint.py's RiskField)
    choose      the kept solution nearest q_now in joint space (None when none is kept)

When no solution has a clear straight path, ``find_goal_path`` looks for one via configuration
q_v (a two-segment joint path, the smallest roadmap there is)::

    vias        q_now + N(0, spread^2), and points on the straight paths to the nearest solutions
                pushed off them by N(0, (spread / 2)^2), clipped to the limits
    keep        q_now -> q_v clear and q_v -> q clear for one of the ``targets`` nearest solutions q
    choose      the shortest q_now -> q_v -> q in joint space: [q_v, q] (None when none is kept)

The probes are a weaker test than the gate's: seven points per ellipsoid at Delta_o, where the
gate proves the whole inflated ellipsoid inside the safe set. Near a goal at the edge of the
arm's reach (franka_hearts' through-obstacles task 3: the goal 0.83 m from the shoulder) most
probe-clear IK solutions, and the straight ways to them, are not certifiable at all: the arm held
0.11-0.12 m from the goal for 150 steps, aiming at such targets 19 times, while holdable targets
with holdable straight ways lay 0.5-1.1 rad away (docs/benchmarks.md). Given ``holdable`` (the
gate's hold certificate, ``CommandSelector.holdable``), ``find_goal_path`` therefore also asks::

    target      holdable(q), for the ``hold_tries`` nearest probe-clear solutions q
    way         holdable at ``hold_points`` evenly spaced interior points of each straight segment,
                the middle first (a failure ends the check)

and returns the first path that passes; only when none does, the probe-only answer (still better
than nothing: the detour is the alternative).

The target only steers the cost (planner/loop/select.py adds alpha_p |q - q_goal| for a while);
the gate still certifies every command, so a path that is clear only at the probes costs
rejections, never safety.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from planner.loop.waypoint import RiskField

__all__ = [
    "solve_positions",
    "find_goal_configuration",
    "find_goal_path",
    "joint_path_clear",
    "configurations_clear",
]

_SIGNS = np.array([[0.0], [1.0], [-1.0]])  # the centre and the two ends of a semi-axis


def _end_effector(links, q: np.ndarray) -> np.ndarray:
    """(..., 3) world position [m] of the end-effector link for q (..., nq) (float64, host)."""
    chain = links.chain
    pose = links.base @ chain.forward_numpy(q)[..., chain.link_index(links.robot.end_effector_link), :, :]
    return pose[..., :3, 3]


def solve_positions(
    links, goal: np.ndarray, seeds: np.ndarray, lower: np.ndarray, upper: np.ndarray,
    *, iterations: int = 80, damping: float = 0.05, step: float = 0.5, eps: float = 1e-6,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Damped least squares from every seed (S, nq) [rad] toward the end-effector position goal
    (3,) [m], within [lower, upper]: (q (S, nq), |p(q) - goal| (S,) [m]). The Jacobian is a central
    difference of the float64 host FK; each step is at most ``step`` rad per joint."""
    q = np.clip(np.array(seeds, dtype=np.float64), lower, upper)
    S, nq = q.shape
    goal = np.asarray(goal, dtype=np.float64).reshape(3)
    offsets = np.concatenate([np.eye(nq), -np.eye(nq)]) * eps  # (2 nq, nq)
    for _ in range(int(iterations)):
        error = goal - _end_effector(links, q)  # (S, 3)
        p = _end_effector(links, q[:, None, :] + offsets[None])  # (S, 2 nq, 3)
        J = ((p[:, :nq] - p[:, nq:]) / (2 * eps)).transpose(0, 2, 1)  # (S, 3, nq)
        JJt = J @ J.transpose(0, 2, 1) + damping**2 * np.eye(3)
        dq = np.einsum("sij,sj->si", J.transpose(0, 2, 1), np.linalg.solve(JJt, error[..., None])[..., 0])
        dq = np.clip(dq, -step, step)
        q = np.clip(q + dq, lower, upper)
    return q, np.linalg.norm(_end_effector(links, q) - goal, axis=-1)


def joint_path_clear(
    links, risk: RiskField, q_from: np.ndarray, q_to: np.ndarray, threshold: float, points: int = 12,
    resolution: float = 0.05,
) -> np.ndarray:  # fmt: skip
    """(S,) bool: the straight joint paths q_from (nq,) -> q_to (S, nq) keep every link ellipsoid's
    centre and semi-axis ends at risk <= threshold at ``points`` points after the start, or more:
    no joint moves more than ``resolution`` [rad] between two checked points."""
    q_to = np.atleast_2d(np.asarray(q_to, dtype=np.float64))
    longest = float(np.max(np.abs(q_to - q_from))) if q_to.size else 0.0
    points = max(int(points), int(np.ceil(longest / resolution)))
    t = np.linspace(0.0, 1.0, points + 1)[1:]  # the start is where the arm is (certified)
    q = q_from[None, None, :] + t[None, :, None] * (q_to - q_from)[:, None, :]  # (S, P, nq)
    return np.all(configurations_clear(links, risk, q, threshold), axis=1)


def configurations_clear(links, risk: RiskField, q: np.ndarray, threshold: float) -> np.ndarray:
    """(...) bool: configurations q (..., nq) keep every link ellipsoid's centre and semi-axis
    ends at risk <= threshold."""
    centres, axes = links.nominal(q)  # (..., E, 3), (..., E, 3, 3)
    ends = axes.swapaxes(-1, -2)  # (..., E, 3 axes, 3): each semi-axis as a row
    probes = centres[..., None, None, :] + _SIGNS * ends[..., :, None, :]  # (..., E, 3, 3 signs, 3)
    values = np.asarray(risk(probes.reshape(-1, 3)), dtype=np.float64).reshape(*q.shape[:-1], -1)
    return np.all(values <= threshold, axis=-1)


def _solutions(links, goal, q_now, lower, upper, rng, seeds, spread, tolerance, iterations) -> np.ndarray:
    """The IK solutions (K, nq) within ``tolerance`` of goal, nearest q_now first."""
    starts = q_now + spread * rng.normal(size=(max(int(seeds), 1), q_now.size))
    starts[0] = q_now
    q, error = solve_positions(links, goal, starts, lower, upper, iterations=iterations)
    reached = np.flatnonzero(error <= tolerance)
    return q[reached[np.argsort(np.linalg.norm(q[reached] - q_now, axis=1))]]


def find_goal_configuration(
    links, risk: RiskField, goal: np.ndarray, q_now: np.ndarray, lower: np.ndarray, upper: np.ndarray,
    threshold: float, rng: np.random.Generator,
    *, seeds: int = 32, spread: float = 1.0, tolerance: float = 0.01, points: int = 12, iterations: int = 80,
) -> np.ndarray | None:  # fmt: skip
    """A joint configuration (nq,) [rad] whose end effector is within ``tolerance`` [m] of goal
    and whose straight joint path from q_now is clear (module docstring), or None."""
    path = find_goal_path(links, risk, goal, q_now, lower, upper, threshold, rng, seeds=seeds, spread=spread,
                          tolerance=tolerance, points=points, iterations=iterations, vias=0)  # fmt: skip
    return None if path is None else path[0]


def find_goal_path(
    links, risk: RiskField, goal: np.ndarray, q_now: np.ndarray, lower: np.ndarray, upper: np.ndarray,
    threshold: float, rng: np.random.Generator,
    *, seeds: int = 32, spread: float = 1.0, tolerance: float = 0.01, points: int = 12, iterations: int = 80,
    vias: int = 64, targets: int = 4, holdable: Callable[[np.ndarray], bool] | None = None,
    hold_tries: int = 8, hold_points: int = 3,
) -> list[np.ndarray] | None:  # fmt: skip
    """The joint configurations to aim at in turn, ending at one whose end effector is within
    ``tolerance`` [m] of goal: [q] on a clear straight path from q_now, else [q_v, q] through one of
    ``vias`` sampled via configurations (module docstring); None when neither is found. With
    ``holdable``, a path whose target and ways the gate can hold (``hold_tries`` solutions, ``hold_points``
    points per segment) comes first."""
    q_now = np.asarray(q_now, dtype=np.float64)
    lower, upper = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
    solutions = _solutions(links, goal, q_now, lower, upper, rng, seeds, spread, tolerance, iterations)
    if not len(solutions):
        return None
    solutions = solutions[configurations_clear(links, risk, solutions, threshold)]
    if not len(solutions):  # every solution itself is in the risk
        return None
    clear = joint_path_clear(links, risk, q_now, solutions, threshold, points)
    fallback = [solutions[int(np.argmax(clear))].copy()] if clear.any() else None
    if holdable is not None:
        holdable = _remembered(holdable)  # a via shared by several ends is certified once
    held: list[np.ndarray] = []  # targets the gate holds
    held_clear = None  # the nearest of them on a probe-clear straight way
    if holdable is not None:
        tries = np.concatenate([np.flatnonzero(clear), np.flatnonzero(~clear)])[: max(int(hold_tries), 0)]
        for k in tries:
            if not holdable(solutions[k]):
                continue
            held.append(solutions[k])
            if clear[k]:
                if _way_holdable(holdable, q_now, solutions[k], hold_points):
                    return [solutions[k].copy()]
                if held_clear is None:  # a held target on a probe-clear way beats an unheld one
                    held_clear = solutions[k]
        if held_clear is not None:
            fallback = [held_clear.copy()]
    if fallback is not None and not held:
        return fallback
    if int(vias) < 1:
        return fallback
    ends = np.array(held) if held else solutions[: max(int(targets), 1)]
    path = _via_path(links, risk, q_now, ends, lower, upper, threshold, rng, vias, spread, points,
                     holdable, hold_tries, hold_points)  # fmt: skip
    return path if path is not None else fallback


def _remembered(holdable: Callable[[np.ndarray], bool]) -> Callable[[np.ndarray], bool]:
    """``holdable`` with its answers kept per configuration (one search's calls)."""
    answers: dict[bytes, bool] = {}

    def check(q: np.ndarray) -> bool:
        key = np.asarray(q, dtype=np.float64).tobytes()
        if key not in answers:
            answers[key] = bool(holdable(q))
        return answers[key]

    return check


def _way_holdable(holdable: Callable[[np.ndarray], bool], a: np.ndarray, b: np.ndarray, points: int) -> bool:
    """holdable at ``points`` evenly spaced interior points of the straight joint path a -> b, the
    middle first, then outward (a failure ends the check)."""
    t = np.linspace(0.0, 1.0, int(points) + 2)[1:-1]
    for u in t[np.argsort(np.abs(t - 0.5), kind="stable")]:
        if not holdable(a + u * (b - a)):
            return False
    return True


def _via_path(links, risk, q_now, ends, lower, upper, threshold, rng, vias, spread, points,
              holdable, hold_tries, hold_points) -> list[np.ndarray] | None:  # fmt: skip
    """[q_v, q]: the shortest two-segment path through a sampled via whose segments are clear at
    the probes (module docstring); with ``holdable``, the shortest of those, up to ``hold_tries``,
    whose via and ways the gate holds too, else the shortest probe-clear one. None: none clear."""
    n_line = int(vias) // 2
    t = rng.uniform(0.2, 0.8, size=(n_line, 1))
    along = q_now + t * (ends[rng.integers(len(ends), size=n_line)] - q_now)
    candidates = np.concatenate([
        q_now + spread * rng.normal(size=(int(vias) - n_line, q_now.size)),
        along + 0.5 * spread * rng.normal(size=along.shape),
    ])  # fmt: skip
    candidates = np.clip(candidates, lower, upper)
    first = joint_path_clear(links, risk, q_now, candidates, threshold, points)
    if not first.any():
        return None
    candidates = candidates[first]
    options = []  # (length, via, end) for every probe-clear two-segment path
    for end in ends:  # the second segments end -> via (the same straight path, reversed)
        second = joint_path_clear(links, risk, end, candidates, threshold, points)
        lengths = np.linalg.norm(candidates - q_now, axis=1) + np.linalg.norm(candidates - end, axis=1)
        options += [(lengths[k], k, end) for k in np.flatnonzero(second)]
    if not options:
        return None
    options.sort(key=lambda o: o[0])
    if holdable is not None:
        for _, k, end in options[: max(int(hold_tries), 0)]:
            via = candidates[k]
            if (
                holdable(via)
                and _way_holdable(holdable, q_now, via, hold_points)
                and _way_holdable(holdable, via, end, hold_points)
            ):
                return [via.copy(), end.copy()]
    _, k, end = options[0]
    return [candidates[k].copy(), end.copy()]


def holdable_goal_configuration(
    links, risk: RiskField, goal: np.ndarray, q_now: np.ndarray, lower: np.ndarray, upper: np.ndarray,
    threshold: float, holdable: Callable[[np.ndarray], bool], rng: np.random.Generator,
    *, tolerance: float, seeds: int = 64, spread: float = 1.5, limit: int = 8, iterations: int = 120,
) -> tuple[np.ndarray | None, int, int]:  # fmt: skip
    """A configuration (nq,) [rad] with the end effector within ``tolerance`` [m] of goal that
    ``holdable`` accepts (the gate certifies it for holding), or None; with the counts of IK
    solutions found and of those clear of the risk contours (``configurations_clear``), of
    which at most ``limit``, nearest q_now first, are tried. None does not prove that no such
    configuration exists (the IK is sampled): it says the goal is likely out of the certified
    set (e.g. between obstacles closer than the inflated links fit)."""
    q_now = np.asarray(q_now, dtype=np.float64)
    lower, upper = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
    solutions = _solutions(links, goal, q_now, lower, upper, rng, seeds, spread, tolerance, iterations)
    clear = (
        solutions[configurations_clear(links, risk, solutions, threshold)] if len(solutions) else solutions
    )
    for q in clear[: max(int(limit), 0)]:
        if holdable(q):
            return q.copy(), len(solutions), len(clear)
    return None, len(solutions), len(clear)

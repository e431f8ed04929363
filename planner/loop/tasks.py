"""Task generator: the paper's evaluation protocol of 10 tasks with random start and goal
configurations (section IV-C), deterministic by seed, for any scene.

A task is a start configuration q_s and a goal position p_g = FK_ee(q_g) for a second random
configuration q_g. Both are drawn uniformly inside the joint limits shrunk by ``limit_margin`` and
kept only if (1) every probe point of the link ellipsoids grown by ``clearance`` (5 cm) at q_s
and at q_g has Cantelli risk bound <= Delta / 2 for every obstacle (the closed loop's default
Delta_o: the robot starts and ends where the gate can certify it; with the bare ellipsoids at
Delta, some starts could never be certified and every step of such a run fell back), (2) the
end effector is above ``min_height`` at both, and (3) |FK_ee(q_s) - p_g| >= ``min_distance``.
Draws use numpy's default_rng(seed); rejected draws are skipped, so the list depends only on the
seed and the scene.

``through_obstacles``: also require (4) the straight end-effector segment from FK_ee(q_s) to p_g to
cross an obstacle's unsafe set (risk bound > Delta at one of 64 points along it), so that every
task has to go around an obstacle (the uniform draws of (1)-(3) mostly stay clear of the
obstacles, and then the table measures reaching, not avoiding).

``holdable``: a predicate on start configurations, e.g. ``CommandSelector.holdable`` of a closed
loop on the scene: (5) the gate certifies the start for holding. (1) is a probe-point screen; the
gate's certificate is stricter near an obstacle (franka_hearts_narrow: two of three screened
starts could not be certified, and the loop refuses such a start), so a task's start is redrawn
until the gate would accept it. The predicate draws no random numbers: the tasks before the first
refused start are the same with and without it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from planner.errors import InputError
from planner.loop.metrics import ellipsoid_probe_points
from planner.safety.gate import risk_budget
from planner.safety.link_ellipsoids import LinkEllipsoids, inflate_axes
from scenes.robots import load_scene_robot

__all__ = ["Task", "generate_tasks"]


@dataclass(frozen=True)
class Task:
    """start (nq,) [rad]; goal_position (3,) [m]; goal_configuration (nq,) [rad] (one that reaches it)."""

    index: int
    start: np.ndarray
    goal_position: np.ndarray
    goal_configuration: np.ndarray

    def to_dict(self) -> dict:
        return {
            "index": self.index,
            "start": self.start.tolist(),
            "goal_position": self.goal_position.tolist(),
            "goal_configuration": self.goal_configuration.tolist(),
        }


def generate_tasks(
    scene,
    count: int = 10,
    *,
    seed: int = 0,
    limit_margin: float = 0.2,
    min_height: float = 0.1,
    min_distance: float = 0.3,
    max_draws: int = 20_000,
    through_obstacles: bool = False,
    clearance: float = 0.05,
    holdable: Callable[[np.ndarray], bool] | None = None,
) -> list[Task]:
    """``count`` tasks for ``scene`` (see the module docstring). Raises InputError if too few fit."""
    robot = load_scene_robot(scene)
    links = LinkEllipsoids(robot)
    chain = robot.kinematic_chain()
    ee = chain.link_index(robot.end_effector_link)
    lower, upper = robot.lower + limit_margin, robot.upper - limit_margin
    probe = ellipsoid_probe_points()
    rng = np.random.default_rng(seed)
    delta_o = risk_budget(scene.delta, 1).delta_o  # the closed loop's default split of Delta

    def acceptable(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B,) bool and (B, 3) end-effector positions [m] for configurations q (B, nq): (1)-(2)."""
        positions = chain.forward_numpy(q)[:, ee, :3, 3]
        ok = positions[:, 2] >= min_height
        centres, axes = links.nominal(q)  # (B, E, 3), (B, E, 3, 3)
        if clearance > 0:
            axes = inflate_axes(axes, np.full(axes.shape[:2], clearance))
        if scene.obstacles:
            points = centres[:, :, None, :] + np.einsum("beij,pj->bepi", axes, probe)
            risk = scene.risk(points.reshape(-1, 3)).reshape(len(q), -1)
            ok &= ~np.any(risk > delta_o, axis=1)
        return ok, positions

    tasks: list[Task] = []
    refused = 0
    batch = 256  # draws screened at once; drawn in the same order as one at a time
    for first in range(0, max_draws, batch):
        if len(tasks) == count:
            break
        draws = rng.uniform(lower, upper, size=(min(batch, max_draws - first), 2, robot.nq))  # (start, goal)
        ok, positions = acceptable(draws.reshape(-1, robot.nq))
        ok, positions = ok.reshape(-1, 2), positions.reshape(-1, 2, 3)
        ok = ok[:, 0] & ok[:, 1] & (np.linalg.norm(positions[:, 0] - positions[:, 1], axis=1) >= min_distance)
        for i in np.flatnonzero(ok):
            if len(tasks) == count:
                break
            (q_start, q_goal), (p_start, p_goal) = draws[i], positions[i]
            if through_obstacles:
                segment = p_start + np.linspace(0.0, 1.0, 64)[:, None] * (p_goal - p_start)
                if not (scene.obstacles and np.any(scene.risk(segment) > scene.delta)):
                    continue
            if holdable is not None and not holdable(q_start):
                refused += 1
                continue
            tasks.append(Task(len(tasks), q_start.copy(), p_goal.copy(), q_goal.copy()))
    if len(tasks) < count:
        raise InputError(
            f"only {len(tasks)} of {count} tasks fit the scene in {max_draws} draws "
            "(obstacles too close to everything, or limits too tight"
            + ("; or no start-goal segment crosses an obstacle" if through_obstacles else "")
            + (f"; {refused} starts not certifiable for holding" if refused else "")
            + ")"
        )
    return tasks

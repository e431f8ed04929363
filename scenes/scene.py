"""The world model the planner reasons about: robot, start, goal, Delta and uncertain obstacles."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .distributions import Distribution, parse_distribution
from .errors import SceneError
from .obstacle import UncertainObstacle

__all__ = ["Scene", "check_delta"]


def check_delta(delta: float, what: str = "Delta") -> float:
    """Return ``delta`` as float if it lies in (0, 1), else raise SceneError naming ``what``."""
    try:
        value = float(delta)
    except (TypeError, ValueError):
        raise SceneError(f"{what} must be a number in (0, 1), got {delta!r}") from None
    if not (0.0 < value < 1.0):
        raise SceneError(f"{what} must lie in (0, 1), got {value:g}")
    return value


@dataclass
class Scene:
    """A planning problem.

    robot: built-in robot name (``panda``, ``ur5e``) or an absolute URDF path.
    start: (nq,) start joint configuration [rad].
    delta: risk tolerance Delta in (0, 1).
    goal_position: (3,) world [m]; goal_radius: success distance [m].
    obstacles: uncertain obstacles (prim paths as names).
    max_planning_cycles: zbar of the risk budget (paper appendix), or None for the planner default.
    motion_noise: distribution text of the per-step motion noise w_d, or None for the default.
    path: the file it was loaded from, if any.
    end_effector: end-effector link of a URDF robot, or None for the default (the deepest link).
    joints: planned joints of a URDF robot in q order, or None for the default (the movable
    joints on the path from the root to the end effector).
    locked_joints: {joint: value [rad | m]} of a URDF robot's joints locked at other values than 0.
    """

    robot: str
    start: np.ndarray
    delta: float
    goal_position: np.ndarray
    goal_radius: float
    obstacles: list[UncertainObstacle] = field(default_factory=list)
    max_planning_cycles: int | None = None
    motion_noise: str | None = None
    path: str | None = None
    end_effector: str | None = None
    joints: tuple[str, ...] | None = None
    locked_joints: dict[str, float] | None = None

    def __post_init__(self):
        self.start = np.asarray(self.start, dtype=np.float64).reshape(-1)
        self.goal_position = np.asarray(self.goal_position, dtype=np.float64).reshape(3)
        self.delta = check_delta(self.delta)
        if not np.all(np.isfinite(self.start)) or self.start.size == 0:
            raise SceneError("start must be a non-empty list of finite joint angles")
        if not np.all(np.isfinite(self.goal_position)):
            raise SceneError("goal position must be finite")
        if not (np.isfinite(self.goal_radius) and self.goal_radius > 0):
            raise SceneError(f"goal radius must be positive, got {self.goal_radius!r}")
        if self.max_planning_cycles is not None and int(self.max_planning_cycles) < 1:
            raise SceneError(f"maxPlanningCycles must be >= 1, got {self.max_planning_cycles}")
        if self.motion_noise is not None:
            parse_distribution(self.motion_noise)  # raises DistributionError if malformed
        if self.joints is not None:
            self.joints = tuple(str(j) for j in self.joints)
        if self.locked_joints is not None:
            self.locked_joints = {str(k): float(v) for k, v in self.locked_joints.items()}

    @property
    def motion_noise_distribution(self) -> Distribution | None:
        return None if self.motion_noise is None else parse_distribution(self.motion_noise)

    def obstacle(self, name: str) -> UncertainObstacle:
        for ob in self.obstacles:
            if ob.name == name or ob.name.rsplit("/", 1)[-1] == name:
                return ob
        raise KeyError(name)

    def risk(self, points_world: np.ndarray) -> np.ndarray:
        """(n, n_obstacles) Cantelli bounds at (n, 3) world points (float64, NumPy reference)."""
        pts = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
        if not self.obstacles:
            return np.zeros((len(pts), 0))
        return np.stack([ob.risk(pts) for ob in self.obstacles], axis=-1)

    def safe(self, points_world: np.ndarray, delta: float | None = None) -> np.ndarray:
        """(n,) bool: every obstacle's bound <= Delta at the point."""
        delta = self.delta if delta is None else check_delta(delta)
        return np.all(self.risk(points_world) <= delta, axis=-1)

    def summary(self) -> str:
        lines = [
            f"scene: {self.path or '(in memory)'}",
            f"robot: {self.robot}",
            *([f"end effector: {self.end_effector}"] if self.end_effector else []),
            *([f"planned joints: {', '.join(self.joints)}"] if self.joints else []),
            *(
                ["locked joints: " + ", ".join(f"{k}={v:g}" for k, v in self.locked_joints.items())]
                if self.locked_joints
                else []
            ),
            "start: [" + ", ".join(f"{v:.4g}" for v in self.start) + "] rad",
            "goal: ({:.4g}, {:.4g}, {:.4g}) m, radius {:.4g} m".format(*self.goal_position, self.goal_radius),
            f"risk tolerance Delta: {self.delta:g}",
        ]
        if self.max_planning_cycles is not None:
            lines.append(f"max planning cycles (zbar): {self.max_planning_cycles}")
        if self.motion_noise is not None:
            lines.append(f"motion noise w_d: {self.motion_noise}")
        lines.append(f"obstacles: {len(self.obstacles)}")
        for ob in self.obstacles:
            lines.append("  " + ob.describe().replace("\n", "\n  "))
        return "\n".join(lines)

"""The world model the planner reasons about: robot, start, goal, Delta and uncertain obstacles."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .distributions import Distribution, parse_distribution
from .errors import SceneError
from .meshing import contour_bounding_box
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
    collision_from_visual: a URDF robot's links without ``<collision>`` take their ``<visual>``
    shapes as collision geometry.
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
    collision_from_visual: bool = False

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

    def goal_risk(self, goal: np.ndarray | None = None) -> np.ndarray:
        """(n_obstacles,) Cantelli bounds at the goal point (world [m]; default the scene's goal)."""
        goal = self.goal_position if goal is None else np.asarray(goal, dtype=np.float64).reshape(3)
        return self.risk(goal[None])[0]

    def goal_blocked(self, goal: np.ndarray | None = None, delta: float | None = None) -> str | None:
        """One line naming the obstacle whose Delta contour holds the goal point, with the risk
        there, or None when the goal is safe. The certifier never certifies a point whose bound
        exceeds Delta, so no certified motion can bring the end effector to such a goal."""
        goal = self.goal_position if goal is None else np.asarray(goal, dtype=np.float64).reshape(3)
        delta = self.delta if delta is None else check_delta(delta)
        risk = self.goal_risk(goal)
        bad = np.flatnonzero(risk > delta)
        if len(bad) == 0:
            return None
        worst = int(bad[np.argmax(risk[bad])])
        where = "({:.4g}, {:.4g}, {:.4g})".format(*goal)
        fix = "move the goal" if risk[worst] >= 1.0 else "move the goal or raise Delta (riskmppi:riskTolerance, plan --risk)"
        more = f" and {len(bad) - 1} more obstacle(s)" if len(bad) > 1 else ""
        return (
            f"goal {where} lies inside the Delta = {delta:g} contour of {self.obstacles[worst].name}"
            f"{more}: risk {risk[worst]:.3g} > {delta:g} there; no certified motion can reach it: {fix}"
        )

    def summary(self) -> str:
        """What a user checks before planning: the robot, start, goal (and its risk), Delta, and
        per obstacle its polynomial, type, parameter distributions, frame and the world box of
        its Delta contour."""
        details, robot = _robot_details(self)
        prismatic = [] if robot is None else robot.prismatic_joints()
        lines = [
            f"scene: {self.path or '(in memory)'}",
            f"robot: {self.robot}" + details,
            *([f"end effector: {self.end_effector}"] if self.end_effector else []),
            *([f"planned joints: {', '.join(self.joints)}"] if self.joints else []),
            *(
                [f"planned joints (the chain to the end effector): {', '.join(robot.joint_names)}"]
                if not self.joints and robot is not None
                else []
            ),
            *(
                ["locked joints: " + ", ".join(f"{k}={v:g}" for k, v in self.locked_joints.items())]
                if self.locked_joints
                else []
            ),
            *(
                ["collision geometry: the <visual> shapes of links without <collision>"]
                if self.collision_from_visual
                else []
            ),
            "start: [" + ", ".join(f"{v:.4g}" for v in self.start) + "] rad"
            + (f" (m for the prismatic {', '.join(prismatic)})" if prismatic else ""),
            "goal: ({:.4g}, {:.4g}, {:.4g}) m, radius {:.4g} m".format(*self.goal_position, self.goal_radius),
        ]
        if self.obstacles:
            blocked = self.goal_blocked()
            risk = float(self.goal_risk().max())
            lines.append(
                f"  risk at the goal: {risk:.3g}" + ("" if blocked is None else f"  PROBLEM: {blocked}")
            )
        lines.append(f"risk tolerance Delta: {self.delta:g}")
        if self.max_planning_cycles is not None:
            lines.append(f"max planning cycles (zbar): {self.max_planning_cycles}")
        if self.motion_noise is not None:
            lines.append(f"motion noise w_d: {self.motion_noise}")
        lines.append(
            f"obstacles: {len(self.obstacles)}" + ("" if self.obstacles else " (every point is safe)")
        )
        for ob in self.obstacles:
            lines.append("  " + ob.describe().replace("\n", "\n  "))
            lines.append("      " + _contour_line(ob, self.delta))
        return "\n".join(lines)


def _robot_details(scene: Scene):
    """(' (N planned joints, end effector LINK, reach <= R m)' with any PROBLEM and notes, the
    RobotDescription), or ("", None) if the robot cannot be read: the planner reports that error
    itself."""
    from .robots import geometry_problem, goal_reach_problem, load_scene_robot, mesh_problem, robot_notes

    try:
        robot = load_scene_robot(scene, check_geometry=False)
    except SceneError:
        return "", None
    problem = (
        geometry_problem(robot, scene)
        or mesh_problem(robot, scene)
        or goal_reach_problem(robot, scene.goal_position, scene.goal_radius)
    )
    return (
        f" ({robot.nq} planned joints, end effector {robot.end_effector_link}, reach <= {robot.reach():.3g} m)"
        + ("" if problem is None else f"  PROBLEM: {problem}")
        + "".join(f"\n  note: {note}" for note in robot_notes(robot, scene))
    ), robot


def _contour_line(obstacle: UncertainObstacle, delta: float) -> str:
    try:
        box = contour_bounding_box(obstacle, delta)
    except SceneError as exc:
        return f"Delta contour: {exc}"
    if box is None:
        return f"Delta = {delta:g} contour: empty (risk <= Delta everywhere)"
    lo, hi, cut = box
    return (
        f"Delta = {delta:g} contour, world box: x {lo[0]:.3f}..{hi[0]:.3f}, y {lo[1]:.3f}..{hi[1]:.3f}, "
        f"z {lo[2]:.3f}..{hi[2]:.3f} m"
        + ("  (WARNING: it reaches riskmppi:bounds, which cut it: widen them)" if cut else "")
    )

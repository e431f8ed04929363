"""The scenes shipped with riskmppi, built in Python and written with ``scenes.save``.

``python -m scenes.shipped`` rewrites ``scenes/*.usda`` from this file; a test checks that the
committed files still load to the same scenes.

How we read the paper where it is ambiguous (also written into each file's documentation):

- ``w2 ~ N(0.05, 0.01)`` (section IV-C): the second argument is a standard deviation. The paper
  writes the motion noise the same way, ``N(0, sigma)`` with ``sigma = {0.15, 0.20, 0.25}``
  (section IV-D), so N(mean, std) is its convention throughout.
- The hearts' poses and the goal are not given; we place the two hearts side by side between
  the Panda's start and goal with a gap the arm can pass through (or go around).
- The UR5e worker's forearms are ellipsoids with normally distributed centres (std 2 cm per axis)
  and the nozzle goal between the hands; sizes are a typical adult forearm.
- The forearms' distance is not given either. With their centres at y = +-0.2 m no UR5e
  configuration with the nozzle at the goal can be certified for holding (so no run can reach
  it); the least distance that allows one is +-0.24 m at the scene's noise N(0, 0.15) and
  +-0.26 m at the study's largest, N(0, 0.25) (docs/benchmarks.md, "The UR5e study's goal").
  They stand at +-0.28 m: that distance plus 2 cm, as for franka_hearts_narrow.
"""

from __future__ import annotations

import pathlib

import numpy as np

from .distributions import parse_distribution
from .obstacle import UncertainObstacle
from .polynomial import parse_polynomial
from .scene import Scene
from .usd import save

__all__ = ["franka_hearts", "franka_hearts_narrow", "ur5e_rebar", "sphere_radius", "write_all", "SHIPPED"]

HEART = "(25*x**2 + 225/4*y**2 + 25*z**2 - 1)**3 - 3125*x**2*z**3 - 5625/16*y**2*z**3 - w"
PANDA_READY = [0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398]
UR5E_HOME = [0.0, -1.570796, 1.570796, -1.570796, -1.570796, 0.0]

NOTES = __doc__.split("How we read", 1)[1].split("\n", 1)[1].strip()


def _pose(translation, yaw_deg: float = 0.0) -> np.ndarray:
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    T = np.eye(4)
    T[:3, :3] = np.round([[c, -s, 0], [s, c, 0], [0, 0, 1]], 15)  # exact 0/1 at right angles
    T[:3, 3] = translation
    return T


def _obstacle(name, expression, parameters, distributions, pose, bounds=None) -> UncertainObstacle:
    variables = ("x", "y", "z", *parameters)
    return UncertainObstacle(
        name=f"/World/Obstacles/{name}",
        polynomial=parse_polynomial(expression, variables),
        parameters=tuple(parameters),
        distributions=tuple(parse_distribution(d) for d in distributions),
        local_to_world=pose,
        bounds=bounds,
        expression=expression,
    )


def franka_hearts() -> Scene:
    """Paper section IV-C: Panda between two uncertain heart-shaped obstacles, Delta = 0.3."""
    return _franka_hearts(0.45)


def _franka_hearts(offset: float) -> Scene:
    """franka_hearts with the hearts' centres at y = +-offset [m]."""
    # Local heart: width 0.46 m along x, depth 0.27 m along y, height 0.44 m along z. Yawed by
    # 90 deg so the hearts show their broad side to the robot. Centres at y = +-0.45: the gap
    # between the contours is >= 0.42 m at Delta = 0.3 and >= 0.415 m at the gate's Delta_o = 0.15,
    # ~7 cm wider than the Panda hand's inflated link ellipsoid (0.34 m along its longest axis in
    # the start orientation). At y = +-0.36 (gap 0.23 m) the hand could only pass turned by ~90 deg
    # about its axis, which the planner never found; at +-0.42 (gap 0.355 m) the run with seed 1
    # stalled in the gap with every command uncertified.
    box = (np.array([-0.3, -0.2, -0.3]), np.array([0.3, 0.2, 0.32]))
    return Scene(
        robot="panda",
        start=PANDA_READY,
        delta=0.3,
        goal_position=[0.68, 0.0, 0.32],
        goal_radius=0.1,
        obstacles=[
            _obstacle("Heart1", HEART, ["w"], ["uniform(-0.1, 0.1)"], _pose([0.5, offset, 0.45], 90.0), box),
            _obstacle("Heart2", HEART, ["w"], ["normal(0.05, 0.01)"], _pose([0.5, -offset, 0.45], 90.0), box),
        ],
        max_planning_cycles=500,
        motion_noise="normal(0.2, 0.2)",
    )


NARROW_HEART_OFFSET = 0.445
"""|y| [m] of the hearts in franka_hearts_narrow: the smallest offset at which the Panda's hold
ellipsoids at its crossing pose are certified against both hearts at Delta_o = 0.15 (0.4254 m,
``benchmarks/narrow_gap.py``, 2026-12-16) plus 2 cm."""


def franka_hearts_narrow() -> Scene:
    """franka_hearts with the paper's narrow space: the hearts as close as the certified hand allows plus 2 cm."""
    # benchmarks/narrow_gap.py: the hand's hold ellipsoids (one-step noise at Delta_ell = 3e-4)
    # at the pose where the default run crosses the hearts' plane are certified down to an offset
    # of 0.4254 m (origins 0.851 m apart); Cantelli's Delta_o = 0.15 contour of the hearts
    # reaches far beyond their mean surface, so the certified gap is much wider than the hand.
    return _franka_hearts(NARROW_HEART_OFFSET)


#: y [m] of the forearms' centres in ur5e_rebar (the module docstring says why)
UR5E_FOREARM_Y = 0.28


def _forearm(cx: str, cy: str, cz: str) -> str:
    return f"((x - {cx})/0.13)**2 + ((y - {cy})/0.045)**2 + ((z - {cz})/0.045)**2 - 1"


def ur5e_rebar() -> Scene:
    """Paper section IV-D: UR5e tying rebars between a worker's uncertain forearms, Delta = 0.1."""
    params = ["cx", "cy", "cz"]
    noise = ["normal(0, 0.02)"] * 3
    box = (np.array([-0.25, -0.15, -0.15]), np.array([0.25, 0.15, 0.15]))
    return Scene(
        robot="ur5e",
        start=UR5E_HOME,
        delta=0.1,
        goal_position=[0.52, 0.0, 0.35],
        goal_radius=0.05,
        obstacles=[
            _obstacle(
                "LeftForearm", _forearm(*params), params, noise, _pose([0.68, UR5E_FOREARM_Y, 0.35]), box
            ),
            _obstacle(
                "RightForearm", _forearm(*params), params, noise, _pose([0.68, -UR5E_FOREARM_Y, 0.35]), box
            ),
        ],
        max_planning_cycles=300,
        motion_noise="normal(0, 0.15)",
    )


def sphere_radius() -> Scene:
    """A small scene: the Panda passes a sphere whose radius is uniform on [0.10, 0.12] m."""
    return Scene(
        robot="panda",
        start=PANDA_READY,
        delta=0.1,
        goal_position=[0.5, 0.2, 0.35],
        goal_radius=0.1,
        obstacles=[
            _obstacle(
                "Sphere",
                "x**2 + y**2 + z**2 - w**2",
                ["w"],
                ["uniform(0.10, 0.12)"],
                _pose([0.56, 0.0, 0.62]),
            )
        ],
        max_planning_cycles=200,
        motion_noise="normal(0.2, 0.2)",
    )


SHIPPED = {
    "franka_hearts": franka_hearts,
    "franka_hearts_narrow": franka_hearts_narrow,
    "ur5e_rebar": ur5e_rebar,
    "sphere_radius": sphere_radius,
}


def write_all(directory: str | pathlib.Path | None = None) -> list[pathlib.Path]:
    directory = pathlib.Path(directory or pathlib.Path(__file__).parent)
    paths = []
    for name, build in SHIPPED.items():
        doc = f"riskmppi scene {name}: {build.__doc__}\n\n{NOTES}"
        paths.append(save(build(), directory / f"{name}.usda", comment=doc))
    return paths


if __name__ == "__main__":
    for p in write_all():
        print("wrote", p)

"""What a viewer draws: the static scene once, then one StepInfo at a time (viser scene tree).

Node names (so tools and tests can find them; planner/viewer/server.py's docstring says what each
shows): /ground, /goal, /robot/<link>, /obstacles/<name>/{scan,mean,contour}, /ellipsoids/<link>,
/rollouts/sampled, /rollouts/chosen, /trail, /park. Poses come from the float64 reference FK
``KinematicChain.forward_numpy``; ``draw`` runs on the viewer's drawing thread.
"""

from __future__ import annotations

import numpy as np

from planner.errors import InputError
from planner.safety.link_ellipsoids import LinkEllipsoids
from planner.viewer.geometry import (
    ellipsoid_pose,
    mean_surface_mesh,
    polyline_segments,
    quaternions_wxyz,
    robot_link_meshes,
)
from scenes.meshing import risk_contour_mesh

__all__ = ["VERDICT_COLOURS", "ViewerScene"]

VERDICT_COLOURS = {
    "certified": (40, 190, 80),
    "unsafe": (225, 40, 40),
    "undecided": (240, 170, 20),
    "skipped": (150, 150, 160),
}
ROLLOUT_COLOUR, CHOSEN_COLOUR, TRAIL_COLOUR = (0, 200, 230), (255, 140, 0), (60, 60, 200)
CONTOUR_COLOUR, MEAN_COLOUR, SCAN_COLOUR = (230, 40, 40), (150, 70, 140), (170, 170, 170)
GOAL_COLOUR = (40, 200, 60)
PARK_COLOUR = (250, 200, 0)


class ViewerScene:
    """The viser scene of one run: builds every node in ``__init__``, then only moves them.

    server: a ``viser.ViserServer``. scene: scenes.Scene. robot: RobotDescription.
    geometry: ``visual`` or ``collision`` robot meshes. contour_delta: the Delta of the drawn
    risk contours, meshed with ``contour_resolution`` cells along each obstacle box's longest side.
    """

    def __init__(self, server, scene, robot, *, geometry: str, contour_delta: float, contour_resolution: int):
        self.server, self.scene, self.robot = server, scene, robot
        self.chain = robot.kinematic_chain()
        self.contour_resolution = int(contour_resolution)
        self.contour_delta = float(contour_delta)
        s = server.scene
        s.add_grid("/ground", width=2.0, height=2.0, cell_size=0.1, position=(0.0, 0.0, 0.0))
        goal = np.asarray(scene.goal_position, dtype=np.float64)
        s.add_icosphere(
            "/goal", radius=float(scene.goal_radius), color=GOAL_COLOUR, position=goal, opacity=0.7
        )
        self.robot_nodes = {}
        for link, mesh in robot_link_meshes(robot, geometry).items():
            if link in self.chain.link_names:
                self.robot_nodes[link] = s.add_mesh_trimesh(f"/robot/{link}", mesh)
        self._link_index = {link: self.chain.link_index(link) for link in self.robot_nodes}
        self._ee_index = self.chain.link_index(robot.end_effector_link)
        self._links = None  # LinkEllipsoids, made on first use (nominal ellipsoids)
        for obstacle in scene.obstacles:
            name = _node_name(obstacle.name)
            if obstacle.mesh is not None:
                vertices, faces = obstacle.mesh
                s.add_mesh_simple(f"/obstacles/{name}/scan", vertices, faces, color=SCAN_COLOUR)
            else:
                vertices, faces = mean_surface_mesh(obstacle, self.contour_delta, self.contour_resolution)
                if len(faces):
                    s.add_mesh_simple(f"/obstacles/{name}/mean", vertices, faces, color=MEAN_COLOUR)
        self.contour_nodes = {}
        self.mesh_contours(self.contour_delta)
        self.ellipsoid_nodes = {
            link: s.add_icosphere(f"/ellipsoids/{link}", radius=1.0, subdivisions=2, opacity=0.2,
                                  color=VERDICT_COLOURS["skipped"], visible=False)
            for link in robot.ellipsoid_links
        }  # fmt: skip
        empty = np.zeros((1, 2, 3), dtype=np.float32)
        self.rollout_node = s.add_line_segments("/rollouts/sampled", empty, ROLLOUT_COLOUR, thickness=0.003)
        self.chosen_node = s.add_line_segments("/rollouts/chosen", empty, CHOSEN_COLOUR, thickness=0.008)
        self.trail_node = s.add_line_segments("/trail", empty, TRAIL_COLOUR, thickness=0.005)
        # the committed park's end effector: where the arm holds when no plan step is certified
        self.park_node = s.add_icosphere("/park", radius=0.02, color=PARK_COLOUR, opacity=0.8, visible=False)
        # look between the robot's base (the world origin) and the goal, from the front right
        centre = 0.5 * goal + np.array([0.0, 0.0, 0.25])
        server.initial_camera.position = (centre[0] + 1.2, centre[1] - 1.2, centre[2] + 0.6)
        server.initial_camera.look_at = tuple(centre)

    def mesh_contours(self, delta: float) -> None:
        """(Re)mesh every obstacle's Delta risk contour and replace its node (the caller holds the
        viewer's lock while a drawing thread runs)."""
        if not 0.0 < delta < 1.0:
            raise InputError(f"Delta {delta}: expected a number in (0, 1)")
        meshes = {
            _node_name(o.name): risk_contour_mesh(o, delta, self.contour_resolution)
            for o in self.scene.obstacles
        }
        with self.server.atomic():
            for name, (vertices, faces) in meshes.items():
                old = self.contour_nodes.pop(name, None)
                if old is not None:
                    old.remove()
                if len(faces):
                    self.contour_nodes[name] = self.server.scene.add_mesh_simple(
                        f"/obstacles/{name}/contour", vertices, faces, color=CONTOUR_COLOUR, opacity=0.3,
                        side="double", cast_shadow=False, receive_shadow=False,
                    )  # fmt: skip
            self.contour_delta = float(delta)

    def draw(self, info, controls) -> None:
        """Pose every node for one StepInfo; ``controls`` (ViewerControls) says how many rollouts
        and whether the ellipsoids are shown."""
        links = self.chain.forward_numpy(np.asarray(info.q, dtype=np.float64))
        poses = links[list(self._link_index.values())]
        for node, T, wxyz in zip(self.robot_nodes.values(), poses, quaternions_wxyz(poses[:, :3, :3])):
            node.position, node.wxyz = T[:3, 3], wxyz
        rollouts = np.asarray(info.rollouts_ee, dtype=np.float64)
        if rollouts.size == 0 and info.rollouts_q is not None and np.size(info.rollouts_q):
            rollouts = self.chain.forward_numpy(info.rollouts_q)[..., self._ee_index, :3, 3]
        available = len(rollouts) if rollouts.ndim == 3 else 0
        shown = rollouts[: controls.rollouts_shown(available)] if available else rollouts
        _set_segments(self.rollout_node, polyline_segments(shown), ROLLOUT_COLOUR)
        chosen = info.chosen_ee if info.chosen_ee is not None else (rollouts[0] if available else None)
        _set_segments(
            self.chosen_node, polyline_segments(chosen[None]) if chosen is not None else None, CHOSEN_COLOUR
        )
        trail = (
            None
            if info.trail is None or len(info.trail) < 2
            else polyline_segments(np.asarray(info.trail)[None])
        )
        _set_segments(self.trail_node, trail, TRAIL_COLOUR)
        if info.park is not None:
            park = self.chain.forward_numpy(np.asarray(info.park, dtype=np.float64))[self._ee_index]
            self.park_node.position, self.park_node.visible = park[:3, 3], True
        else:
            self.park_node.visible = False
        self._draw_ellipsoids(info, controls.ellipsoids_shown)

    def _draw_ellipsoids(self, info, shown: bool) -> None:
        if not shown:
            for node in self.ellipsoid_nodes.values():
                node.visible = False
            return
        if info.ellipsoids is None:
            if self._links is None:
                self._links = LinkEllipsoids(self.robot)
            centres, axes = self._links.nominal(np.asarray(info.q, dtype=np.float64))
        else:
            centres, axes = info.ellipsoids
        verdicts = info.ellipsoid_verdicts or [info.verdict] * len(centres)
        rotations, scales = ellipsoid_pose(axes)
        for k, node in enumerate(self.ellipsoid_nodes.values()):
            if k >= len(centres):
                node.visible = False
                continue
            node.position, node.wxyz = centres[k], rotations[k]
            node.scale = tuple(float(v) for v in scales[k])
            node.color = VERDICT_COLOURS.get(verdicts[k], VERDICT_COLOURS["skipped"])
            node.visible = True


def _node_name(prim_path: str) -> str:
    return "".join(c if c.isalnum() or c in "_-" else "_" for c in prim_path.rsplit("/", 1)[-1]) or "obstacle"


def _set_segments(node, segments: np.ndarray | None, colour) -> None:
    if segments is None or len(segments) == 0:
        node.visible = False
        return
    node.points = segments
    node.colors = np.broadcast_to(np.asarray(colour, dtype=np.uint8), segments.shape).copy()
    node.visible = True

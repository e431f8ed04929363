"""See the planner think: a viser web view of a run, live while planning or replayed from a record.

What it draws (scene-tree names in brackets, so tools and tests can find them):

- the robot [/robot/<link>]: its URDF visual meshes (collision geometry where a link has no
  visual), each link posed by the float64 reference FK ``KinematicChain.forward_numpy(q)``;
- each obstacle [/obstacles/<name>/...]: its scanned mesh if the scene has one [scan], else the
  mean surface { p : E[o(p, w)] = 0 } [mean]; and the boundary of its unsafe set
  { p : risk(p) > Delta } [contour] in translucent red (``scenes.meshing.risk_contour_mesh``),
  at Delta = Delta_o (the level the gate certifies at) until the Delta slider re-meshes it;
- the goal [/goal]: a green sphere of the success radius;
- the committed park [/park]: a yellow dot at its end effector (planner/loop/: where the arm
  holds when no plan step is certified);
- the end-effector paths of the current step's lowest-cost rollouts [/rollouts/sampled] (cyan,
  lowest cost first, as many as the "rollouts shown" slider says), the chosen one
  [/rollouts/chosen] (orange: the lowest-cost rollout, the one run records keep first) and the
  executed end-effector trail [/trail];
- the link ellipsoids the gate checks [/ellipsoids/<link>], coloured by verdict: green certified,
  red unsafe, amber undecided, grey not checked.

The panel shows step, simulated time, replanning rate 1 / (optimize + predict + certify) [Hz],
Delta / Delta_o / Delta_ell, certified steps, rejections (re-optimisations) and fallbacks.
Controls: Pause / Resume and Step (live: they hold the planning loop inside its progress
callback; replay: play and single-step), rollouts shown, Delta contour; in replay a time slider.

Cost: viser is imported only when a viewer is made (``riskmppi plan`` without ``--view`` never
imports it). Live updates are throttled to ``ViewerConfig.max_rate_hz``; a throttled step costs a
clock read. A drawn step hands a StepInfo of copies to the viewer's drawing thread (FK of the
robot and the rollouts, ellipsoid poses, viser messages happen there) and does not wait for it;
the two threads still share the GIL (docs/benchmarks.md, "Viewer overhead").
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np

from planner.errors import InputError
from planner.viewer.geometry import (
    ellipsoid_pose,
    mean_surface_mesh,
    polyline_segments,
    quaternions_wxyz,
    robot_link_meshes,
)

__all__ = [
    "ViewerConfig",
    "StepInfo",
    "LiveViewer",
    "VERDICT_COLOURS",
]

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


@dataclass
class ViewerConfig:
    """Settings of the web view."""

    host: str = "127.0.0.1"
    """Interface to bind: loopback by default, so a run is not published to the network."""
    port: int = 8080
    """TCP port (viser moves on to the next free one if it is taken; ``LiveViewer.url`` tells)."""
    max_rate_hz: float = 10.0
    """Most scene updates per second in live mode; steps in between are only counted."""
    shown_rollouts: int = 8
    """Rollouts drawn initially (the slider goes up to what the step provides)."""
    geometry: str = "visual"
    """Robot meshes: ``visual`` (URDF <visual>, falling back to <collision>) or ``collision``."""
    contour_resolution: int = 48
    """Marching-cubes cells along the longest side of each obstacle box."""
    delta: float | None = None
    """Initial Delta of the drawn contours (None: Delta_o of the run's risk budget)."""
    light_rendering: bool = False
    """No shadows and no environment map: 3x faster drawing for browsers without a GPU."""


@dataclass
class StepInfo:
    """What one frame of the view shows; the closed loop (live) or a run record (replay) fills it.

    step: control step index t. q: (nq,) true joint positions [rad] of the robot drawn.
    rollouts_ee: (R, H, 3) [m] end-effector paths of the step's rollouts, lowest cost first.
    rollouts_q: (R, H, nq) [rad] their joint paths instead (the viewer's thread does the FK).
    chosen_ee: (H, 3) [m] the chosen path (None: rollouts_ee[0]).
    trail: (k, 3) [m] executed end-effector positions so far (None: the viewer traces the drawn
    frames' end effector itself).
    ellipsoids: (centres (E, 3), axes (E, 3, 3)) [m], E = {c + L u : |u| <= 1}, or None: the
    nominal link ellipsoids at q.
    ellipsoid_verdicts: (E,) per-ellipsoid verdict, or None: every ellipsoid gets ``verdict``.
    verdict: certified | unsafe | undecided | skipped (the step's gate outcome).
    fallback: the fallback command was applied. stage_ms: (4,) optimize, predict, certify,
    simulate [ms]. goal_distance [m]. time_s: simulated time [s].
    certified_steps, rejections, fallbacks: running totals up to and including this step
    (fallbacks: hold steps). applied: ``plan`` | ``hold`` (what the step applied; planner/loop/).
    park: (nq,) [rad] the committed park after the step (its end effector is drawn), or None.
    tube_exits: running total. gate: ``on`` or the ablation's ``off (UNSAFE ...)`` label.
    total_steps: steps of the whole run (replay) or None (live).
    """

    step: int
    q: np.ndarray
    rollouts_ee: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 3)))
    rollouts_q: np.ndarray | None = None
    chosen_ee: np.ndarray | None = None
    trail: np.ndarray | None = None
    ellipsoids: tuple[np.ndarray, np.ndarray] | None = None
    ellipsoid_verdicts: list[str] | None = None
    verdict: str = "skipped"
    fallback: bool = False
    stage_ms: np.ndarray = field(default_factory=lambda: np.zeros(4))
    goal_distance: float = float("nan")
    time_s: float = 0.0
    certified_steps: int = 0
    rejections: int = 0
    fallbacks: int = 0
    applied: str = "plan"
    park: np.ndarray | None = None
    tube_exits: int = 0
    gate: str = "on"
    total_steps: int | None = None


# -- the viewer -------------------------------------------------------------------------------


class LiveViewer:
    """A viser server that draws a scene, a robot and one StepInfo at a time.

    scene: scenes.Scene. robot: RobotDescription. budget: dict with delta, delta_o, delta_ell
    (``RiskBudget.to_dict()`` or RUN.json's "risk"). replay: a callable frame index -> StepInfo
    with ``frames`` frames, for the time slider and play (None: live mode).
    """

    def __init__(
        self,
        scene,
        robot,
        budget: dict,
        config: ViewerConfig | None = None,
        *,
        replay=None,
        frames: int = 0,
    ):
        import viser

        self.config = cfg = config or ViewerConfig()
        if not 0 <= int(cfg.port) <= 65535:
            raise InputError(f"--port {cfg.port}: expected a TCP port in 0..65535")
        self.scene, self.robot, self.budget = scene, robot, dict(budget)
        self.chain = robot.kinematic_chain()
        self._lock = threading.RLock()
        self._resume = threading.Event()
        self._resume.set()
        self._step_once = False
        self._last_push = -np.inf
        self._last_info: StepInfo | None = None
        self._replay, self._frames = replay, int(frames)
        self._stop = threading.Event()
        _check_host(cfg.host)
        try:
            self.server = viser.ViserServer(host=cfg.host, port=int(cfg.port), verbose=False)
        except OSError as exc:
            raise InputError(f"cannot serve on {cfg.host}:{cfg.port} ({exc})") from None
        self.server.scene.set_up_direction("+z")
        if cfg.light_rendering:
            self.server.scene.configure_default_lights(True, cast_shadow=False)
            self.server.scene.configure_environment_map(hdri=None)
        try:
            self._build_static()
            self._build_gui()
        except BaseException:
            self.server.stop()  # do not leave a half-built page holding the port
            raise
        self._pending: StepInfo | None = None
        self._handoff = threading.Lock()
        self._submitted = self._drawn = 0  # tickets of update() calls handed over / drawn
        self._draw_wanted = threading.Event()
        self._drawer = threading.Thread(target=self._draw_loop, name="riskmppi-viewer", daemon=True)
        self._drawer.start()
        self._player = None
        if replay is not None:
            self._player = threading.Thread(target=self._play_loop, name="riskmppi-replay", daemon=True)
            self._player.start()
            self.show_frame(0)

    @property
    def url(self) -> str:
        return f"http://{self.server.get_host()}:{self.server.get_port()}"

    def scene_node_names(self) -> list[str]:
        """Names of the nodes in viser's server-side scene tree."""
        return sorted(self.server.scene._handle_from_node_name)

    def close(self) -> None:
        """Stop the replay thread, release a paused planner and stop the server."""
        self._stop.set()
        self._resume.set()
        for thread in (self._player, self._drawer):
            if thread is not None:
                thread.join(timeout=2.0)
        self.server.stop()

    # -- static scene --------------------------------------------------------------------------
    def _build_static(self) -> None:
        s, scene = self.server.scene, self.scene
        s.add_grid("/ground", width=2.0, height=2.0, cell_size=0.1, position=(0.0, 0.0, 0.0))
        goal = np.asarray(scene.goal_position, dtype=np.float64)
        s.add_icosphere(
            "/goal", radius=float(scene.goal_radius), color=GOAL_COLOUR, position=goal, opacity=0.7
        )
        self.robot_nodes = {}
        for link, mesh in robot_link_meshes(self.robot, self.config.geometry).items():
            if link in self.chain.link_names:
                self.robot_nodes[link] = s.add_mesh_trimesh(f"/robot/{link}", mesh)
        self._link_index = {link: self.chain.link_index(link) for link in self.robot_nodes}
        self._ee_index = self.chain.link_index(self.robot.end_effector_link)
        self._trail: list[tuple[int, np.ndarray]] = []
        self._links = None  # LinkEllipsoids, made on first use (nominal ellipsoids)
        for obstacle in scene.obstacles:
            name = _node_name(obstacle.name)
            if obstacle.mesh is not None:
                vertices, faces = obstacle.mesh
                s.add_mesh_simple(f"/obstacles/{name}/scan", vertices, faces, color=SCAN_COLOUR)
            else:
                vertices, faces = mean_surface_mesh(
                    obstacle, self.contour_delta, self.config.contour_resolution
                )
                if len(faces):
                    s.add_mesh_simple(f"/obstacles/{name}/mean", vertices, faces, color=MEAN_COLOUR)
        self.contour_nodes = {}
        self._mesh_contours(self.contour_delta)
        self.ellipsoid_nodes = {
            link: s.add_icosphere(f"/ellipsoids/{link}", radius=1.0, subdivisions=2, opacity=0.2,
                                  color=VERDICT_COLOURS["skipped"], visible=False)
            for link in self.robot.ellipsoid_links
        }  # fmt: skip
        empty = np.zeros((1, 2, 3), dtype=np.float32)
        self.rollout_node = s.add_line_segments("/rollouts/sampled", empty, ROLLOUT_COLOUR, thickness=0.003)
        self.chosen_node = s.add_line_segments("/rollouts/chosen", empty, CHOSEN_COLOUR, thickness=0.008)
        self.trail_node = s.add_line_segments("/trail", empty, TRAIL_COLOUR, thickness=0.005)
        # the committed park's end effector: where the arm holds when no plan step is certified
        self.park_node = s.add_icosphere("/park", radius=0.02, color=PARK_COLOUR, opacity=0.8, visible=False)
        # look between the robot's base (the world origin) and the goal, from the front right
        centre = 0.5 * goal + np.array([0.0, 0.0, 0.25])
        self.server.initial_camera.position = (centre[0] + 1.2, centre[1] - 1.2, centre[2] + 0.6)
        self.server.initial_camera.look_at = tuple(centre)

    @property
    def contour_delta(self) -> float:
        if getattr(self, "_contour_delta", None) is None:
            d = self.config.delta if self.config.delta is not None else self.budget.get("delta_o")
            self._contour_delta = float(d if d is not None else self.scene.delta)
        return self._contour_delta

    def _mesh_contours(self, delta: float) -> None:
        """(Re)mesh every obstacle's Delta risk contour and replace its node."""
        from scenes.meshing import risk_contour_mesh

        if not 0.0 < delta < 1.0:
            raise InputError(f"Delta {delta}: expected a number in (0, 1)")
        meshes = {
            _node_name(o.name): risk_contour_mesh(o, delta, self.config.contour_resolution)
            for o in self.scene.obstacles
        }
        with self._lock, self.server.atomic():
            for name, (vertices, faces) in meshes.items():
                old = self.contour_nodes.pop(name, None)
                if old is not None:
                    old.remove()
                if len(faces):
                    self.contour_nodes[name] = self.server.scene.add_mesh_simple(
                        f"/obstacles/{name}/contour", vertices, faces, color=CONTOUR_COLOUR, opacity=0.3,
                        side="double", cast_shadow=False, receive_shadow=False,
                    )  # fmt: skip
            self._contour_delta = float(delta)

    # -- GUI -----------------------------------------------------------------------------------
    def _build_gui(self) -> None:
        gui = self.server.gui
        self.status = gui.add_markdown("waiting for the first step ...")
        self.pause_button = gui.add_button("Pause" if self._replay is None else "Play")
        self.step_button = gui.add_button("Step")
        self.rollout_slider = gui.add_slider(
            "rollouts shown", min=0, max=max(self.config.shown_rollouts, 1), step=1,
            initial_value=self.config.shown_rollouts,
        )  # fmt: skip
        self.ellipsoid_checkbox = gui.add_checkbox("link ellipsoids", initial_value=True)
        self.delta_slider = gui.add_slider(
            "Delta contour", min=0.001, max=0.999, step=0.001, initial_value=round(self.contour_delta, 3)
        )
        self.time_slider = None
        if self._replay is not None:
            self.time_slider = gui.add_slider("time step", min=0, max=max(self._frames - 1, 1), step=1,
                                              initial_value=0)  # fmt: skip
            self.speed_slider = gui.add_slider("play [steps/s]", min=1, max=60, step=1, initial_value=10)
            self.time_slider.on_update(lambda _: self.show_frame(int(self.time_slider.value)))
            self._resume.clear()  # a replay starts paused
        self.pause_button.on_click(lambda _: self.toggle_pause())
        self.step_button.on_click(lambda _: self.step())
        self.rollout_slider.on_update(lambda _: self._redraw())
        self.ellipsoid_checkbox.on_update(lambda _: self._redraw())
        self.delta_slider.on_update(lambda _: self._mesh_contours(float(self.delta_slider.value)))

    @property
    def paused(self) -> bool:
        return not self._resume.is_set()

    def toggle_pause(self) -> None:
        """Pause (live: the planner waits in its callback; replay: stop playing) or resume."""
        if self.paused:
            self._resume.set()
        else:
            self._resume.clear()
        running = "Pause" if self._replay is None else "Stop"
        stopped = "Resume" if self._replay is None else "Play"
        self.pause_button.label = stopped if self.paused else running

    def step(self) -> None:
        """While paused: let one step through (live) or show the next frame (replay)."""
        if self._replay is not None:
            self.show_frame(min(int(self.time_slider.value) + 1, self._frames - 1))
        elif self.paused:
            self._step_once = True
            self._resume.set()

    # -- per step ------------------------------------------------------------------------------
    def wants_update(self) -> bool:
        """Whether ``update`` would draw now (paused or the throttle interval has passed)."""
        return self.paused or time.monotonic() - self._last_push >= 1.0 / self.config.max_rate_hz

    def update(self, info: StepInfo, force: bool = False) -> bool:
        """Hand ``info`` to the drawing thread unless throttled (returns whether it was taken);
        the caller does not wait for the drawing. Live and paused: blocks until Resume or Step is
        pressed (or ``close``), which holds the planning loop."""
        drawn = False
        if force or self.wants_update():
            with self._handoff:  # not self._lock: a draw in progress must not hold the planner
                self._pending, self._last_push = info, time.monotonic()
                self._submitted += 1
                self._draw_wanted.set()
            drawn = True
        if self._replay is None:
            if self._step_once:
                self._step_once = False
                self._resume.clear()
            while not self._resume.wait(timeout=0.1):
                if self._stop.is_set():
                    break
        return drawn

    def flush(self, timeout: float = 5.0) -> None:
        """Wait until the drawing thread has drawn the last StepInfo handed to ``update``."""
        deadline = time.monotonic() + timeout
        while self._drawn < self._submitted and time.monotonic() < deadline:
            time.sleep(0.005)

    def _draw_loop(self) -> None:
        while not self._stop.is_set():
            if not self._draw_wanted.wait(timeout=0.1):
                continue
            with self._handoff:
                info, self._pending = self._pending, None
                ticket = self._submitted
                self._draw_wanted.clear()
            if info is not None:
                self._draw(info)
            self._drawn = ticket

    def show_frame(self, index: int) -> None:
        """Replay: draw frame ``index`` and move the time slider there."""
        if self._replay is None:
            raise InputError("show_frame: this viewer has no run record (live mode)")
        index = int(np.clip(index, 0, self._frames - 1))
        self._draw(self._replay(index))
        if self.time_slider is not None and int(self.time_slider.value) != index:
            self.time_slider.value = index

    def _play_loop(self) -> None:
        while not self._stop.is_set():
            if not self._resume.wait(timeout=0.1):
                continue
            current = int(self.time_slider.value)
            if current >= self._frames - 1:
                self.toggle_pause()  # stop at the end
                continue
            self.show_frame(current + 1)
            time.sleep(1.0 / float(self.speed_slider.value))

    def _redraw(self) -> None:
        if self._last_info is not None:
            self._draw(self._last_info)

    def _draw(self, info: StepInfo) -> None:
        with self._lock, self.server.atomic():
            self._last_info = info
            links = self.chain.forward_numpy(np.asarray(info.q, dtype=np.float64))
            poses = links[list(self._link_index.values())]
            for node, T, wxyz in zip(self.robot_nodes.values(), poses, quaternions_wxyz(poses[:, :3, :3])):
                node.position, node.wxyz = T[:3, 3], wxyz
            rollouts = np.asarray(info.rollouts_ee, dtype=np.float64)
            if rollouts.size == 0 and info.rollouts_q is not None and np.size(info.rollouts_q):
                rollouts = self.chain.forward_numpy(info.rollouts_q)[..., self._ee_index, :3, 3]
            available = len(rollouts) if rollouts.ndim == 3 else 0
            if available > self.rollout_slider.max:
                self.rollout_slider.max = available
            shown = rollouts[: int(self.rollout_slider.value)] if available else rollouts
            _set_segments(self.rollout_node, polyline_segments(shown), ROLLOUT_COLOUR)
            chosen = info.chosen_ee if info.chosen_ee is not None else (rollouts[0] if available else None)
            _set_segments(
                self.chosen_node,
                polyline_segments(chosen[None]) if chosen is not None else None,
                CHOSEN_COLOUR,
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
            self._draw_ellipsoids(info)
            self.status.content = self._status_text(info)

    def _draw_ellipsoids(self, info: StepInfo) -> None:
        if not self.ellipsoid_checkbox.value:
            for node in self.ellipsoid_nodes.values():
                node.visible = False
            return
        if info.ellipsoids is None:
            if self._links is None:
                from planner.safety.link_ellipsoids import LinkEllipsoids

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
            node.position, node.wxyz, node.scale = (
                centres[k],
                rotations[k],
                tuple(float(v) for v in scales[k]),
            )
            node.color = VERDICT_COLOURS.get(verdicts[k], VERDICT_COLOURS["skipped"])
            node.visible = True

    def _status_text(self, info: StepInfo) -> str:
        ms = np.asarray(info.stage_ms, dtype=np.float64)
        planning = float(ms[:3].sum()) if ms.size >= 3 else 0.0
        hz = f"{1000.0 / planning:.1f} Hz" if planning > 0 else "n/a"
        b = self.budget
        total = "" if info.total_steps is None else f" / {info.total_steps}"
        lines = [
            f"**step** {info.step}{total} &nbsp; t = {info.time_s:.2f} s &nbsp; goal distance {info.goal_distance:.3f} m",
            f"**replanning** {hz} (optimize {ms[0]:.1f}, predict {ms[1]:.1f}, certify {ms[2]:.1f} ms)"
            if ms.size >= 3 else f"**replanning** {hz}",
            f"**Delta** {b.get('delta', float('nan')):.4g} &nbsp; **Delta_o** {b.get('delta_o', float('nan')):.4g}"
            f" &nbsp; **Delta_ell** {b.get('delta_ell', float('nan')):.3g} &nbsp; contour at {self.contour_delta:.3g}",
            f"**applied** {'HOLD toward the park' if info.applied == 'hold' else info.applied}"
            f" &nbsp; **certificate** {info.verdict}",
            f"**certified steps** {info.certified_steps} &nbsp; **rejections** {info.rejections}"
            f" &nbsp; **holds** {info.fallbacks} &nbsp; **tube exits** {info.tube_exits}",
        ]  # fmt: skip
        if info.gate != "on":
            lines.insert(0, f"**gate {info.gate}**")
        if self.paused and self._replay is None:
            lines.append("*paused: the planner waits*")
        return "\n\n".join(lines)


def _check_host(host: str) -> None:
    """InputError unless ``host`` is an interface of this machine (viser would retry forever)."""
    import socket

    try:
        infos = socket.getaddrinfo(host, None, type=socket.SOCK_STREAM)
    except (socket.gaierror, UnicodeError) as exc:
        raise InputError(f"--host {host!r}: unknown host ({exc})") from None
    family, _, _, _, address = infos[0]
    try:
        with socket.socket(family, socket.SOCK_STREAM) as probe:
            probe.bind((address[0], 0))
    except OSError as exc:
        raise InputError(
            f"--host {host!r}: not an interface of this machine ({exc.strerror or exc})"
        ) from None


def _node_name(prim_path: str) -> str:
    return "".join(c if c.isalnum() or c in "_-" else "_" for c in prim_path.rsplit("/", 1)[-1]) or "obstacle"


def _set_segments(node, segments: np.ndarray | None, colour) -> None:
    if segments is None or len(segments) == 0:
        node.visible = False
        return
    node.points = segments
    node.colors = np.broadcast_to(np.asarray(colour, dtype=np.uint8), segments.shape).copy()
    node.visible = True

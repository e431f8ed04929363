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

Modules: this one (the server, its drawing and replay threads, ``ViewerConfig``, ``StepInfo``),
planner/viewer/scene.py (the nodes), planner/viewer/controls.py (the panel), feeds.py (live and
replay sources of StepInfo), geometry.py (meshes and poses).

Cost: viser is imported only when a viewer is made (``riskmppi plan`` without ``--view`` never
imports it). Live updates are throttled to ``ViewerConfig.max_rate_hz``; a throttled step costs a
clock read. A drawn step hands a StepInfo of copies to the viewer's drawing thread (FK of the
robot and the rollouts, ellipsoid poses, viser messages happen there) and does not wait for it;
the two threads still share the GIL (docs/benchmarks.md, "Viewer overhead").
"""

from __future__ import annotations

import socket
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from planner.errors import InputError
from planner.viewer.controls import ViewerControls, status_text
from planner.viewer.scene import ViewerScene

__all__ = ["ViewerConfig", "StepInfo", "LiveViewer"]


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
    """No shadows and no environment map: faster drawing for browsers without a GPU (docs/viewer.md)."""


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
    """A viser server that draws a scene, a robot and one StepInfo at a time: the scene tree is a
    ``ViewerScene`` (planner/viewer/scene.py), the panel ``ViewerControls`` (controls.py); this
    class owns the server, the drawing thread and, in a replay, the player thread.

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
        self._lock = threading.RLock()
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
        delta = cfg.delta if cfg.delta is not None else self.budget.get("delta_o")
        try:
            self.drawing = ViewerScene(
                self.server, scene, robot, geometry=cfg.geometry,
                contour_delta=float(delta if delta is not None else scene.delta),
                contour_resolution=cfg.contour_resolution,
            )  # fmt: skip
            self.controls = ViewerControls(
                self.server.gui, shown_rollouts=cfg.shown_rollouts, contour_delta=self.drawing.contour_delta,
                frames=None if replay is None else self._frames, redraw=self._redraw, step=self.step,
                contour=self._mesh_contours, frame=self.show_frame,
            )  # fmt: skip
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
        self.controls.resume.set()
        for thread in (self._player, self._drawer):
            if thread is not None:
                thread.join(timeout=2.0)
        self.server.stop()

    def _mesh_contours(self, delta: float) -> None:
        with self._lock:
            self.drawing.mesh_contours(delta)

    # -- pause and step ------------------------------------------------------------------------
    @property
    def paused(self) -> bool:
        return self.controls.paused

    def toggle_pause(self) -> None:
        """Pause (live: the planner waits in its callback; replay: stop playing) or resume."""
        self.controls.toggle_pause()

    def step(self) -> None:
        """While paused: let one step through (live) or show the next frame (replay)."""
        if self._replay is not None:
            self.show_frame(min(int(self.controls.time_slider.value) + 1, self._frames - 1))
        else:
            self.controls.let_one_step_through()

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
            self.controls.wait_while_paused(self._stop)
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
        slider = self.controls.time_slider
        if slider is not None and int(slider.value) != index:
            slider.value = index

    def _play_loop(self) -> None:
        while not self._stop.is_set():
            if not self.controls.resume.wait(timeout=0.1):
                continue
            current = int(self.controls.time_slider.value)
            if current >= self._frames - 1:
                self.toggle_pause()  # stop at the end
                continue
            self.show_frame(current + 1)
            time.sleep(1.0 / float(self.controls.speed_slider.value))

    def _redraw(self) -> None:
        if self._last_info is not None:
            self._draw(self._last_info)

    def _draw(self, info: StepInfo) -> None:
        with self._lock, self.server.atomic():
            self._last_info = info
            self.drawing.draw(info, self.controls)
            self.controls.status.content = status_text(
                info, self.budget, self.drawing.contour_delta, self.paused and self._replay is None
            )


def _check_host(host: str) -> None:
    """InputError unless ``host`` is an interface of this machine (viser would retry forever)."""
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

"""The viewer's panel: status text, Pause / Step, sliders, and the pause state they control.

Live, Pause holds the planning loop inside its progress callback (``wait_while_paused``) and Step
lets one step through; in a replay Play / Stop and Step move through the frames and a time slider
picks one. "rollouts shown", "link ellipsoids" and "Delta contour" change what is drawn.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import numpy as np

__all__ = ["ViewerControls", "status_text"]


class ViewerControls:
    """The GUI widgets of one viewer (viser ``server.gui``) and the pause state.

    shown_rollouts: initial "rollouts shown". contour_delta: initial "Delta contour".
    frames: frames of a replay (None: live). The callbacks: ``redraw()`` (what is shown changed),
    ``step()`` (the Step button), ``contour(delta)`` (the Delta slider), ``frame(index)`` (the
    time slider).
    """

    def __init__(
        self,
        gui,
        *,
        shown_rollouts: int,
        contour_delta: float,
        frames: int | None,
        redraw: Callable[[], None],
        step: Callable[[], None],
        contour: Callable[[float], None],
        frame: Callable[[int], None],
    ):
        self.live = frames is None
        self.resume = threading.Event()  # set: running; clear: paused
        self.resume.set()
        self.step_once = False
        self.status = gui.add_markdown("waiting for the first step ...")
        self.pause_button = gui.add_button("Pause" if self.live else "Play")
        self.step_button = gui.add_button("Step")
        self.rollout_slider = gui.add_slider(
            "rollouts shown", min=0, max=max(shown_rollouts, 1), step=1, initial_value=shown_rollouts
        )
        self.ellipsoid_checkbox = gui.add_checkbox("link ellipsoids", initial_value=True)
        self.delta_slider = gui.add_slider(
            "Delta contour", min=0.001, max=0.999, step=0.001, initial_value=round(contour_delta, 3)
        )
        self.time_slider = self.speed_slider = None
        if not self.live:
            self.time_slider = gui.add_slider(
                "time step", min=0, max=max(frames - 1, 1), step=1, initial_value=0
            )
            self.speed_slider = gui.add_slider("play [steps/s]", min=1, max=60, step=1, initial_value=10)
            self.time_slider.on_update(lambda _: frame(int(self.time_slider.value)))
            self.resume.clear()  # a replay starts paused
        self.pause_button.on_click(lambda _: self.toggle_pause())
        self.step_button.on_click(lambda _: step())
        self.rollout_slider.on_update(lambda _: redraw())
        self.ellipsoid_checkbox.on_update(lambda _: redraw())
        self.delta_slider.on_update(lambda _: contour(float(self.delta_slider.value)))

    @property
    def paused(self) -> bool:
        return not self.resume.is_set()

    @property
    def ellipsoids_shown(self) -> bool:
        return bool(self.ellipsoid_checkbox.value)

    def rollouts_shown(self, available: int) -> int:
        """How many of ``available`` rollouts to draw (the slider's range grows to what a step has)."""
        if available > self.rollout_slider.max:
            self.rollout_slider.max = available
        return int(self.rollout_slider.value)

    def toggle_pause(self) -> None:
        """Pause (live: the planner waits in its callback; replay: stop playing) or resume."""
        if self.paused:
            self.resume.set()
        else:
            self.resume.clear()
        running = "Pause" if self.live else "Stop"
        stopped = "Resume" if self.live else "Play"
        self.pause_button.label = stopped if self.paused else running

    def let_one_step_through(self) -> None:
        """Live and paused: resume until the next step has been handed over."""
        if self.paused:
            self.step_once = True
            self.resume.set()

    def wait_while_paused(self, stop: threading.Event) -> None:
        """Live: block the caller (the planning loop) while paused, until Resume, Step or ``stop``."""
        if self.step_once:
            self.step_once = False
            self.resume.clear()
        while not self.resume.wait(timeout=0.1):
            if stop.is_set():
                break


def status_text(info, budget: dict, contour_delta: float, paused_live: bool) -> str:
    """The panel's markdown for one StepInfo: step, time, replanning rate 1 / (optimize + predict
    + certify) [Hz], the risk budget, what was applied, running totals."""
    ms = np.asarray(info.stage_ms, dtype=np.float64)
    planning = float(ms[:3].sum()) if ms.size >= 3 else 0.0
    hz = f"{1000.0 / planning:.1f} Hz" if planning > 0 else "n/a"
    b = budget
    total = "" if info.total_steps is None else f" / {info.total_steps}"
    lines = [
        f"**step** {info.step}{total} &nbsp; t = {info.time_s:.2f} s &nbsp; goal distance {info.goal_distance:.3f} m",
        f"**replanning** {hz} (optimize {ms[0]:.1f}, predict {ms[1]:.1f}, certify {ms[2]:.1f} ms)"
        if ms.size >= 3 else f"**replanning** {hz}",
        f"**Delta** {b.get('delta', float('nan')):.4g} &nbsp; **Delta_o** {b.get('delta_o', float('nan')):.4g}"
        f" &nbsp; **Delta_ell** {b.get('delta_ell', float('nan')):.3g} &nbsp; contour at {contour_delta:.3g}",
        f"**applied** {'HOLD toward the park' if info.applied == 'hold' else info.applied}"
        f" &nbsp; **certificate** {info.verdict}",
        f"**certified steps** {info.certified_steps} &nbsp; **rejections** {info.rejections}"
        f" &nbsp; **holds** {info.fallbacks} &nbsp; **tube exits** {info.tube_exits}",
    ]  # fmt: skip
    if info.gate != "on":
        lines.insert(0, f"**gate {info.gate}**")
    if paused_live:
        lines.append("*paused: the planner waits*")
    return "\n\n".join(lines)

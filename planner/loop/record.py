"""One record per control step, feeding the run arrays (planner/loop/run_file.py) and the progress
callback (the CLI's progress lines, the live viewer)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.loop.select import Decision, DecisionKind

__all__ = ["StepRecord", "RunRecorder", "STAGES"]

STAGES = ("optimize", "predict", "certify", "simulate")


@dataclass
class StepRecord:
    """Step t: the decision taken at the observed state, what followed, and what it cost.

    decision: the Decision. q_true, q_observed (nq,) [rad] and ee (3,) [m] after the step;
    goal_distance [m]; stage_ms {stage: ms}; rollouts_ee (R, H, 3) [m] the shown rollouts.
    """

    step: int
    decision: Decision
    q_true: np.ndarray
    q_observed: np.ndarray
    ee: np.ndarray
    goal_distance: float
    stage_ms: dict[str, float]
    rollouts_ee: np.ndarray

    def info(self) -> dict:
        """The progress callback's dict (planner/viewer/feeds.py reads it)."""
        d = self.decision
        return {
            "goal_distance_m": self.goal_distance,
            "certified": d.certified,
            "kind": d.kind.value,
            "fallback": d.kind is DecisionKind.HOLD,
            "hold": d.kind is DecisionKind.HOLD,
            "tube_exit": d.tube_exit,
            "park": d.park,
            "attempts": d.rejections,
            "verdict": d.summary,
            "verdicts": None if d.verdict is None else d.verdict.verdicts,
            "ellipsoids": d.ellipsoids,
            "rollouts_ee": self.rollouts_ee,
            "stage_ms": self.stage_ms,
        }


class RunRecorder:
    """Accumulates the start state and the StepRecords of a run into RUN.npz's arrays."""

    def __init__(self, nq: int, dt: float, horizon: int, goal: np.ndarray):
        self.nq, self.dt, self.horizon, self.goal = nq, float(dt), int(horizon), np.asarray(goal, float)
        self.q_true: list[np.ndarray] = []
        self.q_observed: list[np.ndarray] = []
        self.ee: list[np.ndarray] = []
        self.goal_distance: list[float] = []
        self.steps: list[StepRecord] = []

    def state(self, q_true: np.ndarray, q_observed: np.ndarray, ee: np.ndarray, goal_distance: float) -> None:
        """The state the run starts from (or, through ``add``, reaches after a step)."""
        self.q_true.append(np.asarray(q_true, dtype=np.float64))
        self.q_observed.append(np.asarray(q_observed, dtype=np.float64))
        self.ee.append(np.asarray(ee, dtype=np.float64))
        self.goal_distance.append(float(goal_distance))

    def add(self, record: StepRecord) -> None:
        self.steps.append(record)
        self.state(record.q_true, record.q_observed, record.ee, record.goal_distance)

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays of planner/loop/run_file.py."""
        nq, steps = self.nq, len(self.steps)
        decisions = [r.decision for r in self.steps]
        hold = np.array([d.kind is DecisionKind.HOLD for d in decisions], dtype=bool)
        certified = np.array([d.certified for d in decisions], dtype=bool)
        rollouts = [r.rollouts_ee for r in self.steps]
        return {
            "q_true": np.array(self.q_true).reshape(-1, nq),
            "q_observed": np.array(self.q_observed).reshape(-1, nq),
            "u": np.array([d.command.double().cpu().numpy() for d in decisions]).reshape(-1, nq),
            "ee": np.array(self.ee).reshape(-1, 3),
            "goal_distance": np.array(self.goal_distance),
            "time": self.dt * np.arange(steps + 1),
            "certified": certified,
            "gate_attempts": np.array([d.rejections for d in decisions], dtype=np.int32),
            "applied": np.array([d.kind.value for d in decisions], dtype="U4"),
            "park": np.array([d.park for d in decisions], dtype=np.float64).reshape(-1, nq),
            "tube_exit": np.array([d.tube_exit for d in decisions], dtype=bool),
            "fallback": hold,
            "uncertified_fallback": hold & ~certified,
            "verdict": np.array([d.summary for d in decisions], dtype="U16"),
            "rollouts_ee": np.array(rollouts).reshape(steps, -1, self.horizon, 3),
            "stage_ms": np.array([[r.stage_ms[s] for s in STAGES] for r in self.steps]).reshape(
                steps, len(STAGES)
            ),
            "goal": self.goal.copy(),
        }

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


#: the per-step arrays (one row a step), those ``RunRecorder`` keeps of a loaded checkpoint
STEP_KEYS = ("u", "certified", "gate_attempts", "applied", "park", "tube_exit", "fallback", "verdict",
             "rollouts_ee", "stage_ms")  # fmt: skip


class RunRecorder:
    """Accumulates the start state and the StepRecords of a run into RUN.npz's arrays."""

    def __init__(self, nq: int, dt: float, horizon: int, goal: np.ndarray):
        self.nq, self.dt, self.horizon, self.goal = nq, float(dt), int(horizon), np.asarray(goal, float)
        self.q_true: list[np.ndarray] = []
        self.q_observed: list[np.ndarray] = []
        self.ee: list[np.ndarray] = []
        self.goal_distance: list[float] = []
        self.steps: list[StepRecord] = []
        self._earlier: dict[str, np.ndarray] = {}  # the per-step arrays of a loaded checkpoint

    def state(self, q_true: np.ndarray, q_observed: np.ndarray, ee: np.ndarray, goal_distance: float) -> None:
        """The state the run starts from (or, through ``add``, reaches after a step)."""
        self.q_true.append(np.asarray(q_true, dtype=np.float64))
        self.q_observed.append(np.asarray(q_observed, dtype=np.float64))
        self.ee.append(np.asarray(ee, dtype=np.float64))
        self.goal_distance.append(float(goal_distance))

    def add(self, record: StepRecord) -> None:
        self.steps.append(record)
        self.state(record.q_true, record.q_observed, record.ee, record.goal_distance)

    @property
    def step_count(self) -> int:
        """Steps recorded, those of a loaded checkpoint included."""
        return len(self._earlier["certified"]) + len(self.steps) if self._earlier else len(self.steps)

    def _step_arrays(self) -> dict[str, np.ndarray]:
        """The per-step arrays of the steps added since the start (or the loaded checkpoint)."""
        nq, steps = self.nq, len(self.steps)
        decisions = [r.decision for r in self.steps]
        rollouts = [r.rollouts_ee for r in self.steps]
        return {
            "u": np.array([d.command.double().cpu().numpy() for d in decisions]).reshape(-1, nq),
            "certified": np.array([d.certified for d in decisions], dtype=bool),
            "gate_attempts": np.array([d.rejections for d in decisions], dtype=np.int32),
            "applied": np.array([d.kind.value for d in decisions], dtype="U4"),
            "park": np.array([d.park for d in decisions], dtype=np.float64).reshape(-1, nq),
            "tube_exit": np.array([d.tube_exit for d in decisions], dtype=bool),
            "fallback": np.array([d.kind is DecisionKind.HOLD for d in decisions], dtype=bool),
            "verdict": np.array([d.summary for d in decisions], dtype="U16"),
            "rollouts_ee": np.array(rollouts).reshape(steps, -1, self.horizon, 3) if steps else None,
            "stage_ms": np.array([[r.stage_ms[s] for s in STAGES] for r in self.steps]).reshape(
                steps, len(STAGES)
            ),
        }

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays of planner/loop/run_file.py."""
        nq, per_step = self.nq, self._step_arrays()
        for key, earlier in self._earlier.items():
            part = per_step[key]
            if part is not None and key == "rollouts_ee" and part.shape[1] != earlier.shape[1]:
                # another number of shown rollouts before the checkpoint: NaN rows fill the fewer
                count = max(part.shape[1], earlier.shape[1])
                earlier, part = (np.concatenate([a, np.full((len(a), count - a.shape[1], *a.shape[2:]), np.nan)], 1)
                                 for a in (earlier, part))  # fmt: skip
            per_step[key] = earlier if part is None else np.concatenate([earlier, part.astype(earlier.dtype)])
        if per_step["rollouts_ee"] is None:
            per_step["rollouts_ee"] = np.zeros((0, 0, self.horizon, 3))
        hold, certified = per_step["fallback"], per_step["certified"]
        return {
            "q_true": np.array(self.q_true).reshape(-1, nq),
            "q_observed": np.array(self.q_observed).reshape(-1, nq),
            "ee": np.array(self.ee).reshape(-1, 3),
            "goal_distance": np.array(self.goal_distance),
            "time": self.dt * np.arange(len(certified) + 1),
            **per_step,
            "uncertified_fallback": hold & ~certified,
            "goal": self.goal.copy(),
        }

    def state_dict(self) -> dict:
        """The run so far as arrays (planner/loop/checkpoint.py encodes them)."""
        arrays = self.arrays()
        state = {k: arrays[k] for k in ("q_true", "q_observed", "ee", "goal_distance")}
        state["steps"] = {k: arrays[k] for k in STEP_KEYS}
        state["steps"]["rollouts_ee"] = state["steps"]["rollouts_ee"].astype(
            np.float32
        )  # display only: half the file
        return state

    def load_state_dict(self, state: dict) -> None:
        """Go on from ``state_dict``'s run: later ``add``s append to it."""
        self.q_true = list(np.asarray(state["q_true"], dtype=np.float64))
        self.q_observed = list(np.asarray(state["q_observed"], dtype=np.float64))
        self.ee = list(np.asarray(state["ee"], dtype=np.float64))
        self.goal_distance = [float(v) for v in state["goal_distance"]]
        self.steps = []
        self._earlier = dict(state["steps"])
        self._earlier["rollouts_ee"] = np.asarray(self._earlier["rollouts_ee"], dtype=np.float64)

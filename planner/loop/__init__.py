"""The closed loop's parts (issue 15's target shape): the command choice (``select``), the hold
set and backup policy behind it (``park``), and the step record (``record``).
``planner.closed_loop.ClosedLoop`` wires them: optimize -> select -> execute -> record."""

from .park import HOLD_TOLERANCE, HoldModel, HoldSet, hold_command
from .record import STAGES, RunRecorder, StepRecord
from .select import (
    CommandSelector,
    Decision,
    DecisionKind,
    Recovery,
    SelectConfig,
    StageTimer,
    StartNotHoldable,
    refused_outcome,
)

__all__ = [
    "HOLD_TOLERANCE",
    "HoldModel",
    "HoldSet",
    "hold_command",
    "STAGES",
    "RunRecorder",
    "StepRecord",
    "CommandSelector",
    "Decision",
    "DecisionKind",
    "Recovery",
    "SelectConfig",
    "StageTimer",
    "StartNotHoldable",
    "refused_outcome",
]

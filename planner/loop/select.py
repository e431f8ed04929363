"""The command choice of one control step: a certified plan command, else the hold, else stop.

Given the observed joint positions q_t and the optimiser after ``MPPI.optimize``,
``CommandSelector.select`` returns a ``Decision``::

    if q_t left the hold set S(park) (noise beyond the inflation): count a tube exit and, unless
        the park's certificate covers q_t (a hold margin, planner/loop/park.py), try to certify a
        new park at q_t
    u* = MPPI's command
    repeat (Algorithm 1, lines 10-12, up to ``max_reoptimizations``):
        park' = predicted q_{t+1} + dt E[w]; certify the swept step q_t -> S(park') (its hold
        ellipsoids, planner/loop/park.py): one check certifies the step AND park' for holding
        certified -> PLAN u*, park <- park'
        else: penalise u* (cost.rejection) and re-optimise
    try the first commands of the ``alternatives`` lowest-cost samples the same way
    HOLD: u = hold_command(q_t, park), certified by the park's certificate while q_t is in S(park)
        and the velocity limits do not clip it; otherwise (after a tube exit without a new park)
        only if its own step into S(park) is certified; else a certified step toward an earlier
        committed park (``retreat_before_stop``)
    STOP when not even that is certified: the loop ends with ``Decision.reason``

No other command is ever applied with the gate on; with the gate off (ablation) every u* is
applied as PLAN with ``certified=False``.

Leaving a wedge (``Recovery``): after ``recover_after`` hold steps in a row the selector helps
the optimiser out of the state where every candidate is rejected; docs/benchmarks.md measures
the modes on the wedge task (franka_hearts, the first --through-obstacles task, N = 100): only
``detour`` (the default until 2026-12-21) reached the goal (108 steps, 25 holds); ``retreat`` ended 0.13 m from
it, ``subgoal`` 0.28 m, ``none`` and ``repel`` stayed wedged at 0.40 m. ``waypoint`` (aim at a
point from which the end effector's straight way to the goal is clear, planner/loop/waypoint.py)
reached franka_hearts' through-obstacles task 8, which ``detour`` does not, but lost tasks 0 and 2
(N = 200, one seed each; docs/benchmarks.md): an option, not the default. While holding, the rejected commands stay penalised (the arm is
still where they were rejected) in every mode except ``none``.

Leaving a cost minimum (``SelectConfig.stall_steps``): when the end effector has not come
``stall_progress`` closer to the goal over ``stall_steps`` control steps, the selector acts
although nothing was rejected. On ur5e_rebar the failures of the through-obstacles tasks held 0
times: the Cantelli bound of the forearms' normal(0, 0.02) centres is still 0.01-0.05 half a metre
away, so the collision term (from 0.5 Delta_o) outweighs alpha_p |p - g| over a wide band that the
gate can certify, and MPPI settles in it (0.09-0.63 m from the goal, with the gate off too). A
stall without holding aims at an IK goal configuration with a clear joint path
(``stall_configuration``, planner/loop/ik_goal.py: the ur5e_rebar stalls are a weak goal gradient
near the folded-elbow singularity, which a joint-space target does not have; the collision weight
is ``configuration_collision_scale`` while it is aimed at), and multiplies the collision weight by
``stall_collision_scale`` when there is none (the gate, not the cost, keeps every applied command
certified); a stall while holding runs the recovery's action. Measured (docs/benchmarks.md,
through-obstacles tasks, N = 200, 10 x 1, CPU): ur5e_rebar 6/10 -> 9/10, sphere_radius 9/10 ->
10/10, franka_hearts 7/10 unchanged (its failures are held wedges). As the wedge recovery,
``configuration`` (the default since 2026-12-21: its target through a via configuration when no
straight joint path is clear, dropped for a detour after ``configuration_hold_limit`` holds in a
row) takes franka_hearts to 9/10 (``detour``: 7/10) and keeps sphere_radius at 10/10 and
ur5e_rebar at 9/10; without the hold limit it held its way into sphere_radius (0/3 of its first
tasks). Since 2026-12-23 its targets must also pass the gate's hold certificate, at the target and
at ``configuration_hold_points`` points of each straight way (``configuration_hold_tries``): the
probes alone passed targets the gate could not hold near a goal at the edge of reach (franka_hearts'
task 3); Table IV's N = 200 row on the CPU went 96/100 -> 99/100 on both task sets. Where the
gate then rejects every candidate on the way to such a target (MPPI's commands toward it cut the
corner the hold points do not cover), ``configuration_walk`` tries a step straight toward it in
joint space before holding, certified like any command (since 2026-12-23: task 3's last wedge).
"""

from __future__ import annotations

import enum
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from planner.costs.terms import end_effector_position
from planner.errors import InputError
from planner.loop.checkpoint import decode, encode, load_object_state, object_state
from planner.loop.ik_goal import find_goal_path, holdable_goal_configuration
from planner.loop.park import HoldModel, HoldSet, hold_command
from planner.loop.waypoint import RiskField, find_waypoint
from planner.safety.certify import CERTIFIED, UNSAFE
from planner.safety.gate import CertificationGate, GateVerdict
from planner.timing import StageTimer
from planner.validate import check_integer, check_real, require

__all__ = [
    "DecisionKind",
    "Decision",
    "Recovery",
    "SelectConfig",
    "CommandSelector",
    "StartNotHoldable",
    "refused_outcome",
]


MIN_COLLISION_SCALE = 1e-3
"""Floor of the collision term's stall relaxation (``SelectConfig.stall_collision_scale``)."""


class DecisionKind(enum.Enum):
    """What a control step applies."""

    PLAN = "plan"  # the optimiser's (or an alternative sample's) command
    HOLD = "hold"  # the backup policy toward the committed park
    STOP = "stop"  # nothing certified: the loop stops (no command applied)


class Recovery(enum.Enum):
    """How the selector helps the optimiser leave a wedge (module docstring)."""

    NONE = "none"  # rejections cleared every step, nothing else
    PERSIST = "persist"  # keep the rejected commands penalised while holding
    REPEL = "repel"  # persist + widen the rejection penalty around the rejected commands
    EXPLORE = "explore"  # persist + widen MPPI's sampling and forget the plan
    RETREAT = "retreat"  # persist + warm-start the plan back toward an earlier park
    SUBGOAL = "subgoal"  # persist + aim the goal term at an earlier park's end effector for a while
    DETOUR = "detour"  # persist + aim the goal term beside the wedge (random, across the goal line)
    WAYPOINT = "waypoint"  # persist + aim at a waypoint with clear straight ways (planner/loop/waypoint.py)
    CONFIGURATION = (
        "configuration"  # persist + pull the joints toward an IK goal configuration (planner/loop/ik_goal.py)
    )
    ALTERNATE = "alternate"  # persist + configuration and detour in turn, one per wedge action

    @classmethod
    def parse(cls, value) -> Recovery:
        if isinstance(value, cls):
            return value
        try:
            return cls(str(value))
        except ValueError:
            raise InputError(
                f"recovery {value!r}: expected one of {', '.join(m.value for m in cls)}"
            ) from None


class StartNotHoldable(InputError):
    """The start configuration cannot be certified for holding (names the obstacle and margin)."""


def refused_outcome(reason: str) -> dict:
    """The outcome of a run whose start the gate could not certify for holding: no step taken,
    counted as a stop (``stopped`` = "refused: ..."), not a crash of a task table or a grid."""
    return {"success": False, "time_to_goal_s": None, "path_length_m": 0.0, "steps": 0, "replan_hz": None,
            "certification_failures": 0, "fallbacks": 0, "uncertified_fallbacks": 0, "uncertified_commands": 0,
            "holds": 0, "tube_exits": 0, "stalled": False, "stopped": f"refused: {reason}",
            "audit": {"collision_frequency": 0.0}}  # fmt: skip


@dataclass
class SelectConfig:
    """Settings of the command choice."""

    max_reoptimizations: int = 3
    """Re-optimisations after a rejection before the alternatives (Algorithm 1, lines 10-12)."""
    held_reoptimizations: int | None = None
    """Re-optimisations when the previous step held (None: ``max_reoptimizations``): after a hold
    the cascade rarely finds a certified command (docs/benchmarks.md, "Where a held step's
    candidates go"), and each rejected candidate may cost a whole refinement budget."""
    alternatives: int = 4
    """First commands of this many lowest-cost samples tried after the re-optimisations."""
    reoptimize_iterations: int = 1
    """MPPI iterations per re-optimisation."""
    recovery: Recovery = Recovery.CONFIGURATION
    """How to leave a wedge (module docstring; docs/benchmarks.md measures the modes)."""
    recover_after: int = 3
    """Hold steps in a row before the recovery acts (``explore``, ``retreat``, ``subgoal``)."""
    repel_scale: float = 4.0
    """``repel``: the rejection penalty's radius is multiplied by this while the arm holds."""
    explore_std: float = 1.0
    """``explore``: MPPI's sampling std [rad/s] after the reset."""
    retreat_parks: int = 5
    """``retreat`` / ``subgoal``: how many committed parks back the target lies; also how many
    earlier parks ``retreat_before_stop`` tries."""
    retreat_before_stop: bool = True
    """When nothing is certified at q_t (after a tube exit: no new park, no plan step, no hold step
    toward the committed park), try a certified step toward each earlier committed park (the last
    ``retreat_parks``, the latest first) before stopping (False: stop, as before 2026-12-22)."""
    subgoal_steps: int = 10
    """``subgoal`` / ``detour``: control steps the goal term aims at the temporary goal."""
    detour_distance: float = 0.2
    """``detour``: distance [m] of the temporary goal from the end effector, across the goal line."""
    stall_steps: int = 20
    """Control steps over which the end effector must come ``stall_progress`` closer to the goal;
    if it does not (a minimum of goal + collision cost in front of an obstacle, where no command is
    rejected and the arm never holds) the recovery acts as after a hold streak (0: off)."""
    stall_progress: float = 0.02
    """Progress [m] toward the goal expected within ``stall_steps`` control steps."""
    waypoint_reach: float = 0.6
    """``waypoint``: the farthest [m] a waypoint candidate lies from the end effector."""
    waypoint_clearance: float = 0.05
    """``waypoint``: clearance [m] of the straight ways ee -> waypoint -> goal from the Delta_o contours."""
    waypoint_candidates: int = 256
    """``waypoint``: random candidates drawn per search."""
    waypoint_steps: int = 40
    """``waypoint``: the most control steps the goal term aims at a waypoint."""
    waypoint_radius: float = 0.05
    """``waypoint``: the end effector within this distance [m] of the waypoint has reached it (the
    goal term aims at the goal again)."""
    configuration_steps: int = 60
    """``configuration``: the control steps the joint target of an IK goal configuration is kept
    (its end effector is at the goal: reaching it ends the run; a hold streak aims anew)."""
    configuration_weight: float = 10.0
    """``configuration``: w_j of the joint-target term w_j |q - q_goal| [1/rad] (alpha_p's scale)."""
    configuration_seeds: int = 32
    """``configuration``: IK seeds (q_t and q_t + N(0, ``configuration_spread``^2) per joint)."""
    configuration_spread: float = 1.0
    """``configuration``: std [rad] of the IK seeds around q_t."""
    configuration_vias: int = 64
    """``configuration``: via configurations sampled when no IK solution has a clear straight joint
    path (0: the straight paths only; planner/loop/ik_goal.py)."""
    configuration_hold_tries: int = 8
    """``configuration``: IK solutions (and via paths) whose target (and via) the gate is asked to
    certify for holding, nearest first; a target is aimed at first if its straight way also holds
    at ``configuration_hold_points`` points (planner/loop/ik_goal.py; 0: the probes only, as before
    2026-12-23)."""
    configuration_hold_points: int = 3
    """``configuration``: interior points of each straight joint segment the gate is asked to hold."""
    configuration_via_radius: float = 0.1
    """``configuration``: every joint within this [rad] of the via has reached it (then the goal
    configuration is aimed at)."""
    configuration_hold_limit: int = 6
    """``configuration``, ``alternate``: this many hold steps in a row while a goal configuration
    is aimed at drop it for a detour (its joint path is clear at the probes, not at the gate)."""
    configuration_speed: float = 0.5
    """``configuration``: the plan is warm-started toward the target at most this fraction of the
    velocity limits."""
    configuration_walk: float = 0.25
    """``configuration``: when every candidate is rejected while a joint target is aimed at, a step
    straight toward it in joint space (its way is the one ``find_goal_path`` had the gate hold at
    points) at this fraction of the velocity limits is tried before holding, and at a quarter of
    it; certified like any command (the step and the park it lands in), it commits that park and
    walks the arm along the way the gate holds, where MPPI's own commands were rejected (0: off)."""
    configuration_collision_scale: float = 0.1
    """``configuration``: the collision term's weight is multiplied by this while the target is aimed at
    (restored after): the target's joint path is clear at Delta_o, where the risk cost already counts."""
    stall_configuration: bool = True
    """A stall without holding aims at an IK goal configuration (the ``configuration`` recovery's
    joint target, planner/loop/ik_goal.py) whatever the recovery; the collision term is weakened
    only when there is none. False: weakened instead, as before 2026-12-21 (docs/benchmarks.md),
    except under the ``configuration`` and ``alternate`` recoveries, which always aim at one."""
    stall_collision_scale: float = 0.1
    """On each stall without holding the collision term's weight is multiplied by this (for the
    rest of the run, down to ``MIN_COLLISION_SCALE``; a stall while holding runs the recovery): the Cantelli far field of an uncertain obstacle (risk
    0.01-0.05 half a metre away on ur5e_rebar) outweighs the goal term over a wide band the gate
    can certify, and MPPI settles in it; the gate, not the cost, keeps every command safe (1: off)."""

    def __post_init__(self):
        self.recovery = Recovery.parse(self.recovery)
        for name, low in _INTEGER_MINIMUMS.items():
            check_integer(f"select.{name}", getattr(self, name), low)
        if self.held_reoptimizations is not None:
            check_integer("select.held_reoptimizations", self.held_reoptimizations, 0)
        require(isinstance(self.stall_configuration, (bool, np.bool_)), "select.stall_configuration",
                self.stall_configuration, "true or false")  # fmt: skip
        require(isinstance(self.retreat_before_stop, (bool, np.bool_)), "select.retreat_before_stop",
                self.retreat_before_stop, "true or false")  # fmt: skip
        for name, (low, high, low_open, unit) in _REAL_RANGES.items():
            check_real(f"select.{name}", getattr(self, name), low, high, low_open=low_open, unit=unit)


#: clear IK configurations at the goal that ``CommandSelector.goal_configuration`` tries for holding
GOAL_CHECK_TRIES = 8
#: the IK starts it samples around the start configuration
GOAL_CHECK_SEEDS = 64

_INTEGER_MINIMUMS = {
    "max_reoptimizations": 0, "alternatives": 0, "recover_after": 0, "retreat_parks": 0, "subgoal_steps": 0,
    "stall_steps": 0, "waypoint_steps": 0, "configuration_steps": 0, "reoptimize_iterations": 1,
    "configuration_hold_limit": 1, "configuration_vias": 0, "configuration_seeds": 1,
    "configuration_hold_tries": 0, "configuration_hold_points": 0, "waypoint_candidates": 1,
}  # fmt: skip
"""SelectConfig's integer fields and their smallest allowed value."""

_REAL_RANGES = {
    "repel_scale": (1.0, np.inf, False, ""), "explore_std": (0.0, np.inf, True, " [rad/s]"),
    "detour_distance": (0.0, np.inf, True, " [m]"), "stall_progress": (0.0, np.inf, False, " [m]"),
    "waypoint_reach": (0.0, np.inf, True, " [m]"),
    "waypoint_radius": (0.0, np.inf, True, " [m]"), "waypoint_clearance": (0.0, np.inf, False, " [m]"),
    "configuration_weight": (0.0, np.inf, True, ""), "configuration_spread": (0.0, np.inf, True, ""),
    "configuration_via_radius": (0.0, np.inf, True, ""), "configuration_speed": (0.0, 1.0, True, ""),
    "configuration_walk": (0.0, 1.0, False, ""),
    "stall_collision_scale": (0.0, 1.0, True, ""), "configuration_collision_scale": (0.0, 1.0, True, ""),
}  # fmt: skip
"""SelectConfig's real fields: (low, high, low excluded, unit); high is included."""


@dataclass
class Decision:
    """The outcome of one command choice.

    command: (nq,) [rad/s] on the optimiser's device (None for STOP). certified: the command's
    step and its park were certified (False with the gate off). verdict: the GateVerdict of that
    certificate (for HOLD: the park's hold certificate; None with the gate off). park: (nq,) [rad]
    the committed park after this decision. rejections: candidates the gate rejected this step.
    ellipsoids: (centres (E, 3), axes (E, 3, 3)) [m] the certificate covers (the park's hold
    ellipsoids). tube_exit: q_t was outside the hold set of the park. reason: why STOP (or "").
    """

    kind: DecisionKind
    command: torch.Tensor | None
    certified: bool
    verdict: GateVerdict | None
    park: np.ndarray
    rejections: int = 0
    ellipsoids: tuple[np.ndarray, np.ndarray] | None = None
    tube_exit: bool = False
    reason: str = ""

    @property
    def summary(self) -> str:
        """certified | unsafe | undecided | skipped (gate off)."""
        return "skipped" if self.verdict is None else self.verdict.summary


#: predict(state (2 nq,), command (nq,)) -> (q_next (nq,) [rad], spread (nq,) [rad] or None)
Predictor = Callable[[torch.Tensor, torch.Tensor], tuple[np.ndarray, np.ndarray | None]]


class CommandSelector:
    """Chooses each step's command (module docstring).

    gate: CertificationGate or None (ablation). mppi: planner.mpc.mppi.MPPI. cost: the PlannerCost
    (its ``rejection`` penalty and ``goal_position``). predict: Predictor. hold_model: HoldModel.
    velocity_limit: (nq,) [rad/s] of the hold command (None: unclipped). risk: (n, 3) world
    points [m] -> (n,) largest risk bound over the obstacles, for ``waypoint`` (None: it falls back
    to ``detour``).
    """

    def __init__(
        self,
        gate: CertificationGate | None,
        mppi,
        cost,
        predict: Predictor,
        hold_model: HoldModel,
        config: SelectConfig | None = None,
        *,
        velocity_limit: np.ndarray | None = None,
        device: str = "cpu",
        risk: RiskField | None = None,
    ):
        self.gate, self.mppi, self.cost, self.predict = gate, mppi, cost, predict
        self.risk = risk
        self.model, self.config = hold_model, config or SelectConfig()
        self.velocity_limit = None if velocity_limit is None else np.asarray(velocity_limit, dtype=np.float64)
        self.device = device
        self.hold: HoldSet | None = None
        self.hold_verdict: GateVerdict | None = None
        self.hold_streak = 0
        self.tube_exits = 0
        self.retreats = 0  # steps toward an earlier park instead of a STOP (``retreat_before_stop``)
        self.parks: deque[np.ndarray] = deque(maxlen=max(self.config.retreat_parks, 1) + 1)
        self._goal: torch.Tensor | None = None
        self._subgoal_left = 0
        self._radius = float(cost.rejection.radius)
        self._rng = np.random.default_rng(int(getattr(mppi.config, "seed", 0)))
        self._progress: deque[float] = deque(maxlen=self.config.stall_steps + 1)
        self.stalls = 0
        self.waypoint: np.ndarray | None = None  # the waypoint aimed at, (3,) [m]
        self.waypoints = 0  # waypoints aimed at in this run
        self.configuration: np.ndarray | None = None  # the IK goal configuration aimed at, (nq,) [rad]
        self.configurations = 0  # IK goal configurations aimed at in this run
        self.walks = 0  # certified steps straight toward the joint target where every candidate was rejected
        self._configuration_next: list[np.ndarray] = []  # the goal configuration after the via aimed at
        self._wedge_actions = 0  # ``alternate``: wedge actions taken in this run
        self._collision_scale_before = 1.0  # the collision weight to restore when the target ends

    #: the parts a selector is built with and keeps (not saved in a run checkpoint); every other
    #: attribute is run state that ``state_dict`` saves
    COMPONENTS = frozenset({"gate", "mppi", "cost", "predict", "risk", "model", "config", "velocity_limit",
                            "device", "_radius"})  # fmt: skip

    def state_dict(self) -> dict:
        """Everything a later step reads (parks, the committed hold set and its certificate,
        counters, the sub-goal and recovery state, the generator) and the cost's settings it
        changes, encoded for planner/loop/checkpoint.py."""
        hold = self.hold
        state = object_state(self, self.COMPONENTS | {"hold"})
        state["hold"] = encode(
            None if hold is None else {"park": hold.park, "centres": hold.centres, "axes": hold.axes}
        )
        state["cost"] = encode(self.cost.state_dict())
        return state

    def load_state_dict(self, state: dict) -> None:
        """Go on from ``state_dict``'s state (a fresh selector of the same loop)."""
        state = dict(state)
        self.cost.load_state_dict(decode(state.pop("cost"), device=self.device))
        hold = decode(state.pop("hold"))
        load_object_state(self, state, self.device)
        self.hold = None if hold is None else HoldSet(hold["park"], self.model, hold["centres"], hold["axes"])

    # -- certificates ---------------------------------------------------------------------------
    def hold_set(self, park: np.ndarray) -> HoldSet:
        return self.model.at(park, self.gate.links)

    def certify_hold(self, hold: HoldSet) -> GateVerdict:
        """Certify the hold ellipsoids of ``hold`` (poses only: they contain the swept motion)."""
        start = time.perf_counter()
        verdicts = list(self.gate.certify(hold.centres, hold.axes, None, self.gate.budget.delta_o))
        return GateVerdict(all(v == "certified" for v in verdicts), verdicts, time.perf_counter() - start)

    def holdable(self, q: np.ndarray) -> bool:
        """Whether the gate certifies q (nq,) [rad] for holding (what ``reset`` requires of a start)."""
        return not self.weak_joints() and self.certify_hold(self.hold_set(q)).certified

    def goal_configuration(self, q_start: np.ndarray, radius: float, *, seeds: int = GOAL_CHECK_SEEDS,
                           limit: int = GOAL_CHECK_TRIES, seed: int = 0):  # fmt: skip
        """``holdable_goal_configuration`` for this selector's goal, IK seeded around q_start
        (nq,) [rad]: (configuration or None, IK solutions, clear ones). Without a gate: (None, 0,
        0); without obstacles (no risk field) every IK solution is clear."""
        if self.gate is None:
            return None, 0, 0
        robot = self.gate.links.robot
        goal = self._final_goal().double().cpu().numpy()
        # without obstacles every configuration is clear (there was no search, read as "no IK solution")
        risk = self.risk if self.risk is not None else (lambda points: np.zeros(len(points)))
        return holdable_goal_configuration(
            self.gate.links, risk, goal, q_start, robot.lower, robot.upper, self.gate.budget.delta_o,
            self.holdable, np.random.default_rng(seed), tolerance=float(radius), seeds=seeds, limit=limit,
        )  # fmt: skip

    def _final_goal(self) -> torch.Tensor:
        """(3,) the task's goal position [m]: the cost's, or the one a sub-goal has set aside."""
        return self._goal if self._goal is not None else self.cost.goal_position

    def weak_joints(self) -> str | None:
        """Why no park can be held, or None: the hold command at the park itself is u = -E[w], so a
        joint whose velocity limit does not exceed |E[w]| is clipped there and drifts out of every
        hold set (the park certificate assumes an unclipped hold command)."""
        if self.velocity_limit is None:
            return None
        mean = abs(float(self.model.noise_mean))
        weak = np.flatnonzero(self.velocity_limit <= mean)
        if not len(weak):
            return None
        names = getattr(getattr(self.gate.links, "robot", None), "joint_names", None)
        joints = ", ".join(
            f"{names[j] if names is not None else f'joint {j}'} ({self.velocity_limit[j]:.3g})" for j in weak
        )
        return (f"no configuration can be certified for holding: the velocity limit of {joints} does not "
                f"exceed the motion noise's mean |E[w]| = {mean:.3g} [rad/s or m/s], so the hold command "
                "cannot cancel the drift; lower the scene's motion noise or use a robot whose limits exceed it")  # fmt: skip

    def check_command(self, state: torch.Tensor, q_now: np.ndarray, command: torch.Tensor, timer: StageTimer):
        """(GateVerdict, HoldSet of the next park) of a candidate command (module docstring)."""
        t0 = time.perf_counter()
        q_next, spread = self.predict(state, command)
        timer.add("predict", t0, self.device)
        return self._check_predicted(q_now, command, q_next, spread, timer)

    def _check_predicted(self, q_now, command, q_next, spread, timer: StageTimer):
        """``check_command`` after the prediction (q_next (nq,) [rad], spread (nq,) or None)."""
        t0 = time.perf_counter()
        dt, mean = self.model.dt, self.model.noise_mean
        if spread is None:
            hold = self.hold_set(q_next + dt * mean)
            verdict = self.gate.check(q_now, q_next, None, end=hold.ellipsoids)
        else:  # a learned model's own spread: its step, then the park where the declared noise lands
            u = command.double().cpu().numpy()
            hold = self.hold_set(q_now + dt * (u + mean))
            verdict = self.gate.check(q_now, q_next, spread)
            if verdict.certified:
                park_verdict = self.certify_hold(hold)
                verdict = GateVerdict(park_verdict.certified, verdict.verdicts + park_verdict.verdicts,
                                      verdict.seconds + park_verdict.seconds)  # fmt: skip
        timer.add("certify", t0)
        return verdict, hold

    # -- the run ---------------------------------------------------------------------------------
    def reset(self, q_start: np.ndarray) -> Decision:
        """Commit the start as the first park; with the gate on it must be certified for holding,
        else StartNotHoldable names the obstacle and the margin."""
        q_start = np.asarray(q_start, dtype=np.float64)
        self.hold_streak, self.tube_exits, self._subgoal_left, self.stalls = 0, 0, 0, 0
        self.retreats = 0
        self.waypoints, self.configurations, self._wedge_actions, self.walks = 0, 0, 0, 0
        self.parks.clear()
        self._progress.clear()
        self._end_subgoal()
        self.cost.collision_scale = 1.0
        self.cost.rejection.radius = self._radius
        if self.gate is None:
            self.hold, self.hold_verdict = None, None
            return Decision(DecisionKind.HOLD, None, False, None, q_start.copy())
        weak = self.weak_joints()
        if weak:
            raise StartNotHoldable(weak)
        hold = self.hold_set(q_start)
        verdict = self.certify_hold(hold)
        if not verdict.certified:
            raise StartNotHoldable(self._refusal(verdict, hold))
        self.hold, self.hold_verdict = hold, verdict
        self.parks.append(hold.park)
        return Decision(DecisionKind.HOLD, None, True, verdict, hold.park, ellipsoids=hold.ellipsoids)

    def _refusal(self, verdict: GateVerdict, hold: HoldSet | None = None) -> str:
        last = getattr(self.gate.certify, "last", None)
        links = self.gate.links.links
        if last is not None and getattr(last, "verdict", None) is not None and last.verdict.size:
            # the pair that failed: an unsafe one first, else the undecided one of least margin; a
            # pair the certifier left unchecked after an unsafe one has margin -inf and is not it
            bad = np.argwhere(last.verdict == UNSAFE)
            if not len(bad):
                bad = np.argwhere(last.verdict != CERTIFIED)
            margins = last.margin[tuple(bad.T)]
            finite = np.isfinite(margins)
            e, k = bad[int(np.argmin(np.where(finite, margins, np.inf)))] if finite.any() else bad[0]
            why = f"margin {last.margin[e, k]:.3g} in q units, needs > 0"
            risk = self._hold_risk(hold, int(e))
            if risk is not None and last.verdict[e, k] == UNSAFE:  # readable where q is not (deep inside, q ~ 0)
                why = (f"risk up to {risk:.3g} > Delta_o = {self.gate.budget.delta_o:.3g} in its hold ellipsoid, the "
                       f"link swollen by the motion noise; margin {last.margin[e, k]:.3g} in q units")  # fmt: skip
            return (f"the start cannot be certified for holding: link {links[e]} against obstacle "
                    f"{last.obstacle_names[k]} is {verdict.summary} ({why}); move the start away from the obstacle")  # fmt: skip
        worst = next((i for i, v in enumerate(verdict.verdicts) if v != "certified"), 0)
        return f"the start cannot be certified for holding: check {worst} is {verdict.summary}"

    def _hold_risk(self, hold: HoldSet | None, e: int) -> float | None:
        """The largest risk bound (``self.risk``) at points of hold ellipsoid e (its centre, and 2
        x 64 points at half and full radius), or None without either."""
        if hold is None or self.risk is None:
            return None
        rng = np.random.default_rng(0)
        u = rng.normal(size=(64, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        centre, axes = np.asarray(hold.centres[e], dtype=np.float64), np.asarray(hold.axes[e], dtype=np.float64)
        points = np.concatenate([centre[None], centre + 0.5 * u @ axes.T, centre + u @ axes.T])
        return float(np.max(self.risk(points)))

    def select(self, state: torch.Tensor, q_now: np.ndarray, timer: StageTimer | None = None) -> Decision:
        """The command for the observed state (2 nq,) with joint positions q_now (nq,) [rad],
        after ``mppi.optimize(state)``; see the module docstring."""
        timer = timer or StageTimer()
        mppi, cfg = self.mppi, self.config
        t0 = time.perf_counter()
        self._watch_progress(q_now)
        # a stall's recovery target (an IK goal path, a waypoint: host work, up to seconds on a
        # scan fit's many terms) is planning: counted in the replanning rate, not left out of it
        timer.add("optimize", t0)
        if self.gate is None:
            return Decision(DecisionKind.PLAN, mppi.command.clone(), False, None, np.asarray(q_now, float))
        q_now = np.asarray(q_now, dtype=np.float64)
        rejection = self.cost.rejection
        tube_exit = not self.hold.contains(q_now)
        hold_reaches = self.hold.covers(q_now)  # (with a hold margin, a tube exit may still be covered)
        if tube_exit:
            self.tube_exits += 1
        if not hold_reaches:
            here = self.hold_set(q_now)
            t0 = time.perf_counter()
            here_verdict = self.certify_hold(here)
            timer.add("certify", t0)
            if here_verdict.certified:
                self._commit(here, here_verdict)
                hold_reaches = True
        rejected = 0
        candidate = mppi.command
        tries = cfg.max_reoptimizations
        if self.hold_streak > 0 and cfg.held_reoptimizations is not None:
            tries = cfg.held_reoptimizations
        for attempt in range(tries + 1):
            verdict, hold = self.check_command(state, q_now, candidate, timer)
            if verdict.certified:
                return self._plan(candidate, verdict, hold, rejected, tube_exit)
            rejected += 1
            if attempt == tries:
                break
            rejection.reject(candidate)
            t0 = time.perf_counter()
            mppi.optimize(state, iterations=cfg.reoptimize_iterations)
            timer.add("optimize", t0, self.device)
            candidate = mppi.command
        if cfg.alternatives > 0:
            found, tried = self._first_certified(state, q_now, self._alternatives(cfg.alternatives), timer)
            if found is not None:
                return self._plan(*found, rejected + tried, tube_exit)
            rejected += tried
        if cfg.configuration_walk > 0 and self.configuration is not None:
            found, tried = self._first_certified(
                state, q_now, self._walk_commands(q_now, self.configuration), timer
            )
            if found is not None:
                self.walks += 1
                return self._plan(*found, rejected + tried, tube_exit)
            rejected += tried
        return self._hold(state, q_now, rejected, tube_exit, hold_reaches, timer)

    def _first_certified(self, state, q_now: np.ndarray, commands: list[torch.Tensor], timer: StageTimer):
        """((command, verdict, hold set) of the first certified of ``commands``, or None; how many
        were rejected before it), one ``check_commands`` batch."""
        rejected = 0
        for command, (verdict, hold) in zip(commands, self.check_commands(state, q_now, commands, timer)):
            if verdict.certified:
                return (command, verdict, hold), rejected
            rejected += 1
        return None, rejected

    def _walk_commands(self, q_now: np.ndarray, target: np.ndarray) -> list[torch.Tensor]:
        """Commands (nq,) [rad/s] whose expected step goes straight toward target (nq,) [rad], the
        fastest joint at ``configuration_walk`` (then a quarter of it) of its velocity limit (1
        rad/s without limits), not past the target; the mean motion noise is taken off."""
        cfg, dt, mean = self.config, self.model.dt, self.model.noise_mean
        way = np.asarray(target, dtype=np.float64) - q_now
        limit = (
            np.ones_like(way) if self.velocity_limit is None else np.asarray(self.velocity_limit, np.float64)
        )
        like = self.mppi.command
        commands = []
        for fraction in (cfg.configuration_walk, cfg.configuration_walk / 4):
            # the largest s <= 1 with |s way / dt| <= fraction * limit per joint (the direction kept)
            s = min(1.0, float(np.min(fraction * limit * dt / np.maximum(np.abs(way), 1e-12))))
            u = s * way / dt - mean
            if self.velocity_limit is not None:
                u = np.clip(u, -limit, limit)
            commands.append(torch.as_tensor(u, dtype=like.dtype, device=like.device))
        return commands

    def _alternatives(self, count: int) -> list[torch.Tensor]:
        """First commands of the ``count`` lowest-cost samples of the last iteration, skipping
        those equal to u* (already rejected)."""
        mppi, out = self.mppi, []
        for index in torch.argsort(mppi.total_costs)[: count + 2].tolist():
            alternative = mppi.controls[index, 0]
            if torch.allclose(alternative, mppi.command):
                continue
            out.append(alternative)
            if len(out) >= count:
                break
        return out

    def check_commands(self, state, q_now: np.ndarray, commands: list[torch.Tensor], timer: StageTimer):
        """``check_command`` for several candidates, in order, as one certifier batch
        (CertificationGate.check_many): up to the first certified candidate, each is certified
        exactly when a one-at-a-time check certifies it (the later ones are not worked on). Yields
        (GateVerdict, HoldSet). A model with its own spread is checked one candidate at a time,
        predicted lazily as before (a sampled spread draws from the model's generator)."""
        if not commands:
            return
        t0 = time.perf_counter()
        q_next, spread = self.predict(state, commands[0])
        timer.add("predict", t0, self.device)
        if spread is not None:
            yield self._check_predicted(q_now, commands[0], q_next, spread, timer)
            for command in commands[1:]:
                yield self.check_command(state, q_now, command, timer)
            return
        t0 = time.perf_counter()
        q_nexts = [q_next] + [self.predict(state, command)[0] for command in commands[1:]]
        timer.add("predict", t0, self.device)
        t0 = time.perf_counter()
        dt, mean = self.model.dt, self.model.noise_mean
        holds = [self.hold_set(q + dt * mean) for q in q_nexts]
        verdicts = self.gate.check_many(q_now, [hold.ellipsoids for hold in holds])
        timer.add("certify", t0)
        yield from zip(verdicts, holds)

    def _plan(self, command, verdict, hold, rejected, tube_exit) -> Decision:
        self._commit(hold, verdict)
        self.hold_streak = 0
        self.cost.rejection.clear()
        self.cost.rejection.radius = self._radius
        return Decision(DecisionKind.PLAN, command.clone(), True, verdict, hold.park, rejected,
                        hold.ellipsoids, tube_exit)  # fmt: skip

    def _commit(self, hold: HoldSet, verdict: GateVerdict) -> None:
        self.hold, self.hold_verdict = hold, verdict
        self.parks.append(hold.park)

    def _hold(self, state, q_now, rejected, tube_exit, reaches, timer) -> Decision:
        u, unclipped = hold_command(q_now, self.hold.park, self.model.dt, self.model.noise_mean,
                                    self.velocity_limit)  # fmt: skip
        command = torch.as_tensor(u, dtype=self.mppi.command.dtype, device=self.mppi.command.device)
        if reaches and unclipped:
            decision = Decision(DecisionKind.HOLD, command, True, self.hold_verdict, self.hold.park,
                                rejected, self.hold.ellipsoids, tube_exit)  # fmt: skip
        else:
            # outside the hold set (or clipped): the hold step needs its own certificate
            verdict, hold = self.check_command(state, q_now, command, timer)
            if not verdict.certified:
                retreat = self._retreat(state, q_now, timer) if self.config.retreat_before_stop else None
                if retreat is None:
                    tried = " nor a step toward an earlier park" if self.config.retreat_before_stop else ""
                    return Decision(DecisionKind.STOP, None, False, verdict, self.hold.park, rejected + 1,
                                    None, tube_exit,
                                    f"no certified command at q_t (tube exit {tube_exit}): neither a new park "
                                    f"nor a plan step nor the hold step toward the park{tried} could be certified")  # fmt: skip
                command, verdict, hold = retreat
                self.retreats += 1
            self._commit(hold, verdict)
            decision = Decision(DecisionKind.HOLD, command, True, verdict, hold.park, rejected,
                                hold.ellipsoids, tube_exit)  # fmt: skip
        self.hold_streak += 1
        t0 = time.perf_counter()
        self._recover(q_now)
        timer.add("optimize", t0)  # a recovery's new target is planning too (``select``)
        return decision

    def _retreat(self, state, q_now, timer):
        """(command, verdict, hold set) of the first certified step toward an earlier committed
        park (the latest first, each certified for holding when it was committed; the step and
        the park it lands in get their own certificate here), or None."""
        dt, mean = self.model.dt, self.model.noise_mean
        targets: list[np.ndarray] = []
        for park in reversed(self.parks):
            if all(np.max(np.abs(park - p)) > 1e-9 for p in [self.hold.park, *targets]):
                targets.append(park)
        like = self.mppi.command
        commands = [torch.as_tensor(hold_command(q_now, park, dt, mean, self.velocity_limit)[0], dtype=like.dtype,
                                    device=like.device) for park in targets]  # fmt: skip
        return self._first_certified(state, q_now, commands, timer)[0]

    # -- leaving a wedge -------------------------------------------------------------------------
    def begin_step(self) -> None:
        """Before ``mppi.optimize``: forget last step's rejections unless the arm is holding
        (then they still apply) and the recovery keeps them; count down a sub-goal."""
        if self.config.recovery is Recovery.NONE or self.hold_streak == 0:
            self.cost.rejection.clear()
        if self._subgoal_left > 0:
            self._subgoal_left -= 1
            if self._subgoal_left == 0:
                self._end_subgoal()

    def _watch_progress(self, q_now: np.ndarray) -> None:
        """Stall detection: the true goal's distance over the last ``stall_steps`` steps (not
        while a temporary goal is aimed at); no progress of ``stall_progress`` -> recover."""
        cfg, q = self.config, np.asarray(q_now, dtype=np.float64)
        here = torch.as_tensor(q[None], dtype=torch.float32, device=self.device)
        if self.waypoint is not None:
            ee = end_effector_position(self.cost.kinematics, here)[0].double().cpu().numpy()
            if np.linalg.norm(ee - self.waypoint) <= cfg.waypoint_radius:
                self._end_subgoal()  # reached: aim at the goal again
        if (
            self._configuration_next
            and np.max(np.abs(q - self.configuration)) <= cfg.configuration_via_radius
        ):
            self._pull_toward(self._configuration_next.pop(0), q)  # the via reached: the goal configuration
        if cfg.stall_steps == 0 or self._subgoal_left > 0:
            self._progress.clear()
            return
        position = end_effector_position(self.cost.kinematics, here)
        goal = self._final_goal()
        self._progress.append(float((position[0] - goal.to(position.dtype)).norm()))
        if len(self._progress) == self._progress.maxlen:
            if self._progress[0] - min(self._progress) < cfg.stall_progress:
                self.stalls += 1
                self._progress.clear()
                if self.hold_streak > 0:  # a wedge: the recovery's action
                    self._act(q)
                elif cfg.recovery is Recovery.WAYPOINT and self._aim_waypoint(q):
                    pass  # a cost minimum in front of an obstacle: go around it
                elif (
                    cfg.recovery in (Recovery.CONFIGURATION, Recovery.ALTERNATE) or cfg.stall_configuration
                ) and self._aim_configuration(q):
                    pass  # a cost minimum (a weak goal gradient near a singularity): a joint-space target
                else:  # a cost minimum with every command certified: weaken the collision term
                    self.cost.collision_scale = max(self.cost.collision_scale * cfg.stall_collision_scale,
                                                    MIN_COLLISION_SCALE)  # fmt: skip

    def _recover(self, q_now: np.ndarray) -> None:
        cfg = self.config
        if cfg.recovery in (Recovery.NONE, Recovery.PERSIST) or cfg.recover_after == 0:
            return
        if cfg.recovery is Recovery.REPEL:
            if self.hold_streak >= cfg.recover_after:
                self.cost.rejection.radius = self._radius * cfg.repel_scale
            return
        if self.hold_streak % cfg.recover_after != 0:
            return
        self._act(q_now)

    def _act(self, q_now: np.ndarray) -> None:
        """The recovery's one action (a hold streak of ``recover_after`` or a stall)."""
        cfg, mppi = self.config, self.mppi
        if cfg.recovery is Recovery.EXPLORE:
            mppi.reset()
            mppi.variance.fill_(cfg.explore_std**2)
            mppi.std.fill_(cfg.explore_std)
        elif cfg.recovery is Recovery.RETREAT and self.parks:
            target = self.parks[0]
            steps = mppi.config.horizon
            velocity = (target - q_now) / (steps * self.model.dt) - self.model.noise_mean
            mppi.reset(np.broadcast_to(velocity, mppi.mean.shape).copy())
        elif cfg.recovery is Recovery.SUBGOAL and self._subgoal_left == 0 and self.parks:
            target = torch.as_tensor(self.parks[0][None], dtype=torch.float32, device=self.device)
            position = end_effector_position(self.cost.kinematics, target)
            self._aim(position[0])
        elif cfg.recovery is Recovery.WAYPOINT and self._subgoal_left == 0:
            if not self._aim_waypoint(q_now):
                self._detour(q_now)
        elif (
            cfg.recovery in (Recovery.CONFIGURATION, Recovery.ALTERNATE)
            and self.configuration is not None
            and self.hold_streak >= cfg.configuration_hold_limit
        ):
            self._detour(q_now)  # the target's way is blocked where the gate checks: drop it
        elif cfg.recovery is Recovery.CONFIGURATION and self._subgoal_left == 0:
            if not self._aim_configuration(q_now):
                self._detour(q_now)
        elif cfg.recovery is Recovery.ALTERNATE and self._subgoal_left == 0:
            self._wedge_actions += 1
            if self._wedge_actions % 2 == 0 or not self._aim_configuration(q_now):
                self._detour(q_now)
        elif cfg.recovery is Recovery.DETOUR and self._subgoal_left == 0:
            self._detour(q_now)

    def _aim_configuration(self, q_now: np.ndarray) -> bool:
        """Pull the joints toward ``find_goal_path``'s IK solution (planner/loop/ik_goal.py),
        through its via configuration first when it has one, for up to ``configuration_steps``
        steps each, with the plan warm-started toward it; False (nothing aimed at) when there is none."""
        cfg = self.config
        if self.risk is None or self.gate is None:
            return False
        robot = self.gate.links.robot
        goal = self._final_goal().double().cpu().numpy()
        path = find_goal_path(
            self.gate.links, self.risk, goal, q_now, robot.lower, robot.upper, self.gate.budget.delta_o,
            self._rng, seeds=cfg.configuration_seeds, spread=cfg.configuration_spread,
            vias=cfg.configuration_vias, holdable=self.holdable if cfg.configuration_hold_tries else None,
            hold_tries=cfg.configuration_hold_tries, hold_points=cfg.configuration_hold_points,
        )  # fmt: skip
        if path is None:
            return False
        self._end_subgoal()
        self._collision_scale_before = self.cost.collision_scale
        self.cost.collision_scale = max(self.cost.collision_scale * cfg.configuration_collision_scale,
                                        MIN_COLLISION_SCALE)  # fmt: skip
        self.cost.joint_weight = cfg.configuration_weight
        self.configurations += 1
        self._pull_toward(path[0], q_now)
        self._configuration_next = path[1:]
        return True

    def _pull_toward(self, target: np.ndarray, q_now: np.ndarray) -> None:
        """Aim the joint-target term at target (nq,) [rad] for ``configuration_steps`` steps."""
        cfg, mppi = self.config, self.mppi
        self.cost.joint_goal = torch.as_tensor(
            target, dtype=self.cost.goal_position.dtype, device=self.device
        )
        self._subgoal_left = cfg.configuration_steps
        self.configuration = target
        velocity = (target - q_now) / (mppi.config.horizon * self.model.dt) - self.model.noise_mean
        if self.velocity_limit is not None:
            limit = cfg.configuration_speed * self.velocity_limit
            velocity = np.clip(velocity, -limit, limit)
        mppi.reset(np.broadcast_to(velocity, mppi.mean.shape).copy())

    def _aim_waypoint(self, q_now: np.ndarray) -> bool:
        """Aim the goal term at ``find_waypoint``'s waypoint (planner/loop/waypoint.py) for up to
        ``waypoint_steps`` steps; False (nothing aimed at) when there is none."""
        cfg = self.config
        if self.risk is None or self.gate is None:
            return False
        here = torch.as_tensor(q_now[None], dtype=torch.float32, device=self.device)
        ee = end_effector_position(self.cost.kinematics, here)[0].double().cpu().numpy()
        goal = self._final_goal().double().cpu().numpy()
        target = find_waypoint(self.risk, ee, goal, self.gate.budget.delta_o, self._rng,
                               candidates=cfg.waypoint_candidates, reach=cfg.waypoint_reach,
                               clearance=cfg.waypoint_clearance)  # fmt: skip
        if target is None:
            return False
        self._aim(torch.as_tensor(target, device=self.device), cfg.waypoint_steps)
        self.waypoint = target
        self.waypoints += 1
        return True

    def _detour(self, q_now: np.ndarray) -> None:
        """Aim the goal term ``detour_distance`` beside the end effector, across the goal line."""
        cfg = self.config
        here = torch.as_tensor(q_now[None], dtype=torch.float32, device=self.device)
        position = end_effector_position(self.cost.kinematics, here)
        ee = position[0].double().cpu().numpy()
        goal = self._final_goal().double().cpu().numpy()
        line = (goal - ee) / max(np.linalg.norm(goal - ee), 1e-9)
        side = self._rng.normal(size=3)
        side -= side.dot(line) * line
        side /= max(np.linalg.norm(side), 1e-9)
        self._aim(torch.as_tensor(ee + cfg.detour_distance * side, device=self.device))

    def _aim(self, target: torch.Tensor, steps: int | None = None) -> None:
        """Aim the goal term at ``target`` (3,) [m] for ``steps`` (default ``subgoal_steps``)
        steps and forget the plan."""
        if self._goal is None:
            self._goal = self.cost.goal_position.clone()
        self.cost.goal_position.copy_(target.to(self.cost.goal_position.dtype))
        self._subgoal_left = self.config.subgoal_steps if steps is None else int(steps)
        self.waypoint = None
        self._drop_configuration()
        self.mppi.reset()

    def _drop_configuration(self) -> None:
        """Forget the joint target and give the collision term back its weight."""
        if self.configuration is not None:
            self.cost.collision_scale = self._collision_scale_before
        self.cost.joint_goal, self.cost.joint_weight = None, 0.0
        self.configuration, self._configuration_next = None, []

    def _end_subgoal(self) -> None:
        self.waypoint = None
        if self.configuration is not None:
            self._drop_configuration()
            self._subgoal_left = 0
        if self._goal is not None:
            self.cost.goal_position.copy_(self._goal)
            self._goal = None
            self._subgoal_left = 0

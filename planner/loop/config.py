"""The settings of one closed-loop run, one dataclass per component, composed by ClosedLoopConfig.

    ClosedLoopConfig
        mppi       MPPIConfig       the optimiser (planner/mpc/mppi.py)
        costs      CostWeights      the cost's weights (planner/costs/weights.py)
        dynamics   DynamicsConfig   the planner's rollout backend and what the gate certifies
        gate       GateConfig       the risk budget and the certification gate
        collision  CollisionConfig  MPPI's collision term
        select     SelectConfig     the command choice and the wedge recovery (planner/loop/select.py)
        run        RunConfig        step budget, recording, the audit and the simulated robot

Defaults reproduce the paper where it gives them. Every string mode is a ``StrEnum`` parsed once,
in its config's ``__post_init__`` (an InputError names the field, the value and the choices).
``config_to_dict`` / ``config_from_dict`` (planner/config_io.py) turn a ClosedLoopConfig into the
nested dict RUN.json records under ``config.closed_loop`` and back.
"""

from __future__ import annotations

import copy
import enum
import math
from dataclasses import dataclass, field

from planner.config_io import parse_mode
from planner.costs.risk import INFLATION, PROBE_COUNT, RISK_MARGIN
from planner.costs.weights import CostWeights
from planner.dynamics.learned import LEARNED_MODELS
from planner.dynamics.simulation import SimulationConfig
from planner.loop.park import HOLD_TOLERANCE
from planner.loop.select import SelectConfig
from planner.mpc.mppi import MPPIConfig
from planner.validate import require
from scenes.meshing import CONTACT_MESH_RESOLUTION

__all__ = [
    "ClosedLoopConfig",
    "DynamicsConfig",
    "GatePrediction",
    "GateConfig",
    "CollisionConfig",
    "CollisionTerm",
    "ContactShapes",
    "RiskInflation",
    "RiskFieldMode",
    "RunConfig",
]

DYNAMICS_BACKENDS = ("integrator", "newton", *LEARNED_MODELS)
SIMULATORS = ("integrator", "newton")


class GatePrediction(enum.StrEnum):
    """What the gate certifies for a learned backend (``DynamicsConfig.gate_prediction``)."""

    DECLARED = "declared"  # the nominal next pose q + dt u under the declared motion noise
    MODEL = "model"  # the learned model's own mean and spread (the paper's Algorithm 1, line 9)


class CollisionTerm(enum.StrEnum):
    """MPPI's collision term (planner/loop/closed_loop.py's module docstring)."""

    AUTO = "auto"  # BOTH on CUDA, RISK on the CPU
    RISK = "risk"  # Cantelli risk of the inflated link ellipsoids (planner.costs.risk)
    CONTACT = "contact"  # Newton contact force against the obstacle meshes (planner.costs.contact)
    BOTH = "both"  # their sum


class ContactShapes(enum.StrEnum):
    """What of the robot the contact term collides."""

    LINKS = "links"  # the links' convex collision hulls (the paper's)
    ELLIPSOIDS = "ellipsoids"  # polytopes around the gate's inflated link ellipsoids


class RiskInflation(enum.StrEnum):
    """Link-ellipsoid inflation of the risk cost at horizon step h."""

    STEP = "step"  # the gate's one-step noise
    ACCUMULATED = "accumulated"  # the open-loop spread after h + 1 steps


class RiskFieldMode(enum.StrEnum):
    """How the risk cost evaluates the Cantelli risk."""

    GRID = "grid"  # a per-scene grid of the margin, trilinear in float32 (kernels/risk_grid.py)
    EXACT = "exact"  # the moment polynomials in float64 at every probe


@dataclass
class DynamicsConfig:
    """The planner's rollout model."""

    backend: str = "integrator"
    """Rollout backend: ``integrator`` | ``newton`` | a learned model name (planner/dynamics/learned.py)."""
    weights: str | None = None
    """Weights file of a learned backend (None: the shipped one)."""
    gate_prediction: GatePrediction = GatePrediction.DECLARED
    """What the safety gate certifies for a learned backend: ``declared`` (the nominal next pose
    q + dt u under the scene's declared motion-noise distribution, the model the Delta_ell
    containment bound is proved for) or ``model`` (the learned model's own mean and spread, the
    paper's Algorithm 1 line 9; RM-DeSKO's spread is not calibrated, docs/learned_dynamics.md, so
    the containment bound then rests on the model). Nominal backends always use the declared noise
    (the simulated robot's nominal step: ``ClosedLoop._predict``)."""

    def __post_init__(self):
        require(self.backend in DYNAMICS_BACKENDS, "dynamics.backend", self.backend,
                 "one of " + ", ".join(DYNAMICS_BACKENDS))  # fmt: skip
        # weights of a backend that has none would be ignored without a word
        require(self.weights is None or self.backend not in ("integrator", "newton"), "dynamics.weights",
                self.weights, f"unset: dynamics.backend {self.backend!r} is not learned (a learned "
                "--dynamics takes them: rmdesko, lstm, ...)")  # fmt: skip
        self.gate_prediction = parse_mode(GatePrediction, self.gate_prediction, "dynamics.gate_prediction")


@dataclass
class GateConfig:
    """The risk budget and the certification gate (planner/safety/gate.py)."""

    enabled: bool = True
    """Run the safety gate (False only for ablations: every u* is then applied uncertified)."""
    swept: bool = True
    """Certify the swept motion between the poses, not only the next pose."""
    delta: float | None = None
    """Risk tolerance Delta (None: the scene's)."""
    zbar: int | None = None
    """Planning-cycle bound of the risk budget (None: the scene's maxPlanningCycles, else max_steps)."""
    ellipsoid_share: float = 0.5
    """Share of Delta spent on ellipsoid containment: zbar Delta_ell = share Delta."""
    certify_sos: bool = False
    """Let the gate's certifier run its SOS stage on checks the sound bounds leave undecided
    (seconds per program on a CPU; off: undecided counts as not certified)."""
    refine_budget: int | None = None
    """Boxes of the certifier's host-side Bernstein refinement per undecided check in the gate
    (None: ``CertifyConfig.refine_budget``, 4000). Near an obstacle it decides the checks the fixed
    Bernstein levels leave; a smaller budget is faster and only rejects more, never certifies
    more. Too small a budget fails plans that graze a contour (docs/benchmarks.md, "Figures
    moved from the code")."""
    refine_on_device: bool | None = None
    """Run that refinement's searches in Warp on the loop's device, a wave of up to 8 checks at a
    time with every level decided on the device (``CertifyConfig.refine_device``,
    kernels/refine.py: the host's search and verdicts), else one at a time on the host (NumPy).
    None: on a CUDA device, on the host on the CPU (where the compiled search runs on one thread
    and is slower than NumPy's: docs/benchmarks.md, "The refinement on the device"). The
    verdicts and their soundness do not depend on it."""
    ball_multiplier: bool = False
    """Let the certifier's refinement bound g + lam (|u|^2 - 1) on boxes that reach outside an
    ellipsoid's ball (``kernels.bounds.ball_multiplier_bound``): it certifies pairs that touch a
    contour from outside, which the plain box bounds leave undecided (sound either way). Off in
    the gate: on the CPU task protocol (franka_hearts and its narrow variant, 10 tasks, N = 200) it
    left success unchanged (9/10 both ways on both) but held 33-37 % more and took 1.4-2.3x the
    time per step (docs/benchmarks.md, "A ball multiplier"): certified closer to a contour, the arm
    wedges deeper. ``riskmppi certify`` (``CertifyConfig``) uses it."""
    hold_tolerance: float = HOLD_TOLERANCE
    """eps [rad] of the hold sets (planner/loop/park.py): float32 rounding of the simulated state."""
    hold_margin: float = 0.0
    """m: every park's hold ellipsoids are certified for the enlarged set S_m(park) of radius
    (1 + m) r, not only for the landing set S(park) of radius r (planner/loop/park.py). A tube exit
    that stays inside S_m (the noise beyond r, short of (1 + m) r) is then held by the park's own
    certificate, where with m = 0 the hold step needs a certificate of its own, which near a
    contour may not come (the loop stops). Costs: every hold ellipsoid is larger by m of its
    inflation. 0: off."""

    def __post_init__(self):
        if self.delta is not None:
            require(
                math.isfinite(self.delta) and 0 < self.delta < 1,
                "gate.delta",
                self.delta,
                "a value in (0, 1)",
            )
        if self.zbar is not None:
            require(int(self.zbar) >= 1, "gate.zbar", self.zbar, ">= 1 planning cycles")
        require(math.isfinite(self.ellipsoid_share) and 0 < self.ellipsoid_share < 1, "gate.ellipsoid_share",
                 self.ellipsoid_share, "a share in (0, 1)")  # fmt: skip
        if self.refine_budget is not None:
            require(int(self.refine_budget) >= 0, "gate.refine_budget", self.refine_budget, ">= 0 boxes")
        require(self.refine_on_device is None or isinstance(self.refine_on_device, bool), "gate.refine_on_device",
                self.refine_on_device, "true, false or unset (the device's default)")  # fmt: skip
        require(isinstance(self.ball_multiplier, bool), "gate.ball_multiplier", self.ball_multiplier,
                "true or false")  # fmt: skip
        require(math.isfinite(self.hold_tolerance) and self.hold_tolerance > 0, "gate.hold_tolerance",
                 self.hold_tolerance, "a finite value > 0 [rad]")  # fmt: skip
        require(isinstance(self.hold_margin, (int, float)) and not isinstance(self.hold_margin, bool)
                and math.isfinite(self.hold_margin)
                and 0 <= self.hold_margin <= 2, "gate.hold_margin", self.hold_margin, "a value in [0, 2]")  # fmt: skip

    def refines_on_device(self, device: str) -> bool:
        """``refine_on_device`` resolved for the loop's ``device``."""
        if self.refine_on_device is None:
            return str(device).startswith("cuda")
        return self.refine_on_device


@dataclass
class CollisionConfig:
    """MPPI's collision term (planner/loop/closed_loop.py's module docstring says why ``both``)."""

    term: CollisionTerm = CollisionTerm.AUTO
    """``contact`` (Newton contact force against the obstacle meshes, the paper's), ``risk`` (risk
    of the inflated link ellipsoids), ``both`` (their sum) or ``auto`` (``both`` on CUDA, ``risk``
    on the CPU)."""
    enabled: bool = True
    """False: no collision term in MPPI's cost at all, whatever ``term`` says (ablations)."""
    contact_shapes: ContactShapes = ContactShapes.LINKS
    """What of the robot the ``contact`` term collides: ``links`` (the links' convex collision
    hulls, the paper's) or ``ellipsoids`` (polytopes around the link ellipsoids the gate certifies
    after one step, inflated for the motion noise, plus ``contact_margin``: zero exactly where the
    gate has room to certify, so ``term="contact"`` alone plans without rejections, but 14x
    dearer on an H100)."""
    contact_margin: float = 0.015
    """Clearance [m] added to the ``ellipsoids`` of the contact term: the gate's Bernstein bounds
    need a little room to certify, and the 24-cell contour misses up to 3 mm of the surface."""
    contact_triangle_pairs: int | None = None
    """Newton's mesh triangle-pair buffer per predicted state of the contact term (None: its
    default, 256); pairs beyond it are dropped (with Newton's warning), which lowers the force of
    states deep in an obstacle but keeps it positive."""
    contact_mesh_resolution: int = CONTACT_MESH_RESOLUTION
    """Marching-cubes cells along the longest side of an obstacle's risk-contour mesh (obstacles
    without a scanned mesh) for the ``contact`` term (default: scenes.meshing's, chosen for speed)."""
    risk_inflation: RiskInflation = RiskInflation(INFLATION)
    """Link-ellipsoid inflation of the risk cost at horizon step h: ``step`` (the gate's one-step
    noise, what the closed loop will have to certify there) or ``accumulated`` (open-loop spread
    after h + 1 steps; blocks narrow passages such as franka_hearts' gap)."""
    risk_probe_points: int = PROBE_COUNT
    """Points per link ellipsoid of the risk cost: 7 (centre, column ends) or more (centre + sphere);
    thin ellipsoids (the Panda hand) need more to be seen near an obstacle."""
    risk_field: RiskFieldMode = RiskFieldMode.GRID
    """How the risk cost evaluates the Cantelli risk: ``grid`` (a per-scene grid of the margin
    P2 / std(o), sampled trilinearly in float32: kernels/risk_grid.py) or ``exact`` (the moment
    polynomials in float64 at every probe). The gate is exact either way."""
    risk_margin: float = RISK_MARGIN
    """Fraction of Delta_o from which the risk cost counts, in [0, 1]: each probe point adds
    relu(risk - risk_margin Delta_o) / Delta_o. 0 penalises every nonzero risk; 1 only risk beyond
    what the gate can certify. Below 1 the cost also covers the Cantelli far field of obstacles
    with uncertain centres (risk 0.01-0.05 half a metre from ur5e_rebar's rebar at Delta_o =
    0.05), a band the gate certifies but MPPI avoids (docs/benchmarks.md)."""

    def __post_init__(self):
        self.term = parse_mode(CollisionTerm, self.term, "collision.term")
        self.contact_shapes = parse_mode(ContactShapes, self.contact_shapes, "collision.contact_shapes")
        self.risk_inflation = parse_mode(RiskInflation, self.risk_inflation, "collision.risk_inflation")
        self.risk_field = parse_mode(RiskFieldMode, self.risk_field, "collision.risk_field")
        require(math.isfinite(self.contact_margin) and self.contact_margin >= 0, "collision.contact_margin",
                 self.contact_margin, "a finite value >= 0 [m]")  # fmt: skip
        if self.contact_triangle_pairs is not None:
            require(int(self.contact_triangle_pairs) >= 1, "collision.contact_triangle_pairs",
                     self.contact_triangle_pairs, ">= 1 per state")  # fmt: skip
        require(int(self.contact_mesh_resolution) >= 4, "collision.contact_mesh_resolution",
                 self.contact_mesh_resolution, ">= 4 cells")  # fmt: skip
        require(
            int(self.risk_probe_points) >= 1, "collision.risk_probe_points", self.risk_probe_points, ">= 1"
        )
        require(math.isfinite(self.risk_margin) and 0 <= self.risk_margin <= 1, "collision.risk_margin",
                 self.risk_margin, "a fraction of Delta_o in [0, 1]")  # fmt: skip

    def resolved(self, device: str) -> CollisionTerm:
        """``risk`` | ``contact`` | ``both``: ``term`` with ``auto`` resolved for ``device``."""
        if self.term is CollisionTerm.AUTO:
            return CollisionTerm.BOTH if str(device).startswith("cuda") else CollisionTerm.RISK
        return self.term


@dataclass
class RunConfig:
    """The step budget, what is recorded and audited, and the simulated robot."""

    max_steps: int = 400
    """Step budget; success must happen within it."""
    shown_rollouts: int = 8
    """Lowest-cost rollouts recorded per step (end-effector paths) for the viewer."""
    audit_draws: int = 200
    """Obstacle realisations drawn for the collision-frequency audit of the executed path."""
    seed: int = 0
    """Seeds the audit's obstacle draws."""
    simulation: SimulationConfig = field(default_factory=SimulationConfig)
    """The 'real' robot; its ``dt`` is replaced by ``MPPIConfig.dt`` (the control period) and its
    default motion noise by the scene's."""
    speculate: bool | None = None
    """Optimise the next step's plan from the predicted state on a second MPPI while the gate
    certifies this step's command (planner/loop/speculate.py; every command is still certified
    from the observed state). None: on for a CUDA device with the loop's own collision term (with
    MPPIConfig.graph: 71.8 -> 117.9-131.0 Hz on an H100 with the full gate, and the same 20/20
    through-obstacles runs as without, docs/benchmarks.md); off on the CPU, where the spare runs in
    turn and only adds time."""

    def __post_init__(self):
        require(int(self.max_steps) >= 1, "run.max_steps", self.max_steps, ">= 1")
        require(int(self.shown_rollouts) >= 0, "run.shown_rollouts", self.shown_rollouts, ">= 0")
        require(int(self.audit_draws) >= 0, "run.audit_draws", self.audit_draws, ">= 0")
        require(self.simulation.backend in SIMULATORS, "run.simulation.backend", self.simulation.backend,
                 "one of " + ", ".join(SIMULATORS))  # fmt: skip
        require(self.speculate is None or isinstance(self.speculate, bool), "run.speculate", self.speculate,
                "true, false or unset (the device's default)")  # fmt: skip

    def speculates(self, device: str, own_collision: bool) -> bool:
        """``speculate`` resolved for the loop's ``device``; unset, it needs the loop's own
        collision term (``own_collision``: the spare builds a second one)."""
        if self.speculate is None:
            return str(device).startswith("cuda") and own_collision
        return self.speculate


@dataclass
class ClosedLoopConfig:
    """Settings of one closed-loop run, per component (module docstring)."""

    mppi: MPPIConfig = field(default_factory=MPPIConfig)
    """The optimiser; ``mppi.dt`` is also the simulator's control period."""
    costs: CostWeights = field(default_factory=CostWeights)
    """Weights of MPPI's cost."""
    dynamics: DynamicsConfig = field(default_factory=DynamicsConfig)
    """The planner's rollout model."""
    gate: GateConfig = field(default_factory=GateConfig)
    """The risk budget and the certification gate."""
    collision: CollisionConfig = field(default_factory=CollisionConfig)
    """MPPI's collision term."""
    select: SelectConfig = field(default_factory=SelectConfig)
    """The command choice: re-optimisations, alternatives, the wedge recovery."""
    run: RunConfig = field(default_factory=RunConfig)
    """Step budget, recording, audit and the simulated robot."""

    def seeded(self, seed: int) -> ClosedLoopConfig:
        """A copy whose sampler, simulated noise and audit all draw from ``seed``."""
        out = copy.deepcopy(self)
        out.mppi.seed = out.run.simulation.seed = out.run.seed = int(seed)
        return out

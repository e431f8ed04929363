"""Algorithm 1 in a closed loop: MPPI plans, the gate certifies, the simulated robot moves.

One control step t (the planner sees only the observed state x_t): optimize -> select ->
execute -> record::

    shift the plan                                                    line 2
    u* = MPPI.optimize(x_t)                K iterations               lines 3-8
    decision = CommandSelector.select(x_t)                            lines 9-12
        PLAN u* (or a re-optimised / alternative command) whose step AND next park are
        certified; else HOLD toward the committed park (certified once, planner/loop/park.py);
        else STOP (the run ends with the reason: never an uncertified command)
    apply the decision's command: the simulator adds motion noise     line 13
    record the step (planner/loop/record.py)
    success when the TRUE end effector is within the goal radius      line 1

The loop always holds a committed park certified for holding (DESIGN.md, "Always a certified
place to stop"); the start must be one, else ``run`` raises StartNotHoldable (an InputError naming
the link, the obstacle and the margin). With ``gate=False`` (ablation) every u* is applied
uncertified and the outcome says so (``gate: "off (UNSAFE)"``, ``uncertified_commands``).

MPPI's collision term (``ClosedLoopConfig.collision``, reported as the outcome's ``collision``):
``contact`` alpha_c times Newton's contact force against each obstacle's scanned mesh, else its
risk-contour boundary at Delta_o (the paper's cost; planner.costs.contact.NewtonContactCost), the robot
being its links' convex hulls (``contact_shapes="links"``, default) or polytopes around the link
ellipsoids the gate certifies after one step plus ``contact_margin`` (``"ellipsoids"``); ``risk``
alpha_c times the Cantelli risk at probe points of those inflated ellipsoids
(planner.costs.risk.RiskContourCost); ``both`` their sum; ``none`` without a term (``risk_cost``
False, or a scene without obstacles). ``auto`` is ``both`` on CUDA and ``risk`` on the CPU, where
Newton's collision over N H worlds is slow (2-core CPU, N = 200, H = 15: 0.1-1.4 s per iteration).

Why ``both``: the gate rejects any command whose inflated ellipsoids it cannot certify, and the
contact force of the bare links is zero right up to the contour, so ``contact`` alone with link
hulls drives MPPI into commands the gate rejects (franka_hearts, N = 64, CPU: 595 rejections, 73
fallbacks); the risk term sees the inflation (0 rejections). Contact with the inflated ellipsoids
fixes that too (0 rejections) but on an H100 at N = 1000, H = 15 it costs 50 ms per iteration
against 3.6 ms for the link hulls: ``both`` replans at 58.7 Hz there, ``contact`` with
ellipsoids at 16 Hz (docs/benchmarks.md).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np
import torch

from planner.dynamics.simulation import DEFAULT_MOTION_NOISE, ArmSimulation, SimulationConfig
from planner.loop.park import HOLD_TOLERANCE, HoldModel
from planner.loop.record import STAGES, RunRecorder, StepRecord
from planner.loop.select import CommandSelector, DecisionKind, Recovery, SelectConfig
from planner.mpc.mppi import MPPI, MPPIConfig
from planner.safety.gate import CertificationGate, MotionUncertainty, RiskBudget, risk_budget
from planner.timing import StageTimer
from scenes.meshing import CONTACT_MESH_RESOLUTION

__all__ = ["ClosedLoopConfig", "ClosedLoop", "RunResult", "STAGES", "COLLISION_COSTS", "resolve_collision"]
COLLISION_COSTS = ("auto", "risk", "contact", "both")


def resolve_collision(collision: str, device: str) -> str:
    """``risk`` | ``contact`` | ``both`` for a ``ClosedLoopConfig.collision`` value on ``device``
    (``auto``: ``both`` on CUDA, ``risk`` on the CPU). Raises InputError for other values."""
    if collision not in COLLISION_COSTS:
        from planner.errors import InputError

        raise InputError(f"collision {collision!r}: expected one of {', '.join(COLLISION_COSTS)}")
    if collision == "auto":
        return "both" if str(device).startswith("cuda") else "risk"
    return collision


@dataclass
class ClosedLoopConfig:
    """Settings of one closed-loop run; ``mppi.dt`` is also the simulator's control period."""

    mppi: MPPIConfig = field(default_factory=MPPIConfig)
    simulation: SimulationConfig = field(default_factory=SimulationConfig)
    dynamics: str = "integrator"
    """Rollout backend of the planner: ``integrator`` | ``newton`` | a learned model name."""
    weights: str | None = None
    """Weights file of a learned backend (None: the shipped one)."""
    gate_prediction: str = "declared"
    """What the safety gate certifies for a learned backend: ``declared`` (the nominal next pose
    q + dt u under the scene's declared motion-noise distribution, the model the Delta_ell
    containment bound is proved for) or ``model`` (the learned model's own mean and spread, the
    paper's Algorithm 1 line 9; RM-DeSKO's spread is not calibrated, docs/learned_dynamics.md, so
    the containment bound then rests on the model). Nominal backends always use the declared noise."""
    max_steps: int = 400
    """Step budget; success must happen within it."""
    delta: float | None = None
    """Risk tolerance Delta (None: the scene's)."""
    zbar: int | None = None
    """Planning-cycle bound of the risk budget (None: the scene's maxPlanningCycles, else max_steps)."""
    ellipsoid_share: float = 0.5
    """Share of Delta spent on ellipsoid containment: zbar Delta_ell = share Delta."""
    gate: bool = True
    """Run the safety gate (False only for ablations: every u* is then applied uncertified)."""
    swept: bool = True
    """Certify the swept motion between the poses, not only the next pose."""
    collision: str = "auto"
    """MPPI's collision term (module docstring): ``contact`` (Newton contact force against the
    obstacle meshes, the paper's), ``risk`` (risk of the inflated link ellipsoids), ``both`` (their
    sum) or ``auto`` (``both`` on CUDA, ``risk`` on the CPU)."""
    contact_shapes: str = "links"
    """What of the robot the ``contact`` term collides: ``links`` (the links' convex collision
    hulls, the paper's) or ``ellipsoids`` (polytopes around the link ellipsoids the gate certifies
    after one step, inflated for the motion noise, plus ``contact_margin``: zero exactly where the
    gate has room to certify, so ``collision="contact"`` alone plans without rejections, but 14x
    dearer on an H100; module docstring)."""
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
    risk_cost: bool = True
    """False: no collision term in MPPI's cost at all, whatever ``collision`` says (ablations)."""
    risk_inflation: str = "step"
    """Link-ellipsoid inflation of the risk cost at horizon step h: ``step`` (the gate's one-step
    noise, what the closed loop will have to certify there) or ``accumulated`` (open-loop spread
    after h + 1 steps; blocks narrow passages such as franka_hearts' gap)."""
    risk_probe_points: int = 26
    """Points per link ellipsoid of the risk cost: 7 (centre, column ends) or more (centre + sphere);
    thin ellipsoids (the Panda hand) need more to be seen near an obstacle."""
    risk_field: str = "grid"
    """How the risk cost evaluates the Cantelli risk: ``grid`` (a per-scene grid of the margin
    P2 / std(o), sampled trilinearly in float32: kernels/risk_grid.py) or ``exact`` (the moment
    polynomials in float64 at every probe). The gate is exact either way."""
    certify_sos: bool = False
    """Let the gate's certifier run its SOS stage on checks the sound bounds leave undecided
    (seconds per program on a CPU; off: undecided counts as not certified)."""
    gate_refine_budget: int | None = None
    """Boxes of the certifier's host-side Bernstein refinement per undecided check in the gate
    (None: ``CertifyConfig.refine_budget``, 4000). Near an obstacle it decides the checks the fixed
    Bernstein levels leave, at ~30 ms per check on the 2-core CPU; a smaller budget is faster and
    only rejects more, never certifies more. What it costs depends on how close the plans come:
    250 boxes left franka_hearts' gated runs unchanged, but sphere_radius with the bare link
    hulls as the only collision term (plans that graze the contour) then failed (592 rejections
    in 80 steps, against 159 and the goal in 38 steps with 4000)."""
    max_reoptimizations: int = 3
    """Re-optimisations after a rejection before the alternatives (Algorithm 1, lines 10-12)."""
    alternatives: int = 4
    """After the re-optimisations: first commands of this many lowest-cost samples tried by the
    gate before the arm holds."""
    reoptimize_iterations: int = 1
    """MPPI iterations per re-optimisation."""
    recovery: str = "detour"
    """How the command choice leaves a wedge after ``recover_after`` hold steps in a row:
    ``none`` | ``persist`` | ``repel`` | ``explore`` | ``retreat`` | ``subgoal`` | ``detour`` (planner/loop/select.py;
    measured in docs/benchmarks.md)."""
    recover_after: int = 3
    """Hold steps in a row before the recovery acts."""
    hold_tolerance: float = HOLD_TOLERANCE
    """eps [rad] of the hold sets (planner/loop/park.py): float32 rounding of the simulated state."""
    shown_rollouts: int = 8
    """Lowest-cost rollouts recorded per step (end-effector paths) for the viewer."""
    audit_draws: int = 200
    """Obstacle realisations drawn for the collision-frequency audit of the executed path."""
    seed: int = 0

    def __post_init__(self):
        resolve_collision(self.collision, "cpu")  # raises InputError naming the option
        if self.risk_field not in ("grid", "exact"):
            from planner.errors import InputError

            raise InputError(f"risk_field {self.risk_field!r}: expected 'grid' or 'exact'")
        self.select_config()  # raises InputError naming a bad recovery setting
        if not (np.isfinite(self.hold_tolerance) and self.hold_tolerance > 0):
            from planner.errors import InputError

            raise InputError(f"hold_tolerance {self.hold_tolerance}: expected a finite value > 0 [rad]")
        if self.contact_shapes not in ("ellipsoids", "links"):
            from planner.errors import InputError

            raise InputError(f"contact_shapes {self.contact_shapes!r}: expected 'ellipsoids' or 'links'")
        if not (np.isfinite(self.contact_margin) and self.contact_margin >= 0):
            from planner.errors import InputError

            raise InputError(f"contact_margin {self.contact_margin}: expected a finite value >= 0 [m]")
        if self.gate_refine_budget is not None and int(self.gate_refine_budget) < 0:
            from planner.errors import InputError

            raise InputError(f"gate_refine_budget {self.gate_refine_budget}: expected >= 0 boxes")
        if self.contact_triangle_pairs is not None and int(self.contact_triangle_pairs) < 1:
            from planner.errors import InputError

            raise InputError(f"contact_triangle_pairs {self.contact_triangle_pairs}: expected >= 1 per state")
        if int(self.contact_mesh_resolution) < 4:
            from planner.errors import InputError

            raise InputError(f"contact_mesh_resolution {self.contact_mesh_resolution}: expected >= 4 cells")

    def select_config(self) -> SelectConfig:
        """The command choice's settings."""
        return SelectConfig(
            max_reoptimizations=self.max_reoptimizations, alternatives=self.alternatives,
            reoptimize_iterations=self.reoptimize_iterations, recovery=Recovery.parse(self.recovery),
            recover_after=self.recover_after,
        )  # fmt: skip

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class RunResult:
    """Arrays of one run (see planner/loop/run_file.py for the file layout) and the outcome."""

    arrays: dict[str, np.ndarray]
    outcome: dict
    config: dict
    budget: RiskBudget


class ClosedLoop:
    """Everything of one planning problem wired together (see the module docstring).

    scene: scenes.scene.Scene. config: ClosedLoopConfig. device: ``cpu`` | ``cuda:K``.
    certify: the gate's Certifier (default: planner.safety.certify on the scene, at Delta_o).
    contact: optional ContactCost for the MPPI cost, replacing the one ``config.collision`` names
    (its ``name`` attribute, else ``custom``, is reported as ``collision``; share one between runs
    of the same scene and sizes to build it once, see ``collision_cost``).
    progress: called as progress(step, info dict) after every step.
    """

    def __init__(
        self,
        scene,
        config: ClosedLoopConfig | None = None,
        *,
        device: str = "cpu",
        certify=None,
        contact=None,
        progress: Callable[[int, dict], None] | None = None,
        start=None,
        goal=None,
    ):
        from planner.costs.terms import PlannerCost, WarpEndEffector
        from planner.dynamics.rollout import make_rollout
        from scenes.robots import load_scene_robot

        self.scene, self.config, self.device, self.progress = (
            scene,
            config or ClosedLoopConfig(),
            device,
            progress,
        )
        cfg = self.config
        if cfg.gate_prediction not in ("declared", "model"):
            raise ValueError(f"gate_prediction {cfg.gate_prediction!r}: expected 'declared' or 'model'")
        self.robot = load_scene_robot(scene)
        nq = self.robot.nq
        self.start = np.asarray(scene.start if start is None else start, dtype=np.float64)
        self.goal = np.asarray(scene.goal_position if goal is None else goal, dtype=np.float64)
        if self.start.shape != (nq,):
            from planner.errors import InputError

            raise InputError(f"start: the robot {self.robot.name} has {nq} joints, got {self.start.shape}")
        delta = scene.delta if cfg.delta is None else cfg.delta
        zbar = cfg.zbar or scene.max_planning_cycles or cfg.max_steps
        self.budget = risk_budget(delta, zbar, cfg.ellipsoid_share)
        mcfg = cfg.mppi
        self.fk = WarpEndEffector(self.robot, device=device)
        _, start_rotation = self.fk(torch.tensor(self.start[None], dtype=torch.float32, device=device))
        velocity_limit = (
            torch.as_tensor(self.robot.velocity_limits, dtype=torch.float32) * mcfg.velocity_limit_scale
        )
        sim_cfg = SimulationConfig(**{**cfg.simulation.to_dict(), "dt": mcfg.dt})
        if sim_cfg.motion_noise == DEFAULT_MOTION_NOISE and scene.motion_noise is not None:
            sim_cfg.motion_noise = scene.motion_noise
        self.simulation_config = sim_cfg
        motion = MotionUncertainty.from_text(sim_cfg.motion_noise)
        self.motion = motion
        if contact is None:
            contact = self.collision_cost(scene, cfg, self.robot, self.budget, motion, device)
        self.collision = "none" if contact is None else getattr(contact, "name", "custom")
        self.contact = contact
        self.cost = PlannerCost(
            mcfg, self.fk, self.goal, dof=nq, goal_rotation=start_rotation[0], lower=self.robot.lower,
            upper=self.robot.upper, velocity_limit=velocity_limit, contact=contact, device=device,
        )  # fmt: skip
        self.rollout = make_rollout(
            cfg.dynamics,
            dof=nq,
            dt=mcfg.dt,
            sample_count=mcfg.sample_count,
            horizon=mcfg.horizon,
            device=device,
            robot=self.robot,
            weights=cfg.weights,
        )
        self.mppi = MPPI(mcfg, self.rollout, self.cost, velocity_limit=velocity_limit.to(device))
        self.simulation = ArmSimulation(nq, 1, sim_cfg, robot=self.robot, device=device)
        self.gate = None
        if cfg.gate:
            from planner.safety.link_ellipsoids import LinkEllipsoids

            if certify is None:
                from planner.safety.adapter import scene_certifier

                certify = scene_certifier(
                    scene, device=device, use_sos=cfg.certify_sos, refine_budget=cfg.gate_refine_budget
                )
            self.gate = CertificationGate(
                LinkEllipsoids(self.robot),
                certify,
                self.budget,
                motion,
                mcfg.dt,
                swept=cfg.swept,
            )
        from planner.safety.link_ellipsoids import joint_reach

        self.hold_model = HoldModel(
            mcfg.dt, motion.mean, motion.std, self.budget.delta_ell, motion.distribution, nq,
            joint_reach(self.robot), cfg.hold_tolerance,
        )  # fmt: skip
        self.selector = CommandSelector(
            self.gate, self.mppi, self.cost, self._predict, self.hold_model, cfg.select_config(),
            velocity_limit=velocity_limit.double().numpy(), device=device,
        )  # fmt: skip

    @staticmethod
    def contact_ellipsoids(robot, cfg: ClosedLoopConfig, budget: RiskBudget, motion) -> dict:
        """{link: (centre, axes)} in the link frames [m] that ``contact_shapes="ellipsoids"``
        collides: the gate's one-step inflation for ``motion`` at Delta_ell, plus ``contact_margin``."""
        from planner.safety.link_ellipsoids import step_inflated_table

        std = np.full(robot.nq, cfg.mppi.dt * motion.std)
        return step_inflated_table(robot, std, budget.delta_ell, motion.distribution, cfg.contact_margin)

    @staticmethod
    def collision_cost(scene, cfg: ClosedLoopConfig, robot, budget: RiskBudget, motion, device: str):
        """The ContactCost ``cfg.collision`` names on ``device`` (None: no collision term)."""
        mode = resolve_collision(cfg.collision, device)
        if not cfg.risk_cost or not scene.obstacles:
            return None
        mcfg, terms = cfg.mppi, []
        if mode in ("risk", "both"):
            from planner.costs.risk import RiskContourCost

            terms.append(RiskContourCost(
                robot, scene.obstacles, budget.delta_o, motion, mcfg.dt, budget.delta_ell,
                sample_count=mcfg.sample_count, horizon=mcfg.horizon, device=device,
                probe_count=cfg.risk_probe_points, inflation=cfg.risk_inflation, field=cfg.risk_field,
            ))  # fmt: skip
        if mode in ("contact", "both"):
            from planner.costs.contact import NewtonContactCost

            options = {}
            if cfg.contact_shapes == "ellipsoids":
                options = dict(link_shape="ellipsoid", link_ellipsoids=ClosedLoop.contact_ellipsoids(
                    robot, cfg, budget, motion))  # fmt: skip
            if cfg.contact_triangle_pairs is not None:
                options["triangle_pairs_per_state"] = int(cfg.contact_triangle_pairs)
            terms.append(NewtonContactCost.from_scene(
                robot, scene.obstacles, budget.delta_o, sample_count=mcfg.sample_count,
                horizon=mcfg.horizon, device=device, mesh_resolution=cfg.contact_mesh_resolution,
                **options,
            ))  # fmt: skip
        if len(terms) == 1:
            return terms[0]
        from planner.costs.collision import CollisionSum

        return CollisionSum(*terms)

    # -- one step -----------------------------------------------------------------------------
    def _predict(
        self, state: torch.Tensor, command: torch.Tensor | None = None
    ) -> tuple[np.ndarray, np.ndarray | None]:
        command = self.mppi.command if command is None else command
        nxt, spread = self.rollout.predict(state, command)
        nq = self.robot.nq
        if spread is not None and self.config.gate_prediction == "declared":
            # a learned model's spread carries no proved coverage: certify the nominal motion under
            # the declared noise instead (the gate adds dt E[w] and inflates for dt std(w))
            q_next = (state[:nq] + self.config.mppi.dt * command).double().cpu().numpy()
            return q_next, None
        q_next = nxt[:nq].double().cpu().numpy()
        return q_next, None if spread is None else spread.double().cpu().numpy()

    def run(self, max_steps: int | None = None) -> RunResult:
        """Drive the arm from the start until success, the step budget or a STOP; returns RunResult.

        Raises StartNotHoldable (an InputError) if the gate cannot certify the start for holding."""
        from planner.loop.metrics import audit_collisions, outcome_metrics

        cfg, nq = self.config, self.robot.nq
        steps_budget = int(max_steps or cfg.max_steps)
        sim, mppi, selector = self.simulation, self.mppi, self.selector
        sim.reset(torch.tensor(self.start, dtype=torch.float32))
        mppi.reset()
        recorder = RunRecorder(nq, mppi.config.dt, mppi.config.horizon, self.goal)
        wall_start = time.perf_counter()
        success_step, stopped = None, None

        def observed_state(q_t: torch.Tensor, q_o: torch.Tensor) -> tuple[np.ndarray, ...]:
            position, _ = self.fk(q_t.float())
            ee = position[0].double().cpu().numpy()
            return (
                q_t[0].double().cpu().numpy(),
                q_o[0].double().cpu().numpy(),
                ee,
                float(np.linalg.norm(ee - self.goal)),
            )

        q_o, qd_o = sim.observe()
        recorder.state(*observed_state(sim.q, q_o))
        selector.reset(q_o[0].double().cpu().numpy())
        dist = recorder.goal_distance[-1]
        for step in range(steps_budget):
            if dist <= self.scene.goal_radius:
                success_step = step
                break
            timer = StageTimer(dict.fromkeys(STAGES, 0.0))
            state = torch.cat([q_o[0], qd_o[0]])
            if step > 0:
                mppi.shift()
            selector.begin_step()
            t0 = time.perf_counter()
            mppi.optimize(state)  # optimize
            timer.add("optimize", t0, self.device)
            decision = selector.select(state, q_o[0].double().cpu().numpy(), timer)  # select
            if decision.kind is DecisionKind.STOP:
                stopped = f"step {step}: {decision.reason}"
                break
            rollouts = self._shown_rollouts()
            t0 = time.perf_counter()
            sim.step(decision.command[None])  # execute
            q_o, qd_o = sim.observe()
            timer.add("simulate", t0, self.device)
            q_true, q_obs, ee, dist = observed_state(sim.q, q_o)
            record = StepRecord(step, decision, q_true, q_obs, ee, dist,
                                {s: 1000.0 * timer.seconds[s] for s in STAGES}, rollouts)  # fmt: skip
            recorder.add(record)  # record
            if self.progress is not None:
                self.progress(step, record.info())
        else:
            if dist <= self.scene.goal_radius:
                success_step = steps_budget
        wall = time.perf_counter() - wall_start
        arrays = recorder.arrays()
        audit = audit_collisions(
            self.scene, self.robot, arrays["q_true"], draws=cfg.audit_draws, seed=cfg.seed
        )
        outcome = outcome_metrics(arrays, success_step, self.scene.goal_radius, wall, self.budget, audit)
        outcome.update(
            collision=self.collision,
            gate="on" if self.gate is not None else "off (UNSAFE: commands applied without certificate)",
            tube_exits=selector.tube_exits,
            stopped=stopped,
            stalled=bool(success_step is None and stopped is None and outcome["holds"] > 0),
        )
        config = {"closed_loop": cfg.to_dict(), "simulation": self.simulation_config.to_dict()}
        return RunResult(arrays, outcome, config, self.budget)

    def _shown_rollouts(self) -> np.ndarray:
        """End-effector paths (R, H, 3) [m] of the R lowest-cost rollouts of the last iteration."""
        count = min(self.config.shown_rollouts, self.mppi.config.sample_count)
        if count == 0:
            return np.zeros((0, self.mppi.config.horizon, 3))
        index = torch.topk(-self.mppi.total_costs, count).indices
        position, _ = self.cost.end_effector(self.mppi.states[index])
        return position.double().cpu().numpy()

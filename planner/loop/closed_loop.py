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
the link, the obstacle and the margin). With ``GateConfig.enabled=False`` (ablation) every u* is applied
uncertified and the outcome says so (``gate: "off (UNSAFE)"``, ``uncertified_commands``).
The settings are planner/loop/config.py's ClosedLoopConfig, one dataclass per component.

MPPI's collision term (``CollisionConfig.term``, reported as the outcome's ``collision``):
``contact`` alpha_c times Newton's contact force against each obstacle's scanned mesh, else its
risk-contour boundary at Delta_o (the paper's cost; planner.costs.contact.NewtonContactCost), the robot
being its links' convex hulls (``contact_shapes="links"``, default) or polytopes around the link
ellipsoids the gate certifies after one step plus ``contact_margin`` (``"ellipsoids"``); ``risk``
alpha_c times the Cantelli risk at probe points of those inflated ellipsoids
(planner.costs.risk.RiskContourCost); ``both`` their sum; ``none`` without a term (``CollisionConfig.enabled``
False, or a scene without obstacles). ``auto`` is ``both`` on CUDA and ``risk`` on the CPU, where
Newton's collision over N H worlds is slow on the CPU (docs/benchmarks.md).

Why ``both``: the gate rejects any command whose inflated ellipsoids it cannot certify, and the
contact force of the bare links is zero right up to the contour, so ``contact`` alone with link
hulls drives MPPI into commands the gate rejects; the risk term sees the inflation. Contact with
the inflated ellipsoids fixes that too but costs an order of magnitude more than the link hulls
on a GPU (figures: docs/benchmarks.md, "Figures moved from the code").
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from planner.config_io import config_to_dict
from planner.costs.collision import CollisionSum
from planner.costs.contact import NewtonContactCost
from planner.costs.risk import RiskContourCost
from planner.costs.terms import PlannerCost, WarpEndEffector
from planner.dynamics.learned import LEARNED_MODELS
from planner.dynamics.rollout import make_rollout
from planner.dynamics.simulation import DEFAULT_MOTION_NOISE, ArmSimulation, SimulationConfig
from planner.errors import InputError
from planner.generators import generator_state, restore_generator
from planner.loop.checkpoint import RunCheckpoint, RunInterrupted, decode, encode
from planner.loop.config import ClosedLoopConfig, CollisionTerm, ContactShapes, GatePrediction
from planner.loop.metrics import audit_collisions, outcome_metrics
from planner.loop.park import HoldModel
from planner.loop.record import STAGES, RunRecorder, StepRecord
from planner.loop.select import CommandSelector, DecisionKind
from planner.loop.speculate import SPARE_SEED_OFFSET, Speculation
from planner.mpc.mppi import MPPI
from planner.safety.adapter import scene_certifier
from planner.safety.gate import CertificationGate, MotionUncertainty, RiskBudget, risk_budget
from planner.safety.link_ellipsoids import LinkEllipsoids, joint_reach, step_inflated_table
from planner.timing import StageTimer
from scenes.distributions import parse_noise
from scenes.robots import load_scene_robot

__all__ = ["ClosedLoop", "RunResult", "STAGES"]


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
    contact: optional ContactCost for the MPPI cost, replacing the one ``config.collision`` builds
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
        self.scene, self.config, self.device, self.progress = (
            scene,
            config or ClosedLoopConfig(),
            device,
            progress,
        )
        cfg = self.config
        self.robot = load_scene_robot(scene)
        nq = self.robot.nq
        self.start = np.asarray(scene.start if start is None else start, dtype=np.float64)
        self.goal = np.asarray(scene.goal_position if goal is None else goal, dtype=np.float64)
        if self.start.shape != (nq,):
            raise InputError(f"start: the robot {self.robot.name} has {nq} joints, got {self.start.shape}")
        if not np.all(np.isfinite(self.start)):
            raise InputError(f"start: joint angles must be finite, got {self.start.tolist()}")
        outside = [
            f"{name}={value:.4g} not in [{lo:.4g}, {hi:.4g}]"
            for name, value, lo, hi in zip(self.robot.joint_names, self.start, self.robot.lower, self.robot.upper)
            if not lo - 1e-9 <= value <= hi + 1e-9
        ]
        if outside:
            raise InputError("start: outside the joint limits: " + "; ".join(outside))
        if self.goal.shape != (3,) or not np.all(np.isfinite(self.goal)):
            raise InputError(f"goal: expected 3 finite coordinates [m], got {self.goal.tolist()}")
        gcfg, mcfg = cfg.gate, cfg.mppi
        delta = scene.delta if gcfg.delta is None else gcfg.delta
        zbar = gcfg.zbar or scene.max_planning_cycles or cfg.run.max_steps
        self.budget = risk_budget(delta, zbar, gcfg.ellipsoid_share)
        self.fk = WarpEndEffector(self.robot, device=device)
        _, start_rotation = self.fk(torch.tensor(self.start[None], dtype=torch.float32, device=device))
        velocity_limit = (
            torch.as_tensor(self.robot.velocity_limits, dtype=torch.float32) * cfg.costs.velocity_limit_scale
        )
        sim_cfg = SimulationConfig(**{**config_to_dict(cfg.run.simulation), "dt": mcfg.dt})
        if sim_cfg.motion_noise == DEFAULT_MOTION_NOISE and scene.motion_noise is not None:
            sim_cfg.motion_noise = scene.motion_noise
        self.simulation_config = sim_cfg
        if gcfg.enabled and parse_noise(sim_cfg.observation_noise) is not None:
            # the hold sets and the swept checks assume the planner sees the true q (planner/loop/park.py):
            # 5 mrad of observation noise gave 7 tube exits in 15 steps on sphere_radius
            raise InputError(
                f"observation noise {sim_cfg.observation_noise!r} with the safety gate on: the gate's "
                "certificates cover the motion noise only, not an error in the observed joint positions; "
                "simulate observation noise with the gate off (--no-gate, an ablation labelled unsafe)"
            )
        motion = MotionUncertainty.from_text(sim_cfg.motion_noise)
        self.motion = motion
        if contact is None:
            contact = self.collision_cost(scene, cfg, self.robot, self.budget, motion, device)
        self.collision = "none" if contact is None else getattr(contact, "name", "custom")
        self.contact = contact

        def optimiser(contact, fk, config=mcfg):  # MPPI with its own rollout and cost (FK buffers: ``fk``'s)
            cost = PlannerCost(
                cfg.costs, fk, self.goal, dof=nq, goal_rotation=start_rotation[0], lower=self.robot.lower,
                upper=self.robot.upper, velocity_limit=velocity_limit, contact=contact, device=device,
            )  # fmt: skip
            rollout = make_rollout(
                cfg.dynamics.backend,
                dof=nq,
                dt=mcfg.dt,
                sample_count=mcfg.sample_count,
                horizon=mcfg.horizon,
                device=device,
                robot=self.robot,
                weights=cfg.dynamics.weights,
            )
            return MPPI(config, rollout, cost, velocity_limit=velocity_limit.to(device))

        self.mppi = optimiser(contact, self.fk)
        self.cost, self.rollout = self.mppi.cost, self.mppi.rollout
        #: a learned rollout model: the gate certifies the declared motion, not its prediction (``_predict``)
        self.learned = cfg.dynamics.backend.strip().lower() in LEARNED_MODELS
        self.speculation = None
        own_collision = contact is None or isinstance(
            contact, (RiskContourCost, NewtonContactCost, CollisionSum)
        )
        if cfg.run.speculates(device, own_collision) and gcfg.enabled:
            if not own_collision:
                raise InputError("run.speculate needs a second collision term: it builds the loop's own, "
                                 "not a custom one (pass contact=None)")  # fmt: skip
            spare_contact = self.collision_cost(scene, cfg, self.robot, self.budget, motion, device)
            # its own FK too: the two optimisers may run at once on two CUDA streams. And its own
            # sample stream: with the loop's seed its k-th draw would be the loop's k-th, so an
            # adopted plan would reuse the sample set of an earlier step (fewer distinct samples
            # where a wedge needs them; speculate.py)
            spare_config = dataclasses.replace(mcfg, seed=SPARE_SEED_OFFSET + int(mcfg.seed))
            spare = optimiser(spare_contact, WarpEndEffector(self.robot, device=device), spare_config)
            self.speculation = Speculation(spare, mcfg.dt, motion.mean)
        self.simulation = ArmSimulation(nq, 1, sim_cfg, robot=self.robot, device=device)
        self.gate = None
        if gcfg.enabled:
            if certify is None:
                certify = scene_certifier(
                    scene, device=device, use_sos=gcfg.certify_sos, refine_budget=gcfg.refine_budget,
                    refine_device=device if gcfg.refines_on_device(device) else None, ball_multiplier=gcfg.ball_multiplier,
                )  # fmt: skip
            self.gate = CertificationGate(
                LinkEllipsoids(self.robot),
                certify,
                self.budget,
                motion,
                mcfg.dt,
                swept=gcfg.swept,
            )
        # the simulated robot clips q to the limits (the integrator one; Newton's limits are its own)
        clips = sim_cfg.clip_to_limits and sim_cfg.backend == "integrator"
        self.hold_model = HoldModel(
            mcfg.dt, motion.mean, motion.std, self.budget.delta_ell, motion.distribution, nq,
            joint_reach(self.robot), gcfg.hold_tolerance, margin=float(gcfg.hold_margin),
            lower=np.asarray(self.robot.lower, np.float64) if clips else None,
            upper=np.asarray(self.robot.upper, np.float64) if clips else None,
        )  # fmt: skip
        self.selector = CommandSelector(
            self.gate, self.mppi, self.cost, self._predict, self.hold_model, cfg.select,
            velocity_limit=velocity_limit.double().numpy(), device=device,
            risk=(lambda points: scene.risk(points).max(axis=-1)) if scene.obstacles else None,
        )  # fmt: skip

    @staticmethod
    def contact_ellipsoids(robot, cfg: ClosedLoopConfig, budget: RiskBudget, motion) -> dict:
        """{link: (centre, axes)} in the link frames [m] that ``contact_shapes="ellipsoids"``
        collides: the gate's one-step inflation for ``motion`` at Delta_ell, plus ``contact_margin``."""
        std = np.full(robot.nq, cfg.mppi.dt * motion.std)
        return step_inflated_table(
            robot, std, budget.delta_ell, motion.distribution, cfg.collision.contact_margin
        )

    @staticmethod
    def collision_cost(scene, cfg: ClosedLoopConfig, robot, budget: RiskBudget, motion, device: str):
        """The ContactCost ``cfg.collision`` describes on ``device`` (None: no collision term)."""
        ccfg, mcfg, terms = cfg.collision, cfg.mppi, []
        mode = ccfg.resolved(device)
        if not ccfg.enabled or not scene.obstacles:
            return None
        if mode in (CollisionTerm.RISK, CollisionTerm.BOTH):
            terms.append(RiskContourCost(
                robot, scene.obstacles, budget.delta_o, motion, mcfg.dt, budget.delta_ell,
                sample_count=mcfg.sample_count, horizon=mcfg.horizon, device=device,
                probe_count=ccfg.risk_probe_points, inflation=str(ccfg.risk_inflation), field=str(ccfg.risk_field),
                margin=ccfg.risk_margin,
            ))  # fmt: skip
        if mode in (CollisionTerm.CONTACT, CollisionTerm.BOTH):
            options = {}
            if ccfg.contact_shapes is ContactShapes.ELLIPSOIDS:
                options = dict(link_shape="ellipsoid", link_ellipsoids=ClosedLoop.contact_ellipsoids(
                    robot, cfg, budget, motion))  # fmt: skip
            if ccfg.contact_triangle_pairs is not None:
                options["triangle_pairs_per_state"] = int(ccfg.contact_triangle_pairs)
            terms.append(NewtonContactCost.from_scene(
                robot, scene.obstacles, budget.delta_o, sample_count=mcfg.sample_count,
                horizon=mcfg.horizon, device=device, mesh_resolution=ccfg.contact_mesh_resolution,
                **options,
            ))  # fmt: skip
        if len(terms) == 1:
            return terms[0]
        return CollisionSum(*terms)

    # -- one step -----------------------------------------------------------------------------
    def _predict(
        self, state: torch.Tensor, command: torch.Tensor | None = None
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """What the gate certifies the next step for: (q_next (nq,) [rad], spread (nq,) or None).

        The nominal motion of the simulated robot (``run.simulation.backend``) under the declared
        noise, the model the Delta_ell containment bound is proved for: q + dt u for the integrator
        robot, whatever the rollout model (a learned model's mean and spread carry no proved
        coverage, and a deterministic one, e.g. the LSTM or the Transformer, has no spread but its
        mean is no better; Newton rollouts lag a velocity step that the integrator robot does not);
        the Newton rollout's own step for a Newton robot. ``dynamics.gate_prediction = model`` with a
        learned backend: the model's mean and spread (the paper's Algorithm 1, line 9). The gate
        adds dt E[w] and inflates for dt std(w)."""
        command = self.mppi.command if command is None else command
        nq = self.robot.nq
        if self.learned and self.config.dynamics.gate_prediction is GatePrediction.MODEL:
            nxt, spread = self.rollout.predict(state, command)
            return nxt[:nq].double().cpu().numpy(), None if spread is None else spread.double().cpu().numpy()
        if not self.learned and self.simulation_config.backend == "newton":
            return self.rollout.predict(state, command)[0][:nq].double().cpu().numpy(), None
        return (state[:nq] + self.config.mppi.dt * command).double().cpu().numpy(), None

    def goal_check(self) -> tuple[np.ndarray | None, int, int] | None:
        """Before a run: can a configuration with the end effector in the goal sphere be certified
        for holding? ``CommandSelector.goal_configuration`` from the start: (configuration or
        None, IK solutions, clear ones); None with the gate off (``riskmppi plan`` warns on a None
        configuration, the experiment records report it)."""
        if self.gate is None:
            return None
        return self.selector.goal_configuration(self.start, self.scene.goal_radius)

    # -- checkpoints (planner/loop/checkpoint.py) ----------------------------------------------
    def _loop_state(self, q_o, qd_o, dist: float, contact_growths: int, recorder: RunRecorder) -> dict:
        """Everything the next step reads, encoded (checkpoint.py's module doc)."""
        rollout_generator = getattr(self.rollout, "generator", None)  # a CUDA one: reseeded on resume
        state = encode({
            "simulation": self.simulation.state_dict(),
            "observed": (q_o, qd_o),
            "goal_distance": float(dist),
            "mppi": self.mppi.state_dict(),
            "speculation": None if self.speculation is None else self.speculation.state_dict(),
            "rollout_generator": None if rollout_generator is None else generator_state(rollout_generator),
            "recorder": recorder.state_dict(),
            "contact_buffer_growths": int(contact_growths),
        })  # fmt: skip
        state["selector"] = self.selector.state_dict()  # encoded by the selector (its own attributes)
        return state

    def _load_loop_state(self, encoded: dict, recorder: RunRecorder):
        """Set the loop's parts from ``_loop_state``'s state: (q_o, qd_o, dist, contact growths)."""
        selector = encoded["selector"]
        state = decode({k: v for k, v in encoded.items() if k != "selector"}, device=self.device)
        # the generators a CUDA graph advances are not saved (MPPI.state_dict): they go on from a
        # seed of the run's seed and the step, so a resumed GPU run draws new samples, not a replay
        step = len(state["recorder"]["steps"]["certified"])
        resume_seed = (int(self.config.mppi.seed) * 1_000_003 + step) % 2**62
        self.simulation.load_state_dict(state["simulation"], resume_seed + 3)
        self.mppi.load_state_dict(state["mppi"], resume_seed)
        if self.speculation is not None and state["speculation"] is not None:
            self.speculation.load_state_dict(state["speculation"], resume_seed + 1)
        generator = getattr(self.rollout, "generator", None)
        if generator is not None:
            restore_generator(generator, state["rollout_generator"], resume_seed + 2)
        self.selector.load_state_dict(selector)
        recorder.load_state_dict(state["recorder"])
        q_o, qd_o = state["observed"]
        return q_o, qd_o, state["goal_distance"], state["contact_buffer_growths"]

    def run(self, max_steps: int | None = None, *, checkpoint: RunCheckpoint | None = None) -> RunResult:
        """Drive the arm from the start until success, the step budget or a STOP; returns RunResult.

        checkpoint: a RunCheckpoint (planner/loop/checkpoint.py): the run goes on from its loaded
        state if it has one, saves every ``checkpoint.every`` steps, and after
        ``checkpoint.request_stop()`` saves at the end of the step in progress and raises
        RunInterrupted. Raises StartNotHoldable (an InputError) if the gate cannot certify the
        start for holding."""
        try:
            result = self._run(max_steps, checkpoint)
        except BaseException:
            self._settle(quiet=True)
            raise
        self._settle()
        return result

    def _settle(self, quiet: bool = False) -> None:
        """Wait, on the host, for a speculative optimisation still in flight on its own stream (the
        step before the goal launches one that is never adopted): the loop's CUDA graphs and
        buffers may be freed once the run returns, and a graph freed while a replay reads its
        RNG state is a use-after-free (PyTorch's pull request 176753). ``quiet``: an error is
        already on its way (a CUDA fault is reported again by every later call)."""
        stream = None if self.speculation is None else self.speculation.stream
        if stream is None:
            return
        try:
            stream.synchronize()
        except RuntimeError:
            if not quiet:
                raise

    def _run(self, max_steps: int | None, checkpoint: RunCheckpoint | None) -> RunResult:
        cfg, nq = self.config, self.robot.nq
        steps_budget = int(max_steps or cfg.run.max_steps)
        sim, mppi, selector = self.simulation, self.mppi, self.selector
        recorder = RunRecorder(nq, mppi.config.dt, mppi.config.horizon, self.goal)
        success_step, stopped = None, None
        grow_contacts, contact_growths = getattr(self.contact, "grow_if_overflowed", None), 0
        resumes = checkpoint is not None and checkpoint.resumes
        if resumes:
            q_o, qd_o, dist, contact_growths = self._load_loop_state(checkpoint.state, recorder)
            first_step = recorder.step_count
            earlier_wall = sum(float(s.get("loop_wall_s", 0.0)) for s in checkpoint.segments)
        else:
            sim.reset(torch.tensor(self.start, dtype=torch.float32))
            mppi.reset()
            first_step, earlier_wall = 0, 0.0
        wall_start = time.perf_counter()

        def observed_state(q_t: torch.Tensor, q_o: torch.Tensor) -> tuple[np.ndarray, ...]:
            ee = self.fk.position(q_t.float())[0].double().cpu().numpy()
            return (
                q_t[0].double().cpu().numpy(),
                q_o[0].double().cpu().numpy(),
                ee,
                float(np.linalg.norm(ee - self.goal)),
            )

        if not resumes:
            q_o, qd_o = sim.observe()
            recorder.state(*observed_state(sim.q, q_o))
            selector.reset(q_o[0].double().cpu().numpy())
            dist = recorder.goal_distance[-1]
        speculation, adopt = self.speculation, False
        for step in range(first_step, steps_budget):
            if dist <= self.scene.goal_radius:
                success_step = step
                break
            timer = StageTimer(dict.fromkeys(STAGES, 0.0), stream_only=speculation is not None)
            state = torch.cat([q_o[0], qd_o[0]])
            if step > 0 and not adopt:
                mppi.shift()
            selector.begin_step()
            t0 = time.perf_counter()
            if adopt:  # the plan optimised from the predicted state while the gate worked (speculate.py)
                speculation.adopt(mppi)
            else:
                mppi.optimize(state)  # optimize
            timer.add("optimize", t0, self.device)
            # Newton's contact buffer: contacts beyond it were dropped from the cost; larger from now on
            if grow_contacts is not None and grow_contacts():
                contact_growths += 1
                mppi.invalidate_graph()  # the cost's buffers moved
            if speculation is not None and step > 0 and speculation.grow_contacts():
                contact_growths += 1
            if (
                speculation is not None
            ):  # its host time counts as optimising (the GPU's work overlaps the gate)
                t0 = time.perf_counter()
                speculation.launch(mppi, state)
                timer.add("optimize", t0)
            decision = selector.select(state, q_o[0].double().cpu().numpy(), timer)  # select
            if speculation is not None:
                adopt = decision.kind is DecisionKind.PLAN and speculation.usable(mppi, decision)
                if not adopt:
                    speculation.drop()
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
            if checkpoint is not None and checkpoint.due(step, steps_budget - 1):
                loop_wall = time.perf_counter() - wall_start
                checkpoint.save(self._loop_state(q_o, qd_o, dist, contact_growths, recorder), step + 1,
                                first_step, loop_wall)  # fmt: skip
                if checkpoint.stop_requested:
                    if speculation is not None:
                        speculation.drop()
                    raise RunInterrupted(step + 1, checkpoint.path)
        else:
            if dist <= self.scene.goal_radius:
                success_step = steps_budget
        wall = earlier_wall + time.perf_counter() - wall_start
        arrays = recorder.arrays()
        audit = audit_collisions(
            self.scene, self.robot, arrays["q_true"], draws=cfg.run.audit_draws, seed=cfg.run.seed
        )
        outcome = outcome_metrics(arrays, success_step, self.scene.goal_radius, wall, self.budget, audit)
        outcome.update(
            collision=self.collision,
            gate="on" if self.gate is not None else "off (UNSAFE: commands applied without certificate)",
            tube_exits=selector.tube_exits,
            retreats=selector.retreats,
            stalls=selector.stalls,
            waypoints=selector.waypoints,
            configurations=selector.configurations,
            walks=selector.walks,
            stopped=stopped,
            stalled=bool(success_step is None and stopped is None and outcome["holds"] > 0),
            contact_buffer_growths=contact_growths,
            speculated_steps=0 if speculation is None else speculation.adopted,
            resumed_at=[int(seg["to_step"]) for seg in checkpoint.segments] if resumes else [],
        )
        config = {
            "closed_loop": config_to_dict(cfg),
            "simulation": config_to_dict(self.simulation_config),
            "start": self.start.tolist(),
            "goal": self.goal.tolist(),
        }
        return RunResult(arrays, outcome, config, self.budget)

    def _shown_rollouts(self) -> np.ndarray:
        """End-effector paths (R, H, 3) [m] of the R lowest-cost rollouts of the last iteration."""
        count = min(self.config.run.shown_rollouts, self.mppi.config.sample_count)
        if count == 0:
            return np.zeros((0, self.mppi.config.horizon, 3))
        index = torch.topk(-self.mppi.total_costs, count).indices
        return self.cost.end_effector_position(self.mppi.states[index]).double().cpu().numpy()

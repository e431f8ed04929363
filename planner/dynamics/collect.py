"""Training data for the learned dynamics (paper section IV-A).

1. Nominal trajectory of ``waypoint_count`` steps from the scene's start to a goal configuration,
   in the obstacle-free scene. ``nominal="interpolate"`` (default): a straight joint-space line at
   constant velocity to a goal configuration found without IK, by picking among sampled
   configurations near the start the one whose end effector is closest to the goal.
   ``nominal="mppi"``: the baseline planner (integrator rollouts, no obstacles, no noise) drives
   the arm to the goal and its executed path is the nominal trajectory (the paper's choice).
2. Around each waypoint (q_i, qdot_i), ``samples_per_waypoint`` starts
       q = q_i + U[-q_offset, q_offset]^nq,   qdot = qdot_i + U[-qd_offset, qd_offset]^nq
   (paper: 0.2 rad, 0.05 rad/s), each rolled out ``horizon`` (H = 15) steps in the simulator
   (planner/dynamics/simulation.py) with motion noise w_d, under Halton-spline joint-velocity commands
   around the nominal velocity (planner/mpc/sampling.py; std ``control_std`` [rad/s]).
3. The rollouts are saved as an ``rmdesko.dataset`` file.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np
import torch

from planner.dynamics.simulation import DEFAULT_MOTION_NOISE, ArmSimulation, SimulationConfig
from planner.errors import InputError
from planner.loop.closed_loop import ClosedLoop
from planner.loop.config import ClosedLoopConfig, GateConfig, RunConfig
from planner.mpc.mppi import MPPIConfig
from planner.mpc.sampling import HaltonSplineSampler
from rmdesko.dataset import TrajectoryDataset
from scenes.robots import load_scene_robot

__all__ = ["CollectConfig", "collect", "goal_configuration", "nominal_trajectory"]


@dataclasses.dataclass
class CollectConfig:
    """Settings of one data collection; defaults follow the paper where it gives them."""

    horizon: int = 15
    """H, steps per rollout (paper: 15)."""
    waypoint_count: int = 60
    """l_n, waypoints of the nominal trajectory (paper: 177 for the UR5e)."""
    samples_per_waypoint: int = 64
    """N, rollouts started around each waypoint."""
    q_offset: float = 0.2
    """Half-width of the uniform joint-position offsets [rad] (paper: 0.2)."""
    qd_offset: float = 0.05
    """Half-width of the uniform joint-velocity offsets [rad/s] (paper: 0.05)."""
    control_std: float = 0.4
    """Std of the Halton-spline commands around the nominal velocity [rad/s] (MPPI's init_std)."""
    dt: float = MPPIConfig.dt
    """Control period [s]; the planner's default, so that trained weights fit ``riskmppi plan``."""
    motion_noise: str | None = None
    """w_d [rad/s] per step; None: the scene's, else the simulator's default normal(0.2, 0.2)."""
    backend: str = "integrator"
    """Simulator backend: ``integrator`` or ``newton``."""
    nominal: str = "interpolate"
    """How the nominal trajectory is made: ``interpolate`` or ``mppi``."""
    seed: int = 0
    """Seeds the goal search, the offsets, the controls and the motion noise."""

    def __post_init__(self):
        checks = {  # name: (holds, what it must be)
            "horizon": (self.horizon >= 1, ">= 1"),
            "waypoint_count": (self.waypoint_count >= 2, ">= 2"),
            "samples_per_waypoint": (self.samples_per_waypoint >= 3, ">= 3"),
            "q_offset": (self.q_offset >= 0, ">= 0"),
            "qd_offset": (self.qd_offset >= 0, ">= 0"),
            "control_std": (self.control_std >= 0, ">= 0"),
            "dt": (self.dt > 0, "> 0"),
            "backend": (self.backend in ("integrator", "newton"), "integrator or newton"),
            "nominal": (self.nominal in ("interpolate", "mppi"), "interpolate or mppi"),
        }
        bad = [(name, rule) for name, (ok, rule) in checks.items() if not ok]
        if bad:
            values = ", ".join(f"{name}={getattr(self, name)!r} (must be {rule})" for name, rule in bad)
            raise InputError(f"CollectConfig: invalid {values}")


def goal_configuration(
    robot, start: np.ndarray, goal_position: np.ndarray, seed: int = 0, count: int = 20000
) -> np.ndarray:
    """A configuration (nq,) [rad] whose end effector is near ``goal_position`` (3,) [m], without IK.

    Samples ``count`` configurations q = start + U[-1.5, 1.5]^nq (clipped to the limits), then
    refines the best by 3 rounds of shrinking random perturbations; minimises
    |p_ee(q) - goal| + 0.02 |q - start| (prefers short joint motions among equally good poses).
    """
    chain = robot.kinematic_chain()
    ee = chain.link_index(robot.end_effector_link)
    rng = np.random.default_rng(seed)

    def score(q):
        p = chain.forward_numpy(q)[..., ee, :3, 3]
        return np.linalg.norm(p - goal_position, axis=-1) + 0.02 * np.linalg.norm(q - start, axis=-1)

    q = np.clip(start + rng.uniform(-1.5, 1.5, (count, robot.nq)), robot.lower, robot.upper)
    best = q[np.argmin(score(q))]
    for width in (0.3, 0.1, 0.03):
        q = np.clip(best + rng.uniform(-width, width, (count // 4, robot.nq)), robot.lower, robot.upper)
        q = np.vstack([best, q])
        best = q[np.argmin(score(q))]
    return best


def nominal_trajectory(
    scene, robot, config: CollectConfig, log: Callable[[str], None] | None = None
) -> np.ndarray:
    """Nominal joint path (waypoint_count + 1, nq) [rad] from the scene's start, obstacle-free."""
    start = np.asarray(scene.start, dtype=np.float64)
    if config.nominal == "interpolate":
        goal = goal_configuration(robot, start, scene.goal_position, seed=config.seed)
        s = np.linspace(0.0, 1.0, config.waypoint_count + 1)[:, None]
        return start + s * (goal - start)

    free = dataclasses.replace(scene, obstacles=[])
    loop_config = ClosedLoopConfig(
        mppi=MPPIConfig(dt=config.dt),
        gate=GateConfig(enabled=False),
        run=RunConfig(
            max_steps=config.waypoint_count, simulation=SimulationConfig(dt=config.dt, motion_noise=None)
        ),
    ).seeded(config.seed)
    result = ClosedLoop(free, loop_config).run()
    q = np.asarray(result.arrays["q_true"], dtype=np.float64)
    if log:
        log(f"nominal: MPPI ran {len(q) - 1} steps, outcome {result.outcome.get('success')}")
    return q


def collect(
    scene, config: CollectConfig | None = None, log: Callable[[str], None] | None = print, device: str = "cpu"
):
    """Collect the dataset for ``scene`` (a scenes.Scene); returns an rmdesko TrajectoryDataset.

    States (M, H+1, 2nq) [rad, rad/s] and actions (M, H, nq) [rad/s] with M = (waypoints) x N.
    """

    config = config or CollectConfig()
    started = time.monotonic()
    robot = load_scene_robot(scene)
    nq = robot.nq
    if len(scene.start) != nq:
        raise InputError(f"scene start has {len(scene.start)} joints, robot {robot.name} has {nq}")
    path = nominal_trajectory(scene, robot, config, log)
    waypoints = path[:-1]
    velocities = np.diff(path, axis=0) / config.dt  # nominal qdot at each waypoint [rad/s]
    limit = np.asarray(robot.velocity_limits, dtype=np.float64)
    if np.any(np.abs(velocities) > limit):
        raise InputError(
            f"nominal trajectory exceeds the velocity limits: raise the waypoint count (--waypoints, now {config.waypoint_count})"
        )
    if log:
        log(
            f"nominal trajectory: {len(waypoints)} waypoints ({config.nominal}), max |qdot| "
            f"{np.abs(velocities).max():.3f} rad/s"
        )

    n, h = config.samples_per_waypoint, config.horizon
    m = len(waypoints) * n
    rng = np.random.default_rng(config.seed)
    q0 = np.repeat(waypoints, n, axis=0) + rng.uniform(-config.q_offset, config.q_offset, (m, nq))
    q0 = np.clip(q0, robot.lower, robot.upper)
    qd0 = np.repeat(velocities, n, axis=0) + rng.uniform(-config.qd_offset, config.qd_offset, (m, nq))

    sampler = HaltonSplineSampler(n, h, nq, device=device, seed=config.seed)
    std = torch.full((nq,), config.control_std, device=device)
    limit_t = torch.as_tensor(limit, dtype=torch.float32, device=device)
    actions = torch.empty(m, h, nq, device=device)
    for i in range(len(waypoints)):
        # commands continue the nominal motion: the mean is the velocity of the next H segments
        ahead = velocities[np.minimum(np.arange(i, i + h), len(velocities) - 1)]
        mean = torch.as_tensor(ahead, dtype=torch.float32, device=device)
        actions[i * n : (i + 1) * n] = torch.clamp(sampler.sample(mean, std), -limit_t, limit_t)

    noise = config.motion_noise or scene.motion_noise or DEFAULT_MOTION_NOISE
    sim = ArmSimulation(
        nq,
        m,
        SimulationConfig(dt=config.dt, motion_noise=noise, backend=config.backend, seed=config.seed),
        robot=robot,
        device=device,
    )
    q, qd = sim.reset(torch.as_tensor(q0, dtype=torch.float32), torch.as_tensor(qd0, dtype=torch.float32))
    states = torch.empty(m, h + 1, 2 * nq, device=device)
    states[:, 0, :nq], states[:, 0, nq:] = q, qd
    for k in range(h):
        q, qd = sim.step(actions[:, k])
        states[:, k + 1, :nq], states[:, k + 1, nq:] = q, qd
        if log and (k + 1) % 5 == 0:
            log(f"simulated step {k + 1}/{h} of {m} rollouts ({time.monotonic() - started:.1f} s)")
    metadata = {
        "robot": str(scene.robot),
        "nq": nq,
        "dt": config.dt,
        "horizon": h,
        "noise": str(noise),
        "seed": config.seed,
        "control": "joint_velocity",
        "scene": str(scene.path) if scene.path else "",
        "collect": dataclasses.asdict(config),
        "nominal_path": path.tolist(),
    }
    return TrajectoryDataset(states.cpu().numpy(), actions.cpu().numpy(), metadata)

"""The closed loop's "real" robot: a batch of B arms under joint-velocity commands and motion noise.

How the motion noise w_d is applied (the paper leaves it open; this is the definition)::

    w      ~ D  iid per (arm, joint, step), in [rad/s]        default D = normal(0.2, 0.2)
    qd'    = u + w                      realised joint velocity: the command plus a tracking error
    q'     = clip(q + dt * qd', lower, upper)                 integrated over one step dt [s]
    qd'    = 0 on joints that hit a position limit

So with the default the arm drifts by E[w] dt = 0.004 rad per joint per 0.02 s step (a systematic
bias, as an uncompensated payload gives) plus jitter of std 0.2 dt; a nominal model that predicts
q + dt u cannot know either. ``motion_noise=None`` (or ``"none"``) makes the simulator exact.
The ``newton`` backend applies the same qd' as the joint velocity target of a Newton simulation
of the arm (planner/dynamics/newton_arm.py; Newton's joint limits apply instead of the clip); the integrator backend is the formula above.

Observation noise (off by default): ``observe()`` returns q + v with v ~ D_obs iid [rad] and the
realised qd' unchanged. The planner sees only ``observe()``; audits use the true ``q``.

Distributions are the scene syntax (scenes/distributions.py): ``normal(m, s)`` and
``uniform(a, b)`` are drawn on the device with torch; the others are drawn with NumPy and copied.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch

from planner.dynamics.newton_arm import NewtonArm
from planner.errors import InputError
from planner.generators import restore_generator
from scenes.distributions import DistributionError, Normal, Uniform, parse_noise

__all__ = ["SimulationConfig", "NoiseSampler", "ArmSimulation", "DEFAULT_MOTION_NOISE"]

DEFAULT_MOTION_NOISE = "normal(0.2, 0.2)"


@dataclass
class SimulationConfig:
    """Settings of the simulated robot."""

    dt: float = 0.02
    """Control period [s]: one ``step`` lasts dt (the closed loop sets it to MPPIConfig.dt)."""
    motion_noise: str | None = DEFAULT_MOTION_NOISE
    """Distribution of w_d [rad/s] added to the commanded joint velocity every step (None: exact)."""
    observation_noise: str | None = None
    """Distribution of the noise [rad] on the observed joint positions (None: exact)."""
    backend: str = "integrator"
    """``integrator`` (q += dt (u + w)) or ``newton`` (Newton physics under velocity control)."""
    clip_to_limits: bool = True
    """Clip q to the robot's position limits (and stop those joints) when limits are given."""
    seed: int = 0
    """Seeds the noise generators."""

    def to_dict(self) -> dict:
        return asdict(self)


class NoiseSampler:
    """iid draws of one scene-syntax distribution into a (B, nq) buffer on ``device``.

    text: e.g. ``normal(0.2, 0.2)``; None or ``none`` gives zeros. ``draw()`` refills and
    returns the buffer.
    """

    def __init__(
        self,
        text: str | None,
        shape: tuple[int, ...],
        *,
        device: str = "cpu",
        dtype: torch.dtype = torch.float32,
        seed: int = 0,
        what: str = "noise",
    ):
        try:
            self.distribution = parse_noise(text)
        except DistributionError as exc:
            raise InputError(f"{what} {text!r}: {exc}") from None
        self.text = None if self.distribution is None else str(text)
        self.device = torch.device(device)
        self.buffer = torch.zeros(shape, dtype=dtype, device=self.device)
        self._kind = (
            type(self.distribution).__name__ if isinstance(self.distribution, (Normal, Uniform)) else "numpy"
        )
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(int(seed))
        self._rng = np.random.default_rng(seed)

    @property
    def mean(self) -> float:
        return 0.0 if self.distribution is None else float(self.distribution.mean)

    @property
    def std(self) -> float:
        return 0.0 if self.distribution is None else float(self.distribution.std)

    def draw(self) -> torch.Tensor:
        d = self.distribution
        if d is None:
            return self.buffer.zero_()
        if self._kind == "Normal":
            return self.buffer.normal_(d.mean_, d.std_, generator=self.generator)
        if self._kind == "Uniform":
            return self.buffer.uniform_(d.low, d.high, generator=self.generator)
        values = d.sample(self._rng, tuple(self.buffer.shape))
        return self.buffer.copy_(torch.as_tensor(values, dtype=self.buffer.dtype))

    def state_dict(self) -> dict:
        """Where the draws stand (planner/loop/checkpoint.py)."""
        return {"generator": self.generator.get_state(), "rng": self._rng.bit_generator.state}

    def load_state_dict(self, state: dict, resume_seed: int = 0) -> None:
        restore_generator(self.generator, state["generator"], resume_seed)  # seeded: another device's
        self._rng.bit_generator.state = state["rng"]


class ArmSimulation:
    """B arms with nq joints stepped under joint-velocity commands plus motion noise.

    dof: nq. batch_count: B. config: SimulationConfig. robot: a scenes.robots.RobotDescription
    (needed by the newton backend; gives the position limits when ``lower``/``upper`` are None).
    lower, upper: (nq,) position limits [rad] for clipping (None: no clipping).

    State after ``reset``/``step``: ``q`` (B, nq) [rad] and ``qd`` (B, nq) [rad/s], the TRUE
    state; ``noise`` (B, nq) [rad/s] the w_d of the last step.
    """

    def __init__(
        self,
        dof: int,
        batch_count: int = 1,
        config: SimulationConfig | None = None,
        *,
        robot=None,
        lower=None,
        upper=None,
        device: str = "cpu",
    ):
        self.config = config or SimulationConfig()
        if self.config.dt <= 0:
            raise InputError(f"simulation dt must be > 0 [s], got {self.config.dt}")
        if batch_count < 1:
            raise InputError(f"batch_count must be >= 1, got {batch_count}")
        self.dof, self.batch_count, self.device, self.robot = dof, batch_count, torch.device(device), robot
        shape = (batch_count, dof)
        seed = self.config.seed
        self.motion = NoiseSampler(
            self.config.motion_noise, shape, device=device, seed=seed, what="motion noise"
        )
        self.observation = NoiseSampler(
            self.config.observation_noise, shape, device=device, seed=seed + 7919, what="observation noise"
        )
        if robot is not None and lower is None:
            lower, upper = robot.lower, robot.upper
        self.lower = (
            None if lower is None else torch.as_tensor(np.asarray(lower), dtype=torch.float32, device=device)
        )
        self.upper = (
            None if upper is None else torch.as_tensor(np.asarray(upper), dtype=torch.float32, device=device)
        )
        self.q = torch.zeros(shape, device=self.device)
        self.qd = torch.zeros(shape, device=self.device)
        self.noise = self.motion.buffer
        self._velocity = torch.zeros(shape, device=self.device)
        self.time = 0.0
        self.backend = self.config.backend
        if self.backend == "newton":
            if robot is None:
                raise InputError("the newton simulation backend needs a robot description")
            self._newton = NewtonArm(robot, batch_count, self.config.dt, device=device)
        elif self.backend != "integrator":
            raise InputError(f"simulation backend {self.backend!r}: expected integrator or newton")

    def _batch(self, value, name: str) -> torch.Tensor:
        t = torch.as_tensor(value, dtype=torch.float32, device=self.device)
        if t.shape == (self.dof,):
            t = t.expand(self.batch_count, self.dof)
        if t.shape != (self.batch_count, self.dof):
            raise InputError(f"{name}: expected shape ({self.batch_count}, {self.dof}), got {tuple(t.shape)}")
        if not bool(torch.isfinite(t).all()):
            raise InputError(f"{name}: values must be finite")
        return t

    def reset(self, q, qd=None) -> tuple[torch.Tensor, torch.Tensor]:
        """Set the true state: q (B, nq) or (nq,) [rad], qd likewise [rad/s] (default 0)."""
        self.q.copy_(self._batch(q, "q"))
        self.qd.copy_(self._batch(0.0 * self.q if qd is None else qd, "qd"))
        self.time = 0.0
        if self.backend == "newton":
            self._newton.reset(self.q, self.qd)
        return self.q, self.qd

    def state_dict(self) -> dict:
        """The true state, the time, the noise generators and Newton's drive targets, as tensors
        and plain values (planner/loop/checkpoint.py)."""
        state = {"q": self.q.detach().cpu().clone(), "qd": self.qd.detach().cpu().clone(), "time": self.time,
                 "motion": self.motion.state_dict(), "observation": self.observation.state_dict()}  # fmt: skip
        if self.backend == "newton":
            state["newton"] = self._newton.state_dict()
        return state

    def load_state_dict(self, state: dict, resume_seed: int = 0) -> None:
        """Go on from ``state_dict``'s state (a fresh simulation of the same configuration; a
        noise generator saved on another device starts from ``resume_seed``)."""
        self.reset(state["q"], state["qd"])
        self.time = float(state["time"])
        self.motion.load_state_dict(state["motion"], resume_seed)
        self.observation.load_state_dict(state["observation"], resume_seed + 7919)
        if self.backend == "newton":
            self._newton.load_state_dict(state["newton"])

    def step(self, u) -> tuple[torch.Tensor, torch.Tensor]:
        """Apply commands u (B, nq) [rad/s] for dt with fresh motion noise; returns the true (q, qd)."""
        u = self._batch(u, "u")
        velocity = torch.add(u, self.motion.draw(), out=self._velocity)  # qd' = u + w
        if self.backend == "newton":
            q, qd = self._newton.step(velocity)
            self.q.copy_(q)
            self.qd.copy_(qd)
        else:
            self.q.add_(velocity, alpha=self.config.dt)
            self.qd.copy_(velocity)
        if self.config.clip_to_limits and self.lower is not None and self.backend != "newton":
            at_limit = (self.q <= self.lower) | (self.q >= self.upper)
            torch.clamp(self.q, self.lower, self.upper, out=self.q)
            self.qd.masked_fill_(at_limit, 0.0)
        self.time += self.config.dt
        return self.q, self.qd

    def observe(self) -> tuple[torch.Tensor, torch.Tensor]:
        """What the planner sees: (q + v, qd), v ~ observation noise [rad]; new tensors."""
        return self.q + self.observation.draw(), self.qd.clone()

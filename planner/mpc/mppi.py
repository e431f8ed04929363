"""MPPI over joint-velocity sequences: sample, roll out, cost, update (Eq. (10) of the paper).

One iteration, with the policy pi = prod_h N(mu_h, diag(sigma_h^2)) over U (N, H, nq) [rad/s]::

    U        = sampler(mu, sigma)                      Halton/B-spline samples, row 0 = mu, row 1 = 0
    X        = rollout(x_t, U)                         (N, H, 2 nq)
    c        = cost(X, U)                              (N, H)
    C_n      = sum_h gamma^h c[n, h]                   discounted total
    w_n      = exp(-(C_n - min C) / lambda) / sum      importance weights, temperature lambda
    mu_h    <- (1 - alpha_mu) mu_h + alpha_mu sum_n w_n U[n, h]
    s2_hj   <- (1 - alpha_sigma) s2_hj + alpha_sigma sum_n w_n (U[n, h, j] - mu_hj)^2

The covariance is diagonal (independent joints, as the paper says): ``covariance="joint"``
shares one variance per joint over the horizon (STORM's diag_AxA: the weighted squared deviation
is averaged over h), ``"joint_step"`` keeps one per (h, joint) as Eq. (10) writes it. Variances
are clamped to [min_std^2, max_std^2] so exploration never dies or explodes.

The command is u* = mu_0. ``shift()`` then drops mu_0, moves the plan forward one step and
appends the default (zero or the last command): the warm start of the next control step.
After ``__init__`` the iteration is torch ops on preallocated buffers with no host sync, so with
a capturable rollout and cost it can be captured in a CUDA graph (see tests/test_mppi.py).
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass

import torch

from planner.config_io import parse_mode
from planner.dynamics.rollout import Rollout
from planner.errors import InputError
from planner.generators import generator_state, restore_generator
from planner.mpc.sampling import HaltonSplineSampler
from planner.warp_bridge import CapturedCall

__all__ = ["MPPIConfig", "Covariance", "ShiftFill", "MPPI", "CostFunction"]

#: cost(X (N, H, 2 nq), U (N, H, nq)) -> c (N, H), per-step costs before discounting
CostFunction = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


class Covariance(enum.StrEnum):
    """How Eq. (10)'s diagonal covariance is shared (module docstring)."""

    JOINT = "joint"  # one variance per joint, averaged over the horizon (STORM's diag_AxA)
    JOINT_STEP = "joint_step"  # one variance per (step, joint), as Eq. (10) writes it


class ShiftFill(enum.StrEnum):
    """What ``MPPI.shift`` appends at the end of the plan."""

    ZERO = "zero"
    LAST = "last"  # repeat the last command


@dataclass
class MPPIConfig:
    """The optimiser's settings (the cost weights are planner.costs.weights.CostWeights);
    defaults reproduce the paper where it gives them."""

    sample_count: int = 1000
    """N, control sequences per iteration (paper: 1000)."""
    horizon: int = 15
    """H, steps per sequence (paper: 15)."""
    iterations: int = 1
    """K, policy updates per control step (Algorithm 1, line 3)."""
    dt: float = 0.02
    """Control period and rollout step [s] (the paper does not state it). The gate inflates the
    link ellipsoids by the one-step joint uncertainty dt std(w_d), so a shorter step keeps them
    tight: at 0.05 s the Panda's hand ellipsoid grows by ~0.1 m under N(0.2, 0.2), at 0.02 s by
    ~0.04 m."""
    gamma: float = 0.98
    """Discount of step h's cost by gamma^h (STORM's value)."""
    temperature: float = 1.0
    """lambda of the importance weights exp(-C / lambda), in units of cost."""
    alpha_mu: float = 0.9
    """Step size of the mean update in Eq. (10)."""
    alpha_sigma: float = 0.1
    """Step size of the covariance update in Eq. (10)."""
    init_std: float = 0.4
    """Initial per-joint standard deviation of the commands [rad/s]."""
    min_std: float = 0.05
    """Lower clamp of the standard deviation [rad/s]: keeps exploring."""
    max_std: float = 1.0
    """Upper clamp of the standard deviation [rad/s]."""
    covariance: Covariance = Covariance.JOINT
    """``joint``: one variance per joint; ``joint_step``: one per (step, joint)."""
    knot_count: int | None = None
    """B-spline control points per joint (>= 4, cubic); None: max(4, H // 3)."""
    shift_fill: ShiftFill = ShiftFill.ZERO
    """What ``shift`` appends at the end of the plan: ``zero`` or ``last``."""
    seed: int = 0
    """Seeds the sampler."""
    graph: bool | None = None
    """On CUDA: replay each iteration as one captured CUDA graph (captured on the third iteration;
    the cost's ``capturable`` is switched on, the rollout must launch without host syncs; a failed
    capture falls back to direct launches for good). None: on for a CUDA device (the same plans
    as launched directly; 71.8 -> 90.5 Hz on an H100 with the full gate, docs/benchmarks.md);
    nothing is captured on the CPU either way."""

    def __post_init__(self):
        self.covariance = parse_mode(Covariance, self.covariance, "MPPIConfig.covariance")
        self.shift_fill = parse_mode(ShiftFill, self.shift_fill, "MPPIConfig.shift_fill")
        checks = {
            "sample_count": self.sample_count >= 3,
            "horizon": self.horizon >= 1,
            "iterations": self.iterations >= 1,
            "dt": self.dt > 0,
            "gamma": 0.0 <= self.gamma <= 1.0,
            "temperature": self.temperature > 0,
            "alpha_mu": 0.0 < self.alpha_mu <= 1.0,
            "alpha_sigma": 0.0 <= self.alpha_sigma <= 1.0,
            "init_std": self.init_std > 0,
            "min_std": 0 < self.min_std <= self.max_std,
            "knot_count": self.knot_count is None or self.knot_count >= 4,
        }
        bad = [name for name, ok in checks.items() if not ok]
        if self.graph is not None and not isinstance(self.graph, bool):
            bad.append("graph")
        if bad:
            values = ", ".join(f"{name}={getattr(self, name)!r}" for name in bad)
            raise InputError(f"MPPIConfig: invalid {values} (see the field docstrings for the valid ranges)")


class MPPI:
    """Sampling-based MPC over joint velocities with injected sampler, rollout and cost.

    config: MPPIConfig. rollout: a Rollout (planner/dynamics/rollout.py). cost: CostFunction.
    velocity_limit: (nq,) [rad/s] clamp of every sampled command, as given (the closed loop
        applies ``CostWeights.velocity_limit_scale``; None: no clamp).
    sampler: defaults to HaltonSplineSampler(N, H, nq) on the rollout's device.
    """

    def __init__(
        self,
        config: MPPIConfig,
        rollout: Rollout,
        cost: CostFunction,
        *,
        velocity_limit: torch.Tensor | None = None,
        sampler: HaltonSplineSampler | None = None,
    ):
        self.config, self.rollout, self.cost = config, rollout, cost
        self.dof, self.device = rollout.dof, torch.device(rollout.device)
        n, h, nq = config.sample_count, config.horizon, rollout.dof
        self.sampler = sampler or HaltonSplineSampler(
            n, h, nq, knot_count=config.knot_count, device=str(self.device), seed=config.seed
        )
        dtype = self.sampler.dtype
        self.discount = config.gamma ** torch.arange(h, dtype=dtype, device=self.device)  # (H,)
        self.mean = torch.zeros(h, nq, dtype=dtype, device=self.device)
        self.variance = torch.full((h, nq), config.init_std**2, dtype=dtype, device=self.device)
        self.std = self.variance.sqrt()
        self.state = torch.zeros(2 * nq, dtype=dtype, device=self.device)
        self.weights = torch.zeros(n, dtype=dtype, device=self.device)
        self.total_costs = torch.zeros(n, dtype=dtype, device=self.device)
        self.step_costs = torch.zeros(n, h, dtype=dtype, device=self.device)
        self.controls = self.sampler.controls  # (N, H, nq), the last samples
        self.states = torch.zeros(n, h, 2 * nq, dtype=dtype, device=self.device)  # the last rollouts
        graph = config.graph is not False and self.device.type == "cuda"
        self._captured = CapturedCall(self.iterate, enabled=graph, name="MPPI", generator=self.sampler.generator,
                                      renew_generator=self.sampler.renew_generator)  # fmt: skip
        if graph and hasattr(cost, "capturable"):
            cost.capturable = True
        if velocity_limit is not None:
            limit = torch.as_tensor(velocity_limit, dtype=dtype, device=self.device)
            if limit.shape != (nq,) or not bool((limit > 0).all()):
                raise ValueError(
                    f"velocity_limit must be ({nq},) and positive [rad/s], got {tuple(limit.shape)}"
                )
            self.velocity_limit = limit
        else:
            self.velocity_limit = None

    # -- policy -------------------------------------------------------------------------------
    def reset(self, mean: torch.Tensor | None = None) -> None:
        """Forget the plan: mean = ``mean`` (H, nq) [rad/s] or zeros (a warm start if given)."""
        if mean is None:
            self.mean.zero_()
        else:
            self.mean.copy_(torch.as_tensor(mean, dtype=self.mean.dtype, device=self.device))
        self.variance.fill_(self.config.init_std**2)
        self.std.copy_(self.variance.sqrt())

    def state_dict(self) -> dict:
        """The plan (mean, variance, std), the last state and, on the CPU, the sample generator,
        as CPU tensors (planner/loop/checkpoint.py); the last rollouts and costs are not kept
        (the next ``optimize`` overwrites them). A CUDA generator is left alone (a captured graph
        advances it): ``load_state_dict`` then reseeds it (``resume_seed``)."""
        plan = {k: getattr(self, k).detach().cpu().clone() for k in ("mean", "variance", "std", "state")}
        return {**plan, "generator": generator_state(self.sampler.generator)}

    def load_state_dict(self, state: dict, resume_seed: int = 0) -> None:
        """Go on from ``state_dict``'s plan, in place (a captured graph reads these buffers); a
        generator not saved starts from ``resume_seed``."""
        for name in ("mean", "variance", "std", "state"):
            getattr(self, name).copy_(state[name])
        restore_generator(self.sampler.generator, state["generator"], resume_seed)

    @property
    def command(self) -> torch.Tensor:
        """u* = mu_0 (nq,) [rad/s], the command to apply now (a view of the mean)."""
        return self.mean[0]

    def shift(self) -> None:
        """Advance the plan one step: mu_h <- mu_{h+1}, append zero or the last command.

        With ``covariance="joint_step"`` the variances shift too and the new last one is reset
        to init_std^2.
        """
        last = self.mean[-1].clone()
        self.mean[:-1] = self.mean[1:].clone()
        if self.config.shift_fill is ShiftFill.ZERO:
            self.mean[-1].zero_()
        else:
            self.mean[-1] = last
        if self.config.covariance is Covariance.JOINT_STEP:
            self.variance[:-1] = self.variance[1:].clone()
            self.variance[-1].fill_(self.config.init_std**2)
            self.std.copy_(self.variance.sqrt())

    # -- one iteration --------------------------------------------------------------------------
    @property
    def _graph(self):
        """The captured CUDA graph of one iteration (``MPPIConfig.graph``), None until captured."""
        return self._captured.graph

    def invalidate_graph(self) -> None:
        """Capture again at the next iteration (a part reallocated its buffers, e.g. a contact
        buffer that grew: planner/costs/contact.py)."""
        self._captured.invalidate()

    def iterate(self) -> None:
        """One sample / roll out / cost / update from ``self.state``; no host sync."""
        controls = self.sampler.sample(self.mean, self.std)
        if self.velocity_limit is not None:
            torch.clamp(controls, -self.velocity_limit, self.velocity_limit, out=controls)
        states = self.rollout(self.state, controls)
        self.states.copy_(states)
        self.step_costs.copy_(self.cost(states, controls))
        self.update(controls, self.step_costs)

    def update(self, controls: torch.Tensor, step_costs: torch.Tensor) -> None:
        """Eq. (10) from U (N, H, nq) and per-step costs c (N, H)."""
        cfg = self.config
        torch.matmul(step_costs, self.discount, out=self.total_costs)
        # a non-finite cost (NaN from a diverged rollout) must not poison the weights
        torch.nan_to_num_(self.total_costs, nan=float("inf"), posinf=float("inf"))
        shifted = self.total_costs - self.total_costs.min()
        torch.softmax(-shifted / cfg.temperature, dim=0, out=self.weights)
        weights = self.weights.view(-1, 1, 1)
        new_mean = (weights * controls).sum(dim=0)
        deviation_sq = (controls - self.mean).square_()
        new_variance = (weights * deviation_sq).sum(dim=0)  # (H, nq)
        if cfg.covariance is Covariance.JOINT:
            new_variance = new_variance.mean(dim=0, keepdim=True).expand_as(new_variance)
        self.mean.mul_(1.0 - cfg.alpha_mu).add_(new_mean, alpha=cfg.alpha_mu)
        self.variance.mul_(1.0 - cfg.alpha_sigma).add_(new_variance, alpha=cfg.alpha_sigma)
        self.variance.clamp_(cfg.min_std**2, cfg.max_std**2)
        torch.sqrt(self.variance, out=self.std)

    def optimize(self, state: torch.Tensor, iterations: int | None = None) -> torch.Tensor:
        """K iterations from x_t (2 nq,) (Algorithm 1, lines 3-8); returns u* (nq,) [rad/s]."""
        self.state.copy_(torch.as_tensor(state, dtype=self.state.dtype, device=self.device))
        for _ in range(self.config.iterations if iterations is None else iterations):
            self._captured()
        return self.command

    def best_index(self) -> torch.Tensor:
        """Index of the lowest-cost sample of the last iteration (0-d tensor, stays on device)."""
        return torch.argmin(self.total_costs)

"""The interface every learned dynamics model shares, and its configuration.

A model maps a start state and a control sequence to a predicted state sequence:

    predict(x0 (B, 2nq), U (B, H, nq)) -> X (B, H, 2nq)      X[:, k] = predicted x_{k+1}

States are x = (q, qdot) [rad, rad/s]. Every model works internally on normalised values
x_n = (x - state_mean) / state_std, u_n = (u - action_mean) / action_std, whose statistics are
buffers fitted to the training data (``fit_normalization``) and saved with the weights.

Stochastic models (the RM-DeSKO family) also draw samples of the prediction,
``sample(x0, U, sample_count) -> (S, B, H, 2nq)``: the lifted state psi_0 = lambda(x0) +
eps * sigma(x0) is random, and each sample is propagated, so the spread that reaches the risk
bound is the propagated one (DESIGN.md section 5), not a linearised guess.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import torch
from torch import nn

__all__ = ["ModelConfig", "DynamicsModel", "mlp"]


@dataclasses.dataclass
class ModelConfig:
    """Architecture of one model; saved with its weights. Defaults reproduce the paper (Panda).

    Attributes:
        name: registry name (``rmdesko``, ``rmdesko-n``, ``rmdesko-a``, ``dku``, ``lstm``, ``mlp``,
            ``transformer``).
        nq: joint count; states have 2 nq entries.
        hidden: hidden layer widths of the encoders / MLPs (paper: (64,) Panda, (64, 128, 64) UR5e).
        latent_dim: dimension of the learned observables: the lifted state psi (RM-DeSKO) or
            the observables appended to x (DKU: 34).
        lift_state: RM-DeSKO family only: psi's mean is [x, lambda(x)] instead of lambda(x), so the
            lift contains the state exactly (as DKU's does) and C starts as the selection [I 0].
            Off reproduces the paper's architecture.
        affine: ``rmdesko`` only: the latent step has a bias, psi_{k+1} = A psi_k + B u_k + b (a
            constant observable, the Koopman eigenfunction of eigenvalue 1). Needed by the linear
            prior (``rmdesko.train.TrainConfig.linear_prior``): in normalised coordinates even the
            integrator q' = q + dt (u + E[w]) has a constant term. Off reproduces the paper's.
        layers: recurrent layers (LSTM: 4) or encoder layers (Transformer: 2).
        width: feature width of LSTM hidden state / Transformer embeddings (64).
        heads: attention heads (Transformer).
        max_horizon: longest horizon the Transformer's position table supports.
        robot: robot the model was trained for (name or URDF path), informational.
        dt: control period [s] of the training data, informational.
    """

    name: str
    nq: int
    hidden: tuple[int, ...] = (64,)
    latent_dim: int = 64
    layers: int = 4
    width: int = 64
    heads: int = 4
    max_horizon: int = 64
    lift_state: bool = False
    affine: bool = False
    robot: str = ""
    dt: float = 0.0

    @property
    def lifted_dim(self) -> int:
        """Dimension of RM-DeSKO's psi: latent_dim, plus 2 nq with ``lift_state``."""
        return self.latent_dim + (2 * self.nq if self.lift_state else 0)

    def to_dict(self) -> dict[str, Any]:
        """Plain-Python dict (ints, floats, strings, lists): safe for ``weights_only`` loading."""
        data = dataclasses.asdict(self)
        data["hidden"] = list(self.hidden)
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise TypeError."""
        data = dict(data)
        data["hidden"] = tuple(int(h) for h in data.get("hidden", (64,)))
        return cls(**data)


def mlp(
    sizes: list[int], activation: type[nn.Module] = nn.ReLU, final_activation: bool = False
) -> nn.Sequential:
    """Linear layers ``sizes[0] -> ... -> sizes[-1]`` with ``activation`` between them."""
    modules: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        modules.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2 or final_activation:
            modules.append(activation())
    return nn.Sequential(*modules)


class DynamicsModel(nn.Module):
    """Base class: normalisation buffers and the ``predict`` / ``sample`` interface.

    Subclasses implement ``_rollout(x0_n (B, 2nq), U_n (B, H, nq), eps (B, L) | None) -> X_n
    (B, H, 2nq)`` in normalised coordinates; ``eps`` is None for the mean prediction.
    """

    #: True when the prediction is a distribution (the lifted state is sampled)
    stochastic: bool = False

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        nq = config.nq
        self.state_dim = 2 * nq
        self.control_dim = nq
        self.register_buffer("state_mean", torch.zeros(2 * nq))
        self.register_buffer("state_std", torch.ones(2 * nq))
        self.register_buffer("action_mean", torch.zeros(nq))
        self.register_buffer("action_std", torch.ones(nq))

    # -- normalisation ---------------------------------------------------------------------------
    @torch.no_grad()
    def fit_normalization(self, states: torch.Tensor, actions: torch.Tensor) -> None:
        """Set the statistics from training data: states (M, H+1, 2nq), actions (M, H, nq).

        A floor on the std keeps constant columns (e.g. a joint that never moves) finite.
        """
        s = states.reshape(-1, self.state_dim).to(self.state_mean)
        a = actions.reshape(-1, self.control_dim).to(self.action_mean)
        self.state_mean.copy_(s.mean(0))
        self.state_std.copy_(s.std(0).clamp_min(1e-3))
        self.action_mean.copy_(a.mean(0))
        self.action_std.copy_(a.std(0).clamp_min(1e-3))

    def normalize_state(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.state_mean) / self.state_std

    def denormalize_state(self, x_n: torch.Tensor) -> torch.Tensor:
        return x_n * self.state_std + self.state_mean

    def normalize_action(self, u: torch.Tensor) -> torch.Tensor:
        return (u - self.action_mean) / self.action_std

    # -- interface ---------------------------------------------------------------------------------
    def _check(self, x0: torch.Tensor, U: torch.Tensor) -> None:
        if x0.ndim != 2 or x0.shape[1] != self.state_dim:
            raise ValueError(f"x0: expected shape (B, {self.state_dim}), got {tuple(x0.shape)}")
        if U.ndim != 3 or U.shape[2] != self.control_dim or U.shape[0] != x0.shape[0]:
            raise ValueError(
                f"U: expected shape ({x0.shape[0]}, H, {self.control_dim}), got {tuple(U.shape)}"
            )

    def _rollout(self, x0_n: torch.Tensor, u_n: torch.Tensor, eps: torch.Tensor | None) -> torch.Tensor:
        raise NotImplementedError

    def noise_dim(self) -> int:
        """Size L of eps for one prediction (0 for deterministic models)."""
        return 0

    def forward(self, x0: torch.Tensor, U: torch.Tensor, eps: torch.Tensor | None = None) -> torch.Tensor:
        """X (B, H, 2nq) [rad, rad/s] for x0 (B, 2nq) and U (B, H, nq); ``eps`` (B, L) or None (mean)."""
        self._check(x0, U)
        x_n = self._rollout(self.normalize_state(x0), self.normalize_action(U), eps)
        return self.denormalize_state(x_n)

    def predict(self, x0: torch.Tensor, U: torch.Tensor) -> torch.Tensor:
        """Mean prediction X (B, H, 2nq) [rad, rad/s] (eps = 0 for stochastic models)."""
        return self.forward(x0, U, None)

    def sample(
        self, x0: torch.Tensor, U: torch.Tensor, sample_count: int, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """Samples of the prediction, (S, B, H, 2nq) [rad, rad/s]; S copies of the mean if deterministic."""
        if sample_count < 1:
            raise ValueError(f"sample_count: expected >= 1, got {sample_count}")
        b, h = U.shape[0], U.shape[1]
        if not self.stochastic:
            return self.predict(x0, U).unsqueeze(0).expand(sample_count, b, h, self.state_dim)
        eps = torch.randn(
            sample_count * b, self.noise_dim(), generator=generator, device=x0.device, dtype=x0.dtype
        )
        x0_rep = x0.repeat(sample_count, 1)
        u_rep = U.repeat(sample_count, 1, 1)
        return self.forward(x0_rep, u_rep, eps).reshape(sample_count, b, h, self.state_dim)

    def predict_distribution(
        self,
        x0: torch.Tensor,
        U: torch.Tensor,
        sample_count: int = 32,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Sample mean and std of the prediction, each (B, H, 2nq); std is 0 for deterministic models."""
        if not self.stochastic:
            x = self.predict(x0, U)
            return x, torch.zeros_like(x)
        samples = self.sample(x0, U, sample_count, generator)
        return samples.mean(0), samples.std(0, unbiased=sample_count > 1)

    def regularizer(self, x0: torch.Tensor) -> dict[str, torch.Tensor]:
        """Extra training terms; the stochastic models return ``{"entropy": H(psi_0)}`` (batch mean)."""
        return {}

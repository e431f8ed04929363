"""Koopman models: RM-DeSKO (paper section III-B), its variants RM-DeSKO-N / -A, and DKU.

RM-DeSKO lifts the state to a Gaussian observable and propagates it linearly:

    psi_0     = lambda(x_0) + eps * sigma(x_0),   eps ~ N(0, I),  sigma = softplus(.) > 0
    psi_{k+1} = A psi_k + B u_k                    (A, B bias-free linear maps)       Eq. (11)
    x_k       = C psi_k                            (linear decoder)

All in normalised coordinates (see ``base``). With A, B, C fixed the whole horizon is one linear
map of (psi_0, u_0..u_{H-1}):

    x_k = C A^k psi_0 + sum_{j<k} C A^{k-1-j} B u_j

which ``RMDeSKO`` evaluates with one einsum (Markov parameters) instead of H dependent steps.

With ``affine`` the step is psi_{k+1} = A psi_k + B u_k + b (a constant observable; the einsum
treats b as the column of a constant input 1). ``RMDeSKO.init_linear_prior`` starts the state's
rows of [A B b] at the least-squares one-step fit of the training data (DMD with control),
x_{k+1} ~ A_x x_k + B_x u_k + b_x, with the observables' couplings into x at zero: training
starts from the best linear model of the state and the observables learn what it misses.

RM-DeSKO-N:  psi_{k+1} = A psi_k + b(x_k, u_k)       b: MLP, one hidden layer of 64
RM-DeSKO-A:  psi_{k+1} = A psi_k + B(x_k) u_k        B(x): MLP, one hidden layer of 64, -> (L, nq)
with x_k = C psi_k, so these step one at a time.

DKU (Shi & Meng 2022): z = [x, g(x)] with g an MLP [2nq, 128, 128, 128, 128, 34]; z_{k+1} =
A z_k + B u_k; x_k = the first 2nq entries of z_k. The paper quotes A as 34 x 34, which cannot act
on the concatenation; we let A act on all of z ((2nq + 34) x (2nq + 34)) as DKU's authors do.
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

from .base import DynamicsModel, ModelConfig, mlp

__all__ = ["RMDeSKO", "RMDeSKOControlNet", "RMDeSKOStateInput", "DKU", "fit_linear_prior", "gaussian_entropy"]


def gaussian_entropy(sigma: torch.Tensor) -> torch.Tensor:
    """Differential entropy [nats] of N(mu, diag(sigma^2)) per row: sum log sigma + L/2 log(2 pi e)."""
    latent = sigma.shape[-1]
    return torch.log(sigma).sum(-1) + 0.5 * latent * math.log(2.0 * math.pi * math.e)


def markov_rollout(
    A: torch.Tensor, B: torch.Tensor, C: torch.Tensor, z0: torch.Tensor, u: torch.Tensor
) -> torch.Tensor:
    """x_k = C A^k z0 + sum_{j<k} C A^{k-1-j} B u_j for k = 1..H.

    A (L, L), B (L, nq), C (nx, L), z0 (B, L), u (B, H, nq) -> (B, H, nx).
    """
    h = u.shape[1]
    powers = [torch.eye(A.shape[0], dtype=A.dtype, device=A.device)]
    for _ in range(h):
        powers.append(A @ powers[-1])
    ca = torch.stack([C @ p for p in powers])  # (H+1, nx, L): C A^k
    free = torch.einsum("kxl,bl->bkx", ca[1:], z0)
    cab = ca[:h] @ B  # (H, nx, nq): C A^m B, m = 0..H-1
    # lag[k, j] = k - j for the output step k+1 (k = 0..H-1) and input j <= k
    k_idx = torch.arange(h, device=u.device)
    lag = k_idx[:, None] - k_idx[None, :]
    mask = (lag >= 0).to(u.dtype)
    toeplitz = cab[lag.clamp_min(0)] * mask[:, :, None, None]  # (H, H, nx, nq)
    forced = torch.einsum("kjxn,bjn->bkx", toeplitz, u)
    return free + forced


@torch.no_grad()
def fit_linear_prior(
    states_n: torch.Tensor, actions_n: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Least-squares affine one-step model x_{k+1} = A x_k + B u_k + b of normalised rollouts.

    states_n (M, H+1, nx), actions_n (M, H, nq), every transition of every rollout; returns
    A (nx, nx), B (nx, nq), b (nx,) and the std of the one-step residual per entry (nx,), in
    float64. Rank-deficient data (a joint that never moves) get the minimum-norm solution.
    """
    nx, nq = states_n.shape[-1], actions_n.shape[-1]
    x = states_n[:, :-1].reshape(-1, nx).double().cpu()
    y = states_n[:, 1:].reshape(-1, nx).double().cpu()
    u = actions_n.reshape(-1, nq).double().cpu()
    if x.shape[0] < nx + nq + 1:
        raise ValueError(f"linear prior: {x.shape[0]} transitions cannot fit {nx + nq + 1} unknowns per entry")
    features = torch.cat([x, u, torch.ones(x.shape[0], 1, dtype=torch.float64)], dim=1)
    theta = torch.linalg.lstsq(features, y, driver="gelsd").solution  # (nx + nq + 1, nx)
    residual = (y - features @ theta).std(0)
    return theta[:nx].T.contiguous(), theta[nx : nx + nq].T.contiguous(), theta[-1].contiguous(), residual


class _StochasticEncoder(nn.Module):
    """lambda(x) and sigma(x) = softplus(.) : (B, 2nq) -> (B, L), (B, L); with ``lift_state`` the
    mean is [x, lambda(x)] (L = 2nq + latent_dim)."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        sizes = [2 * config.nq, *config.hidden]
        self.lift_state = config.lift_state
        self.mean = nn.Sequential(mlp(sizes, final_activation=True), nn.Linear(sizes[-1], config.latent_dim))
        self.std = nn.Sequential(mlp(sizes, final_activation=True), nn.Linear(sizes[-1], config.lifted_dim))

    def forward(self, x_n: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean = self.mean(x_n)
        if self.lift_state:
            mean = torch.cat([x_n, mean], dim=-1)
        # the small floor keeps log sigma finite in the entropy term
        return mean, F.softplus(self.std(x_n)) + 1e-6


class _KoopmanBase(DynamicsModel):
    """Shared parts of the RM-DeSKO family: the stochastic encoder, A, C and the entropy term."""

    stochastic = True

    def __init__(self, config: ModelConfig):
        super().__init__(config)
        latent = self.lifted = config.lifted_dim
        nx = 2 * config.nq
        self.encoder = _StochasticEncoder(config)
        self.A = nn.Linear(latent, latent, bias=False)
        self.C = nn.Linear(latent, nx, bias=False)
        # start near the identity: a stable, slowly varying lift is the physically sensible prior
        with torch.no_grad():
            self.A.weight.copy_(torch.eye(latent) + 0.01 * torch.randn(latent, latent))
            if config.lift_state:
                self.C.weight.zero_()
                self.C.weight[:, :nx] = torch.eye(nx)

    def noise_dim(self) -> int:
        return self.lifted

    def lift(self, x0_n: torch.Tensor, eps: torch.Tensor | None) -> torch.Tensor:
        """psi_0 (B, L) = lambda + eps * sigma (lambda alone when eps is None)."""
        mean, std = self.encoder(x0_n)
        return mean if eps is None else mean + eps * std

    def regularizer(self, x0: torch.Tensor) -> dict[str, torch.Tensor]:
        _, std = self.encoder(self.normalize_state(x0))
        return {"entropy": gaussian_entropy(std).mean()}

    def latent_step(self, psi: torch.Tensor, u_n: torch.Tensor) -> torch.Tensor:
        """psi_{k+1} (B, L) from psi_k (B, L) and normalised u_k (B, nq)."""
        raise NotImplementedError

    def decode(self, psi: torch.Tensor) -> torch.Tensor:
        """Normalised state x_n = C psi, (B, 2nq)."""
        return self.C(psi)

    def _rollout(self, x0_n, u_n, eps):
        psi = self.lift(x0_n, eps)
        out = []
        for k in range(u_n.shape[1]):
            psi = self.latent_step(psi, u_n[:, k])
            out.append(self.decode(psi))
        return torch.stack(out, dim=1)


class RMDeSKO(_KoopmanBase):
    """RM-DeSKO: psi_{k+1} = A psi_k + B u_k (bias-free), x = C psi; horizon in one einsum."""

    def __init__(self, config: ModelConfig):
        super().__init__(config)
        self.B = nn.Linear(config.nq, self.lifted, bias=False)
        self.bias = nn.Parameter(torch.zeros(self.lifted)) if config.affine else None

    def latent_step(self, psi, u_n):
        step = self.A(psi) + self.B(u_n)
        return step if self.bias is None else step + self.bias

    def _rollout(self, x0_n, u_n, eps):
        B = self.B.weight
        if self.bias is not None:  # b is the column of a constant input 1
            B = torch.cat([B, self.bias[:, None]], dim=1)
            u_n = torch.cat([u_n, torch.ones_like(u_n[..., :1])], dim=-1)
        return markov_rollout(self.A.weight, B, self.C.weight, self.lift(x0_n, eps), u_n)

    @torch.no_grad()
    def init_linear_prior(self, states_n: torch.Tensor, actions_n: torch.Tensor) -> None:
        """Start the state's rows of A, B and b at ``fit_linear_prior`` of normalised training
        rollouts (module docstring); needs ``lift_state`` and ``affine``. The mean prediction is
        then exactly that linear model's until training moves it, and sigma(x) starts constant:
        the fit's one-step residual std on the state's entries (a calibrated one-step spread) and
        1 on the observables, which do not reach x yet (their entropy meets DeSKO's target)."""
        if not (self.config.lift_state and self.config.affine):
            raise ValueError("linear prior: needs a model with lift_state and affine")
        A_x, B_x, b_x, residual = fit_linear_prior(states_n, actions_n)
        nx = A_x.shape[0]
        weight = self.A.weight
        weight[:nx].zero_()
        weight[:nx, :nx] = A_x.to(weight)
        weight[nx:, :nx].zero_()  # the observables start as a free, slowly varying lift
        self.B.weight[:nx] = B_x.to(weight)
        self.bias.zero_()
        self.bias[:nx] = b_x.to(weight)
        self.C.weight.zero_()
        self.C.weight[:, :nx] = torch.eye(nx, dtype=weight.dtype, device=weight.device)
        head = self.encoder.std[-1]  # the last Linear before softplus
        sigma = torch.ones(self.lifted, dtype=torch.float64)
        sigma[:nx] = residual.clamp_min(1e-4)
        head.weight.zero_()
        head.bias.copy_(torch.log(torch.expm1(sigma - 1e-6)).to(head.bias))  # softplus^-1


class RMDeSKOControlNet(_KoopmanBase):
    """RM-DeSKO-N: psi_{k+1} = A psi_k + b(x_k, u_k), b an MLP with one hidden layer of 64."""

    def __init__(self, config: ModelConfig):
        super().__init__(config)
        self.control_net = mlp([3 * config.nq, 64, self.lifted])

    def latent_step(self, psi, u_n):
        return self.A(psi) + self.control_net(torch.cat([self.decode(psi), u_n], dim=-1))


class RMDeSKOStateInput(_KoopmanBase):
    """RM-DeSKO-A: psi_{k+1} = A psi_k + B(x_k) u_k, B(x) (L, nq) from an MLP with one hidden layer of 64."""

    def __init__(self, config: ModelConfig):
        super().__init__(config)
        self.control_net = mlp([2 * config.nq, 64, self.lifted * config.nq])

    def latent_step(self, psi, u_n):
        b = self.control_net(self.decode(psi)).reshape(-1, self.lifted, self.config.nq)
        return self.A(psi) + torch.einsum("bln,bn->bl", b, u_n)


class DKU(DynamicsModel):
    """Deep Koopman with control: z = [x, g(x)], z_{k+1} = A z_k + B u_k, x = [I 0] z (deterministic)."""

    def __init__(self, config: ModelConfig):
        super().__init__(config)
        nx = 2 * config.nq
        lifted = nx + config.latent_dim
        self.encoder = mlp([nx, 128, 128, 128, 128, config.latent_dim])
        self.A = nn.Linear(lifted, lifted, bias=False)
        self.B = nn.Linear(config.nq, lifted, bias=False)
        with torch.no_grad():
            self.A.weight.copy_(torch.eye(lifted) + 0.01 * torch.randn(lifted, lifted))
        self.register_buffer("C", torch.cat([torch.eye(nx), torch.zeros(nx, config.latent_dim)], dim=1))

    def lift(self, x_n: torch.Tensor) -> torch.Tensor:
        """z (B, 2nq + latent) = [x_n, g(x_n)]."""
        return torch.cat([x_n, self.encoder(x_n)], dim=-1)

    def latent_step(self, z: torch.Tensor, u_n: torch.Tensor) -> torch.Tensor:
        return self.A(z) + self.B(u_n)

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        return z @ self.C.T

    def _rollout(self, x0_n, u_n, eps):
        return markov_rollout(self.A.weight, self.B.weight, self.C, self.lift(x0_n), u_n)

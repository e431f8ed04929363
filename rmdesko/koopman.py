"""Koopman models: RM-DeSKO (paper section III-B), its variants RM-DeSKO-N / -A, and DKU.

RM-DeSKO lifts the state to a Gaussian observable and propagates it linearly:

    psi_0     = lambda(x_0) + eps * sigma(x_0),   eps ~ N(0, I),  sigma = softplus(.) > 0
    psi_{k+1} = A psi_k + B u_k                    (A, B bias-free linear maps)       Eq. (11)
    x_k       = C psi_k                            (linear decoder)

All in normalised coordinates (see ``base``). With A, B, C fixed the whole horizon is one linear
map of (psi_0, u_0..u_{H-1}):

    x_k = C A^k psi_0 + sum_{j<k} C A^{k-1-j} B u_j

which ``RMDeSKO`` evaluates with one einsum (Markov parameters) instead of H dependent steps.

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

__all__ = ["RMDeSKO", "RMDeSKOControlNet", "RMDeSKOStateInput", "DKU", "gaussian_entropy"]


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

    def latent_step(self, psi, u_n):
        return self.A(psi) + self.B(u_n)

    def _rollout(self, x0_n, u_n, eps):
        return markov_rollout(self.A.weight, self.B.weight, self.C.weight, self.lift(x0_n, eps), u_n)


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

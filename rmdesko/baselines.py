"""The paper's baseline predictors (section IV-B): MLP, LSTM and Transformer.

All are deterministic and work on normalised coordinates (see ``base``).

MLP:  x_{k+1} = x_k + f(x_k, u_k),  f: ReLU MLP [3nq, 32, 64, 128, 64, 32, 2nq], iterated H times.
LSTM: (h_{k+1}, c_{k+1}) = LSTM([x_k, u_k], h_k, c_k) with 4 layers of 64 features;
      x_{k+1} = x_k + W h_{k+1}; hidden state starts at zero; iterated H times.
Transformer: states and controls embedded into a shared 64-d space; a 2-layer Transformer
      encoder over the state history (here the current state: the planner knows no more) gives a
      memory; the embedded controls (plus learned step positions) attend causally to each other
      and to that memory (multi-head attention); an MLP head decodes x_k - x_0 for k = 1..H at once.
"""

from __future__ import annotations

import torch
from torch import nn

from .base import DynamicsModel, ModelConfig, mlp

__all__ = ["MLPModel", "LSTMModel", "TransformerModel"]


class MLPModel(DynamicsModel):
    """One-step residual MLP iterated over the horizon."""

    def __init__(self, config: ModelConfig):
        super().__init__(config)
        self.net = mlp([3 * config.nq, 32, 64, 128, 64, 32, 2 * config.nq])

    def step(self, x_n: torch.Tensor, u_n: torch.Tensor) -> torch.Tensor:
        """Normalised x_{k+1} (B, 2nq) from x_k (B, 2nq) and u_k (B, nq)."""
        return x_n + self.net(torch.cat([x_n, u_n], dim=-1))

    def _rollout(self, x0_n, u_n, eps):
        x, out = x0_n, []
        for k in range(u_n.shape[1]):
            x = self.step(x, u_n[:, k])
            out.append(x)
        return torch.stack(out, dim=1)


class LSTMModel(DynamicsModel):
    """Autoregressive LSTM (``layers`` x ``width``) predicting the state increment."""

    def __init__(self, config: ModelConfig):
        super().__init__(config)
        self.lstm = nn.LSTM(3 * config.nq, config.width, num_layers=config.layers, batch_first=True)
        self.head = nn.Linear(config.width, 2 * config.nq)

    def step(
        self, x_n: torch.Tensor, u_n: torch.Tensor, carry: tuple[torch.Tensor, torch.Tensor] | None
    ) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        """(x_{k+1} (B, 2nq), carry) from x_k, u_k and the carry ((layers, B, width) x 2, None at k=0)."""
        out, carry = self.lstm(torch.cat([x_n, u_n], dim=-1).unsqueeze(1), carry)
        return x_n + self.head(out[:, 0]), carry

    def _rollout(self, x0_n, u_n, eps):
        x, carry, out = x0_n, None, []
        for k in range(u_n.shape[1]):
            x, carry = self.step(x, u_n[:, k], carry)
            out.append(x)
        return torch.stack(out, dim=1)


class TransformerModel(DynamicsModel):
    """Controls attend to an encoded state memory; an MLP head gives all H predictions at once."""

    def __init__(self, config: ModelConfig):
        super().__init__(config)
        d = config.width
        self.state_embed = nn.Linear(2 * config.nq, d)
        self.control_embed = nn.Linear(config.nq, d)
        self.position = nn.Parameter(0.02 * torch.randn(config.max_horizon, d))
        layer = nn.TransformerEncoderLayer(
            d, config.heads, dim_feedforward=2 * d, dropout=0.0, batch_first=True
        )
        self.state_encoder = nn.TransformerEncoder(
            layer, num_layers=config.layers, enable_nested_tensor=False
        )
        self.control_decoder = nn.TransformerDecoderLayer(
            d, config.heads, dim_feedforward=2 * d, dropout=0.0, batch_first=True
        )
        self.head = mlp([d, d, 2 * config.nq])

    def _rollout(self, x0_n, u_n, eps):
        h = u_n.shape[1]
        if h > self.config.max_horizon:
            raise ValueError(
                f"U: horizon {h} exceeds the Transformer's max_horizon {self.config.max_horizon}"
            )
        memory = self.state_encoder(self.state_embed(x0_n).unsqueeze(1))  # history of length 1
        queries = self.control_embed(u_n) + self.position[:h]
        causal = torch.triu(torch.full((h, h), float("-inf"), device=u_n.device, dtype=u_n.dtype), diagonal=1)
        attended = self.control_decoder(queries, memory, tgt_mask=causal)
        return x0_n.unsqueeze(1) + self.head(attended)

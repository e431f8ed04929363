"""Training a dynamics model on a trajectory dataset (paper section IV-A).

Loss, in normalised coordinates, over a batch of rollouts (x_0, u_0..u_{H-1}, x_1..x_H):

    L_model = mean_{b,k,j} w_j (xhat_{b,k,j} - x_{b,k,j})^2  -  alpha * H(psi_0)

with w_j = ``position_weight`` on the joint positions and 1 on the velocities (1 everywhere is the
paper's plain MSE; the velocities of noisy data are mostly unpredictable noise, and a larger
position weight stops it from drowning the position error that the planner's costs depend on).

where xhat is the H-step prediction from x_0 alone (psi_0 sampled: eps ~ N(0, I)) and the second
term exists only for the stochastic (RM-DeSKO) models. It enforces the DeSKO entropy constraint
H(psi_0) >= H_target (default -dim(psi), as in SAC/DeSKO) with a learned Lagrange multiplier
alpha = exp(log_alpha), updated by dual ascent on

    L_alpha = log_alpha * (H(psi_0) - H_target)        (d/dlog_alpha < 0 while H < H_target)

so alpha grows while the entropy is below target and decays towards 0 while it is above.
Adam with two parameter groups: the networks at ``learning_rate`` (1e-3) and the multiplier at
``multiplier_learning_rate`` (1e-2). The validation loss is the mean prediction's (eps = 0) MSE
on a held-out split; the best epoch's weights are kept and written to ``out``.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from .base import DynamicsModel
from .checkpoint import save_weights
from .dataset import TrajectoryDataset
from .models import build_model, default_config

__all__ = ["TrainConfig", "TrainResult", "train", "validation_loss"]


@dataclasses.dataclass
class TrainConfig:
    """Training settings; defaults are the paper's where it gives them.

    Attributes:
        epochs: passes over the training split.
        batch_size: rollouts per step.
        learning_rate: Adam rate of the networks (paper: 1e-3).
        multiplier_learning_rate: Adam rate of the Lagrange multiplier log_alpha (paper: 1e-2).
        validation_fraction: share of rollouts held out for validation.
        seed: seeds the split, the initial weights, the batches and eps.
        entropy_target: H_target [nats]; None means -dim(psi).
        initial_alpha: starting multiplier alpha.
        position_weight: weight w of the joint-position entries in the loss (1: plain MSE).
        grad_clip: max gradient norm (A^H amplifies gradients early in training).
        linear_prior: ``rmdesko`` only: build it with ``lift_state`` and ``affine`` and start the
            state's rows of its linear map at the least-squares one-step fit of the training split
            (``RMDeSKO.init_linear_prior``). Off: the paper's near-identity random start.
        max_seconds: stop after this wall time (the best weights so far are kept); None = no limit.
        log_every: print a progress line every this many epochs (0 = never).
        device: torch device for training.
    """

    epochs: int = 200
    batch_size: int = 256
    learning_rate: float = 1e-3
    multiplier_learning_rate: float = 1e-2
    validation_fraction: float = 0.1
    seed: int = 0
    entropy_target: float | None = None
    initial_alpha: float = 0.01
    position_weight: float = 1.0
    grad_clip: float = 10.0
    linear_prior: bool = False
    max_seconds: float | None = None
    log_every: int = 10
    device: str = "cpu"


@dataclasses.dataclass
class TrainResult:
    """What ``train`` returns: the best model (eval mode) and the per-epoch history."""

    model: DynamicsModel
    best_epoch: int
    best_validation_loss: float
    history: list[dict[str, float]]
    log_alpha: float


def _tensors(data: TrajectoryDataset, device: str) -> tuple[torch.Tensor, torch.Tensor]:
    return (
        torch.as_tensor(data.states, device=device),
        torch.as_tensor(data.actions, device=device),
    )


@torch.no_grad()
def validation_loss(
    model: DynamicsModel,
    states: torch.Tensor,
    actions: torch.Tensor,
    batch_size: int = 4096,
    weights: torch.Tensor | None = None,
) -> float:
    """Mean-prediction (weighted) MSE in normalised coordinates over (M, H+1, 2nq) states and
    (M, H, nq) actions; ``weights`` (2nq,) per state entry, None for plain MSE."""
    was_training = model.training
    model.eval()
    total, count = 0.0, 0
    for start in range(0, states.shape[0], batch_size):
        x, u = states[start : start + batch_size], actions[start : start + batch_size]
        pred = model.normalize_state(model.predict(x[:, 0], u))
        sq = (pred - model.normalize_state(x[:, 1:])) ** 2
        total += float((sq if weights is None else sq * weights).sum())
        count += pred.numel()
    model.train(was_training)
    return total / count


def train(
    data: TrajectoryDataset,
    model_name: str,
    config: TrainConfig | None = None,
    out: str | os.PathLike | None = None,
    log: Callable[[str], None] | None = print,
    **model_overrides: Any,
) -> TrainResult:
    """Train ``model_name`` on ``data``; write the best weights to ``out`` when given.

    ``model_overrides`` adjust the architecture (``hidden``, ``latent_dim``, ...) from the paper's.
    """
    config = config or TrainConfig()
    if config.epochs < 1 or config.batch_size < 1:
        raise ValueError(f"epochs and batch_size: expected >= 1, got {config.epochs}, {config.batch_size}")
    torch.manual_seed(config.seed)
    np.random.seed(config.seed)
    train_data, val_data = data.split(config.validation_fraction, seed=config.seed)
    device = config.device
    x_train, u_train = _tensors(train_data, device)
    x_val, u_val = _tensors(val_data, device)

    meta = data.metadata
    if config.linear_prior:
        if model_name.strip().lower() != "rmdesko":
            raise ValueError(f"linear_prior: only for the rmdesko model, not {model_name!r}")
        model_overrides = {**model_overrides, "lift_state": True, "affine": True}
    model = build_model(
        default_config(
            model_name, data.nq, robot=str(meta.get("robot", "")), dt=float(meta["dt"]), **model_overrides
        )
    )
    model.fit_normalization(x_train.cpu(), u_train.cpu())
    if config.linear_prior:
        model.init_linear_prior(model.normalize_state(x_train.cpu()), model.normalize_action(u_train.cpu()))
    model.to(device).train()

    log_alpha = torch.tensor(math.log(config.initial_alpha), device=device, requires_grad=True)
    groups = [{"params": list(model.parameters()), "lr": config.learning_rate}]
    if model.stochastic:
        groups.append({"params": [log_alpha], "lr": config.multiplier_learning_rate})
    optimizer = torch.optim.Adam(groups)
    target = -float(model.noise_dim()) if config.entropy_target is None else config.entropy_target

    nq = data.nq
    weights = torch.ones(2 * nq, device=device)
    weights[:nq] = config.position_weight
    generator = torch.Generator(device=device).manual_seed(config.seed)
    best_val, best_epoch, best_state = (
        validation_loss(model, x_val, u_val, weights=weights),
        0,
        copy.deepcopy(model.state_dict()),
    )
    history: list[dict[str, float]] = []
    training_info = {
        "seed": config.seed,
        "epochs": config.epochs,
        "batch_size": config.batch_size,
        "learning_rate": config.learning_rate,
        "multiplier_learning_rate": config.multiplier_learning_rate,
        "entropy_target": target,
        "position_weight": config.position_weight,
        "linear_prior": config.linear_prior,
        "train_rollouts": train_data.trajectory_count,
        "validation_rollouts": val_data.trajectory_count,
    }
    started = time.monotonic()
    m = x_train.shape[0]
    for epoch in range(1, config.epochs + 1):
        order = torch.randperm(m, generator=generator, device=device)
        sums = {"loss": 0.0, "mse": 0.0, "entropy": 0.0}
        batches = 0
        for start in range(0, m, config.batch_size):
            idx = order[start : start + config.batch_size]
            x, u = x_train[idx], u_train[idx]
            eps = None
            if model.stochastic:
                eps = torch.randn(x.shape[0], model.noise_dim(), generator=generator, device=device)
            pred = model.normalize_state(model(x[:, 0], u, eps))
            mse = (((pred - model.normalize_state(x[:, 1:])) ** 2) * weights).mean()
            loss = mse
            entropy = model.regularizer(x[:, 0]).get("entropy")
            if entropy is not None:
                alpha = log_alpha.exp().detach()
                loss = loss - alpha * entropy
                # dual ascent: raises alpha while entropy < target
                loss = loss + log_alpha * (entropy.detach() - target)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
            optimizer.step()
            sums["loss"] += float(loss.detach())
            sums["mse"] += float(mse.detach())
            sums["entropy"] += float(entropy.detach()) if entropy is not None else 0.0
            batches += 1
        val = validation_loss(model, x_val, u_val, weights=weights)
        record = {k: v / batches for k, v in sums.items()}
        record.update(epoch=epoch, validation=val, alpha=float(log_alpha.detach().exp()))
        history.append(record)
        improved = val < best_val
        if improved:
            best_val, best_epoch, best_state = val, epoch, copy.deepcopy(model.state_dict())
        out_of_time = config.max_seconds is not None and time.monotonic() - started > config.max_seconds
        if log and config.log_every and (epoch % config.log_every == 0 or epoch == 1 or out_of_time):
            extra = (
                f" entropy {record['entropy']:.1f} alpha {record['alpha']:.3g}" if model.stochastic else ""
            )
            log(
                f"epoch {epoch:4d}/{config.epochs}  train mse {record['mse']:.5f}  val mse {val:.5f}"
                f"{extra}{'  *best' if improved else ''}  ({time.monotonic() - started:.0f} s)"
            )
        if out_of_time:
            if log:
                log(f"stopping: max_seconds {config.max_seconds} reached after epoch {epoch}")
            break

    model.load_state_dict(best_state)
    model.eval()
    training_info.update(
        best_epoch=best_epoch,
        best_validation_mse=best_val,
        epochs_run=len(history),
        seconds=time.monotonic() - started,
    )
    if out is not None:
        save_weights(out, model, dataset=meta, training=training_info)
        if log:
            log(f"wrote {out} (best epoch {best_epoch}, validation mse {best_val:.5f})")
    return TrainResult(model, best_epoch, best_val, history, float(log_alpha.detach()))

"""Prediction accuracy of dynamics models on held-out rollouts (paper Table I and Fig. 4).

For rollouts (x_0, u_0..u_{H-1}) -> (x_1..x_H) and a predictor's mean prediction xhat, the error
of rollout m at step k and state entry j is e[m, k, j] = |xhat[m, k, j] - x[m, k+1, j]|
([rad] for q entries, [rad/s] for qdot entries). The held-out rollouts are split into ``runs``
disjoint random parts (the paper's four runs); per run

    max error  = log10 max_{m, k, j} e        mean error = log10 mean_{m, k, j} e
    per-step curves  log10 max_{m, j} e[:, k, :],  log10 mean_{m, j} e[:, k, :]   (k = 1..H)

and the table reports mean +- std over the runs. ``entries`` restricts j to the joint positions
(``q``), the velocities (``qd``) or keeps all (``all``, the paper's Table I).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable

import numpy as np
import torch

from .dataset import TrajectoryDataset

__all__ = [
    "Predictor",
    "ModelScores",
    "integrator_prediction",
    "prediction_errors",
    "evaluate",
    "format_table",
    "plot_curves",
]

#: (x0 (B, 2nq), U (B, H, nq)) -> X (B, H, 2nq)
Predictor = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def integrator_prediction(x0: torch.Tensor, U: torch.Tensor, dt: float) -> torch.Tensor:
    """Nominal model q_{k+1} = q_k + dt u_k, qdot_{k+1} = u_k: X (B, H, 2nq) from x0 (B, 2nq), U (B, H, nq)."""
    nq = U.shape[-1]
    q = x0[:, None, :nq] + dt * torch.cumsum(U, dim=1)
    return torch.cat([q, U], dim=-1)


@torch.no_grad()
def prediction_errors(
    predictor: Predictor, data: TrajectoryDataset, batch_size: int = 4096, device: str = "cpu"
) -> np.ndarray:
    """Absolute errors e (M, H, 2nq) of ``predictor`` on every rollout of ``data`` (float64)."""
    out = np.empty(data.actions.shape[:2] + (data.states.shape[2],))
    for start in range(0, data.trajectory_count, batch_size):
        x = torch.as_tensor(data.states[start : start + batch_size], device=device)
        u = torch.as_tensor(data.actions[start : start + batch_size], device=device)
        pred = predictor(x[:, 0], u)
        out[start : start + batch_size] = (pred - x[:, 1:]).abs().double().cpu().numpy()
    return out


@dataclasses.dataclass
class ModelScores:
    """Scores of one predictor over R runs: per-run totals (R,) and per-step curves (R, H), log10."""

    name: str
    max_error: np.ndarray
    mean_error: np.ndarray
    max_curve: np.ndarray
    mean_curve: np.ndarray

    def summary(self) -> dict[str, float]:
        """Mean and std over runs of the log10 max and mean errors."""
        return {
            "max_mean": float(self.max_error.mean()),
            "max_std": float(self.max_error.std()),
            "mean_mean": float(self.mean_error.mean()),
            "mean_std": float(self.mean_error.std()),
        }


def evaluate(
    predictors: dict[str, Predictor],
    data: TrajectoryDataset,
    runs: int = 4,
    seed: int = 0,
    device: str = "cpu",
    entries: str = "all",
) -> list[ModelScores]:
    """Score every predictor on ``runs`` disjoint random parts of ``data`` (same parts for all)."""
    if runs < 1 or runs > data.trajectory_count:
        raise ValueError(f"runs: expected 1..{data.trajectory_count}, got {runs}")
    columns = {"all": slice(None), "q": slice(0, data.nq), "qd": slice(data.nq, None)}
    if entries not in columns:
        raise ValueError(f"entries: expected one of {', '.join(columns)}, got {entries!r}")
    parts = np.array_split(np.random.default_rng(seed).permutation(data.trajectory_count), runs)
    scores = []
    for name, predictor in predictors.items():
        e = prediction_errors(predictor, data, device=device)[..., columns[entries]]
        tiny = 1e-12  # log10 of an exact prediction
        per_run = [e[idx] for idx in parts]
        scores.append(
            ModelScores(
                name=name,
                max_error=np.log10([r.max() + tiny for r in per_run]),
                mean_error=np.log10([r.mean() + tiny for r in per_run]),
                max_curve=np.log10([r.max(axis=(0, 2)) + tiny for r in per_run]),
                mean_curve=np.log10([r.mean(axis=(0, 2)) + tiny for r in per_run]),
            )
        )
    return scores


def format_table(scores: list[ModelScores]) -> str:
    """Markdown table: one column per model, rows log10 max / mean error (mean +- std over runs)."""
    names = [s.name for s in scores]
    rows = ["| log10 error | " + " | ".join(names) + " |", "| --- |" + " --- |" * len(names)]
    for key, label in (("max", "Max Err"), ("mean", "Mean Err")):
        cells = [f"{s.summary()[key + '_mean']:.3f} ± {s.summary()[key + '_std']:.3f}" for s in scores]
        rows.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def plot_curves(scores: list[ModelScores], path: str | os.PathLike, title: str = "") -> None:
    """PNG of the per-step log10 max (top) and mean (bottom) errors, mean +- std band over runs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for s in scores:
        steps = np.arange(1, s.max_curve.shape[1] + 1)
        for ax, curve in ((axes[0], s.max_curve), (axes[1], s.mean_curve)):
            mean, std = curve.mean(0), curve.std(0)
            (line,) = ax.plot(steps, mean, marker="o", markersize=3, label=s.name)
            ax.fill_between(steps, mean - std, mean + std, color=line.get_color(), alpha=0.2)
    axes[0].set_ylabel("log10 max error")
    axes[1].set_ylabel("log10 mean error")
    axes[1].set_xlabel("prediction step k")
    axes[0].legend(fontsize=8, ncol=2)
    if title:
        axes[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)

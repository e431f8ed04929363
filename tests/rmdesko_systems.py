"""A real, simple noisy system to train and test the learned models on (not a mock).

qdot_{k+1} = 0.8 qdot_k + 0.2 u_k + w_k,   w_k ~ N(0.05, 0.01^2)  (biased, like the paper's w_d)
q_{k+1}    = q_k + dt * qdot_{k+1}
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rmdesko.dataset import TrajectoryDataset

__all__ = ["linear_noisy_dataset", "mean_q_errors", "one_thread"]


def linear_noisy_dataset(
    m: int = 256, horizon: int = 8, nq: int = 2, seed: int = 0, dt: float = 0.1
) -> TrajectoryDataset:
    """M rollouts of H steps of the system above, starts and controls uniform."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(-1.0, 1.0, (m, nq))
    qd = rng.uniform(-0.5, 0.5, (m, nq))
    u = rng.uniform(-1.0, 1.0, (m, horizon, nq))
    states = [np.concatenate([q, qd], axis=1)]
    for k in range(horizon):
        qd = 0.8 * qd + 0.2 * u[:, k] + rng.normal(0.05, 0.01, (m, nq))
        q = q + dt * qd
        states.append(np.concatenate([q, qd], axis=1))
    meta = {
        "robot": "linear-test",
        "nq": nq,
        "dt": dt,
        "horizon": horizon,
        "noise": "normal(0.05, 0.01)",
        "seed": seed,
        "control": "test",
    }
    return TrajectoryDataset(np.stack(states, axis=1), u, meta)


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """Tiny models on a 2-core machine shared with other jobs run ~5x faster on one thread."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def mean_q_errors(data: TrajectoryDataset, *rollouts, stride: int = 2) -> list[float]:
    """Mean absolute joint-position error [rad] of each planner rollout (``Rollout``: x (2nq,),
    U (1, H, nq) -> X (1, H, 2nq)) on every ``stride``-th rollout of ``data``, and last that of
    "the arm stays where it is"."""
    nq = data.nq
    errors = [[] for _ in range(len(rollouts) + 1)]
    for i in range(0, data.trajectory_count, stride):
        x = torch.as_tensor(data.states[i])
        u = torch.as_tensor(data.actions[i : i + 1])
        truth = x[1:, :nq]
        for k, rollout in enumerate(rollouts):
            errors[k].append(float((rollout(x[0], u)[0, :, :nq] - truth).abs().mean()))
        errors[-1].append(float((x[0, :nq] - truth).abs().mean()))
    return [float(np.mean(e)) for e in errors]

"""RM-DeSKO's linear prior (``affine`` + ``init_linear_prior``): against the known system it was fitted to."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from planner.cli import main
from rmdesko.checkpoint import load_weights, save_weights
from rmdesko.koopman import fit_linear_prior
from rmdesko.models import build_model, default_config
from rmdesko.train import TrainConfig, train
from tests.rmdesko_systems import linear_noisy_dataset, one_thread  # noqa: F401

DT = 0.1


def _true_mean_rollout(x0: np.ndarray, u: np.ndarray, nq: int) -> np.ndarray:
    """The mean of tests/rmdesko_systems.py's system: qd' = 0.8 qd + 0.2 u + 0.05, q' = q + dt qd'."""
    q, qd = x0[:, :nq].copy(), x0[:, nq:].copy()
    out = []
    for k in range(u.shape[1]):
        qd = 0.8 * qd + 0.2 * u[:, k] + 0.05
        q = q + DT * qd
        out.append(np.concatenate([q, qd], axis=1))
    return np.stack(out, axis=1)


def _prior_model(data, latent_dim: int = 6):
    torch.manual_seed(0)
    model = build_model(
        default_config("rmdesko", data.nq, lift_state=True, affine=True, latent_dim=latent_dim)
    )
    states, actions = torch.as_tensor(data.states), torch.as_tensor(data.actions)
    model.fit_normalization(states, actions)
    model.init_linear_prior(model.normalize_state(states), model.normalize_action(actions))
    return model.eval()


def test_fit_linear_prior_recovers_a_known_affine_map(rng):
    nx, nq, m, h = 4, 2, 400, 5
    A = np.eye(nx) + rng.normal(0, 0.05, (nx, nx))
    B, b = rng.normal(size=(nx, nq)), rng.normal(size=nx)
    x = [rng.normal(size=(m, nx))]
    u = rng.normal(size=(m, h, nq))
    for k in range(h):
        x.append(x[-1] @ A.T + u[:, k] @ B.T + b + rng.normal(0, 1e-3, (m, nx)))
    A_fit, B_fit, b_fit, residual = fit_linear_prior(torch.as_tensor(np.stack(x, 1)), torch.as_tensor(u))
    assert np.abs(A_fit.numpy() - A).max() < 1e-3
    assert np.abs(B_fit.numpy() - B).max() < 1e-3 and np.abs(b_fit.numpy() - b).max() < 1e-3
    assert np.allclose(residual.numpy(), 1e-3, rtol=0.1)
    with pytest.raises(ValueError, match="transitions"):
        fit_linear_prior(torch.zeros(1, 2, nx), torch.zeros(1, 1, nq))


def test_prior_model_predicts_the_true_mean_and_the_one_step_spread():
    data = linear_noisy_dataset(m=512, horizon=8, nq=2, seed=0, dt=DT)
    model = _prior_model(data)
    rng = np.random.default_rng(5)  # fresh starts and commands, not the training data
    x0 = np.concatenate([rng.uniform(-1, 1, (64, 2)), rng.uniform(-0.5, 0.5, (64, 2))], axis=1)
    u = rng.uniform(-1, 1, (64, 8, 2))
    with torch.no_grad():
        X = model.predict(torch.as_tensor(x0, dtype=torch.float32), torch.as_tensor(u, dtype=torch.float32))
        _, sigma = model.encoder(model.normalize_state(torch.as_tensor(x0[:1], dtype=torch.float32)))
    truth = _true_mean_rollout(x0, u, 2)
    # w's std is 0.01 per step; the fit's coefficients (4096 transitions) are good to ~2e-4, which
    # the 8 steps accumulate to a few 1e-3 (a missing constant term alone would be 0.05 per step)
    assert np.abs(X.numpy() - truth).max() < 5e-3
    # one-step spread: psi_0's sigma on x is the fit's residual std, i.e. std(w) = 0.01 on qd and dt 0.01 on q
    one_step = (sigma[0, :4] * model.state_std).numpy()
    assert np.allclose(one_step[2:], 0.01, rtol=0.15) and np.allclose(one_step[:2], DT * 0.01, rtol=0.15)


def test_prior_rollout_equals_step_by_step_and_survives_a_weights_file(tmp_path):
    data = linear_noisy_dataset(m=64, horizon=4, nq=2, seed=1, dt=DT)
    model = _prior_model(data).double()
    x0, U = torch.randn(3, 4, dtype=torch.float64), torch.randn(3, 5, 2, dtype=torch.float64)
    eps = torch.randn(3, model.noise_dim(), dtype=torch.float64)
    X = model(x0, U, eps)
    psi = model.lift(model.normalize_state(x0), eps)
    for k in range(5):  # the einsum's constant input equals adding b at every step
        psi = model.latent_step(psi, model.normalize_action(U[:, k]))
        assert torch.allclose(model.denormalize_state(model.decode(psi)), X[:, k], atol=1e-9), k
    path = save_weights(tmp_path / "prior.pt", model.float())
    loaded, info = load_weights(path)
    assert info["config"]["affine"] and info["config"]["lift_state"]
    x0f, Uf = x0.float(), U.float()
    assert torch.allclose(loaded.predict(x0f, Uf), model.predict(x0f, Uf), atol=1e-6)


def test_train_with_the_prior_is_at_least_as_good_as_the_linear_fit():
    data = linear_noisy_dataset(m=256, horizon=6, nq=2, seed=2, dt=DT)
    config = TrainConfig(epochs=3, batch_size=64, linear_prior=True, log_every=0)
    result = train(data, "rmdesko", config, log=None, latent_dim=6)
    assert result.model.config.affine and result.model.config.lift_state
    assert result.best_validation_loss <= result.history[0]["validation"] + 1e-9 or result.best_epoch == 0
    rng = np.random.default_rng(9)
    x0 = np.concatenate([rng.uniform(-1, 1, (32, 2)), rng.uniform(-0.5, 0.5, (32, 2))], axis=1)
    u = rng.uniform(-1, 1, (32, 6, 2))
    with torch.no_grad():
        X = result.model.predict(
            torch.as_tensor(x0, dtype=torch.float32), torch.as_tensor(u, dtype=torch.float32)
        )
    assert np.abs(X.numpy() - _true_mean_rollout(x0, u, 2)).max() < 5e-3
    with pytest.raises(ValueError, match="only for the rmdesko model"):
        train(data, "dku", config, log=None)
    with pytest.raises(ValueError, match="lift_state and affine"):
        build_model(default_config("rmdesko", 2, latent_dim=4)).init_linear_prior(
            torch.as_tensor(data.states), torch.as_tensor(data.actions)
        )


def test_cli_refuses_the_prior_for_other_models(tmp_path, capsys):
    data = linear_noisy_dataset(m=32, horizon=3, nq=2, seed=3, dt=DT)
    path = tmp_path / "d.npz"
    data.save(path)
    code = main(["train", str(path), "--model", "lstm", "--out", str(tmp_path / "w.pt"), "--linear-prior"])
    assert code == 2 and "--linear-prior: only for --model rmdesko" in capsys.readouterr().err
    assert not (tmp_path / "w.pt").exists()


def test_cli_refuses_the_prior_on_too_few_transitions(tmp_path, capsys):
    data = linear_noisy_dataset(m=2, horizon=2, nq=2, seed=4, dt=DT)  # 4 transitions, 7 unknowns
    path = tmp_path / "tiny.npz"
    data.save(path)
    code = main(["train", str(path), "--model", "rmdesko", "--out", str(tmp_path / "w.pt"), "--linear-prior",
                 "--validation-fraction", "0.5"])  # fmt: skip
    assert code == 2 and "4 transitions, too few" in capsys.readouterr().err
    assert not (tmp_path / "w.pt").exists()

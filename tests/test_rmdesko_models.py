"""RM-DeSKO family and baselines: shapes, bias-free operators, rollout vs step-by-step, sampling."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rmdesko.koopman import DKU, RMDeSKO, gaussian_entropy, markov_rollout
from rmdesko.models import MODELS, build_model, default_config
from tests.rmdesko_systems import one_thread  # noqa: F401

NQ, B, H = 3, 5, 7


def _model(name: str, seed: int = 0, **overrides):
    torch.manual_seed(seed)
    model = build_model(default_config(name, NQ, **overrides))
    # non-trivial normalisation so it is exercised too
    with torch.no_grad():
        model.state_mean.uniform_(-0.5, 0.5)
        model.state_std.uniform_(0.5, 2.0)
        model.action_mean.uniform_(-0.5, 0.5)
        model.action_std.uniform_(0.5, 2.0)
    return model.eval()


@pytest.mark.parametrize("name", list(MODELS))
def test_shapes_and_sampling(name):
    model = _model(name)
    x0, U = torch.randn(B, 2 * NQ), torch.randn(B, H, NQ)
    X = model.predict(x0, U)
    assert X.shape == (B, H, 2 * NQ) and torch.isfinite(X).all()
    S = model.sample(x0, U, 4, generator=torch.Generator().manual_seed(1))
    assert S.shape == (4, B, H, 2 * NQ)
    mean, std = model.predict_distribution(x0, U, sample_count=16)
    assert mean.shape == std.shape == (B, H, 2 * NQ)
    if model.stochastic:
        assert (std > 0).any()
        # the samples are not all equal to the mean prediction
        assert not torch.allclose(S[0], S[1])
    else:
        assert torch.equal(std, torch.zeros_like(std))
        assert torch.allclose(S[2], X)
    with pytest.raises(ValueError, match="x0"):
        model.predict(torch.randn(B, 2 * NQ + 1), U)
    with pytest.raises(ValueError, match="U"):
        model.predict(x0, torch.randn(B, H, NQ + 1))


def test_paper_sizes():
    assert default_config("rmdesko", 7, "panda").hidden == (64,)
    assert default_config("rmdesko", 6, "ur5e").hidden == (64, 128, 64)
    dku = build_model(default_config("dku", 7))
    assert [m.out_features for m in dku.encoder if isinstance(m, torch.nn.Linear)] == [128, 128, 128, 128, 34]
    assert dku.A.weight.shape == (48, 48) and dku.B.weight.shape == (48, 7)
    lstm = build_model(default_config("lstm", 7))
    assert lstm.lstm.num_layers == 4 and lstm.lstm.hidden_size == 64
    mlp = build_model(default_config("mlp", 7))
    assert [m.out_features for m in mlp.net if isinstance(m, torch.nn.Linear)] == [32, 64, 128, 64, 32, 14]
    tr = build_model(default_config("transformer", 7))
    assert tr.state_encoder.num_layers == 2 and tr.state_embed.out_features == 64
    with pytest.raises(ValueError, match="expected one of"):
        default_config("gru", 7)


@pytest.mark.parametrize("name", ["rmdesko", "rmdesko-n", "rmdesko-a", "dku"])
def test_koopman_operators_have_no_bias(name):
    model = _model(name)
    assert model.A.bias is None
    if isinstance(getattr(model, "B", None), torch.nn.Linear):
        assert model.B.bias is None
    if isinstance(model.C, torch.nn.Linear):
        assert model.C.bias is None
    # A is linear: A(a + b) = A(a) + A(b), A(0) = 0
    z = torch.randn(2, model.A.in_features)
    assert torch.allclose(model.A(z[0] + z[1]), model.A(z[0]) + model.A(z[1]), atol=1e-5)
    assert torch.equal(model.A(torch.zeros_like(z)), torch.zeros_like(z))


@pytest.mark.parametrize(
    "name, lift_state",
    [("rmdesko", False), ("rmdesko", True), ("rmdesko-n", False), ("rmdesko-a", True), ("dku", False)],
)
def test_rollout_equals_step_by_step_latent_propagation(name, lift_state):
    model = _model(name, seed=3, **({"lift_state": True} if lift_state else {})).double()
    x0, U = torch.randn(B, 2 * NQ, dtype=torch.float64), torch.randn(B, H, NQ, dtype=torch.float64)
    eps = torch.randn(B, model.noise_dim(), dtype=torch.float64) if model.stochastic else None
    X = model(x0, U, eps)
    x0_n, u_n = model.normalize_state(x0), model.normalize_action(U)
    psi = model.lift(x0_n, eps) if model.stochastic else model.lift(x0_n)
    for k in range(H):
        psi = model.latent_step(psi, u_n[:, k])
        assert torch.allclose(model.denormalize_state(model.decode(psi)), X[:, k], atol=1e-9), k


def test_markov_rollout_against_numpy_loop(rng):
    L, nx, nq = 6, 4, 2
    A = rng.normal(0, 0.4, (L, L))
    Bm, C = rng.normal(size=(L, nq)), rng.normal(size=(nx, L))
    z0, u = rng.normal(size=(B, L)), rng.normal(size=(B, H, nq))
    z, expected = z0.copy(), []
    for k in range(H):
        z = z @ A.T + u[:, k] @ Bm.T
        expected.append(z @ C.T)
    got = markov_rollout(*(torch.as_tensor(a) for a in (A, Bm, C, z0, u)))
    assert torch.allclose(got, torch.as_tensor(np.stack(expected, axis=1)), atol=1e-10)


@pytest.mark.parametrize("name", ["mlp", "lstm"])
def test_stepwise_baselines_rollout_equals_steps(name):
    model = _model(name, seed=4).double()
    x0, U = torch.randn(B, 2 * NQ, dtype=torch.float64), torch.randn(B, H, NQ, dtype=torch.float64)
    X = model.predict(x0, U)
    x, carry, u_n = model.normalize_state(x0), None, model.normalize_action(U)
    for k in range(H):
        if name == "lstm":
            x, carry = model.step(x, u_n[:, k], carry)
        else:
            x = model.step(x, u_n[:, k])
        assert torch.allclose(model.denormalize_state(x), X[:, k], atol=1e-9)


def test_transformer_is_causal_in_controls():
    model = _model("transformer", seed=5).double()
    x0, U = torch.randn(B, 2 * NQ, dtype=torch.float64), torch.randn(B, H, NQ, dtype=torch.float64)
    X = model.predict(x0, U)
    U2 = U.clone()
    U2[:, 4:] += 1.0  # changing u_4.. must not change predictions of x_1..x_4
    X2 = model.predict(x0, U2)
    assert torch.allclose(X[:, :4], X2[:, :4], atol=1e-10)
    assert not torch.allclose(X[:, 4:], X2[:, 4:])


def test_stochastic_spread_matches_encoder_sigma_at_first_step():
    """For RM-DeSKO, x_1 = C(A psi_0 + B u_0) is Gaussian with covariance C A diag(sigma^2) A^T C^T."""
    model = _model("rmdesko", seed=6).double()
    x0, U = torch.randn(1, 2 * NQ, dtype=torch.float64), torch.randn(1, 1, NQ, dtype=torch.float64)
    samples = model.sample(x0, U, 20000, generator=torch.Generator().manual_seed(0))[:, 0, 0]
    _, sigma = model.encoder(model.normalize_state(x0))
    CA = model.C.weight @ model.A.weight
    cov_n = CA @ torch.diag(sigma[0] ** 2) @ CA.T
    std = torch.sqrt(torch.diag(cov_n)) * model.state_std
    assert torch.allclose(samples.std(0), std, rtol=0.05)


def test_gaussian_entropy_closed_form():
    sigma = torch.tensor([[0.5, 2.0, 1.0]], dtype=torch.float64)
    dist = torch.distributions.Normal(torch.zeros(3, dtype=torch.float64), sigma[0])
    assert torch.allclose(gaussian_entropy(sigma)[0], dist.entropy().sum())


def test_classes_registered():
    assert MODELS["rmdesko"] is RMDeSKO and MODELS["dku"] is DKU


def test_lift_state_contains_the_state_exactly():
    model = _model("rmdesko", seed=7, lift_state=True, latent_dim=10).double()
    x_n = torch.randn(B, 2 * NQ, dtype=torch.float64)
    psi = model.lift(x_n, None)
    assert psi.shape == (B, 2 * NQ + 10) and torch.equal(psi[:, : 2 * NQ], x_n)
    assert torch.allclose(model.decode(psi), x_n)  # C starts as the selection [I 0]
    assert model.noise_dim() == 2 * NQ + 10 and model.A.weight.shape == (2 * NQ + 10,) * 2

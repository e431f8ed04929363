"""Training: loss decreases, the entropy constraint acts, weights round trip and bad files are refused."""

from __future__ import annotations

import pathlib
import pickle

import pytest
import torch

from rmdesko.checkpoint import load_weights, save_weights
from rmdesko.errors import WeightsError
from rmdesko.models import build_model, default_config
from rmdesko.train import TrainConfig, train, validation_loss
from tests.rmdesko_systems import linear_noisy_dataset, one_thread  # noqa: F401


@pytest.fixture(scope="module")
def data():
    return linear_noisy_dataset(m=384, horizon=6, nq=2, seed=1)


@pytest.mark.parametrize("name", ["rmdesko", "rmdesko-a", "dku", "mlp", "lstm", "transformer"])
def test_training_lowers_validation_loss(data, name, tmp_path):
    config = TrainConfig(epochs=12 if name == "lstm" else 6, batch_size=64, seed=0, log_every=0)
    result = train(data, name, config, out=tmp_path / "w.pt", log=None)
    first = result.history[0]["validation"]
    assert result.best_validation_loss < 0.5 * first, (name, first, result.best_validation_loss)
    # the saved file is the best epoch's model
    model, info = load_weights(tmp_path / "w.pt", model=name, nq=2)
    _, val = data.split(config.validation_fraction, seed=config.seed)
    states, actions = torch.as_tensor(val.states), torch.as_tensor(val.actions)
    assert validation_loss(model, states, actions) == pytest.approx(result.best_validation_loss, rel=1e-5)
    assert info["training"]["best_epoch"] == result.best_epoch
    assert info["dataset"]["robot"] == "linear-test"


def test_learned_model_beats_noise_free_model(data):
    """The data's noise has mean 0.05: a trained RM-DeSKO must predict better than the noise-free system."""
    result = train(data, "rmdesko", TrainConfig(epochs=25, batch_size=64, log_every=0), log=None)
    test = linear_noisy_dataset(m=200, horizon=6, nq=2, seed=99)
    x, u = torch.as_tensor(test.states), torch.as_tensor(test.actions)
    pred = result.model.predict(x[:, 0], u).detach()
    q, qd = x[:, 0, :2].clone(), x[:, 0, 2:].clone()
    nominal = []
    for k in range(6):
        qd = 0.8 * qd + 0.2 * u[:, k]
        q = q + 0.1 * qd
        nominal.append(torch.cat([q, qd], 1))
    nominal = torch.stack(nominal, 1)
    learned_err = (pred - x[:, 1:]).abs().mean()
    nominal_err = (nominal - x[:, 1:]).abs().mean()
    assert learned_err < nominal_err, (learned_err, nominal_err)


def test_entropy_multiplier_rises_below_target_and_falls_above(data):
    cfg = dict(epochs=5, batch_size=64, log_every=0, initial_alpha=0.01)
    # an unreachable target: entropy is always below it, so alpha must grow
    up = train(data, "rmdesko", TrainConfig(**cfg, entropy_target=1e4), log=None)
    assert up.history[-1]["alpha"] > 0.01 * 1.2
    assert all(b["alpha"] >= a["alpha"] for a, b in zip(up.history, up.history[1:]))
    # a trivially met target: alpha must shrink
    down = train(data, "rmdesko", TrainConfig(**cfg, entropy_target=-1e4), log=None)
    assert down.history[-1]["alpha"] < 0.01 / 1.2
    # the constraint pushes the entropy up: higher alpha -> higher entropy than without it
    assert up.history[-1]["entropy"] > down.history[-1]["entropy"]


def test_save_load_round_trip(tmp_path):
    torch.manual_seed(0)
    model = build_model(default_config("rmdesko-n", 3, latent_dim=16)).eval()
    path = save_weights(tmp_path / "m.pt", model, dataset={"robot": "x"}, training={"seed": 1})
    loaded, info = load_weights(path)
    x0, U = torch.randn(4, 6), torch.randn(4, 5, 3)
    assert torch.equal(loaded.predict(x0, U), model.predict(x0, U))
    assert info["config"]["latent_dim"] == 16 and info["training"]["seed"] == 1
    # weights_only loading is what load_weights uses; the file must pass it on its own too
    torch.load(path, weights_only=True)


def test_corrupt_and_mismatched_weights_are_refused(tmp_path):
    model = build_model(default_config("rmdesko", 3))
    good = save_weights(tmp_path / "good.pt", model)
    with pytest.raises(WeightsError, match="holds a 'rmdesko' model, expected 'lstm'"):
        load_weights(good, model="lstm")
    with pytest.raises(WeightsError, match="nq = 3"):
        load_weights(good, nq=7)
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[:200])
    with pytest.raises(WeightsError, match="not a readable"):
        load_weights(truncated)
    # a pickle of an arbitrary object is refused by weights_only, not executed
    evil = tmp_path / "evil.pt"
    evil.write_bytes(pickle.dumps(pathlib.PurePosixPath("/etc"), protocol=2))
    with pytest.raises(WeightsError):
        load_weights(evil)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(WeightsError, match="not a riskmppi"):
        load_weights(foreign)
    # config says latent 64 but the tensors are for latent 16
    payload = torch.load(good, weights_only=True)
    payload["state_dict"] = build_model(default_config("rmdesko", 3, latent_dim=16)).state_dict()
    mismatched = tmp_path / "mismatched.pt"
    torch.save(payload, mismatched)
    with pytest.raises(WeightsError, match="do not match"):
        load_weights(mismatched)
    with pytest.raises(FileNotFoundError):
        load_weights(tmp_path / "absent.pt")


def test_a_file_that_is_not_a_weights_file_is_refused_in_one_line(tmp_path):
    """torch's weights_only refusal is a page long (and advises weights_only=False); the error the
    CLI prints must be one line."""
    text = tmp_path / "mesh.obj"
    text.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(WeightsError, match="not a readable weights file") as info:
        load_weights(text)
    assert "\n" not in str(info.value) and "weights_only" not in str(info.value)


@pytest.mark.parametrize(
    "argv",
    [["--lr", "nan"], ["--lr", "-1"], ["--latent-dim", "0"], ["--max-seconds", "-1"], ["--threads", "0"]],
)
def test_train_refuses_bad_numbers_before_writing_weights(argv, data, tmp_path, capsys):
    """A nan learning rate used to 'train' and save the initial model; latent dim 0 a degenerate one."""
    from planner.cli import main

    dataset = data.save(tmp_path / "data.npz")
    out = tmp_path / "w.pt"
    assert main(["train", str(dataset), "--model", "rmdesko", "--out", str(out), "--epochs", "1", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"riskmppi train: error: {argv[0]}") and "\n" not in err
    assert not out.exists()


def test_a_missing_dataset_or_weights_file_is_named_plainly(tmp_path, capsys):
    """Not Python's "[Errno 2] dataset not found: 'nope.npz'": the file, then what is wrong."""
    from planner.cli import main

    missing = tmp_path / "nope.npz"
    assert main(["train", str(missing), "--model", "rmdesko", "--out", str(tmp_path / "w.pt")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"riskmppi train: error: {missing}: dataset not found"
    assert main(["evaluate", str(missing), str(tmp_path / "w.pt")]) == 2
    assert "[Errno" not in capsys.readouterr().err

"""Evaluation (Table I / Fig. 4) against a NumPy reference, and the train / evaluate commands."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from planner.cli import main
from rmdesko.checkpoint import load_weights
from rmdesko.evaluate import evaluate, format_table, integrator_prediction, plot_curves
from tests.rmdesko_systems import linear_noisy_dataset, one_thread  # noqa: F401


def test_scores_match_numpy_reference(tmp_path):
    data = linear_noisy_dataset(m=40, horizon=5, nq=2, seed=2)

    def scaled(x0, u):  # any predictor: here a deliberately wrong one
        return integrator_prediction(x0, u, 0.07)

    scores = evaluate(
        {"int": lambda x0, u: integrator_prediction(x0, u, 0.1), "other": scaled}, data, runs=4, seed=3
    )
    parts = np.array_split(np.random.default_rng(3).permutation(40), 4)
    for score, dt in zip(scores, (0.1, 0.07)):
        x, u = data.states.astype(np.float64), data.actions.astype(np.float64)
        q = x[:, :1, :2] + dt * np.cumsum(u, axis=1)
        err = np.abs(np.concatenate([q, u], axis=2) - x[:, 1:])
        assert np.allclose(score.max_error, [np.log10(err[p].max()) for p in parts], atol=1e-5)
        assert np.allclose(score.mean_error, [np.log10(err[p].mean()) for p in parts], atol=1e-5)
        assert np.allclose(score.mean_curve[1], np.log10(err[parts[1]].mean(axis=(0, 2))), atol=1e-5)
        assert score.max_curve.shape == (4, 5)
    q_only = evaluate(
        {"int": lambda x0, u: integrator_prediction(x0, u, 0.1)}, data, runs=4, seed=3, entries="q"
    )
    x, u = data.states.astype(np.float64), data.actions.astype(np.float64)
    err_q = np.abs(x[:, :1, :2] + 0.1 * np.cumsum(u, axis=1) - x[:, 1:, :2])
    assert np.allclose(q_only[0].mean_error, [np.log10(err_q[p].mean()) for p in parts], atol=1e-5)
    with pytest.raises(ValueError, match="entries"):
        evaluate({}, data, entries="x")
    table = format_table(scores)
    assert "| Max Err |" in table and "±" in table and "other" in table
    plot_curves(scores, tmp_path / "curves.png")
    assert (tmp_path / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the exact predictor gets the floor value
    exact = evaluate({"x": lambda x0, u: torch.as_tensor(data.states[:, 1:])}, data, runs=1)
    assert exact[0].mean_error[0] == pytest.approx(-12.0)


def test_train_and_evaluate_commands(tmp_path, capsys):
    data_path = linear_noisy_dataset(m=120, horizon=4, nq=2, seed=4).save(tmp_path / "d.npz")
    held_out = linear_noisy_dataset(m=60, horizon=4, nq=2, seed=5).save(tmp_path / "h.npz")
    weights = tmp_path / "w.pt"
    argv = ["train", str(data_path), "--model", "rmdesko", "--out", str(weights), "--epochs", "3", "--batch-size", "32",
            "--latent-dim", "8", "--log-every", "1", "--lift-state", "--position-weight", "2"]  # fmt: skip
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "epoch    1/3" in out and "wrote" in out
    _, info = load_weights(weights)
    assert info["config"]["lift_state"] and info["training"]["position_weight"] == 2.0
    assert (
        main(
            [
                "evaluate",
                str(held_out),
                str(weights),
                "--runs",
                "2",
                "--json",
                "--png",
                str(tmp_path / "e.png"),
            ]
        )
        == 0
    )
    result = json.loads(capsys.readouterr().out)
    assert [m["name"] for m in result["models"]] == ["integrator", "rmdesko+state"] and result["runs"] == 2
    assert (tmp_path / "e.png").is_file()
    # bad input: one line on stderr, exit status 2, no traceback
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"\x00" * 64)
    cases = [
        ["evaluate", str(held_out), str(corrupt)],
        ["train", str(data_path), "--model", "gru", "--out", str(weights)],
        ["train", str(tmp_path / "missing.npz"), "--model", "mlp", "--out", str(weights)],
        ["train", str(corrupt), "--model", "mlp", "--out", str(weights)],
        ["train", str(data_path), "--model", "mlp", "--out", str(weights), "--hidden", "a,b"],
        ["evaluate", str(held_out), str(weights), "--runs", "0"],
        ["train", str(data_path), "--model", "mlp", "--out", str(weights), "--lift-state"],
    ]
    for argv in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith(f"riskmppi {argv[0]}: error:") and "Traceback" not in err, err
    # weights for another joint count are refused by name
    other = linear_noisy_dataset(m=20, horizon=4, nq=3, seed=6).save(tmp_path / "nq3.npz")
    assert main(["evaluate", str(other), str(weights)]) == 2
    assert "nq = 2" in capsys.readouterr().err


def test_evaluate_refuses_data_of_another_time_step(tmp_path, capsys):
    """Weights trained at dt = 0.1 s against data collected at dt = 0.05 s: each prediction would be
    of a step twice as long as the data's (plan refuses the pairing too); one line, naming both."""
    data_path = linear_noisy_dataset(m=60, horizon=4, nq=2, seed=4).save(tmp_path / "d.npz")
    other = linear_noisy_dataset(m=20, horizon=4, nq=2, seed=5, dt=0.05).save(tmp_path / "half.npz")
    weights = tmp_path / "w.pt"
    assert main(["train", str(data_path), "--model", "mlp", "--out", str(weights), "--epochs", "1"]) == 0
    capsys.readouterr()
    assert main(["evaluate", str(other), str(weights)]) == 2
    err = capsys.readouterr().err.strip()
    assert "trained at dt = 0.1 s" in err and "half.npz was collected at dt = 0.05 s" in err and "\n" not in err

"""Defects found reading the code (issue "one place per stage"), each with the test that failed
before its fix: negative coordinates on the command line, a non-.npz training file, the velocity
limit scale applied twice, a config field nobody read."""

from __future__ import annotations

import json

import pytest
import torch

from planner.cli import main
from planner.config_io import config_to_dict
from planner.costs.weights import CostWeights
from planner.dynamics.rollout import IntegratorRollout
from planner.loop.closed_loop import ClosedLoop
from planner.loop.config import ClosedLoopConfig, RunConfig
from planner.mpc.mppi import MPPI, MPPIConfig


def test_risk_takes_points_with_negative_coordinates(capsys, scenes_dir):
    code = main(["risk", str(scenes_dir / "sphere_radius.usda"), "-0.1,0.2,0.3", "0.5,-0.2,-.62", "--json"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert out["points"] == [[-0.1, 0.2, 0.3], [0.5, -0.2, -0.62]]


@pytest.mark.parametrize("form", ["separate", "equals"])
def test_certify_takes_an_ellipsoid_with_negative_coordinates(form, capsys, scenes_dir):
    spec = "-0.1,0.2,0.3,0.05,0.05,0.05"
    args = ["--ellipsoid", spec] if form == "separate" else [f"--ellipsoid={spec}"]
    assert main(["certify", str(scenes_dir / "sphere_radius.usda"), *args, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["ellipsoids"][0]["center"] == [-0.1, 0.2, 0.3]


def test_an_unknown_option_is_still_an_option(capsys, scenes_dir):
    with pytest.raises(SystemExit):
        main(["risk", str(scenes_dir / "sphere_radius.usda"), "0,0,0", "-x"])
    assert "-x" in capsys.readouterr().err


def test_train_on_a_file_that_is_not_an_npz(tmp_path, capsys):
    text = tmp_path / "notes.txt"
    text.write_text("not a dataset")
    assert main(["train", str(text), "--model", "mlp", "--out", str(tmp_path / "w.pt")]) == 2
    err = capsys.readouterr().err
    assert "not an .npz dataset" in err and "pickle" not in err


def test_a_truncated_dataset_and_a_binary_results_file_are_one_line_errors(tmp_path, capsys):
    """A dataset cut short in copying (a zip archive's start, no end) and an experiment report
    given a binary file: one line each, naming the file, no traceback."""
    import io
    import zipfile

    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        archive.writestr("states.npy", b"\x93NUMPY" + bytes(4000))
    cut = tmp_path / "cut.npz"
    cut.write_bytes(buffer.getvalue()[:1500])
    for argv in (["train", str(cut), "--model", "mlp", "--out", str(tmp_path / "w.pt")],
                 ["evaluate", str(cut), str(tmp_path / "w.pt")]):  # fmt: skip
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert "cut.npz: not a readable .npz dataset, corrupt or cut short?" in err and "\n" not in err, err
    binary = tmp_path / "weights.bin"
    binary.write_bytes(bytes(range(256)) * 4)
    assert main(["experiment", "report", str(binary), "--out", str(tmp_path / "r.md")]) == 2
    err = capsys.readouterr().err.strip()
    assert "weights.bin: not a results file" in err and "\n" not in err and not (tmp_path / "r.md").exists()


def test_velocity_limit_scale_is_applied_once(scenes_dir):
    import scenes

    scene = scenes.load(scenes_dir / "sphere_radius.usda")
    scale = 0.5
    config = ClosedLoopConfig(
        mppi=MPPIConfig(sample_count=8, horizon=3, iterations=1),
        costs=CostWeights(velocity_limit_scale=scale),
        run=RunConfig(max_steps=1),
    )
    loop = ClosedLoop(scene, config)
    expected = torch.as_tensor(loop.robot.velocity_limits, dtype=torch.float32) * scale
    torch.testing.assert_close(loop.mppi.velocity_limit.cpu().float(), expected)
    torch.testing.assert_close(loop.cost.velocity_limit.cpu().float(), expected)


def test_mppi_clamps_at_the_limit_it_is_given():
    cfg = MPPIConfig(sample_count=32, horizon=4, init_std=2.0)
    limit = torch.tensor([0.4, 0.8])
    mppi = MPPI(cfg, IntegratorRollout(2, cfg.dt, sample_count=32, horizon=4), lambda x, u: -x[..., 0],
                velocity_limit=limit)  # fmt: skip
    mppi.optimize(torch.zeros(4))
    # the samples reach the given limit (no scale applied on top: that is the closed loop's job)
    assert float(mppi.controls[..., 1].abs().max()) == pytest.approx(0.8, abs=1e-6)
    assert bool((mppi.controls.abs() <= limit + 1e-6).all())


def test_success_radius_is_the_scenes_goal_radius():
    # MPPIConfig had a success_radius nobody read: success is the scene's goal sphere radius
    assert "success_radius" not in config_to_dict(MPPIConfig())


def test_certify_text_names_both_ends_of_a_swept_tube(capsys, scenes_dir):
    args = ["--ellipsoid", "-0.3,0.2,0.3,0.05,0.05,0.05", "--swept", "-0.3,-0.2,0.3,0.04,0.04,0.04"]
    assert main(["certify", str(scenes_dir / "sphere_radius.usda"), *args]) == 0
    out = capsys.readouterr().out
    assert (
        "centre (-0.3, 0.2, 0.3) radii (0.05, 0.05, 0.05) to centre (-0.3, -0.2, 0.3) radii (0.04, 0.04, 0.04)"
        in out
    )

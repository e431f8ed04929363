"""``riskmppi plan``: JSON output keys, run record, clean errors."""

from __future__ import annotations

import json
import pathlib

import numpy as np
import pytest

from planner.cli import main

KEYS = {
    "success",
    "time_to_goal_s",
    "path_length_m",
    "steps",
    "certification_failures",
    "fallbacks",
    "replan_hz",
    "uncertified_commands",
    "holds",
    "tube_exits",
    "retreats",
    "stalls",
    "stalled",
    "stopped",
    "gate",
}


def test_plan_json_and_record(scenes_dir, tmp_path, capsys):
    out = tmp_path / "RUN"
    rc = main(
        [
            "plan",
            str(scenes_dir / "sphere_radius.usda"),
            "--samples",
            "64",
            "--no-gate",
            "--steps",
            "60",
            "--json",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    assert KEYS <= set(doc) and doc["success"] is True and doc["samples"] == 64
    # --no-gate is the unsafe ablation, and says so
    assert "UNSAFE" in doc["gate"] and doc["uncertified_commands"] == doc["steps"]
    assert (tmp_path / "RUN.npz").is_file() and (tmp_path / "RUN.json").is_file()


def test_plan_recovery_reaches_the_recorded_configuration(scenes_dir, tmp_path, capsys):
    """--recovery sets SelectConfig.recovery: the run record holds it (and the default, otherwise)."""
    scene = str(scenes_dir / "sphere_radius.usda")
    for argv, expected in (([], "configuration"), (["--recovery", "detour"], "detour")):
        out = tmp_path / f"run_{expected}"
        assert (
            main(
                ["plan", scene, "--samples", "8", "--horizon", "2", "--steps", "2", "--out", str(out), *argv]
            )
            == 0
        )
        capsys.readouterr()
        recorded = json.loads(out.with_suffix(".json").read_text())["config"]["closed_loop"]["select"][
            "recovery"
        ]
        assert recorded == expected


def test_plan_graph_and_speculate_flags_reach_the_recorded_config(scenes_dir, tmp_path, capsys):
    """--graph / --no-graph and --speculate / --no-speculate set MPPIConfig.graph and
    RunConfig.speculate (unset without them: the device's default); on the CPU no graph is
    captured and the speculating loop still certifies every command."""
    scene = str(scenes_dir / "sphere_radius.usda")
    for argv, expected in (
        ([], None),
        (["--graph", "--speculate"], True),
        (["--no-graph", "--no-speculate"], False),
    ):
        out = tmp_path / f"run_{expected}"
        argv = [
            "plan",
            scene,
            "--samples",
            "8",
            "--horizon",
            "2",
            "--steps",
            "3",
            "--json",
            "--out",
            str(out),
            *argv,
        ]
        assert main(argv) == 0
        doc = json.loads(capsys.readouterr().out)
        assert doc["uncertified_commands"] == 0
        recorded = json.loads(out.with_suffix(".json").read_text())["config"]["closed_loop"]
        assert recorded["mppi"]["graph"] is expected and recorded["run"]["speculate"] is expected


def test_plan_bad_arguments_give_one_line_errors(scenes_dir, capsys):
    scene = str(scenes_dir / "sphere_radius.usda")
    for argv, needle in (
        (["--risk", "1.5"], "--risk"),
        (["--risk-margin", "2"], "--risk-margin: collision.risk_margin = 2.0"),
        (["--recovery", "brake"], "--recovery: recovery 'brake': expected one of none"),
        (["--dynamics", "magic"], "--dynamics"),
        (["--motion-noise", "gauss(1)"], "motion noise"),
        (["--device", "tpu"], "--device"),
    ):
        assert main(["plan", scene, *argv]) == 2
        err = capsys.readouterr().err
        assert needle in err and "Traceback" not in err
    assert main(["plan", "/nonexistent.usda"]) == 2


def test_plan_refuses_a_start_that_cannot_be_held(scenes_dir, tmp_path, capsys):
    """sphere_radius with its ball moved onto the start pose's hand: one line naming the obstacle."""
    text = (scenes_dir / "sphere_radius.usda").read_text()
    moved = text.replace("(0.56, 0, 0.62, 1)", "(0.40, 0, 0.49, 1)")
    assert moved != text
    scene = tmp_path / "blocked.usda"
    scene.write_text(moved)
    assert main(["plan", str(scene), "--samples", "16", "--horizon", "4", "--steps", "5"]) == 2
    err = capsys.readouterr().err.strip()
    assert "/World/Obstacles/Sphere" in err and "margin" in err and "holding" in err
    assert len(err.splitlines()) == 1 and "Traceback" not in err


@pytest.mark.parametrize("command", ["plan", "collect"])
def test_a_negative_seed_is_an_argument_error(command, scenes_dir, tmp_path, capsys):
    argv = [command, str(scenes_dir / "sphere_radius.usda"), "--seed", "-1"]
    if command == "collect":
        argv += ["--out", str(tmp_path / "data.npz")]
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "--seed: expected a non-negative integer, got -1" in err and "Traceback" not in err
    assert not (tmp_path / "data.npz").exists()


def test_plan_refuses_a_goal_beyond_the_arms_reach(scenes_dir, tmp_path, capsys):
    text = (scenes_dir / "sphere_radius.usda").read_text().replace("(0.5, 0.2, 0.35)", "(3, 0.2, 0.35)")
    assert "(3, 0.2, 0.35)" in text
    (tmp_path / "far.usda").write_text(text)
    assert (
        main(
            [
                "plan",
                str(tmp_path / "far.usda"),
                "--samples",
                "8",
                "--horizon",
                "2",
                "--out",
                str(tmp_path / "run"),
            ]
        )
        == 2
    )
    err = capsys.readouterr().err.strip()
    assert "beyond its reach" in err and "\n" not in err
    assert not list(tmp_path.glob("run*"))


def test_plan_warns_of_a_goal_within_the_reach_bound_that_no_configuration_reaches(tmp_path, capsys):
    """A Panda goal 1.25 m out: inside RobotDescription.reach (an upper bound, 1.35 m) so not
    refused, but no configuration puts the hand within the goal radius (200,000 random
    configurations come no nearer than 0.2 m, the reference): the warning says the goal is out of
    reach, not that it cannot be certified, and the run still runs and ends short of it."""
    import json

    from scenes.robots import load_robot

    robot = load_robot("panda")
    chain = robot.kinematic_chain()
    goal = np.array([1.15, 0.0, 0.5])
    q = np.random.default_rng(0).uniform(robot.lower, robot.upper, (200_000, robot.nq))
    hand = chain.forward_numpy(q)[:, chain.link_index(robot.end_effector_link), :3, 3]
    assert np.linalg.norm(hand - goal, axis=1).min() > 0.2
    assert np.linalg.norm(goal) - 0.1 < robot.reach()
    text = pathlib.Path("scenes/franka_hearts.usda").read_text().replace("(0.68, 0, 0.32)", "(1.15, 0, 0.5)")
    assert "(1.15, 0, 0.5)" in text
    (tmp_path / "far.usda").write_text(text)
    assert (
        main(
            ["plan", str(tmp_path / "far.usda"), "--samples", "8", "--horizon", "2", "--steps", "2", "--json"]
        )
        == 0
    )
    captured = capsys.readouterr()
    assert "found no configuration of panda" in captured.err and "out of the arm's reach" in captured.err
    assert "could be certified for holding" not in captured.err
    record = json.loads(captured.out.strip().splitlines()[-1])
    assert record["goal_certifiable"] is False and record["success"] is False


def test_a_scene_error_raised_past_the_loader_names_the_scene_file(scenes_dir, tmp_path, capsys):
    """An endless pole without riskmppi:bounds has no contact mesh; meshing (after loading) raised
    a SceneError that named the prim and attribute but not the file."""
    text = (
        (scenes_dir / "sphere_radius.usda")
        .read_text()
        .replace("x**2 + y**2 + z**2 - w**2", "x**2 + y**2 - w**2")
    )
    path = tmp_path / "pole.usda"
    path.write_text(text)
    argv = ["plan", str(path), "--collision", "contact", "--samples", "4", "--horizon", "2", "--steps", "1"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert f"file {path}, prim /World/Obstacles/Sphere, attribute riskmppi:bounds" in err and "\n" not in err


def test_json_mode_sends_what_native_code_prints_to_stderr(capfd):
    """``plan --json``: while the run goes, file descriptor 1 is stderr's, so a kernel's printf
    (Newton's buffer-overflow warnings are Warp printfs) cannot land before the outcome object;
    C's buffered stdout is flushed before fd 1 is put back."""
    import ctypes
    import os

    from planner.commands.plan import _stdout_to_stderr

    libc = ctypes.CDLL(None)
    with _stdout_to_stderr(True):
        os.write(1, b"raw write\n")
        libc.printf(b"C printf, buffered\n")
        print("python print")
    print("{}")
    out, err = capfd.readouterr()
    assert out == "{}\n", out
    assert "raw write" in err and "C printf, buffered" in err and "python print" in err
    with _stdout_to_stderr(False):
        os.write(1, b"kept\n")
    assert capfd.readouterr().out == "kept\n"


def test_an_obstacle_free_scene_gets_a_real_goal_search(tmp_path, capsys):
    """Without obstacles the goal search returned "no IK solution" unsearched: every such scene was
    warned that its goal was out of reach and reported goal_certifiable false, then reached it.
    Now IK runs (every solution is clear): a reachable goal is certifiable and warns of nothing."""
    import json
    import re

    text = pathlib.Path("scenes/sphere_radius.usda").read_text()
    bare = re.sub(r'    def Scope "Obstacles".*?\n    }\n', "", text, flags=re.S)
    assert "Obstacles" not in bare
    (tmp_path / "bare.usda").write_text(bare)
    argv = ["plan", str(tmp_path / "bare.usda"), "--samples", "8", "--horizon", "2", "--steps", "2", "--json"]
    assert main(argv) == 0
    captured = capsys.readouterr()
    assert "WARNING" not in captured.err, captured.err
    assert json.loads(captured.out.strip().splitlines()[-1])["goal_certifiable"] is True

"""``riskmppi scene`` and ``riskmppi risk``: output, the stable JSON shape, and clean errors."""

import json
import subprocess
import sys

import numpy as np
import pytest

import scenes
from planner.cli import main


def test_scene_summary(scenes_dir, capsys):
    assert main(["scene", str(scenes_dir / "franka_hearts.usda")]) == 0
    out = capsys.readouterr().out
    for text in (
        "robot: panda",
        "Delta: 0.3",
        "/World/Obstacles/Heart1",
        "uniform(-0.1, 0.1)",
        "normal(0.05, 0.01)",
    ):
        assert text in out


def test_the_command_list_and_a_scene_summary_load_neither_torch_nor_the_other_commands(scenes_dir):
    """``riskmppi --help`` builds no command's options and ``riskmppi scene`` only its own (nor
    does ``certify`` load torch: it needs the loop's probe points, not the loop), and a
    URDF is read with pytorch-kinematics' parser without pytorch-kinematics (its package imports
    torch): neither loads torch. The URDF read that way gives the same chain as the package's."""
    code = (
        "import sys, json; from planner.cli import main\n"
        "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
        "assert 'torch' not in sys.modules, 'torch imported by --help'\n"
        f"assert main(['scene', {str(scenes_dir / 'franka_hearts.usda')!r}]) == 0\n"
        "assert 'torch' not in sys.modules and 'pytorch_kinematics' not in sys.modules, 'torch imported by scene'\n"
        f"assert main(['certify', {str(scenes_dir / 'sphere_radius.usda')!r}, '--ellipsoid', '0.5,0.5,1,0.05,0.05,0.05']) == 0\n"
        "assert 'torch' not in sys.modules, 'torch imported by certify'\n"
        "from scenes.robots import load_robot\n"
        "print(json.dumps(load_robot('panda').kinematic_chain().segment_origin.tolist()))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "robot: panda" in done.stdout and "usage: riskmppi" in done.stdout
    import pytorch_kinematics  # noqa: F401 (here the package's own parser reads the URDF)

    from scenes.robots import load_robot

    private = np.array(json.loads(done.stdout.strip().splitlines()[-1]))
    np.testing.assert_array_equal(private, load_robot("panda").kinematic_chain().segment_origin)


def test_risk_json_is_one_object_matching_the_reference(scenes_dir, capsys):
    path = scenes_dir / "franka_hearts.usda"
    points = ["0.5,0,0.45", "0.5,0.36,0.45", "0.5,0.12,0.45"]
    assert main(["risk", str(path), *points, "--json", "--risk", "0.25"]) == 0
    out = capsys.readouterr().out
    data = json.loads(out)  # exactly one JSON document on stdout
    assert set(data) == {"delta", "obstacles", "points", "risk", "max_risk", "safe"}
    assert data["delta"] == 0.25
    assert data["obstacles"] == ["/World/Obstacles/Heart1", "/World/Obstacles/Heart2"]
    scene = scenes.load(path)
    pts = np.array(data["points"])
    np.testing.assert_allclose(data["risk"], scene.risk(pts), rtol=1e-9)
    np.testing.assert_allclose(data["max_risk"], scene.risk(pts).max(axis=1), rtol=1e-9)
    assert data["safe"] == scene.safe(pts, 0.25).tolist()
    assert data["safe"][1] is False  # the centre of Heart1


@pytest.mark.parametrize(
    "argv,fragment",
    [
        (["risk", "{scene}", "1,2"], "expected X,Y,Z"),
        (["risk", "{scene}", "1,2,nan"], "finite"),
        (["risk", "{scene}", "a,b,c"], "expected X,Y,Z"),
        (["risk", "{scene}", "1,2,3", "--risk", "1.5"], "--risk must lie in (0, 1)"),
        (["risk", "{scene}", "1,2,3", "--risk", "0"], "--risk must lie in (0, 1)"),
        (["risk", "missing.usda", "1,2,3"], "no such file"),
        (["scene", "missing.usda"], "no such file"),
        (["risk", "{scene}", "1,2,3", "--device", "tpu"], "expected cpu, cuda"),
    ],
)
def test_bad_input_gives_one_line_error(argv, fragment, scenes_dir, capsys):
    argv = [a.replace("{scene}", str(scenes_dir / "sphere_radius.usda")) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert fragment in err and "Traceback" not in err


def test_console_script_runs_without_traceback(tmp_path):
    bad = tmp_path / "bad.usda"
    bad.write_text("not usd at all")
    proc = subprocess.run(
        [sys.executable, "-m", "planner.cli", "scene", str(bad)], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 2
    assert "not a valid USD file" in proc.stderr and "Traceback" not in proc.stderr


def test_an_obstacle_beyond_the_certifiers_degree_is_named_before_planning(scenes_dir, tmp_path, capsys):
    """A degree-10 ball: q has degree 20, which neither the bound stage (16) nor the pose SOS
    program (Gram <= 120: degree 14) takes, so nothing could be certified against it, even far
    away. ``certify`` finds that out (undecided 2 m away, where its risk is ~1e-29), and ``scene``,
    ``certify`` and ``plan`` name the obstacle and the degree before any planning; the same ball
    written with degree 2 certifies there."""
    from planner.safety.certify import beyond_the_stages

    text = (scenes_dir / "sphere_radius.usda").read_text()
    assert '"x**2 + y**2 + z**2 - w**2"' in text
    high = tmp_path / "ball10.usda"
    high.write_text(text.replace('"x**2 + y**2 + z**2 - w**2"', '"(x**2 + y**2 + z**2)**5 - w**10"'))
    assert beyond_the_stages(scenes.load(scenes_dir / "sphere_radius.usda").obstacles) == []
    (line,) = beyond_the_stages(scenes.load(high).obstacles)
    assert "degree 10 in x, y, z" in line and "q has degree 20" in line
    far = ["--ellipsoid", "2.5,0,0.5,0.05,0.05,0.05", "--json"]
    capsys.readouterr()
    assert main(["certify", str(high), *far]) == 0
    out = capsys.readouterr()
    assert not json.loads(out.out)["ellipsoids"][0]["certified"] and "q has degree 20" in out.err
    assert main(["certify", str(scenes_dir / "sphere_radius.usda"), *far]) == 0
    assert json.loads(capsys.readouterr().out)["ellipsoids"][0]["certified"]
    assert main(["scene", str(high)]) == 0
    assert "PROBLEM: obstacle /World/Obstacles/" in capsys.readouterr().out
    assert main(["plan", str(high), "--samples", "8", "--steps", "2", "--json"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "q has degree 20, above what the certifier proves" in err


def test_scene_flags_a_goal_beyond_the_arms_reach(scenes_dir, tmp_path, capsys):
    """``scene`` says what ``plan`` would refuse: a goal sphere 3 m out, past the Panda's reach bound."""
    text = (scenes_dir / "sphere_radius.usda").read_text()
    assert "double3 xformOp:translate = (0.5, 0.2, 0.35)" in text
    far = tmp_path / "far_goal.usda"
    far.write_text(text.replace("double3 xformOp:translate = (0.5, 0.2, 0.35)", "double3 xformOp:translate = (3, 0, 0.35)"))
    assert main(["scene", str(scenes_dir / "sphere_radius.usda")]) == 0
    assert "PROBLEM" not in capsys.readouterr().out
    assert main(["scene", str(far)]) == 0
    assert "PROBLEM: goal (3, 0, 0.35) is 3.02 m from the base of panda, beyond its reach" in capsys.readouterr().out
    assert main(["plan", str(far), "--samples", "8", "--steps", "2"]) == 2
    assert "beyond its reach" in capsys.readouterr().err

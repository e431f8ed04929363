"""``riskmppi scene``, ``risk``, ``certify`` and ``plan`` as a new user meets them: an empty scene,
a goal inside an obstacle, what the scene summary shows (QA defects, issue list of helper C).

References: the NumPy ``Scene.risk`` (not the Warp field the commands use), Monte Carlo over the
obstacle parameters, and the analytic sphere of ``sphere_radius.usda``.
"""

from __future__ import annotations

import json

import numpy as np

import scenes
from planner.cli import main
from scenes.shipped import PANDA_READY
from tests.conftest import SCENES


def _empty_scene(tmp_path) -> str:
    path = tmp_path / "empty.usda"
    scenes.save(scenes.Scene("panda", PANDA_READY, 0.1, [0.5, 0.2, 0.35], 0.1), path)
    return str(path)


def test_empty_scene_risk_and_certify_agree(tmp_path, capsys):
    path = _empty_scene(tmp_path)
    points = ["0.5,0,0.5", "0,0,0"]
    assert main(["risk", path, *points, "--json"]) == 0
    risk = json.loads(capsys.readouterr().out)
    assert risk["obstacles"] == [] and risk["max_risk"] == [0.0, 0.0] and risk["safe"] == [True, True]
    assert scenes.load(path).safe(np.zeros((2, 3))).all()  # the NumPy reference agrees
    argv = ["certify", path, "--ellipsoid", "0.5,0,0.5,0.1,0.1,0.1", "--ellipsoid", "0,0,0,1,1,1"]
    assert main([*argv, "--json"]) == 0
    cert = json.loads(capsys.readouterr().out)
    assert [e["certified"] for e in cert["ellipsoids"]] == [True, True]
    assert all(e["obstacles"] == [] for e in cert["ellipsoids"])
    assert main([*argv, "--swept", "0.6,0,0.5,0.1,0.1,0.1", "--swept", "1,0,0,1,1,1", "--json"]) == 0
    assert all(e["certified"] for e in json.loads(capsys.readouterr().out)["ellipsoids"])
    # the text forms say so in words
    assert main(["risk", path, *points]) == 0
    assert "no obstacles: risk 0" in capsys.readouterr().out
    assert main(argv) == 0
    assert "no obstacles: every ellipsoid is certified" in capsys.readouterr().out


def _sphere_scene_with_goal(tmp_path, goal) -> str:
    scene = scenes.load(str(SCENES / "sphere_radius.usda"))
    scene.goal_position = np.asarray(goal, dtype=np.float64)
    path = tmp_path / "goal.usda"
    scenes.save(scene, path)
    return str(path)


def _sphere_contour_radius(delta: float) -> float:
    """Analytic Delta contour of x^2 + y^2 + z^2 - w^2, w ~ uniform(0.1, 0.12): risk > Delta
    where P2^2 < V (1 - Delta) / Delta, P2 = |p|^2 - E[w^2], V = Var(w^2)."""
    a, b = 0.1, 0.12
    m2 = (b**3 - a**3) / (3 * (b - a))
    m4 = (b**5 - a**5) / (5 * (b - a))
    return float(np.sqrt(m2 + np.sqrt((m4 - m2**2) * (1 - delta) / delta)))


def test_plan_refuses_a_goal_inside_an_obstacle(tmp_path, capsys):
    centre = np.array([0.56, 0.0, 0.62])  # the sphere of sphere_radius.usda
    edge = _sphere_contour_radius(0.1)
    # inside the mean obstacle (Monte Carlo: always hit), and outside it but inside the Delta
    # contour (never hit, yet no certificate can end there: the bound exceeds Delta)
    for goal, needle in ((centre, "risk 1 >"), (centre + [0.5 * (0.12 + edge), 0, 0], "risk 0.")):
        path = _sphere_scene_with_goal(tmp_path, goal)
        scene = scenes.load(path)
        assert scene.goal_risk()[0] > scene.delta
        assert main(["plan", path, "--samples", "8", "--horizon", "4", "--steps", "2", "--json"]) == 2
        captured = capsys.readouterr()
        lines = captured.err.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in captured.err and captured.out == ""
        assert "/World/Obstacles/Sphere" in lines[0] and needle in lines[0] and "Delta = 0.1" in lines[0]
        # riskmppi scene reports the same problem
        assert main(["scene", path]) == 0
        assert "PROBLEM: goal" in capsys.readouterr().out
    # the last goal's risk (0.15) is below a Delta given on the command line: plan runs
    small = ["--samples", "8", "--horizon", "4", "--steps", "2", "--json"]
    assert main(["plan", path, "--risk", "0.2", *small]) == 0
    assert json.loads(capsys.readouterr().out)["risk"]["delta"] == 0.2
    hits = scene.obstacles[0].collision_frequency(centre[None], np.random.default_rng(0), 1000)
    assert hits[0] == 1.0
    # a goal just outside the contour is not refused by the check
    assert scenes.load(_sphere_scene_with_goal(tmp_path, centre + [edge + 0.01, 0, 0])).goal_blocked() is None


def test_scene_summary_shows_what_a_user_needs(capsys):
    assert main(["scene", str(SCENES / "sphere_radius.usda")]) == 0
    out = capsys.readouterr().out
    for text in (
        "robot: panda (7 planned joints, end effector",
        "goal: (0.5, 0.2, 0.35) m, radius 0.1 m",
        "risk at the goal:",
        "risk tolerance Delta: 0.1",
        "type: polynomial of degree 2 in x, y, z (local) with 1 uncertain parameter(s)",
        "w ~ uniform(0.1, 0.12)   (mean 0.11, std 0.005774)",  # std = 0.02 / sqrt(12)
        "origin (world) = (0.56, 0, 0.62) m",
    ):
        assert text in out, text
    # the contour's world box against the analytic contour radius, to within the grid's cells
    line = next(t for t in out.splitlines() if "contour, world box" in t)
    values = [
        float(v)
        for part in line.split("box:")[1].replace("m", "").split(",")
        for v in part.split()[1].split("..")
    ]
    lo, hi = np.array(values[0::2]), np.array(values[1::2])
    radius = _sphere_contour_radius(0.1)
    centre = np.array([0.56, 0.0, 0.62])
    assert np.all(hi - centre >= radius - 1e-3) and np.all(centre - lo >= radius - 1e-3)
    assert np.all(hi - centre <= radius + 0.04) and np.all(centre - lo <= radius + 0.04)
    # the goal's risk against the analytic Cantelli bound V / (V + P2^2) (printed to 3 digits)
    risk = float(next(t for t in out.splitlines() if "risk at the goal" in t).split(":")[1])
    m2, m4 = (0.12**3 - 0.1**3) / 0.06, (0.12**5 - 0.1**5) / 0.1
    p2 = float(np.sum((np.array([0.5, 0.2, 0.35]) - centre) ** 2)) - m2
    assert abs(risk - (m4 - m2**2) / (m4 - m2**2 + p2**2)) <= 5e-3 * risk


def test_fit_warns_when_the_scan_sits_on_the_goal(tmp_path, capsys, monkeypatch):
    from tests import scan_meshes

    monkeypatch.setattr(scan_meshes, "CENTRE", np.array([0.5, 0.2, 0.35]))  # fit's default goal
    scan = tmp_path / "ongoal.obj"
    scan_meshes.write(scan, *scan_meshes.bumpy_sphere(radius=0.05, bump=0.005))
    out = tmp_path / "g.usda"
    argv = ["fit", str(scan), "--out", str(out), "--max-parts", "1"]
    assert main([*argv, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert "/World/Obstacles/Scan" in doc["goal_problem"] and "risk 1 >" in doc["goal_problem"]
    assert any(doc["goal_problem"] in w for w in doc["warnings"]) and doc["start_problem"] is None
    assert main(argv) == 0
    assert "warning:" in capsys.readouterr().err
    # and plan refuses the scene it wrote, with the same line
    assert main(["plan", str(out), "--samples", "8", "--horizon", "4", "--steps", "2"]) == 2
    assert doc["goal_problem"] in capsys.readouterr().err
    # a scan away from the goal: no problem
    monkeypatch.setattr(scan_meshes, "CENTRE", np.array([0.5, -0.3, 0.6]))
    scan_meshes.write(scan, *scan_meshes.bumpy_sphere(radius=0.05, bump=0.005))
    assert main([*argv, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["goal_problem"] is None


def test_fit_warns_when_the_scan_covers_the_arm_at_its_start(tmp_path, capsys, monkeypatch):
    """A scan around the Panda's hand at the ready pose (fit's default start): the report's
    ``start_problem`` says so, in ``warnings`` and on stderr with --json too, and plan refuses
    the scene it wrote (the start cannot be certified for holding)."""
    from tests import scan_meshes

    monkeypatch.setattr(scan_meshes, "CENTRE", np.array([0.31, 0.0, 0.49]))  # the ready pose's hand
    scan = tmp_path / "onhand.obj"
    scan_meshes.write(scan, *scan_meshes.bumpy_sphere(radius=0.05, bump=0.005))
    out = tmp_path / "s.usda"
    assert main(["fit", str(scan), "--out", str(out), "--max-parts", "1", "--json"]) == 0
    captured = capsys.readouterr()
    doc = json.loads(captured.out)
    assert "covers the robot at its start" in doc["start_problem"] and doc["goal_problem"] is None
    assert doc["start_problem"] in captured.err and any(doc["start_problem"] in w for w in doc["warnings"])
    assert main(["plan", str(out), "--samples", "8", "--horizon", "4", "--steps", "2"]) == 2
    err = capsys.readouterr().err
    # the hand deep inside: the risk it meets, not a margin in q units that reads like a near miss
    assert "the start cannot be certified for holding" in err and "is unsafe (risk up to 1 > Delta_o" in err, err
    # 19 cm ahead of the hand: no link reaches into the contour, but plan's hold ellipsoids (the
    # links swollen by the motion noise) do: fit said nothing, and plan refused
    monkeypatch.setattr(scan_meshes, "CENTRE", np.array([0.50, 0.0, 0.49]))
    scan_meshes.write(scan, *scan_meshes.bumpy_sphere(radius=0.05, bump=0.005))
    assert main(["fit", str(scan), "--out", str(out), "--max-parts", "1", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert "within 10 cm of a fitted obstacle's Delta = 0.1 contour" in doc["start_problem"]
    assert main(["plan", str(out), "--samples", "8", "--horizon", "4", "--steps", "2"]) == 2
    assert "the start cannot be certified for holding" in capsys.readouterr().err


def test_fit_reads_units_and_places_the_scan(tmp_path, capsys, monkeypatch):
    from tests import scan_meshes

    monkeypatch.setattr(scan_meshes, "CENTRE", np.zeros(3))  # a scan made in its own frame
    vertices, faces = scan_meshes.bumpy_sphere()
    metres, millimetres = tmp_path / "m.obj", tmp_path / "mm.obj"
    scan_meshes.write(metres, vertices, faces)
    scan_meshes.write(millimetres, vertices * 1000.0, faces)
    out = tmp_path / "s.usda"
    # a millimetre file read as metres is a 224 m object: refused with the hint
    assert main(["fit", str(millimetres), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "spans 224 m" in err and "--units mm" in err and len(err.strip().splitlines()) == 1
    offset = np.array([0.55, -0.3, 0.6])
    common = ["--max-parts", "1", "--translate", ",".join(map(str, offset)), "--json"]
    obstacles = []
    for path, units in ((metres, "m"), (millimetres, "mm")):
        assert main(["fit", str(path), "--out", str(out), "--units", units, *common]) == 0
        capsys.readouterr()
        obstacles.append(scenes.load(out).obstacles[0])
    for ob in obstacles:
        # the scan's vertices, moved by the offset, are where the written obstacle holds them
        np.testing.assert_allclose(ob.mesh[0].mean(0), vertices.mean(0) + offset, atol=1e-9)
        assert ob.risk(vertices + offset).min() >= 1.0 - 1e-12
    np.testing.assert_allclose(obstacles[0].local_to_world, obstacles[1].local_to_world, atol=1e-9)
    assert main(["fit", str(metres), "--out", str(out), "--translate", "1,2"]) == 2
    assert "--translate" in capsys.readouterr().err

    # the same scan as a graphics tool writes it: y up and in decimetres (no unit the file says);
    # --scale 0.1 --up y puts every vertex where the metre file's is, so a wrong turn (or none)
    # moves the bumps, which an elementwise check sees
    turn = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])  # z up -> y up
    graphics = tmp_path / "yup.obj"
    scan_meshes.write(graphics, 10.0 * vertices @ turn.T, faces)
    assert main(["fit", str(graphics), "--out", str(out), "--scale", "0.1", "--up", "y", *common]) == 0
    capsys.readouterr()
    ob = scenes.load(out).obstacles[0]
    np.testing.assert_allclose(ob.mesh[0], vertices + offset, atol=1e-9)
    assert ob.risk(vertices + offset).min() >= 1.0 - 1e-12
    for bad in ("0", "-2", "nan", "inf"):
        assert main(["fit", str(metres), "--out", str(out), "--scale", bad]) == 2
        err = capsys.readouterr().err
        assert f"--scale {float(bad)}" in err and "Traceback" not in err, err

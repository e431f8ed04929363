"""``riskmppi fit``: scanned meshes -> uncertain polynomial obstacles that contain the scan.

References are independent of the fit: fresh surface samples (another seed) evaluated on the
polynomial parsed back from the written scene, the risk command's Warp field, Monte Carlo over
the parameters, and a closed-loop plan whose audit counts collisions.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

import scenes
from planner.cli import main
from scenes.bernstein import surface_upper_bound
from scenes.fitting import FIT_METHODS, FitConfig, fit_scan
from scenes.polynomial import parse_polynomial
from scenes.scan import Scan, read_scan, scan_pieces
from scenes.shipped import PANDA_READY
from tests import scan_meshes

FAST = dict(surface_samples=1200, grid_cells=28, max_parts=1)


def _fresh_surface(vertices, faces, count=6000, seed=99):
    points, _ = Scan(vertices, faces, closed=False).sample_surface(count, np.random.default_rng(seed))
    return np.concatenate([points, vertices])


def _mean_values(obstacles, points):
    """(n, k) P2 of each obstacle at world points, from the polynomial text as written."""
    return np.stack([ob.mean_polynomial(ob.to_local(points)) for ob in obstacles], -1)


@pytest.mark.parametrize("shape", sorted(scan_meshes.SCANS))
def test_mean_obstacle_contains_fresh_surface_samples(shape, tmp_path):
    vertices, faces = scan_meshes.SCANS[shape]()
    path = tmp_path / f"{shape}.ply"
    scan_meshes.write(path, vertices, faces)
    fit = fit_scan(read_scan(path), FitConfig(**FAST))
    out = tmp_path / "scene.usda"
    scene = scenes.Scene("panda", PANDA_READY, 0.1, [0.5, 0.2, 0.35], 0.1, obstacles=fit.obstacles)
    scenes.save(scene, out)
    written = scenes.load(out).obstacles  # the text as the planner reads it
    values = _mean_values(written, _fresh_surface(vertices, faces))
    # every fresh surface point lies in the mean obstacle, with the certified margin
    margin = min(p["certified_margin"] for p in fit.report["parts"])
    assert values.min(axis=1).max() <= -0.99 * margin
    part = fit.report["parts"][0]
    assert part["method"] in FIT_METHODS and set(part["compared"]) | {"box"} == set(FIT_METHODS)
    assert part["hausdorff_m"] < 0.08 and part["margin_m"] > 0
    if shape != "open_patch":
        assert fit.report["closed"] and 1.0 < part["volume_ratio"] < 3.0
    # the scan travels with the obstacle (contacts, viewer)
    assert written[0].mesh is not None and len(written[0].mesh[1]) == len(faces)
    # coefficients stay well conditioned in the normalised frame
    assert part["coefficient_max_abs"] < 1e4, part["coefficient_max_abs"]


def test_bernstein_bound_is_an_upper_bound_and_tight(rng):
    poly = parse_polynomial("x**4 - 3*x*y*z + y**2 - z**3 + 0.5*x", ("x", "y", "z"))
    triangles = rng.uniform(-1, 1, (40, 3, 3))
    bound, sampled = surface_upper_bound(poly, triangles)
    a, b = rng.random((2, 200000))
    flip = a + b > 1
    a, b = np.where(flip, 1 - a, a), np.where(flip, 1 - b, b)
    k = rng.integers(0, 40, 200000)
    t = triangles[k]
    pts = t[:, 0] + a[:, None] * (t[:, 1] - t[:, 0]) + b[:, None] * (t[:, 2] - t[:, 0])
    brute = poly(pts).max()
    best = max(sampled, brute)  # both are values taken on the triangles
    assert best <= bound and bound - best < 0.05 * (1 + abs(best))


def _fit_one_part(tmp_path, capsys, name: str, vertices, faces):
    """``riskmppi fit NAME.obj --out NAME.usda --max-parts 1 --json`` on a written scan: the scene
    path and the JSON report."""
    scan, out = tmp_path / f"{name}.obj", tmp_path / f"{name}.usda"
    scan_meshes.write(scan, vertices, faces)
    assert main(["fit", str(scan), "--out", str(out), "--max-parts", "1", "--json"]) == 0
    return out, json.loads(capsys.readouterr().out)


def test_risk_command_above_delta_on_the_surface_and_safe_far_away(tmp_path, capsys):
    vertices, faces = scan_meshes.noisy_capsule()
    out, report = _fit_one_part(tmp_path, capsys, "capsule", vertices, faces)
    assert (
        report["obstacles"] == ["/World/Obstacles/Scan"]
        and report["parts"][0]["margin_proven_on"] == "every triangle"
    )
    surface = _fresh_surface(vertices, faces, count=40)[:40]
    far = [[0.55, 0.6, 0.45], [0.0, 0.0, 1.2]]
    points = [",".join(repr(float(v)) for v in p) for p in [*surface, *far]]
    assert main(["risk", str(out), *points, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    risk = np.array(doc["risk"])[:, 0]
    assert np.all(risk[:40] > doc["delta"]) and not any(doc["safe"][:40])
    assert all(doc["safe"][40:])
    # the report's Delta contour box holds the scan, and the risk is below Delta just outside it
    lo, hi = (np.array(v) for v in report["parts"][0]["contour_box_m"])
    assert np.all(lo <= vertices.min(0)) and np.all(hi >= vertices.max(0)) and report["parts"][0]["flat_slab_m"] == 0
    outside = np.array([[x, y, z] for x in (lo[0] - 0.01, hi[0] + 0.01) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    assert np.max(scenes.load(out).obstacles[0].risk(outside)) <= doc["delta"]
    # Monte Carlo over the pose and level parameters: the surface is hit far more than Delta
    ob = scenes.load(out).obstacles[0]
    hits = ob.collision_frequency(surface[:10], np.random.default_rng(3), 4000)
    assert hits.min() > doc["delta"]


@pytest.mark.slow
def test_split_into_several_obstacles(tmp_path, capsys):
    vertices, faces = scan_meshes.box_with_hole()
    scan = tmp_path / "frame.stl"
    scan_meshes.write(scan, vertices, faces)
    out = tmp_path / "frame.usda"
    # a frame splits into its four bars (docs/benchmarks.md, "Scan fitting"); since the fits see the
    # solid, two or three L/U-shaped parts no longer beat the single fit
    rc = main(["fit", str(scan), "--out", str(out), "--name", "Frame", "--max-parts", "4", "--json"])
    assert rc == 0
    report = json.loads(capsys.readouterr().out)
    worst = {t["parts"]: t["hausdorff_m"] for t in report["tried"]}
    assert report["split"] and len(report["obstacles"]) > 1
    assert worst[len(report["obstacles"])] < worst[1]
    written = scenes.load(out).obstacles
    assert [ob.name for ob in written] == report["obstacles"]
    assert _mean_values(written, _fresh_surface(vertices, faces)).min(axis=1).max() < 0
    assert sum(len(ob.mesh[1]) for ob in written) == len(faces)


def test_point_cloud_and_usd_mesh_inputs(tmp_path):
    vertices, faces = scan_meshes.bumpy_sphere()
    cloud = tmp_path / "cloud.ply"
    scan_meshes.write(cloud, vertices, None)
    fit = fit_scan(read_scan(cloud), FitConfig(**FAST, method="christoffel"))
    assert fit.report["parts"][0]["margin_proven_on"] == "every point"
    assert _mean_values(fit.obstacles, vertices).max() < 0

    from pxr import Gf, Usd, UsdGeom, Vt

    usd = tmp_path / "scan.usda"
    stage = Usd.Stage.CreateNew(str(usd))
    mesh = UsdGeom.Mesh.Define(stage, "/Scan/Mesh")
    mesh.AddTranslateOp().Set(Gf.Vec3d(0.1, 0.0, 0.0))
    mesh.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, v)) for v in vertices]))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray([3] * len(faces)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray(faces.reshape(-1).tolist()))
    stage.GetRootLayer().Save()
    scan = read_scan(usd)
    assert scan.closed and np.allclose(scan.vertices, vertices.astype(np.float32) + [0.1, 0, 0], atol=1e-6)
    fit = fit_scan(scan, FitConfig(**FAST, method="gradient-one"))
    assert fit.report["parts"][0]["method"] == "gradient-one"
    assert _mean_values(fit.obstacles, scan.vertices).max() < 0


def test_bad_files_are_refused_with_one_clear_line(tmp_path, capsys):
    out = str(tmp_path / "out.usda")
    empty = tmp_path / "empty.ply"
    empty.write_bytes(b"")
    corrupt = tmp_path / "corrupt.stl"
    corrupt.write_bytes(b"solid \x00\x01\x02 not really" * 5)
    garbage = tmp_path / "garbage.obj"
    garbage.write_text("v 1 2\nf 1 2 3\nthis is not an obj\n")
    nonfinite = tmp_path / "nan.obj"
    nonfinite.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv nan 0 1\nf 1 2 3\nf 1 2 4\n")
    far = tmp_path / "far.obj"
    far.write_text("v 0 0 0\nv 1e6 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\n")
    huge = tmp_path / "huge.ply"
    with open(huge, "wb") as f:  # sparse: refused by its size before anything is read
        f.truncate(600 * 2**20)
    text = tmp_path / "scan.las"
    text.write_text("1 2 3\n")
    bad_row = tmp_path / "bad_row.xyz"
    bad_row.write_text("x y z\n0 0 0\n1 0 0\n0 1 oops\n")
    binary = tmp_path / "binary.pts"
    binary.write_bytes(b"\xff\xfe\x00\x01" * 20)
    nan_cloud = tmp_path / "nan_cloud.csv"
    nan_cloud.write_text("0,0,0\n1,0,0\n0,1,0\n0,0,1\nnan,nan,nan\n")
    not_ply = tmp_path / "not.ply"
    not_ply.write_text("garbage not a ply\n")
    bad_ply = tmp_path / "bad.ply"  # a header of x alone, rows of two values
    bad_ply.write_text("ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nend_header\n1 2\n")
    cases = [
        (not_ply, "not a PLY file: its first line must be 'ply'"),
        (bad_ply, "cannot read as a .ply mesh or point cloud: corrupt?"),
        (empty, "empty"),
        (corrupt, "no geometry"),
        (garbage, "cannot read"),
        (nonfinite, "not finite"),
        (far, "metres"),
        (huge, "MiB"),
        (text, "unknown scan format"),
        (bad_row, "line 4: expected x y z numbers first, got '0 1 oops'"),
        (binary, "not a text point cloud"),
        (nan_cloud, "1 of 5 vertices are not finite (NaN or inf) (riskmppi fit --drop-nan drops them)"),
        (tmp_path / "missing.obj", "no such file"),
        (tmp_path, "directory"),
    ]
    for path, needle in cases:
        assert main(["fit", str(path), "--out", out]) == 2, path
        err = capsys.readouterr().err
        lines = err.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0] and str(path) in lines[0], err
        assert "Traceback" not in err
    assert not os.path.exists(out)
    ok = tmp_path / "ok.obj"
    scan_meshes.write(ok, *scan_meshes.bumpy_sphere())
    for argv, needle in (
        (["--degree", "9"], "--degree: degree"),
        (["--degree", "1"], "--degree: degree"),
        (["--pose-std", "-1"], "--pose-std: pose std"),
        (["--max-parts", "0"], "--max-parts: max parts"),
        (["--name", "two words"], "--name"),
        (["--into", str(tmp_path / "nope.usda")], "no such file"),
        (
            [
                "--into",
                os.path.join(os.path.dirname(scenes.__file__), "franka_hearts.usda"),
                "--name",
                "Heart1",
            ],
            "already has",
        ),
    ):
        assert main(["fit", str(ok), "--out", out, *argv]) == 2
        err = capsys.readouterr().err
        assert needle in err and len(err.strip().splitlines()) == 1
    assert main(["fit", str(ok), "--out", str(tmp_path / "out.txt")]) == 2
    assert "--out" in capsys.readouterr().err
    # the library call refuses what the command line cannot pass
    for kwargs, needle in (
        ({"up": "x"}, "up must be one of z, y"),
        ({"scale": "big"}, "scale must be a number"),
        ({"scale": 0.0}, "scale must be a finite number > 0"),
        ({"scale": float("nan")}, "scale must be a finite number > 0"),
    ):
        with pytest.raises(scenes.SceneError, match=needle):
            read_scan(ok, **kwargs)


def test_plan_around_a_fitted_obstacle_on_the_cpu(tmp_path, capsys, monkeypatch):
    # a capsule scanned where the sphere of sphere_radius.usda sits, added into that scene
    monkeypatch.setattr(scan_meshes, "CENTRE", np.array([0.6, 0.0, 0.62]))
    vertices, faces = scan_meshes.noisy_capsule(length=0.08, radius=0.04)
    scan = tmp_path / "capsule.glb"
    scan_meshes.write(scan, vertices, faces)
    base = tmp_path / "base.usda"
    template = scenes.load(os.path.join(os.path.dirname(scenes.__file__), "sphere_radius.usda"))
    template.obstacles = []
    scenes.save(template, base)
    out = tmp_path / "scene.usda"
    assert (
        main(
            [
                "fit",
                str(scan),
                "--into",
                str(base),
                "--out",
                str(out),
                "--pose-std",
                "0.002",
                "--max-parts",
                "1",
            ]
        )
        == 0
    )
    capsys.readouterr()
    assert main(["scene", str(out)]) == 0 and "/World/Obstacles/Scan" in capsys.readouterr().out
    rc = main(["plan", str(out), "--samples", "32", "--horizon", "8", "--steps", "60", "--json"])
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["success"] and doc["uncertified_commands"] == 0 and doc["certified_steps"] == doc["steps"]
    assert doc["audit"]["collision_frequency"] <= doc["risk"]["delta"]


def _capsule_scene(tmp_path, monkeypatch) -> str:
    monkeypatch.setattr(scan_meshes, "CENTRE", np.array([0.6, 0.0, 0.62]))
    scan = tmp_path / "capsule.off"
    scan_meshes.write(scan, *scan_meshes.noisy_capsule(length=0.08, radius=0.04))
    out = tmp_path / "capsule.usda"
    assert main(["fit", str(scan), "--out", str(out), "--pose-std", "0.002", "--max-parts", "1"]) == 0
    return str(out)


def test_viewer_geometry_and_certificate_of_a_fitted_obstacle(tmp_path, monkeypatch, capsys):
    from planner.viewer.geometry import mean_surface_mesh
    from scenes.meshing import risk_contour_mesh

    scene = scenes.load(_capsule_scene(tmp_path, monkeypatch))
    ob = scene.obstacles[0]
    scan_vertices = ob.mesh[0]
    # mean surface and risk contour enclose the scan: every scan vertex is nearer the centre
    # than the farthest point of either surface in its direction (both are closed around it)
    mean = mean_surface_mesh(ob, scene.delta, 24)
    contour = risk_contour_mesh(ob, scene.delta, 24)
    for vertices, faces in (mean, contour):
        assert len(faces) > 100
        reach = np.linalg.norm(vertices - ob.local_to_world[:3, 3], axis=1).max()
        assert np.linalg.norm(scan_vertices - ob.local_to_world[:3, 3], axis=1).max() < reach
    assert np.ptp(contour[0], axis=0).min() > np.ptp(mean[0], axis=0).min()  # the contour lies outside

    # certify: a ball beside the capsule is certified, one at its centre is not; Monte Carlo over
    # the parameters agrees at points of the certified ball
    capsys.readouterr()
    path = scene.path
    args = [
        "certify",
        path,
        "--ellipsoid",
        "0.6,0.15,0.62,0.03,0.03,0.03",
        "--ellipsoid",
        "0.6,0,0.62,0.02,0.02,0.02",
    ]
    assert main([*args, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert [e["certified"] for e in doc["ellipsoids"]] == [True, False]
    rng = np.random.default_rng(5)
    ball = rng.standard_normal((200, 3))
    ball = 0.03 * ball / np.linalg.norm(ball, axis=1, keepdims=True) * rng.random((200, 1)) ** (1 / 3)
    hits = ob.collision_frequency(ball + [0.6, 0.15, 0.62], rng, 4000)
    assert hits.max() <= doc["delta"]


@pytest.mark.slow
def test_contact_cost_plans_against_the_scan_mesh(tmp_path, monkeypatch, capsys):
    out = _capsule_scene(tmp_path, monkeypatch)
    capsys.readouterr()
    argv = [
        "plan",
        out,
        "--collision",
        "contact",
        "--samples",
        "8",
        "--horizon",
        "4",
        "--steps",
        "3",
        "--json",
    ]
    assert main(argv) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["collision"] == "contact" and doc["uncertified_commands"] == 0


def test_written_bounds_hold_the_scene_delta_contour(tmp_path, capsys):
    """The fit's box (where its over-approximation was measured) is too small for the Delta
    contour of an open patch; the written ``riskmppi:bounds`` are grown until the risk on their
    faces is at most Delta (checked at random points of each face), so meshes are not cut."""
    vertices, faces = scan_meshes.open_patch()
    out, report = _fit_one_part(tmp_path, capsys, "patch", vertices, faces)
    assert report["parts"][0]["bounds_widened_to_contour"] is True
    scene = scenes.load(out)
    (ob,) = scene.obstacles
    lo, hi = (np.asarray(b, dtype=np.float64) for b in ob.bounds)
    rng = np.random.default_rng(5)
    worst = 0.0
    for axis in range(3):  # 20,000 random points on each face (the fit's check uses a grid)
        for side in (lo[axis], hi[axis]):
            face = lo + rng.random((20000, 3)) * (hi - lo)
            face[:, axis] = side
            worst = max(worst, float(ob.risk_local(face).max()))
    assert worst <= scene.delta, worst
    # the scan itself lies well inside them
    local = ob.to_local(vertices)
    assert np.all(local > lo) and np.all(local < hi)


# ----------------------------------------------------------------------------- separate pieces
PIECE_CENTRES = np.array([[0.55, 0.15, 0.45], [0.55, -0.15, 0.45]])  # 20 cm of free space between
BOX_HALF = np.array([0.05, 0.04, 0.03])


def _box_surface_cloud(rng, count, centre):
    """(count, 3) points uniform on the faces of the box centre +- BOX_HALF, in area-blind mix."""
    p = rng.uniform(-1.0, 1.0, (count, 3))
    axis = rng.integers(0, 3, count)
    p[np.arange(count), axis] = np.sign(p[np.arange(count), axis])
    return p * BOX_HALF + centre


def _inside_boxes(rng, count):
    """Points in the inner 90 % of each box (the solids a fit must cover)."""
    return np.concatenate([rng.uniform(-0.9, 0.9, (count, 3)) * BOX_HALF + c for c in PIECE_CENTRES])


def _union_frequency(obstacles, points, seed=5, draws=2000):
    """Monte Carlo frequency, per point, of lying in the union of the obstacles (independent
    parameter draws per obstacle; the union is hit at least as often as its most-hit member)."""
    rng = np.random.default_rng(seed)
    return np.max([ob.collision_frequency(points, rng, draws) for ob in obstacles], axis=0)


def test_two_separate_point_clouds_fit_as_two_pieces_and_leave_the_gap_free(tmp_path, capsys):
    """Two boxes 20 cm apart, 300 points each: each is fitted on its own (before, the hull of both
    was the solid, and the gap between them read as risk 1). The gap's midpoint and the segment
    across it are free (Cantelli bound and Monte Carlo); the scan and the boxes' insides are still
    inside an obstacle."""
    rng = np.random.default_rng(7)
    points = np.concatenate([_box_surface_cloud(rng, 300, c) for c in PIECE_CENTRES])
    rng.shuffle(points)
    path, out = tmp_path / "two.ply", tmp_path / "two.usda"
    scan_meshes.write(path, points, None)
    argv = ["fit", str(path), "--out", str(out), "--max-parts", "1", "--pose-std", "0.005", "--json"]
    assert main(argv) == 0
    captured = capsys.readouterr()
    report = json.loads(captured.out)
    assert report["pieces"] == 2 and not report["split"] and report["stray_points"] == 0
    assert report["obstacles"] == ["/World/Obstacles/Scan_1", "/World/Obstacles/Scan_2"]
    assert [p["piece"] for p in report["parts"]] == [1, 2] and [t["piece"] for t in report["tried"]] == [1, 2]
    assert report["unbounded_parts"] == [] and report["warnings"] == [] and "warning" not in captured.err
    written = scenes.load(out).obstacles
    # each obstacle holds one box: its centre lies near one box centre
    centres = sorted(ob.local_to_world[1, 3] for ob in written)
    assert np.allclose(centres, sorted(PIECE_CENTRES[:, 1]), atol=0.01)
    midpoint = PIECE_CENTRES.mean(axis=0)
    gap = midpoint + np.outer(np.linspace(-0.06, 0.06, 13), [0.0, 1.0, 0.0])  # 4 cm off either box
    delta = 0.1
    assert max(float(ob.risk(gap).max()) for ob in written) < delta
    assert _union_frequency(written, gap).max() < 0.01
    # the over-approximation holds: scan points and the boxes' insides in some obstacle
    for where in (points, _inside_boxes(np.random.default_rng(11), 150)):
        assert np.max([ob.risk(where) for ob in written], axis=0).min() > delta
        hits = _union_frequency(written, where)
        assert hits.min() > delta and hits.mean() > 0.9
    # the same cloud kept whole (--piece-gap inf) is the old fit: its hull makes the gap solid
    whole = fit_scan(read_scan(path), FitConfig(**FAST, pose_std=0.005, piece_gap=float("inf")))
    assert whole.report["pieces"] == 1 and float(whole.obstacles[0].risk(midpoint[None])[0]) > delta


def test_a_mesh_of_two_components_fits_each_component_as_a_closed_solid(tmp_path):
    """A mesh of two disjoint balls (components share no vertex): two pieces, each closed with its
    own volume ratio, its own faces, and the space between them free."""
    import trimesh

    balls = [trimesh.creation.icosphere(subdivisions=2, radius=0.06) for _ in PIECE_CENTRES]
    for ball, centre in zip(balls, PIECE_CENTRES):
        ball.apply_translation(centre)
    both = trimesh.util.concatenate(balls)
    path = tmp_path / "balls.obj"
    scan_meshes.write(path, np.asarray(both.vertices), np.asarray(both.faces, np.int64))
    scan = read_scan(path)
    fit = fit_scan(scan, FitConfig(**FAST, pose_std=0.005))
    report = fit.report
    assert report["pieces"] == 2 and report["piece_gap_m"] is None and len(fit.obstacles) == 2
    assert [ob.name for ob in fit.obstacles] == ["/World/Obstacles/Scan_1", "/World/Obstacles/Scan_2"]
    assert all(1.0 < p["volume_ratio"] < 3.0 for p in report["parts"])  # each piece is a closed solid
    assert sorted(len(ob.mesh[1]) for ob in fit.obstacles) == [len(b.faces) for b in balls]
    midpoint = PIECE_CENTRES.mean(axis=0)[None]
    assert max(float(ob.risk(midpoint)[0]) for ob in fit.obstacles) < 0.1
    assert _union_frequency(fit.obstacles, midpoint).max() < 0.01
    inside = np.concatenate([_fresh_surface(np.asarray(b.vertices), np.asarray(b.faces), 500) for b in balls])
    inside = np.concatenate([inside, PIECE_CENTRES])
    assert _mean_values(fit.obstacles, inside).min(axis=1).max() < 0
    assert _union_frequency(fit.obstacles, inside).min() > 0.1


def test_link_points_lies_between_single_linkage_at_the_gap_and_at_twice_root_three_of_it():
    """``link_points`` against scipy's single linkage: points closer than the gap share a
    cluster; a link never spans more than 2 sqrt(3) gaps (its clusters refine that linkage)."""
    from scipy.cluster.hierarchy import fcluster, linkage

    from scenes.scan import link_points

    rng = np.random.default_rng(4)
    points = np.concatenate([rng.normal(c, 0.02, (60, 3)) for c in rng.uniform(-0.3, 0.3, (8, 3))])
    tree = linkage(points, method="single")
    for gap in (0.005, 0.02, 0.05):
        got = link_points(points, gap)
        fine = fcluster(tree, gap, criterion="distance")
        coarse = fcluster(tree, 2 * np.sqrt(3) * gap, criterion="distance")
        for a, b in ((fine, got), (got, coarse)):  # a refines b: each class of a in one class of b
            pairs = {(int(x), int(y)) for x, y in zip(a, b)}
            assert len(pairs) == len(np.unique(a))


def test_stray_points_are_dropped_with_a_warning_and_duplicates_do_not_shrink_the_gap():
    from scenes.scan import STRAY_MIN_POINTS, Scan, scan_pieces

    rng = np.random.default_rng(2)
    body = _box_surface_cloud(rng, 600, PIECE_CENTRES[0])
    stray = PIECE_CENTRES[0] + rng.uniform(0.2, 0.3, (5, 3)) * rng.choice([-1, 1], (5, 3))
    cloud = Scan(np.concatenate([body, body, stray]), None, closed=False, path="noisy.ply")  # all twice
    found = scan_pieces(cloud)
    assert len(found.pieces) == 1 and found.stray_points == 5 and found.stray_clusters == 5
    assert np.array_equal(found.pieces[0].vertices, np.concatenate([body, body]))
    assert 0.005 < found.gap < 0.05  # a few point spacings, not 0 (the repeated points)
    assert STRAY_MIN_POINTS > 1
    fit = fit_scan(cloud, FitConfig(**FAST, pose_std=0.005))
    (line,) = fit.report["warnings"]
    assert "dropped 5 stray point(s) in 5 small cluster(s)" in line and "noisy.ply" in line


def test_an_unbounded_kept_fit_is_reported_and_warned_about(tmp_path, capsys):
    """Two boxes kept as one piece (the old fit) split in two by k-means: each half must hold the hull's
    tetrahedra across the gap, beyond its own box, so both halves reach their boxes' edges. The
    fit still succeeds, names the parts in ``unbounded_parts`` and warns on stderr."""
    rng = np.random.default_rng(7)
    points = np.concatenate([_box_surface_cloud(rng, 300, c) for c in PIECE_CENTRES])
    path, out = tmp_path / "two.ply", tmp_path / "two.usda"
    scan_meshes.write(path, points, None)
    argv = ["fit", str(path), "--out", str(out), "--piece-gap", "inf", "--max-parts", "2", "--json"]
    assert main(argv) == 0  # the single fit misses by 11 cm, over a quarter of the radius: split
    captured = capsys.readouterr()
    report = json.loads(captured.out)
    assert report["pieces"] == 1 and report["split"]
    assert report["unbounded_parts"] == report["obstacles"] and len(report["obstacles"]) == 2
    for name, part in zip(report["obstacles"], report["parts"]):
        assert not (part["bounded_in_box"] and part["bounded_far"])
        lines = [line for line in captured.err.splitlines() if line.startswith(f"warning: {name}:")]
        assert len(lines) == 1 and "--degree" in lines[0] and "--max-parts" in lines[0]
    # one warning per unbounded part; their far components also reach the default goal and the arm
    # at its start, which goal_problem and start_problem add
    assert sum(w.startswith(tuple(report["obstacles"])) for w in report["warnings"]) == 2
    assert len(report["warnings"]) == 2 + bool(report["goal_problem"]) + bool(report["start_problem"])


def test_summary_of_a_one_method_fit_names_no_other_method(tmp_path, capsys):
    """``--method gradient-one`` fits one method: its summary line says nothing of a method kept
    over (it read "kept over )"), and no distance reads "inf mm"."""
    path = tmp_path / "ball.ply"
    rng = np.random.default_rng(3)
    scan_meshes.write(path, _box_surface_cloud(rng, 400, PIECE_CENTRES[0]), None)
    argv = [
        "fit",
        str(path),
        "--out",
        str(tmp_path / "b.usda"),
        "--method",
        "gradient-one",
        "--max-parts",
        "1",
    ]
    assert main(argv) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("  /World/Obstacles/Scan:"))
    assert line.startswith("  /World/Obstacles/Scan: gradient-one, Hausdorff ") and " mm, margin " in line
    assert "kept over" not in line and "inf" not in line
    from planner.commands.fit import _kept_over

    part = {"method": "christoffel", "compared": {"christoffel": {}, "gradient-one": {"hausdorff_m": np.inf}}}
    assert _kept_over(part) == " (kept over gradient-one: no zero set in its box)"


def test_text_point_clouds_read_like_ply_ones_and_nan_rows_can_be_dropped(tmp_path, capsys):
    """An .xyz / .csv / .pts cloud (a header line, comments, commas, extra columns) reads as the
    same points as a PLY of them; NaN rows are refused unless --drop-nan, which drops and counts
    them; a scan smaller than a centimetre after --units, or placed far from the robot, is warned
    about; a cloud placed 5 km out has the same hull (qhull works on centred points)."""
    from scenes.solid import hull_tetrahedra, inside_solid

    rng = np.random.default_rng(4)
    vertices, _ = scan_meshes.bumpy_sphere()
    ply = tmp_path / "cloud.ply"
    scan_meshes.write(ply, vertices, None)
    reference = read_scan(ply).vertices
    colours = rng.integers(0, 255, (len(vertices), 3))
    xyz = tmp_path / "cloud.xyz"
    xyz.write_text("# exported\n" + "\n".join(f"{a:.17g} {b:.17g} {c:.17g} {r} {g} {b2}"
                                             for (a, b, c), (r, g, b2) in zip(vertices, colours)) + "\n")  # fmt: skip
    csv = tmp_path / "cloud.csv"
    csv.write_text("x,y,z\n" + "\n".join(f"{a:.17g},{b:.17g},{c:.17g}" for a, b, c in vertices) + "\n// end\n")
    pts = tmp_path / "cloud.pts"
    pts.write_text(f"{len(vertices)}\n" + "\n".join(f"{a:.17g}\t{b:.17g}\t{c:.17g}\t0.5" for a, b, c in vertices) + "\n")
    for path in (xyz, csv, pts):
        np.testing.assert_allclose(read_scan(path).vertices, reference, rtol=0, atol=1e-7)
    holes = tmp_path / "holes.xyz"
    holes.write_text(xyz.read_text() + "nan nan nan\n" * 3)
    with pytest.raises(scenes.SceneError, match="3 of .* vertices are not finite"):
        read_scan(holes)
    dropped = read_scan(holes, drop_nonfinite=True)
    assert dropped.dropped == 3 and len(dropped.vertices) == len(reference)
    out = tmp_path / "out.usda"
    fast = ["--degree", "2", "--max-parts", "1", "--method", "christoffel"]
    assert main(["fit", str(holes), "--out", str(out), "--drop-nan", *fast]) == 0
    assert "dropped 3 point(s) that were not finite" in capsys.readouterr().err
    assert main(["fit", str(ply), "--out", str(out), "--units", "cm", *fast]) == 0
    assert "read with --units cm: is the file in metres?" in capsys.readouterr().err
    assert main(["fit", str(ply), "--out", str(out), "--units", "mm", *fast]) == 2  # 0.2 mm: no obstacle
    assert "less than the 1 mm an obstacle must span (is it in metres, read with --units mm?)" in capsys.readouterr().err
    assert main(["fit", str(ply), "--out", str(out), "--translate", "4000,3000,0", *fast]) == 0
    assert "lies 5e+03 m from the world origin" in capsys.readouterr().err
    far = read_scan(ply, translate=np.array([4000.0, 3000.0, 0.0]))
    probe = rng.uniform(reference.min(0), reference.max(0), (2000, 3))
    near_in = inside_solid(read_scan(ply), probe)
    assert 0.2 < near_in.mean() < 0.9 and np.array_equal(inside_solid(far, probe + [4000, 3000, 0]), near_in)
    assert len(hull_tetrahedra(far.vertices)) == len(hull_tetrahedra(reference))


def test_text_clouds_from_spreadsheets_read_their_columns(tmp_path):
    """What spreadsheets and scanner tools write: ``;`` separators with decimal commas, a header
    that names the columns (x, y, z anywhere among them), a UTF-8 byte-order mark; a first line
    of two numbers is an error on line 1, not a header that was skipped."""
    rng = np.random.default_rng(7)
    points = rng.uniform([0.4, -0.1, 0.0], [0.5, 0.1, 0.1], (50, 3))
    euro = tmp_path / "euro.csv"
    euro.write_text("x;y;z\n" + "\n".join(";".join(f"{v:.6f}".replace(".", ",") for v in p) for p in points))
    named = tmp_path / "named.csv"
    named.write_text('"id","intensity","X","Y","Z"\n' + "\n".join(f"{i},7,{a:.6f},{b:.6f},{c:.6f}" for i, (a, b, c) in enumerate(points)))
    bom = tmp_path / "bom.csv"
    bom.write_bytes(b"\xef\xbb\xbf" + "\n".join(",".join(f"{v:.6f}" for v in p) for p in points).encode())
    units = tmp_path / "units.csv"
    units.write_text("X [m],Y [m],Z [m]\n" + "\n".join(",".join(f"{v:.6f}" for v in p) for p in points))
    tabbed = tmp_path / "tabbed.txt"
    tabbed.write_text("\n".join("\t".join(f"{v:.6f}".replace(".", ",") for v in p) for p in points))
    counted = tmp_path / "counted.pts"
    counted.write_text(f"{len(points)}\nx y z intensity\n" + "\n".join(" ".join(f"{v:.6f}" for v in p) + " 9" for p in points))
    for path in (euro, named, bom, units, tabbed, counted):
        np.testing.assert_allclose(read_scan(path).vertices, points, atol=1e-6, err_msg=path.name)
    gap = tmp_path / "gap.csv"  # a missing value: an error naming the line, not shifted columns
    gap.write_text("x,y,z,i\n0.1,0.2,0.3,7\n0.1,,0.3,7\n")
    with pytest.raises(scenes.SceneError, match="line 3: expected"):
        read_scan(gap)
    two = tmp_path / "two.xyz"
    two.write_text("0.1 0.2\n0.3 0.4\n")
    with pytest.raises(scenes.SceneError, match=r"line 1: expected x y z numbers first"):
        read_scan(two)
    short = tmp_path / "short.csv"
    short.write_text("id,x,y,z\n0,0.1,0.2,0.3\n1,0.1,0.2\n")
    with pytest.raises(scenes.SceneError, match=r"line 3: expected numbers in columns \[2, 3, 4\]"):
        read_scan(short)


def test_every_mesh_and_cloud_of_a_file_is_read(tmp_path):
    """A file holding several objects (two Mesh prims, a Points prim, a glTF with two clouds or a
    mesh and a cloud) gave only its first: the others were missing from the scene, so space on
    them read as safe. Now every one is read, each object is its own piece, and a mesh beside a
    cloud is sampled into the cloud (said in a note)."""
    import trimesh
    from pxr import Usd, UsdGeom, Vt

    box = trimesh.creation.box(extents=[0.08, 0.08, 0.08])
    box.apply_translation([0.5, 0.2, 0.05])
    can = trimesh.creation.cylinder(radius=0.04, height=0.1)
    can.apply_translation([0.5, -0.2, 0.05])
    rng = np.random.default_rng(3)
    ball = rng.normal(size=(1500, 3))
    ball = 0.04 * ball / np.linalg.norm(ball, axis=1, keepdims=True) + [0.3, 0.0, 0.05]

    usd = tmp_path / "objects.usda"
    stage = Usd.Stage.CreateNew(str(usd))
    for name, mesh in (("Box", box), ("Can", can)):
        prim = UsdGeom.Mesh.Define(stage, f"/Scan/{name}")
        prim.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(mesh.vertices.astype(np.float32)))
        prim.GetFaceVertexCountsAttr().Set([3] * len(mesh.faces))
        prim.GetFaceVertexIndicesAttr().Set(mesh.faces.reshape(-1).tolist())
    UsdGeom.Points.Define(stage, "/Scan/Ball").GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(ball.astype(np.float32)))
    stage.Save()
    scan = read_scan(usd)
    assert not scan.is_mesh and "2 mesh(es) and 1 point cloud(s)" in scan.notes[0]
    for centre in ([0.5, 0.2, 0.05], [0.5, -0.2, 0.05], [0.3, 0.0, 0.05]):  # every object is there
        assert np.min(np.linalg.norm(scan.vertices - centre, axis=1)) < 0.06
    assert len(scan_pieces(scan).pieces) == 3

    meshes_only = tmp_path / "meshes.glb"
    trimesh.Scene([box, can]).export(meshes_only)
    scan = read_scan(meshes_only)
    assert scan.is_mesh and not scan.notes and len(scan_pieces(scan).pieces) == 2
    clouds = tmp_path / "clouds.glb"
    trimesh.Scene([trimesh.PointCloud(ball), trimesh.PointCloud(ball + [0, 0.3, 0])]).export(clouds)
    scan = read_scan(clouds)
    assert len(scan.vertices) == 3000 and len(scan_pieces(scan).pieces) == 2

    out = tmp_path / "out.usda"
    assert main(["fit", str(usd), "--out", str(out), "--degree", "2", "--max-parts", "1"]) == 0
    fitted = scenes.load(out)
    assert len(fitted.obstacles) == 3
    for centre in ([0.5, 0.2, 0.05], [0.5, -0.2, 0.05], [0.3, 0.0, 0.05]):  # each centre is unsafe
        assert max(float(o.risk(np.array([centre]))[0]) for o in fitted.obstacles) > fitted.delta


def test_a_scan_of_many_objects_splits_at_a_given_gap(tmp_path):
    """Twenty small balls 20 cm apart on a table: at the gap estimated from the spacing, 20
    clusters are too many to trust and the scan is kept whole (a hull over all of them: the space
    between them, the goal above them, solid), with a warning; a --piece-gap given by the user is
    trusted up to 64 pieces, and then each ball is an obstacle and the space between them is free."""
    rng = np.random.default_rng(12)
    centres = np.array([[0.1 + 0.2 * i, -0.3 + 0.2 * j, 0.02] for i in range(5) for j in range(4)])
    sphere = rng.normal(size=(len(centres), 300, 3))
    points = (0.02 * sphere / np.linalg.norm(sphere, axis=2, keepdims=True) + centres[:, None]).reshape(-1, 3)
    cloud = tmp_path / "balls.xyz"
    np.savetxt(cloud, points)
    whole = fit_scan(read_scan(cloud), FitConfig(**FAST, pose_std=0.003))
    assert len(whole.obstacles) == 1 and "kept as one piece (20 clusters" in whole.report["warnings"][0]
    assert "pass --piece-gap" in whole.report["warnings"][0]
    split = fit_scan(read_scan(cloud), FitConfig(**FAST, pose_std=0.003, piece_gap=0.03))
    assert split.report["pieces"] == 20 and len(split.obstacles) == 20
    between = centres[centres[:, 0] < 0.8] + [0.1, 0.0, 0.0]  # halfway to the next ball in x
    risk = lambda obs, p: np.max([ob.risk(p) for ob in obs], axis=0)  # noqa: E731
    assert risk(whole.obstacles, between).min() > 0.1 and risk(split.obstacles, between).max() < 0.1
    assert risk(split.obstacles, centres).min() > 0.1


def test_a_box_is_fitted_by_its_superquadric(tmp_path):
    """A box (a closed mesh 30 x 20 x 10 cm, turned about z): the least-squares fits round it off,
    the oriented box's superquadric follows it; kept by --method auto, it contains the box and
    is the tightest of the three at degree 4."""
    import trimesh

    box = trimesh.creation.box(extents=[0.3, 0.2, 0.1])
    turn = trimesh.transformations.rotation_matrix(0.5, [0, 0, 1])
    box.apply_transform(turn)
    box.apply_translation([0.5, 0.0, 0.2])
    path = tmp_path / "box.stl"
    box.export(path)
    fit = fit_scan(read_scan(path), FitConfig(**FAST))
    (part,) = fit.report["parts"]
    assert part["method"] == "box", part["compared"]
    assert part["hausdorff_m"] < min(r["hausdorff_m"] for m, r in part["compared"].items() if m != "box")
    (ob,) = fit.obstacles
    corners = trimesh.bounds.corners(trimesh.creation.box(extents=[0.3, 0.2, 0.1]).bounds)
    corners = trimesh.transform_points(corners, turn) + [0.5, 0.0, 0.2]
    assert (ob.mean_polynomial(ob.to_local(corners)) < 0).all()


def test_a_table_under_the_objects_is_found_and_can_be_dropped(tmp_path, capsys):
    """A depth camera's view of a table with a box on it: most points lie on the table's plane,
    which the fit joins to the box (one obstacle over the table). fit says so; --drop-plane
    (RANSAC) removes the plane, and the box alone is fitted: its centre unsafe, the table 30 cm
    from it free. --drop-plane on a scan with no such plane, or on a mesh, is refused."""
    rng = np.random.default_rng(21)
    table = np.column_stack([rng.uniform(0.2, 1.0, 12000), rng.uniform(-0.4, 0.4, 12000), rng.normal(0, 0.0005, 12000)])
    centre = np.array([0.55, 0.1, 0.06])
    box = rng.uniform(-1.0, 1.0, (3000, 3))
    axis = rng.integers(0, 3, 3000)
    box[np.arange(3000), axis] = np.sign(box[np.arange(3000), axis])
    box = box * [0.05, 0.05, 0.06] + centre
    box = box[box[:, 2] > 0.001]  # the camera sees no bottom face
    cloud = tmp_path / "table.xyz"
    np.savetxt(cloud, np.concatenate([table, box]))
    out = tmp_path / "t.usda"
    assert main(["fit", str(cloud), "--out", str(out), "--max-parts", "1", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert any("lie on one plane" in w and "--drop-plane removes it" in w for w in doc["warnings"])
    assert main(["fit", str(cloud), "--out", str(out), "--max-parts", "1", "--drop-plane", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert any("dropped the support plane" in w for w in doc["warnings"])
    fitted = scenes.load(out)
    risk = lambda p: max(float(ob.risk(np.array([p]))[0]) for ob in fitted.obstacles)  # noqa: E731
    assert risk(centre) > fitted.delta and risk(centre + [0.0, 0.0, 0.05]) > fitted.delta
    assert risk([0.9, -0.3, 0.01]) < fitted.delta and risk([0.25, 0.35, 0.01]) < fitted.delta
    plain = tmp_path / "box.xyz"
    np.savetxt(plain, box)
    assert main(["fit", str(plain), "--out", str(out), "--drop-plane"]) == 2
    assert "--drop-plane: no plane holds 40% of the points" in capsys.readouterr().err
    mesh = tmp_path / "m.ply"
    scan_meshes.write(mesh, *scan_meshes.bumpy_sphere())
    assert main(["fit", str(mesh), "--out", str(out), "--drop-plane"]) == 2
    assert "applies to point clouds" in capsys.readouterr().err


def test_usd_scans_read_instances_instancers_units_and_skip_hidden_prims(tmp_path):
    """What DCC tools and scanners write to USD: instanceable references (their meshes are instance
    proxies, which a plain traversal skips: the boxes read as safe), a PointInstancer (its
    prototype was fitted where it is defined, at the origin, and its instances dropped), an
    invisible prim and a guide (not part of the scene), points authored only at a time sample,
    and a stage in centimetres, y up."""
    import trimesh
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt

    box = trimesh.creation.box(extents=[0.1, 0.1, 0.1])

    def mesh(stage, where, offset=(0, 0, 0)):
        prim = UsdGeom.Mesh.Define(stage, where)
        prim.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy((box.vertices + offset).astype(np.float32)))
        prim.GetFaceVertexCountsAttr().Set([3] * len(box.faces))
        prim.GetFaceVertexIndicesAttr().Set(box.faces.reshape(-1).tolist())
        return prim

    path = tmp_path / "scene.usda"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.Xform.Define(stage, "/Protos").GetPrim().SetSpecifier(Sdf.SpecifierClass)
    mesh(stage, "/Protos/Box/Geom")
    for name, y in (("A", 0.3), ("B", -0.3)):  # instanceable references
        ref = UsdGeom.Xform.Define(stage, f"/World/{name}")
        ref.GetPrim().GetReferences().AddInternalReference("/Protos/Box")
        ref.GetPrim().SetInstanceable(True)
        ref.AddTranslateOp().Set(Gf.Vec3d(0.5, y, 0.3))
    instancer = UsdGeom.PointInstancer.Define(stage, "/World/Crates")
    mesh(stage, "/World/Crates/Prototypes/Crate")
    instancer.CreatePrototypesRel().SetTargets(["/World/Crates/Prototypes/Crate"])
    instancer.CreateProtoIndicesAttr([0, 0])
    instancer.CreatePositionsAttr([Gf.Vec3f(0.3, 0.3, 0.1), Gf.Vec3f(0.3, -0.3, 0.1)])
    UsdGeom.Imageable(mesh(stage, "/World/Hidden", (0.6, 0.0, 0.6))).MakeInvisible()
    guide = mesh(stage, "/World/Guide", (0.0, 0.6, 0.6))
    UsdGeom.Imageable(guide).CreatePurposeAttr(UsdGeom.Tokens.guide)
    stage.Save()
    scan = read_scan(path)
    assert "left out 2 invisible or guide prim(s): /World/Hidden, /World/Guide" in " ".join(scan.notes)
    centres = [piece.vertices.mean(axis=0) for piece in scan_pieces(scan).pieces]
    expected = [[0.5, 0.3, 0.3], [0.5, -0.3, 0.3], [0.3, 0.3, 0.1], [0.3, -0.3, 0.1]]
    assert len(centres) == 4
    for centre in expected:  # each box where it is placed, none at the origin
        assert min(np.linalg.norm(np.array(centres) - centre, axis=1)) < 1e-6

    timed = tmp_path / "timed.usda"
    stage = Usd.Stage.CreateNew(str(timed))
    stage.SetMetadata("metersPerUnit", 0.01)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    cloud = UsdGeom.Points.Define(stage, "/Cloud")
    cloud.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy((box.vertices * 100 + [50, 30, 0]).astype(np.float32)), Usd.TimeCode(1))
    stage.Save()
    scan = read_scan(timed)  # cm -> m, then y up -> z up (+90 degrees about x)
    np.testing.assert_allclose(scan.vertices.mean(axis=0), [0.5, 0.0, 0.3], atol=1e-6)
    assert any("metersPerUnit = 0.01" in n for n in scan.notes) and any('upAxis = "Y"' in n for n in scan.notes)
    with pytest.raises(scenes.SceneError, match="metersPerUnit = 0.01, which is applied: drop --units cm"):
        read_scan(timed, units="cm")


def test_auto_leaves_the_box_fit_out_for_a_part_thinner_than_the_pose_uncertainty(tmp_path):
    """A superquadric about a plate thinner than a few pose stds blocked far more space than the
    other fits under the pose uncertainty (a sheet of paper: 82 x 114 cm), however tight: auto
    leaves it out there, and keeps it for a thick box."""
    import trimesh

    for extents, expected in (([0.3, 0.2, 0.02], False), ([0.3, 0.2, 0.1], True)):
        path = tmp_path / "plate.stl"
        trimesh.creation.box(extents=extents).apply_translation([0.5, 0.0, 0.2]).export(path)
        fit = fit_scan(read_scan(path), FitConfig(**FAST))
        assert ("box" in fit.report["parts"][0]["compared"]) is expected, extents


def test_drop_plane_follows_a_noisy_table_and_a_plates_face_is_no_table(tmp_path, capsys):
    """With 5 mm of depth noise the plane's band (1.5 point spacings) left the table's noisy points,
    which linked the objects into one piece: it widens to 3 robust stds of the residuals now, so
    the two boxes stay two. A plate's top face (half its points) is no table under objects (the
    plane covers no more than the rest does): no note, and --drop-plane refuses it."""
    rng = np.random.default_rng(22)
    table = np.column_stack([rng.uniform(0.2, 1.0, 15000), rng.uniform(-0.4, 0.4, 15000), rng.normal(0, 0.005, 15000)])
    boxes = []
    for centre in ([0.45, -0.2, 0.08], [0.75, 0.2, 0.08]):
        box = rng.uniform(-1.0, 1.0, (2500, 3))
        axis = rng.integers(0, 3, 2500)
        box[np.arange(2500), axis] = np.sign(box[np.arange(2500), axis])
        boxes.append(box * [0.05, 0.05, 0.06] + centre)
    cloud = tmp_path / "noisy_table.xyz"
    np.savetxt(cloud, np.concatenate([table, *boxes]))
    out = tmp_path / "t.usda"
    assert main(["fit", str(cloud), "--out", str(out), "--max-parts", "1", "--drop-plane", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["pieces"] == 2 and len(doc["obstacles"]) == 2, doc["warnings"]
    plate = rng.uniform(-1.0, 1.0, (4000, 3))
    axis = rng.choice(3, 4000, p=[0.05, 0.05, 0.9])
    plate[np.arange(4000), axis] = np.sign(plate[np.arange(4000), axis])
    flat = tmp_path / "plate.xyz"
    np.savetxt(flat, plate * [0.15, 0.1, 0.01] + [0.5, 0.0, 0.3])
    assert main(["fit", str(flat), "--out", str(out), "--max-parts", "1", "--json"]) == 0
    assert not any("lie on one plane" in w for w in json.loads(capsys.readouterr().out)["warnings"])
    assert main(["fit", str(flat), "--out", str(out), "--drop-plane"]) == 2
    assert "not a face of one" in capsys.readouterr().err

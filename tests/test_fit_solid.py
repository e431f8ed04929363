"""A fitted scan contains the object's solid inside, not only its surface (scenes/solid.py).

Before the fix a point cloud or a scan with holes gave a thin shell: o(p) <= 0 near the scanned
surface only, so the inside of a scanned ball read as safe and an ellipsoid placed there was
certified. References: analytic insides of the shapes (ball, box, torus), Monte Carlo over the
fitted obstacle's parameters, the certifier's verdict, dense sampling for the Bernstein bound.
"""

from __future__ import annotations

import numpy as np
import pytest

import scenes
from planner.cli import main
from scenes.bernstein import evaluate_xyz, tetrahedra_upper_bound
from scenes.fitting import FitConfig, fit_scan
from scenes.polynomial import parse_polynomial
from scenes.scan import read_scan
from scenes.shipped import PANDA_READY
from scenes.solid import hull_tetrahedra, inside_solid, winding_number
from tests import scan_meshes

CENTRE = np.array([0.55, 0.0, 0.45])
DELTA = 0.1
FAST = dict(surface_samples=1200, grid_cells=28, max_parts=1)


def _ball():
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    return np.asarray(mesh.vertices) + CENTRE, np.asarray(mesh.faces, np.int64)


def _box():
    import trimesh

    mesh = trimesh.creation.box([0.24, 0.2, 0.16])
    mesh = mesh.subdivide().subdivide()
    return np.asarray(mesh.vertices) + CENTRE, np.asarray(mesh.faces, np.int64)


def _inside_ball(rng, n):
    p = rng.uniform(-0.09, 0.09, (4 * n, 3))
    return p[np.linalg.norm(p, axis=1) < 0.09][:n] + CENTRE


def _inside_box(rng, n):
    return rng.uniform(-1, 1, (n, 3)) * [0.11, 0.09, 0.07] + CENTRE


def _inside_bumpy(rng, n):  # scan_meshes.bumpy_sphere: r = 0.1 + 0.012 sin(5 theta) cos(4 phi)
    p = rng.uniform(-0.085, 0.085, (4 * n, 3))
    return p[np.linalg.norm(p, axis=1) < 0.085][:n] + CENTRE


def _inside_torus(rng, n):  # the torus of scan_meshes: major 0.1, minor 0.035
    p = rng.uniform(-0.13, 0.13, (20 * n, 3))
    ring = np.hypot(p[:, 0], p[:, 1]) - 0.1
    return p[np.hypot(ring, p[:, 2]) < 0.028][:n] + CENTRE


SHAPES = {
    "ball": (_ball, _inside_ball),
    "box": (_box, _inside_box),
    "bumpy": (scan_meshes.bumpy_sphere, _inside_bumpy),
    "torus": (scan_meshes.torus, _inside_torus),
}


def _holed(vertices, faces, rng):
    """The mesh with 3 % of its triangles missing (a scan with holes: not watertight)."""
    keep = rng.random(len(faces)) > 0.03
    return vertices, faces[keep]


def _surface_points(vertices, faces, rng, count=3000):
    import trimesh

    points, _ = trimesh.sample.sample_surface(
        trimesh.Trimesh(vertices, faces), count, seed=int(rng.integers(1000))
    )
    return np.asarray(points)


@pytest.mark.parametrize("shape", sorted(SHAPES))
@pytest.mark.parametrize("kind", ["point cloud", "mesh with holes"])
def test_inside_of_a_fitted_scan_is_unsafe(shape, kind, tmp_path):
    rng = np.random.default_rng(3)
    make, inside = SHAPES[shape]
    vertices, faces = make()
    path = tmp_path / "scan.ply"
    if kind == "point cloud":
        scan_meshes.write(path, _surface_points(vertices, faces, rng), None)
    else:
        scan_meshes.write(path, *_holed(vertices, faces, rng))
    scan = read_scan(path)
    assert not scan.closed
    fit = fit_scan(scan, FitConfig(**FAST))
    out = tmp_path / "scene.usda"
    scenes.save(
        scenes.Scene("panda", PANDA_READY, DELTA, [0.5, 0.2, 0.35], 0.1, obstacles=fit.obstacles), out
    )
    (ob,) = scenes.load(out).obstacles  # the polynomial as the planner reads it
    points = inside(np.random.default_rng(11), 400)
    # the Cantelli bound and Monte Carlo over a, b, c, l both put the inside at risk >= Delta
    assert ob.risk(points).min() > DELTA
    hits = ob.collision_frequency(points, np.random.default_rng(5), 2000)
    assert hits.min() > DELTA and hits.mean() > 0.9
    assert fit.report["parts"][0]["inside_on"] != "nothing (the scan bounds no solid)"


@pytest.mark.parametrize("flat", ["plane", "line"])
def test_a_point_cloud_that_spans_no_volume_is_fitted_as_a_slab(flat, tmp_path, capsys):
    """A synthetic table top (1,000 points with z = 0 exactly) and a line of points bound no solid
    (qhull refuses their hull). Fitted as they are, the polynomial was huge across the plane and
    flat along it, and under the pose uncertainty the risk stayed above Delta along the whole
    plane (0.6 two metres out): the table top blocked the table. They are now fitted as a slab
    (rod) about them: every point at risk above Delta and inside in most Monte Carlo pose draws,
    and the risk falls below Delta within a few centimetres of the scan along its plane and
    everywhere a metre out."""
    rng = np.random.default_rng(6)
    if flat == "plane":
        points = np.column_stack([rng.uniform(-0.15, 0.15, (1000, 2)), np.zeros(1000)])
        along = np.array([1.0, 0.0, 0.0])
    else:
        points = np.outer(rng.uniform(-0.15, 0.15, 500), [1.0, 0.5, 0.0])
        along = np.array([1.0, 0.5, 0.0]) / np.sqrt(1.25)
    points = points + CENTRE
    scan_meshes.write(tmp_path / "cloud.ply", points, None)
    assert not inside_solid(read_scan(tmp_path / "cloud.ply"), points).any()
    assert hull_tetrahedra(points).shape == (0, 4, 3)
    out = tmp_path / "scene.usda"
    assert main(["fit", str(tmp_path / "cloud.ply"), "--out", str(out), "--max-parts", "1"]) == 0
    captured = capsys.readouterr()
    assert "the scan is flat or thin here" in captured.err and "fitted as a slab" in captured.err
    assert "inside: every tetrahedron of the hull" in captured.out
    (ob,) = scenes.load(out).obstacles
    assert ob.risk(points).min() > DELTA
    hits = ob.collision_frequency(points, np.random.default_rng(5), 500)
    assert hits.min() > DELTA and hits.mean() > 0.9
    reach = float(np.max(np.abs((points - CENTRE) @ along)))
    beyond = CENTRE + np.outer([reach + 0.12, reach + 0.5, 1.0, 2.0, 5.0], along)
    assert ob.risk(np.concatenate([beyond, CENTRE - (beyond - CENTRE)])).max() < DELTA
    far = rng.normal(size=(300, 3))
    far = CENTRE + far / np.linalg.norm(far, axis=1, keepdims=True)
    assert ob.risk(far).max() < DELTA


def test_certifier_refuses_an_ellipsoid_inside_a_scanned_ball(tmp_path, capsys):
    rng = np.random.default_rng(4)
    path = tmp_path / "ball.ply"
    scan_meshes.write(path, _surface_points(*_ball(), rng), None)  # a point cloud of the sphere
    out = tmp_path / "scene.usda"
    assert main(["fit", str(path), "--out", str(out), "--max-parts", "1", "--pose-std", "0.002"]) == 0
    capsys.readouterr()
    inside = "{},{},{},0.03,0.03,0.03".format(*CENTRE)
    beside = "{},{},{},0.03,0.03,0.03".format(*(CENTRE + [0, 0.3, 0]))
    assert main(["certify", str(out), "--ellipsoid", inside, "--ellipsoid", beside, "--json"]) == 0
    import json

    doc = json.loads(capsys.readouterr().out)
    assert [e["certified"] for e in doc["ellipsoids"]] == [False, True]
    assert doc["ellipsoids"][0]["obstacles"][0]["verdict"] == "unsafe"


def test_winding_number_and_inside_test_against_a_ball():
    vertices, faces = _ball()
    rng = np.random.default_rng(0)
    q = rng.uniform(-0.15, 0.15, (2000, 3))
    r = np.linalg.norm(q, axis=1)
    w = winding_number(q + CENTRE, vertices[faces])
    # the icosphere lies between the radii 0.0988 and 0.1 (its flat faces): away from that band
    assert np.abs(w[r < 0.098] - 1).max() < 1e-9 and np.abs(w[r > 0.101]).max() < 1e-9
    holed = _holed(vertices, faces, rng)
    from scenes.scan import Scan

    mesh_inside = inside_solid(Scan(holed[0], holed[1], closed=False), q + CENTRE)
    cloud_inside = inside_solid(Scan(vertices, None, closed=False), q + CENTRE)
    for got in (mesh_inside, cloud_inside):
        assert got[r < 0.08].all() and not got[r > 0.11].any()
    # an open wavy patch (height 3 cm) bounds next to nothing: only points in its troughs,
    # where it wraps more than half the sphere of directions, count as inside
    from scipy.spatial import cKDTree

    patch = Scan(*scan_meshes.open_patch(), closed=False)
    q = rng.uniform(-0.15, 0.15, (3000, 3)) + CENTRE
    got = inside_solid(patch, q)
    assert got.mean() < 0.05 and cKDTree(patch.vertices).query(q[got])[0].max(initial=0) < 0.03


def test_tetrahedra_bound_is_an_upper_bound_and_tight():
    rng = np.random.default_rng(8)
    poly = parse_polynomial("x**4 - 3*x*y*z + z**3 - 2*y**2*x + 0.3*x*y - 0.5", ("x", "y", "z"))
    tets = hull_tetrahedra(rng.normal(size=(80, 3)))
    bound = tetrahedra_upper_bound(poly, tets)
    weights = rng.dirichlet(np.ones(4), size=(len(tets), 400))
    sampled = evaluate_xyz(poly, np.einsum("tnk,tkd->tnd", weights, tets).reshape(-1, 3)).max()
    corners = evaluate_xyz(poly, tets.reshape(-1, 3)).max()
    top = max(sampled, corners)
    assert top <= bound <= top + 0.05 * abs(top) + 1e-9


def test_fast_winding_number_agrees_with_the_exact_sum():
    import trimesh

    from scenes.solid import _winding_exact

    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.1)  # 5120 triangles
    rng = np.random.default_rng(2)
    triangles = np.asarray(sphere.vertices)[np.asarray(sphere.faces)[rng.random(5120) > 0.03]]
    q = rng.uniform(-0.15, 0.15, (1500, 3))
    fast = winding_number(q, triangles)  # 1500 x ~5000 pairs: the clustered path
    exact = _winding_exact(q, triangles)
    assert np.abs(fast - exact).max() < 0.02
    assert np.array_equal(np.abs(fast) >= 0.5, np.abs(exact) >= 0.5)

"""Risk-contour boundary meshes: on the contour, closed, in world coordinates."""

import numpy as np
import pytest

import scenes
from scenes.meshing import risk_contour_mesh, unsafe_bounds
from tests.test_obstacle import make


def contour_radius(a, b, delta):
    """Radius of the Delta contour of x^2+y^2+z^2-w^2, w~U(a,b): root s>m2 of
    Delta s^2 - 2 Delta m2 s + m2^2 - (1-Delta) m4 = 0 (from P2^2 = (1-Delta) P1), s = r^2."""
    m2 = (b**3 - a**3) / (3 * (b - a))
    m4 = (b**5 - a**5) / (5 * (b - a))
    roots = np.roots([delta, -2 * delta * m2, m2**2 - (1 - delta) * m4])
    return float(np.sqrt(roots.real.max()))


@pytest.mark.parametrize("delta", [0.05, 0.3])
def test_sphere_contour_radius_matches_closed_form(delta):
    pose = np.eye(4)
    pose[:3, 3] = [0.3, -0.2, 0.5]
    ob = make("x**2 + y**2 + z**2 - w**2", ["w"], ["uniform(0.10, 0.12)"], pose)
    verts, faces = risk_contour_mesh(ob, delta, resolution=48)
    radii = np.linalg.norm(verts - pose[:3, 3], axis=1)
    expected = contour_radius(0.10, 0.12, delta)
    cell = 2 * expected / 40
    assert np.all(np.abs(radii - expected) < cell), (radii.min(), radii.max(), expected)
    assert len(faces) > 100


def test_heart_mesh_is_closed_and_on_the_contour(scenes_dir):
    import trimesh

    scene = scenes.load(scenes_dir / "franka_hearts.usda")
    ob = scene.obstacles[0]
    verts, faces = risk_contour_mesh(ob, scene.delta, resolution=48)
    mesh = trimesh.Trimesh(verts, faces, process=True)
    assert mesh.is_watertight
    # vertices lie on the contour: stepping slightly outward along the normal leaves the unsafe region
    normals = mesh.vertex_normals
    step = 0.01
    outside = ob.risk(mesh.vertices + step * normals)
    inside = ob.risk(mesh.vertices - step * normals)
    assert np.mean(outside <= scene.delta) > 0.95 and np.mean(inside > scene.delta) > 0.95
    # outward winding encloses a positive volume: that of U(Delta), estimated by Monte Carlo, and
    # more than the mean heart {P2 <= 0}
    rng = np.random.default_rng(0)
    lo, hi = ob.bounds
    local = rng.uniform(lo, hi, (200_000, 3))
    box_volume = np.prod(hi - lo)
    unsafe_volume = box_volume * np.mean(ob.risk(ob.to_world(local)) > scene.delta)
    mean_volume = box_volume * np.mean(ob.mean_polynomial(local) <= 0)
    assert mesh.volume == pytest.approx(unsafe_volume, rel=0.03)
    assert mesh.volume > mean_volume


def test_unbounded_unsafe_region_is_refused():
    ob = make("z - w", ["w"], ["uniform(0, 0.1)"])  # a half-space
    with pytest.raises(scenes.SceneError, match="riskmppi:bounds"):
        unsafe_bounds(ob, 0.1, max_half_size=2.0)


def test_delta_outside_unit_interval_is_refused():
    ob = make("x**2 + y**2 + z**2 - w**2", ["w"], ["uniform(0.10, 0.12)"])
    for bad in (0.0, 1.0, -0.2, float("nan")):
        with pytest.raises(scenes.SceneError, match="Delta"):
            risk_contour_mesh(ob, bad)

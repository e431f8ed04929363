"""The Warp risk-field kernel against the float64 NumPy reference, on every shipped scene."""

import numpy as np
import pytest

import scenes
from kernels.risk_field import RiskField, risk_polynomials
from scenes.obstacle import COEFFICIENT_RELATIVE_ERROR


def field_for(scene, capacity, device):
    return RiskField(
        [risk_polynomials(ob) for ob in scene.obstacles],
        np.array([ob.world_to_local for ob in scene.obstacles]),
        capacity,
        device,
        eps=COEFFICIENT_RELATIVE_ERROR,
    )


@pytest.mark.parametrize("scene_name", ["franka_hearts", "ur5e_rebar", "sphere_radius"])
def test_kernel_matches_numpy_reference(scene_name, scenes_dir, device, rng):
    scene = scenes.load(scenes_dir / f"{scene_name}.usda")
    centres = np.array([ob.local_to_world[:3, 3] for ob in scene.obstacles])
    pts = centres[rng.integers(len(centres), size=3000)] + rng.normal(scale=0.15, size=(3000, 3))
    field = field_for(scene, 4000, device)
    out = field.evaluate(pts, scene.delta)
    for i, ob in enumerate(scene.obstacles):
        p1, p2 = ob.moments_at(pts)
        np.testing.assert_allclose(out["p2"][:, i], p2, rtol=1e-12, atol=1e-14 * max(1, np.abs(p2).max()))
        np.testing.assert_allclose(out["p1"][:, i], p1, rtol=1e-12, atol=1e-14 * max(1, np.abs(p1).max()))
    np.testing.assert_allclose(out["risk"], scene.risk(pts), rtol=1e-9, atol=1e-12)
    expected_safe = scene.safe(pts)
    # both decide risk <= Delta; they may differ only where the bound sits on Delta to rounding
    differ = out["safe"] != expected_safe
    assert np.all(np.abs(scene.risk(pts)[differ] - scene.delta).min(axis=-1) < 1e-9)
    assert 0 < expected_safe.mean() < 1  # the sample straddles the contours


def test_capacity_and_empty_input(scenes_dir):
    scene = scenes.load(scenes_dir / "sphere_radius.usda")
    field = field_for(scene, 10, "cpu")
    assert field.evaluate(np.zeros((0, 3)), 0.1)["safe"].shape == (0,)
    with pytest.raises(ValueError, match="capacity"):
        field.evaluate(np.zeros((11, 3)), 0.1)

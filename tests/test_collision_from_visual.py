"""A URDF whose links have only ``<visual>`` shapes (written for rendering, converted from MJCF):
refused by default with the fix named, planned with ``riskmppi:collisionFromVisual = true``, the
visual shapes then standing for the missing collisions in the ellipsoids and the Newton model."""

from __future__ import annotations

import pathlib
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from scenes.errors import SceneError
from scenes.robots import load_robot

# link1: a visual box only; link2: a small collision sphere and a large visual box (its collision
# wins); tool: no geometry
URDF = """<?xml version="1.0"?>
<robot name="visual_only">
  <link name="base"><visual><geometry><box size="0.2 0.2 0.1"/></geometry></visual></link>
  <link name="link1">
    <visual><origin xyz="0 0 0.15"/><geometry><box size="0.06 0.08 0.3"/></geometry>
      <material name="grey"><color rgba="0.5 0.5 0.5 1"/></material></visual>
  </link>
  <link name="link2">
    <collision><origin xyz="0.1 0 0"/><geometry><sphere radius="0.03"/></geometry></collision>
    <visual><origin xyz="0.1 0 0"/><geometry><box size="0.4 0.4 0.4"/></geometry></visual>
  </link>
  <link name="tool"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="link1"/>
    <origin xyz="0 0 0.05"/><axis xyz="0 0 1"/><limit lower="-2" upper="2" effort="10" velocity="2"/></joint>
  <joint name="j2" type="revolute"><parent link="link1"/><child link="link2"/>
    <origin xyz="0 0 0.3"/><axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="10" velocity="2"/></joint>
  <joint name="tip" type="fixed"><parent link="link2"/><child link="tool"/><origin xyz="0.2 0 0"/></joint>
</robot>
"""

SCENE = """#usda 1.0
(
    defaultPrim = "World"
    metersPerUnit = 1
    upAxis = "Z"
)

def Xform "World"
{{
    custom double riskmppi:riskTolerance = 0.1
    custom string riskmppi:robot = "{robot}"
    custom double[] riskmppi:start = [0, 0.3]
{extra}
    def Sphere "Goal"
    {{
        double radius = 0.05
        double3 xformOp:translate = (0.1, 0.1, 0.3)
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }}
}}
"""


def _urdf(tmp_path, text: str = URDF) -> pathlib.Path:
    path = tmp_path / "visual_only.urdf"
    path.write_text(text)
    return path


def _box_corners(size, centre) -> np.ndarray:
    signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
    return 0.5 * signs * np.asarray(size) + np.asarray(centre)


OBSTACLE = """
    def Scope "Obstacles"
    {
        def Xform "Ball"
        {
            custom string[] riskmppi:distributions = ["uniform(0.04, 0.05)"]
            custom string riskmppi:polynomial = "x**2 + y**2 + z**2 - w**2"
            double3 xformOp:translate = (0.25, -0.2, 0.3)
            uniform token[] xformOpOrder = ["xformOp:translate"]
        }
    }
"""


def test_no_collision_geometry_among_obstacles_is_refused_naming_the_file_and_the_fix(tmp_path):
    """Nothing the joints move could be kept off the obstacles: planning is refused (a certificate
    would hold of no part of the arm); without obstacles the same arm plans (no ellipsoids to certify)."""
    import subprocess
    import sys

    from conftest import ROOT

    import scenes
    from scenes.robots import load_scene_robot

    only_visual = URDF.replace(
        '<collision><origin xyz="0.1 0 0"/><geometry><sphere radius="0.03"/></geometry></collision>', ""
    )
    urdf = _urdf(tmp_path, only_visual)
    assert load_robot(urdf).ellipsoid_links == ()
    path = tmp_path / "scene.usda"
    path.write_text(SCENE.format(robot=urdf.name, extra=OBSTACLE))
    scene = scenes.load(path)
    with pytest.raises(SceneError) as info:
        load_scene_robot(scene)
    text = str(info.value)
    assert str(urdf) in text and "riskmppi:collisionFromVisual" in text and "(j1, j2)" in text
    assert "PROBLEM: no link that the planned joints" in scene.summary()

    def plan():
        return subprocess.run(
            [sys.executable, "-m", "planner.cli", "plan", str(path), "--samples", "8", "--steps", "2"],
            capture_output=True, text=True, cwd=ROOT, timeout=300,
        )  # fmt: skip

    done = plan()
    assert done.returncode != 0 and "collisionFromVisual" in done.stderr and "Traceback" not in done.stderr
    path.write_text(SCENE.format(robot=urdf.name, extra=""))  # no obstacles: nothing to keep off
    assert load_scene_robot(scenes.load(path)).ellipsoid_links == ()
    done = plan()
    assert done.returncode == 0 and "uncertified commands 0" in done.stdout, done.stderr
    robot = load_robot(urdf, collision_from_visual=True)
    assert robot.ellipsoid_links == ("link1", "link2")
    assert robot.urdf.collision_from_visual == ("base", "link1", "link2")
    # nothing to use either way: no geometry at all
    bare = _urdf(tmp_path, only_visual.replace("<visual>", "<!--").replace("</visual>", "-->"))
    path.write_text(
        SCENE.format(
            robot=bare.name, extra="    custom bool riskmppi:collisionFromVisual = true\n" + OBSTACLE
        )
    )
    with pytest.raises(SceneError, match="nor <visual> shapes"):
        load_scene_robot(scenes.load(path))


def test_visual_shapes_stand_in_only_where_collisions_are_missing(tmp_path, rng):
    """link1's ellipsoid contains its visual box (every corner); link2 keeps its small collision
    sphere, not its large visual box; the default loads link2 alone."""
    from planner.safety.link_ellipsoids import contains, ellipsoid_table

    urdf = _urdf(tmp_path)
    assert load_robot(urdf).ellipsoid_links == ("link2",)
    robot = load_robot(urdf, collision_from_visual=True)
    assert robot.ellipsoid_links == ("link1", "link2")
    table = ellipsoid_table(robot, cache_dir=tmp_path / "cache")
    centre, axes = table["link1"]
    assert contains(centre, axes, _box_corners([0.06, 0.08, 0.3], [0, 0, 0.15])).all()
    centre, axes = table["link2"]
    u = rng.normal(size=(500, 3))
    sphere = 0.03 * u / np.linalg.norm(u, axis=1, keepdims=True) + [0.1, 0, 0]
    assert contains(centre, axes, sphere).all()
    assert np.linalg.svd(axes, compute_uv=False)[0] < 0.05  # the sphere's, not the 0.4 m box's
    # the default's table is another cache entry (another key), not this one reused
    default = ellipsoid_table(load_robot(urdf), cache_dir=tmp_path / "cache")
    assert set(default) == {"link2"} and len(list((tmp_path / "cache").glob("*.json"))) == 2


def test_newton_gets_the_visual_shapes_as_collisions(tmp_path):
    import newton

    robot = load_robot(_urdf(tmp_path), collision_from_visual=True)
    root = ET.fromstring(robot.collision_urdf_text())
    links = {link.get("name"): link for link in root.findall("link")}
    assert not root.findall(".//visual") and not root.findall(".//material")
    assert len(links["link1"].findall("collision")) == 1  # the visual box
    assert len(links["link2"].findall("collision")) == 1  # its own sphere only
    assert links["link2"].find("collision/geometry/sphere") is not None
    builder = newton.ModelBuilder()
    builder.add_urdf(**robot.newton_urdf_arguments())
    bodies = [str(label).rsplit("/", 1)[-1] for label in builder.body_label]
    shaped = {bodies[b] for b in builder.shape_body if b >= 0}
    assert {"link1", "link2"} <= shaped
    plain = newton.ModelBuilder()
    plain.add_urdf(**load_robot(_urdf(tmp_path)).newton_urdf_arguments())
    plain_bodies = [str(label).rsplit("/", 1)[-1] for label in plain.body_label]
    assert "link1" not in {plain_bodies[b] for b in plain.shape_body if b >= 0}


def test_the_scene_attribute_loads_plans_and_round_trips(tmp_path):
    import scenes
    from scenes.robots import load_scene_robot

    urdf = _urdf(tmp_path)
    path = tmp_path / "scene.usda"
    path.write_text(
        SCENE.format(robot=urdf.name, extra="    custom bool riskmppi:collisionFromVisual = true\n")
    )
    scene = scenes.load(path)
    assert scene.collision_from_visual is True
    assert load_scene_robot(scene).ellipsoid_links == ("link1", "link2")
    assert "collision geometry: the <visual> shapes" in scene.summary()
    out = tmp_path / "saved.usda"
    scenes.save(scene, out)
    assert scenes.load(out).collision_from_visual is True
    path.write_text(SCENE.format(robot=urdf.name, extra=""))
    assert scenes.load(path).collision_from_visual is False


@pytest.mark.parametrize(
    "robot, extra, fragment",
    [
        ("visual_only.urdf", 'custom string riskmppi:collisionFromVisual = "yes"', "expected a bool"),
        ("panda", "custom bool riskmppi:collisionFromVisual = true", "URDF robots only"),
    ],
)
def test_a_bad_attribute_is_named(tmp_path, robot, extra, fragment):
    import scenes

    _urdf(tmp_path)
    path = tmp_path / "scene.usda"
    path.write_text(SCENE.format(robot=robot, extra=f"    {extra}\n"))
    with pytest.raises(SceneError) as info:
        scenes.load(path)
    assert "riskmppi:collisionFromVisual" in str(info.value) and fragment in str(info.value)


def test_links_drawn_but_not_guarded_are_named(tmp_path):
    """link1 has a visual box and no collision: among obstacles, `riskmppi scene` and `riskmppi
    plan` name it; with the flag, or without obstacles, nothing is said. Of example-robot-data's
    arms, the SO-100's gripper and jaw are such links."""
    import subprocess
    import sys

    from conftest import ROOT

    import scenes
    from scenes.robots import example_robot_data_share, visual_only_links

    urdf = _urdf(tmp_path)
    assert visual_only_links(load_robot(urdf)) == ("link1",)
    assert visual_only_links(load_robot(urdf, collision_from_visual=True)) == ()
    so100 = example_robot_data_share() / "example-robot-data/robots/so_arm_description/urdf/so100.urdf"
    assert visual_only_links(load_robot(so100)) == ("gripper", "jaw")
    path = tmp_path / "scene.usda"
    path.write_text(SCENE.format(robot=urdf.name, extra=OBSTACLE))
    assert (
        "note: link(s) link1 of visual_only have <visual> but no <collision>" in scenes.load(path).summary()
    )
    done = subprocess.run(
        [sys.executable, "-m", "planner.cli", "plan", str(path), "--samples", "8", "--steps", "2"],
        capture_output=True, text=True, cwd=ROOT, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0 and "warning: link(s) link1 of visual_only" in done.stderr, done.stderr
    flagged = "    custom bool riskmppi:collisionFromVisual = true\n" + OBSTACLE
    path.write_text(SCENE.format(robot=urdf.name, extra=flagged))
    assert "note:" not in scenes.load(path).summary()
    path.write_text(SCENE.format(robot=urdf.name, extra=""))
    assert "note:" not in scenes.load(path).summary()

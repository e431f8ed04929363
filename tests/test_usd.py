"""USD scenes: round trip through the writer and loader, transforms, and every bad input refused
with an error that names the file, prim and attribute."""

import numpy as np
import pytest

import scenes
from scenes import SceneError
from scenes.shipped import SHIPPED

GOOD = """#usda 1.0
(
    defaultPrim = "World"
)
def Xform "World"
{
    custom string riskmppi:robot = "panda"
    custom double[] riskmppi:start = [0, -0.785, 0, -2.356, 0, 1.571, 0.785]
    custom double riskmppi:riskTolerance = 0.2
    def Sphere "Goal"
    {
        double radius = 0.05
        double3 xformOp:translate = (0.5, 0.1, 0.3)
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }
    def Scope "Obstacles"
    {
        def Xform "Ball"
        {
            custom string riskmppi:polynomial = "x**2 + y**2 + z**2 - r**2"
            custom string[] riskmppi:parameters = ["r"]
            custom string[] riskmppi:distributions = ["uniform(0.1, 0.12)"]
            double3 xformOp:translate = (0.4, 0, 0.5)
            float3 xformOp:rotateXYZ = (0, 0, 90)
            float3 xformOp:scale = (2, 1, 1)
            uniform token[] xformOpOrder = ["xformOp:translate", "xformOp:rotateXYZ", "xformOp:scale"]
        }
    }
}
"""


def write(tmp_path, text, name="scene.usda"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_good_scene_loads_with_transforms(tmp_path):
    scene = scenes.load(write(tmp_path, GOOD))
    assert scene.robot == "panda" and scene.delta == 0.2 and len(scene.start) == 7
    np.testing.assert_allclose(scene.goal_position, [0.5, 0.1, 0.3])
    assert scene.goal_radius == pytest.approx(0.05)
    ball = scene.obstacles[0]
    assert ball.name == "/World/Obstacles/Ball"
    # translate, then rotate 90 deg about z, then scale local x by 2: local x -> world +y, length 2
    np.testing.assert_allclose(ball.to_world(np.array([1.0, 0, 0])), [0.4, 2.0, 0.5], atol=1e-6)
    np.testing.assert_allclose(ball.to_world(np.array([0, 1.0, 0])), [-0.6, 0, 0.5], atol=1e-6)
    assert ball.risk(np.array([[0.4, 0.0, 0.5]]))[0] == 1.0


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_round_trip_shipped_scenes(name, tmp_path):
    original = SHIPPED[name]()
    path = scenes.save(original, tmp_path / f"{name}.usda")
    loaded = scenes.load(path)
    assert loaded.robot == original.robot
    np.testing.assert_allclose(loaded.start, original.start)
    np.testing.assert_allclose(loaded.goal_position, original.goal_position)
    assert loaded.goal_radius == pytest.approx(original.goal_radius)
    assert loaded.delta == original.delta
    assert loaded.max_planning_cycles == original.max_planning_cycles
    assert loaded.motion_noise == original.motion_noise
    assert [o.name for o in loaded.obstacles] == [o.name for o in original.obstacles]
    for a, b in zip(loaded.obstacles, original.obstacles):
        np.testing.assert_allclose(a.local_to_world, b.local_to_world, atol=1e-12)
        assert a.polynomial.almost_equal(b.polynomial)
        assert [d.text for d in a.distributions] == [d.text for d in b.distributions]
        assert a.second_moment_polynomial.almost_equal(b.second_moment_polynomial)


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_committed_scene_files_match_their_builders(name, scenes_dir):
    loaded = scenes.load(scenes_dir / f"{name}.usda")
    built = SHIPPED[name]()
    assert len(loaded.obstacles) == len(built.obstacles)
    for a, b in zip(loaded.obstacles, built.obstacles):
        assert a.mean_polynomial.almost_equal(b.mean_polynomial)
        np.testing.assert_allclose(a.local_to_world, b.local_to_world, atol=1e-12)


def test_mesh_round_trip(tmp_path):
    import trimesh

    scene = SHIPPED["sphere_radius"]()
    box = trimesh.creation.box(extents=(0.2, 0.2, 0.2))
    ob = scene.obstacles[0]
    ob.mesh = (ob.to_world(box.vertices), box.faces)
    loaded = scenes.load(scenes.save(scene, tmp_path / "m.usda"))
    verts, faces = loaded.obstacles[0].mesh
    np.testing.assert_allclose(verts, ob.mesh[0], atol=1e-6)
    np.testing.assert_array_equal(faces, box.faces)


def test_writer_leaves_no_partial_file_on_failure(tmp_path):
    with pytest.raises(SceneError, match="must end in"):
        scenes.save(SHIPPED["sphere_radius"](), tmp_path / "scene.txt")
    assert list(tmp_path.iterdir()) == []


BAD = [
    # (replace this, with this, fragments expected in the message)
    ('custom string riskmppi:robot = "panda"\n', "", ["/World", "riskmppi:robot", "missing"]),
    ('"panda"', '"kuka"', ["riskmppi:robot", "neither a built-in"]),
    # a goal read at the origin, or 1 m wide, while the file says otherwise
    ("        double radius = 0.05\n", "", ["/World/Goal", "radius is not authored", "1 m"]),
    (
        '        uniform token[] xformOpOrder = ["xformOp:translate"]\n    }\n    def Scope',
        "    }\n    def Scope",
        ["/World/Goal", "xformOp:translate is authored but not in xformOpOrder"],
    ),
    (
        "double3 xformOp:translate = (0.5, 0.1, 0.3)",
        "double3 xformOp:translate.timeSamples = { 0: (0.5, 0.1, 0.3) }",
        ["/World/Goal", "xformOp:translate has only time samples"],
    ),
    ('def Sphere "Goal"\n    {', 'def Sphere "Goal" (\n        active = false\n    )\n    {', ["/World/Goal", "inactive"]),
    ('float3 xformOp:scale = (2, 1, 1)', 'float3 xformOp:scale = (2, 1, 1)\n            float xformOp:rotateZ = 30',
     ["/World/Obstacles/Ball", "xformOp:rotateZ is authored but not in xformOpOrder"]),
    (
        'custom string riskmppi:robot = "panda"\n',
        'custom string riskmppi:robot = "panda"\n    double3 xformOp:translate = (1, 0, 0)\n'
        '    uniform token[] xformOpOrder = ["xformOp:translate"]\n',
        ["/World", "xformOpOrder", "/World is transformed", "not the robot"],
    ),
    ("riskmppi:riskTolerance = 0.2", "riskmppi:riskTolerance = 1.5", ["riskmppi:riskTolerance", "(0, 1)"]),
    ("riskmppi:riskTolerance = 0.2", "riskmppi:riskTolerance = 0", ["riskmppi:riskTolerance", "(0, 1)"]),
    ("riskmppi:riskTolerance = 0.2", "riskmppi:riskTolerance = nan", ["riskmppi:riskTolerance"]),
    (
        "custom double riskmppi:riskTolerance = 0.2",
        'custom string riskmppi:riskTolerance = "x"',
        ["riskmppi:riskTolerance", "expected a number"],
    ),
    ("[0, -0.785, 0, -2.356, 0, 1.571, 0.785]", "[]", ["riskmppi:start"]),
    (
        '"x**2 + y**2 + z**2 - r**2"',
        '"sin(x) - r"',
        ["/World/Obstacles/Ball", "riskmppi:polynomial", "function"],
    ),
    ('"x**2 + y**2 + z**2 - r**2"', '"x**0.5 - r"', ["riskmppi:polynomial", "non-negative integer"]),
    ('"x**2 + y**2 + z**2 - r**2"', '"1/x - r"', ["riskmppi:polynomial", "division"]),
    ('"x**2 + y**2 + z**2 - r**2"', '"x**2 - q"', ["riskmppi:polynomial", "unknown name 'q'"]),
    ('"x**2 + y**2 + z**2 - r**2"', "\"__import__('os').system('echo hi')\"", ["riskmppi:polynomial"]),
    (
        '["uniform(0.1, 0.12)"]',
        '["uniform(0.1, 0.12)", "normal(0, 1)"]',
        ["riskmppi:distributions", "2 distributions for 1"],
    ),
    ('["uniform(0.1, 0.12)"]', '["normal(0.1, 0)"]', ["riskmppi:distributions", "std > 0"]),
    ('["uniform(0.1, 0.12)"]', '["uniform(0.2, 0.1)"]', ["riskmppi:distributions", "a < b"]),
    ('["uniform(0.1, 0.12)"]', '["discrete([1, 2], [0.3, 0.3])"]', ["riskmppi:distributions", "sum to"]),
    ('["uniform(0.1, 0.12)"]', '["cauchy(0, 1)"]', ["riskmppi:distributions", "unknown distribution"]),
    (
        "custom string riskmppi:polynomial",
        "custom string riskmppi:polynomialX",
        ["riskmppi:polynomial", "missing"],
    ),
    (
        "float3 xformOp:scale = (2, 1, 1)",
        "float3 xformOp:scale = (0, 1, 1)",
        ["/World/Obstacles/Ball", "singular"],
    ),
    ("double radius = 0.05", "double radius = -1", ["/World/Goal", "radius"]),
    ('def Sphere "Goal"', 'def Cube "Goal"', ["/World/Goal", "Sphere"]),
    ('["r"]', '["x"]', ["riskmppi:parameters"]),
]


@pytest.mark.parametrize("old,new,fragments", BAD)
def test_bad_scenes_are_refused_with_clear_errors(old, new, fragments, tmp_path):
    assert old in GOOD
    path = write(tmp_path, GOOD.replace(old, new, 1))
    with pytest.raises(SceneError) as info:
        scenes.load(path)
    message = str(info.value)
    assert str(path) in message
    for fragment in fragments:
        assert fragment in message, message


def test_a_moment_error_names_the_obstacle_once(tmp_path):
    path = write(tmp_path, GOOD.replace('["uniform(0.1, 0.12)"]', '["uniform(-1e200, 1e200)"]', 1))
    with pytest.raises(SceneError, match="overflows float64") as info:
        scenes.load(path)
    assert str(info.value).count("/World/Obstacles/Ball") == 1, str(info.value)


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(SceneError, match="no such file"):
        scenes.load(tmp_path / "missing.usda")
    with pytest.raises(SceneError, match="not a valid USD file"):
        scenes.load(write(tmp_path, '#usda 1.0\ndef Xform "World" {{{ broken'))
    with pytest.raises(SceneError, match="not a valid USD file"):
        scenes.load(write(tmp_path, "\x00\x01garbage", "bin.usd"))
    with pytest.raises(SceneError, match="no /World"):
        scenes.load(write(tmp_path, '#usda 1.0\ndef Xform "Other" {}\n'))
    with pytest.raises(SceneError, match="directory"):
        scenes.load(tmp_path)


def test_loading_does_not_modify_the_file(tmp_path):
    path = write(tmp_path, GOOD)
    before = path.read_bytes()
    scenes.load(path)
    assert path.read_bytes() == before


def test_obstacles_may_be_grouped_under_transformed_xforms(tmp_path):
    """An Xform under /World/Obstacles without a polynomial, with obstacles under it, is a group:
    its transform places them (it was refused as an obstacle missing riskmppi:polynomial)."""
    grouped = GOOD.replace(
        '        def Xform "Ball"\n',
        '        def Xform "Shelf"\n        {\n            double3 xformOp:translate = (0.1, 0, 0)\n'
        '            uniform token[] xformOpOrder = ["xformOp:translate"]\n        def Xform "Ball"\n',
    ).replace("            uniform token[] xformOpOrder = [\"xformOp:translate\", \"xformOp:rotateXYZ\", \"xformOp:scale\"]\n        }\n",
              "            uniform token[] xformOpOrder = [\"xformOp:translate\", \"xformOp:rotateXYZ\", \"xformOp:scale\"]\n        }\n        }\n")
    assert grouped != GOOD
    plain, nested = scenes.load(write(tmp_path, GOOD)), scenes.load(write(tmp_path, grouped, "grouped.usda"))
    assert [o.name for o in nested.obstacles] == ["/World/Obstacles/Shelf/Ball"]
    np.testing.assert_allclose(nested.obstacles[0].local_to_world[:3, 3], plain.obstacles[0].local_to_world[:3, 3] + [0.1, 0, 0])


def test_a_file_edited_while_usd_still_holds_it_is_read_anew(tmp_path):
    """USD's layer registry keeps a layer that anything still references (a stage a user holds, the
    traceback of an earlier failed load) and Stage.Open reused it unread: the second load of an
    edited scene returned the old content (seen as a stale error in a test that rewrote one file)."""
    from pxr import Usd

    path = write(tmp_path, GOOD)
    held = Usd.Stage.Open(str(path))  # keeps the layer registered
    assert scenes.load(path).delta == pytest.approx(0.2)
    path.write_text(GOOD.replace("riskTolerance = 0.2", "riskTolerance = 0.25"))
    assert scenes.load(path).delta == pytest.approx(0.25)
    assert held is not None


TWO_JOINT_URDF = """<robot name="arm">
  <link name="base"/><link name="l1"/><link name="l2"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" velocity="1" effort="1"/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0.3 0 0"/>
    <axis xyz="0 1 0"/><limit lower="-1" upper="1" velocity="1" effort="1"/></joint>
</robot>"""


def test_urdf_robot_path_relative_to_file(tmp_path):
    (tmp_path / "robots").mkdir()
    urdf = tmp_path / "robots" / "arm.urdf"
    urdf.write_text(TWO_JOINT_URDF)
    text = GOOD.replace('"panda"', '"robots/arm.urdf"').replace(
        "[0, -0.785, 0, -2.356, 0, 1.571, 0.785]", "[0.1, -0.2]"
    )
    scene = scenes.load(write(tmp_path, text))
    assert scene.robot == str(urdf.resolve())


@pytest.mark.parametrize(
    "start,fragment",
    [
        ("[0, 0, 0]", "3 values for the 7 joints"),
        ("[0, -0.785, 0, -2.356, 0, 1.571, 9]", "outside the joint limits"),
    ],
)
def test_start_must_fit_the_robot(start, fragment, tmp_path):
    path = write(tmp_path, GOOD.replace("[0, -0.785, 0, -2.356, 0, 1.571, 0.785]", start))
    with pytest.raises(SceneError) as info:
        scenes.load(path)
    assert fragment in str(info.value) and "riskmppi:start" in str(info.value)


def test_a_stage_in_other_units_or_y_up_is_refused(scenes_dir, tmp_path):
    """Lengths are read as metres in a z-up world: a stage that declares centimetres or y up would
    be planned wrongly, so it is refused, naming the metadata; the shipped metres-and-z-up file loads."""
    text = (scenes_dir / "sphere_radius.usda").read_text()
    assert "metersPerUnit = 1" in text and 'upAxis = "Z"' in text
    scenes.load(scenes_dir / "sphere_radius.usda")
    for old, new, needle in (
        ("metersPerUnit = 1", "metersPerUnit = 0.01", "metersPerUnit = 0.01: riskmppi scenes are in metres"),
        ('upAxis = "Z"', 'upAxis = "Y"', 'upAxis = "Y": riskmppi scenes are z up'),
    ):
        path = tmp_path / "other.usda"
        path.write_text(text.replace(old, new, 1))
        with pytest.raises(SceneError, match=needle):
            scenes.load(path)

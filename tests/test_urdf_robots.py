"""Any arm from its URDF: every arm of example-robot-data and a URDF written here load, match
pytorch-kinematics, get link ellipsoids that contain their geometry, and plan in the closed loop."""

from __future__ import annotations

import pathlib

import numpy as np
import pytest
import torch

from scenes.errors import SceneError
from scenes.robots import example_robot_data_share, load_robot

#: every arm URDF of example-robot-data (relative to its robots/ folder); the other URDFs there are
#: legged robots, humanoids, hands, drones and pendulums.
ARM_URDFS = [
    "panda_description/urdf/panda.urdf",
    "panda_description/urdf/panda_collision.urdf",
    "kinova_description/robots/kinova.urdf",
    "xarm_description/urdf/xarm7.urdf",
    "so_arm_description/urdf/so100.urdf",
    "so_arm_description/urdf/so101.urdf",
    "z1_description/urdf/z1.urdf",
    "ur_description/urdf/ur3_robot.urdf",
    "ur_description/urdf/ur5_robot.urdf",
    "ur_description/urdf/ur10_robot.urdf",
    "ur_description/urdf/ur3_joint_limited_robot.urdf",
    "ur_description/urdf/ur5_joint_limited_robot.urdf",
    "ur_description/urdf/ur10_joint_limited_robot.urdf",
    "ur_description/urdf/ur3_gripper.urdf",
    "ur_description/urdf/ur5_gripper.urdf",
    "talos_data/robots/talos_left_arm.urdf",
    "baxter_description/urdf/baxter.urdf",
]


def _arm(relative: str) -> pathlib.Path:
    return example_robot_data_share() / "example-robot-data/robots" / relative


def _random_q(robot, count: int, rng) -> np.ndarray:
    return rng.uniform(np.maximum(robot.lower, -np.pi), np.minimum(robot.upper, np.pi), (count, robot.nq))


def _pk_link_matrices(robot, q: np.ndarray) -> dict[str, np.ndarray]:
    """{link: (B, 4, 4)} from pytorch-kinematics in float64. pytorch-kinematics ignores <mimic>,
    so every movable joint gets its value here: planned from q, mimic from its master, locked."""
    import pytorch_kinematics as pk

    chain = pk.build_chain_from_urdf(robot.urdf_path.read_bytes()).to(dtype=torch.float64)
    values = {}
    for name in chain.get_joint_parameter_names():
        if name in robot.joint_names:
            value = q[:, robot.joint_names.index(name)]
        elif name in robot.mimic_joints:
            master, multiplier, offset = robot.mimic_joints[name]
            value = multiplier * q[:, robot.joint_names.index(master)] + offset
        else:
            value = np.full(len(q), robot.locked_joints[name])
        values[name] = torch.as_tensor(value, dtype=torch.float64)
    frames = chain.forward_kinematics(values)
    return {name: frames[name].get_matrix().numpy() for name in frames}


@pytest.mark.parametrize("relative", ARM_URDFS)
def test_every_arm_urdf_loads_and_fk_matches_pytorch_kinematics(relative, rng):
    """Load (transmissions, world roots, continuous and mimic joints, package:// meshes), then the
    float64 reference and the Warp kernel (CPU) against pytorch-kinematics at random configurations."""
    import warp as wp

    from kernels.kinematics import BatchedKinematics

    robot = load_robot(_arm(relative))
    assert 5 <= robot.nq <= 8 and robot.ellipsoid_links
    chain = robot.kinematic_chain()
    q = _random_q(robot, 12, rng)
    reference = _pk_link_matrices(robot, q)
    ours = chain.forward_numpy(q)
    fk = BatchedKinematics(chain, (12, 1), "cpu", chain.link_index(robot.end_effector_link))
    link_poses, ee_position, _ = fk.forward(wp.array(q[:, None].astype(np.float32), dtype=wp.float32))
    warp_positions = link_poses.numpy()[:, 0, :, :3]
    for l, link in enumerate(chain.link_names):
        np.testing.assert_allclose(ours[:, l], reference[link], atol=1e-5, err_msg=link)
        np.testing.assert_allclose(warp_positions[:, l], reference[link][:, :3, 3], atol=1e-5, err_msg=link)
    ee = reference[robot.end_effector_link][:, :3, 3]
    np.testing.assert_allclose(ee_position.numpy()[:, 0], ee, atol=1e-5)


def test_an_empty_urdf_is_refused_naming_the_file():
    path = _arm("ur_description/urdf/ur3.urdf")  # a xacro leftover: <robot> without links
    with pytest.raises(SceneError, match=r"ur3\.urdf: URDF has no <link>"):
        load_robot(path)


def test_baxter_mimic_finger_follows_its_planned_master():
    robot = load_robot(_arm("baxter_description/urdf/baxter.urdf"))
    assert robot.mimic_joints == {"l_gripper_r_finger_joint": ("l_gripper_l_finger_joint", -1.0, 0.0)}
    assert "right_s0" in robot.locked_joints and robot.locked_joints["right_s0"] == 0.0


TOY_URDF = """<?xml version="1.0"?>
<robot name="toy">
  <link name="world"/>
  <joint name="world_joint" type="fixed">
    <parent link="world"/><child link="base"/><origin xyz="0 0 0.1"/>
  </joint>
  <link name="base">
    <visual><origin xyz="0 0 0.02"/><geometry><mesh filename="../meshes/base.obj"/></geometry></visual>
    <collision><origin xyz="0 0 -0.05"/><geometry><cylinder radius="0.06" length="0.1"/></geometry></collision>
  </link>
  <joint name="yaw" type="continuous">
    <parent link="base"/><child link="upper"/><origin xyz="0 0 0.05"/><axis xyz="0 0 1"/>
    <limit effort="10" velocity="2"/>
  </joint>
  <link name="upper">
    <collision><origin xyz="0 0 0.15"/><geometry><capsule radius="0.04" length="0.2"/></geometry></collision>
  </link>
  <joint name="shoulder" type="revolute">
    <parent link="upper"/><child link="arm"/><origin xyz="0 0 0.3" rpy="0.1 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" effort="10" velocity="2"/>
  </joint>
  <link name="arm">
    <collision><origin xyz="0.125 0 0" rpy="0 1.5707963 0"/>
      <geometry><mesh filename="file://{stl}" scale="1 1 5"/></geometry></collision>
  </link>
  <joint name="arm_mount" type="fixed">
    <parent link="arm"/><child link="elbow_mount"/><origin xyz="0.25 0 0"/>
  </joint>
  <link name="elbow_mount"/>
  <joint name="elbow" type="revolute">
    <parent link="elbow_mount"/><child link="forearm"/><axis xyz="0 1 0"/>
    <limit lower="-2.5" upper="2.5" effort="10" velocity="2"/>
  </joint>
  <link name="forearm">
    <collision><origin xyz="0.1 0 0"/><geometry><box size="0.2 0.05 0.05"/></geometry></collision>
  </link>
  <joint name="slide" type="prismatic">
    <parent link="forearm"/><child link="carriage"/><origin xyz="0.2 0 0"/><axis xyz="1 0 0"/>
    <limit lower="0" upper="0.05" effort="10" velocity="0.2"/>
  </joint>
  <link name="carriage">
    <collision><geometry><mesh filename="package://toy_description/meshes/hand.dae"/></geometry></collision>
  </link>
  <joint name="finger" type="revolute">
    <parent link="carriage"/><child link="finger"/><origin xyz="0.03 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/>
    <mimic joint="elbow" multiplier="-0.5" offset="0.1"/>
  </joint>
  <link name="finger">
    <collision><origin xyz="0.03 0 0"/><geometry><sphere radius="0.02"/></geometry></collision>
  </link>
  <joint name="tip_joint" type="fixed">
    <parent link="finger"/><child link="tip"/><origin xyz="0.05 0 0"/>
  </joint>
  <link name="tip"/>
  <joint name="gripper" type="prismatic">
    <parent link="carriage"/><child link="jaw"/><origin xyz="0 0.03 0"/><axis xyz="0 1 0"/>
    <limit lower="0" upper="0.02" effort="1" velocity="0.1"/>
  </joint>
  <link name="jaw">
    <collision><geometry><box size="0.02 0.01 0.02"/></geometry></collision>
  </link>
  <transmission name="shoulder_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="shoulder"><hardwareInterface>hardware_interface/PositionJointInterface</hardwareInterface></joint>
    <actuator name="shoulder_motor"><mechanicalReduction>1</mechanicalReduction></actuator>
  </transmission>
</robot>
"""


@pytest.fixture(scope="module")
def toy_urdf(tmp_path_factory) -> pathlib.Path:
    """A ROS-style package folder: toy_description/urdf/toy.urdf with an OBJ (relative URI), a DAE
    (package://) and an STL (file://, outside the package)."""
    import trimesh

    root = tmp_path_factory.mktemp("toy")
    (root / "toy_description/urdf").mkdir(parents=True)
    (root / "toy_description/meshes").mkdir()
    (root / "elsewhere").mkdir()
    trimesh.creation.box(extents=[0.1, 0.1, 0.04]).export(root / "toy_description/meshes/base.obj")
    trimesh.creation.box(extents=[0.05, 0.06, 0.04]).export(root / "toy_description/meshes/hand.dae")
    stl = root / "elsewhere/arm.stl"
    trimesh.creation.cylinder(radius=0.03, height=0.05).export(stl)  # scaled x5 along z: 0.25 m
    urdf = root / "toy_description/urdf/toy.urdf"
    urdf.write_text(TOY_URDF.replace("{stl}", str(stl)))
    return urdf


def test_toy_urdf_loads_with_defaults(toy_urdf, rng):
    robot = load_robot(toy_urdf)
    assert robot.end_effector_link == "tip"  # the deepest link
    assert robot.joint_names == ("yaw", "shoulder", "elbow", "slide")  # the finger mimics the elbow
    assert robot.mimic_joints == {"finger": ("elbow", -0.5, 0.1)}
    assert robot.locked_joints == {"gripper": 0.0}
    np.testing.assert_allclose(robot.lower[0], -2 * np.pi)  # continuous: planned over +-2 pi
    # links with collision geometry that move get an ellipsoid; elbow_mount and tip have none
    assert robot.ellipsoid_links == ("upper", "arm", "forearm", "carriage", "finger", "jaw")
    kinds = {link: [s.kind for s in robot.collision_shapes(link)] for link in robot.ellipsoid_links}
    assert kinds["upper"] == ["capsule"] and kinds["carriage"] == ["mesh"] and kinds["finger"] == ["sphere"]
    q = _random_q(robot, 16, rng)
    reference = _pk_link_matrices(robot, q)
    ours = robot.kinematic_chain().forward_numpy(q)
    for l, link in enumerate(robot.kinematic_chain().link_names):
        np.testing.assert_allclose(ours[:, l], reference[link], atol=1e-5, err_msg=link)
    from planner.viewer.geometry import robot_link_meshes

    meshes = robot_link_meshes(robot)
    np.testing.assert_allclose(meshes["base"].bounds, [[-0.05, -0.05, 0.0], [0.05, 0.05, 0.04]], atol=1e-9)
    assert set(meshes) == {"base", "upper", "arm", "forearm", "carriage", "finger", "jaw"}


@pytest.mark.parametrize(
    "arm", ["toy", "panda", "ur5e", "z1_description/urdf/z1.urdf", "xarm_description/urdf/xarm7.urdf"]
)
def test_reach_bounds_the_end_effector_distance_from_the_base(arm, toy_urdf, rng):
    """RobotDescription.reach against FK at random q over the full limits (the toy has a prismatic
    joint): never exceeded, and within 10 % of the farthest sampled (the sum of the offsets was
    11 % over for the Panda, whose hand's offset lies along its last axis)."""
    if arm == "toy":
        robot = load_robot(toy_urdf)
    else:
        robot = load_robot(arm if "/" not in arm else _arm(arm))
    chain = robot.kinematic_chain()
    q = rng.uniform(robot.lower, robot.upper, (4000, robot.nq))
    q[:, -1] = np.where(rng.random(4000) < 0.5, robot.lower[-1], robot.upper[-1])
    distance = np.linalg.norm(
        chain.forward_numpy(q)[:, chain.link_index(robot.end_effector_link), :3, 3], axis=1
    )
    assert distance.max() <= robot.reach() < 1.1 * distance.max()


def test_toy_urdf_options_and_errors(toy_urdf):
    robot = load_robot(toy_urdf, end_effector="forearm", locked_joints={"gripper": 0.01, "slide": 0.02})
    assert robot.joint_names == ("yaw", "shoulder", "elbow") and robot.locked_joints["slide"] == 0.02
    robot = load_robot(toy_urdf, joints=["shoulder", "yaw"])
    assert robot.joint_names == ("shoulder", "yaw") and robot.locked_joints["elbow"] == 0.0
    assert robot.locked_joints["finger"] == pytest.approx(0.1)  # mimics the locked elbow
    cases = [
        ({"end_effector": "hand"}, r"toy\.urdf: end effector: URDF has no link 'hand'"),
        ({"joints": ["yaw", "wrist"]}, r"toy\.urdf: planned joint 'wrist' is not a joint"),
        ({"joints": ["yaw", "arm_mount"]}, r"planned joint 'arm_mount' is fixed, not movable"),
        ({"joints": ["finger"]}, r"planned joint 'finger' mimics 'elbow': plan that joint instead"),
        ({"joints": ["yaw", "shoulder"], "locked_joints": {"yaw": 0.0}}, r"joints \['yaw'\] are listed twice"),
        ({"end_effector": "forearm", "joints": ["slide"]}, r"no planned joint moves the end effector 'forearm'"),
        ({"locked_joints": {"finger": 0.3}}, r"locked joint 'finger' mimics planned joint 'elbow'"),
        ({"locked_joints": {"nope": 0.3}}, r"locked joint 'nope' is not a joint"),
        ({"end_effector": "forearm", "locked_joints": {"slide": 0.2}}, r"locked joint 'slide': value 0.2 is outside its limits \[0, 0.05\]"),
    ]
    for options, message in cases:
        with pytest.raises(SceneError, match=message):
            load_robot(toy_urdf, **options)
    # locking a joint of the default chain plans the chain without it (not "listed twice")
    robot = load_robot(toy_urdf, end_effector="forearm", locked_joints={"yaw": 0.4})
    assert robot.joint_names == ("shoulder", "elbow") and robot.locked_joints["yaw"] == 0.4
    # a planned joint beyond the end effector moves links but not the hand: noted, not refused
    from scenes.robots import idle_joints, robot_notes

    assert idle_joints(load_robot(toy_urdf)) == ()
    robot = load_robot(toy_urdf, end_effector="forearm", joints=["yaw", "shoulder", "elbow", "slide"])
    assert idle_joints(robot) == ("slide",)
    notes = robot_notes(robot, type("NoObstacles", (), {"obstacles": []})())
    assert len(notes) == 1 and "planned joint(s) slide do not move the end effector forearm" in notes[0]


def test_urdf_errors_name_the_file_and_joint(tmp_path):
    cases = {
        "<robot name='r'><link name='a'/><link name='b'/><joint name='j' type='revolute'><parent link='a'/>"
        "<child link='c'/><axis xyz='0 0 1'/><limit lower='-1' upper='1' effort='1' velocity='1'/></joint></robot>": (
            r"joint 'j': child link 'c' is not defined"
        ),
        "<robot name='r'><link name='a'/><link name='b'/><joint name='j' type='planar'><parent link='a'/>"
        "<child link='b'/></joint></robot>": r"joint 'j': unsupported type 'planar'",
        "<robot name='r'><link name='a'/><link name='b'/><joint name='j' type='spherical'><parent link='a'/>"
        "<child link='b'/></joint></robot>": r"joint\[@name='j'\]: Invalid joint type: spherical",
        "<robot name='r'><link name='a'/><link name='b'/><joint name='j' type='revolute'><parent link='a'/>"
        "<child link='b'/><axis xyz='0 0 0'/><limit lower='-1' upper='1' effort='1' velocity='1'/></joint></robot>": (
            r"joint 'j': axis must be 3 finite numbers"
        ),
        "<robot name='r'><link name='a'/><link name='b'/><joint name='j' type='revolute'><parent link='a'/>"
        "<child link='b'/><mimic joint='k'/><limit lower='-1' upper='1' effort='1' velocity='1'/></joint></robot>": (
            r"joint 'j': mimics 'k', which is no movable joint"
        ),
        "<robot name='r'><link name='a'><collision><geometry><mesh filename='package://nowhere/m.stl'/>"
        "</geometry></collision></link></robot>": r"link 'a' collision: mesh 'package://nowhere/m.stl' not found",
        "<robot name='r'><link name='a'/><link name='b'/></robot>": r"one tree with one root link, found roots",
        "<robot name='r'><link name='a'/><link name='b'><collision><geometry><sphere radius='0.1'/></geometry>"
        "</collision></link><joint name='j' type='revolute'><parent link='a'/><child link='b'/>"
        "<axis xyz='0 0 1'/></joint></robot>": r"joint 'j': revolute joint has no <limit lower=\.\.\. upper=\.\.\.>",
    }
    for k, (text, message) in enumerate(cases.items()):
        path = tmp_path / f"bad{k}.urdf"
        path.write_text(text)
        with pytest.raises(SceneError, match=rf"file {path}: .*{message}"):
            load_robot(path)


def _capsule_surface(radius: float, length: float, count: int, rng) -> np.ndarray:
    """Points on a capsule's surface along z (independent of the code under test)."""
    u = rng.normal(size=(count, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    points = radius * u
    points[:, 2] += np.sign(u[:, 2]) * 0.5 * length  # hemispheres pushed to the ends
    side = rng.uniform(-0.5 * length, 0.5 * length, count)
    angle = rng.uniform(0, 2 * np.pi, count)
    ring = np.stack([radius * np.cos(angle), radius * np.sin(angle), side], axis=1)
    return np.concatenate([points, ring])


def test_toy_ellipsoids_contain_the_geometry_and_are_cached(toy_urdf, tmp_path, rng):
    """Computed on first use into the cache, read back afterwards; each contains its link's shapes
    (points on the analytic capsule, sphere and box surfaces, the mesh vertices)."""
    import trimesh

    from planner.safety.link_ellipsoids import contains, ellipsoid_table

    robot = load_robot(toy_urdf)
    cache = tmp_path / "cache"
    table = ellipsoid_table(robot, cache_dir=cache)
    files = list(cache.glob("*.json"))
    assert len(files) == 1 and set(table) == set(robot.ellipsoid_links)
    stamp = files[0].stat().st_mtime_ns
    again = ellipsoid_table(robot, cache_dir=cache)
    assert files[0].stat().st_mtime_ns == stamp
    for link in robot.ellipsoid_links:
        np.testing.assert_array_equal(again[link][1], table[link][1])
    surface = {
        "upper": _capsule_surface(0.04, 0.2, 2000, rng) + [0, 0, 0.15],
        "finger": rng.normal(size=(2000, 3)),
        "forearm": (rng.uniform(-0.5, 0.5, (2000, 3)) * [0.2, 0.05, 0.05]) + [0.1, 0, 0],
        "carriage": trimesh.load(toy_urdf.parents[1] / "meshes/hand.dae", force="mesh").vertices,
    }
    surface["finger"] = 0.02 * surface["finger"] / np.linalg.norm(surface["finger"], axis=1, keepdims=True)
    surface["finger"] += [0.03, 0, 0]
    for link, points in surface.items():
        centre, axes = table[link]
        assert contains(centre, axes, np.asarray(points)).all(), link
    # the capsule's ellipsoid is not much larger than the capsule (0.04 radius, 0.14 half-length)
    semi = np.linalg.svd(table["upper"][1], compute_uv=False)
    assert semi[0] < 0.14 * 1.5 and semi[2] < 0.04 * 2.0


def test_newton_model_of_the_toy_matches_our_fk(toy_urdf, rng):
    """Newton's importer on ``newton_urdf_arguments`` (capsule height, absolute meshes), its joint
    coordinates filled by ``newton_coordinates`` (locked gripper, mimic finger): Newton's body poses
    equal our FK of every link."""
    import newton
    import warp as wp

    robot = load_robot(toy_urdf, locked_joints={"gripper": 0.015})
    builder = newton.ModelBuilder()
    builder.add_urdf(**robot.newton_urdf_arguments())
    source, scale, offset = robot.newton_coordinates(builder)
    kinds = {int(t) for t in builder.shape_type}
    assert int(newton.GeoType.CAPSULE) in kinds and int(newton.GeoType.MESH) in kinds
    model = builder.finalize(device="cpu")
    state = model.state()
    chain = robot.kinematic_chain()
    for q in _random_q(robot, 3, rng):
        joint_q = np.where(source >= 0, scale * q[np.maximum(source, 0)], 0.0) + offset
        state.joint_q.assign(wp.array(joint_q.astype(np.float32), dtype=wp.float32, device="cpu"))
        newton.eval_fk(model, state.joint_q, state.joint_qd, state)
        body_q = state.body_q.numpy()
        ours = chain.forward_numpy(q)
        for b, label in enumerate(builder.body_label):
            link = str(label).rsplit("/", 1)[-1]
            np.testing.assert_allclose(
                body_q[b, :3], ours[chain.link_index(link), :3, 3], atol=1e-5, err_msg=link
            )


TOY_SCENE = """#usda 1.0
(
    defaultPrim = "World"
)
def Xform "World"
{{
    custom string riskmppi:robot = "{robot}"
    custom double[] riskmppi:start = {start}
    custom double riskmppi:riskTolerance = 0.2
{extra}
    def Sphere "Goal"
    {{
        double radius = 0.05
        double3 xformOp:translate = (0.4, 0.1, 0.5)
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }}
}}
"""


def _write_scene(tmp_path, toy_urdf, start="[0, 0.5, 0.5]", extra="") -> pathlib.Path:
    path = tmp_path / "toy.usda"
    path.write_text(TOY_SCENE.format(robot=toy_urdf, start=start, extra=extra))
    return path


def test_scene_attributes_choose_the_robot_joints(toy_urdf, tmp_path):
    import scenes
    from scenes.robots import load_scene_robot

    extra = (
        '    custom string riskmppi:endEffector = "carriage"\n'
        '    custom string[] riskmppi:joints = ["yaw", "shoulder", "elbow"]\n'
        '    custom string[] riskmppi:lockedJoints = ["slide=0.03", "gripper = 0.01"]\n'
    )
    scene = scenes.load(_write_scene(tmp_path, toy_urdf, extra=extra))
    assert scene.end_effector == "carriage" and scene.joints == ("yaw", "shoulder", "elbow")
    assert scene.locked_joints == {"slide": 0.03, "gripper": 0.01}
    robot = load_scene_robot(scene)
    assert robot.end_effector_link == "carriage" and robot.locked_joints["slide"] == 0.03
    saved = scenes.load(scenes.save(scene, tmp_path / "again.usda"))
    assert (saved.end_effector, saved.joints, saved.locked_joints) == (
        scene.end_effector,
        scene.joints,
        scene.locked_joints,
    )
    assert "locked joints: slide=0.03, gripper=0.01" in scene.summary()


@pytest.mark.parametrize(
    "extra, start, fragment",
    [
        (
            'custom string riskmppi:endEffector = "hand"',
            "[0, 0.5, 0.5, 0]",
            "attribute riskmppi:endEffector: file",
        ),
        (
            'custom string[] riskmppi:joints = ["yaw", "wrist"]',
            "[0, 0]",
            "planned joint 'wrist' is not a joint",
        ),
        ('custom string[] riskmppi:lockedJoints = ["slide"]', "[0, 0.5, 0.5]", "expected 'joint=value'"),
        ('custom string[] riskmppi:lockedJoints = ["slide=1", "slide=2"]', "[0, 0.5, 0.5]", "locked twice"),
        ('custom string[] riskmppi:lockedJoints = ["tip_joint=0"]', "[0, 0.5, 0.5]", "'tip_joint' is fixed"),
        ('custom string[] riskmppi:joints = ["yaw", "elbow"]', "[0, 0.5, 0.5]", "3 values for the 2 joints"),
    ],
)
def test_bad_robot_attributes_name_the_attribute_and_the_joint(toy_urdf, tmp_path, extra, start, fragment):
    import scenes

    with pytest.raises(SceneError, match="prim /World") as error:
        scenes.load(_write_scene(tmp_path, toy_urdf, start=start, extra="    " + extra))
    assert fragment in str(error.value)


def test_builtin_robots_refuse_urdf_options():
    with pytest.raises(SceneError, match="apply to URDF robots only"):
        load_robot("panda", end_effector="panda_link8")


def _reach_scene(robot_path: str, start, joint_offset: float):
    """Goal: the end effector at start with the first joint turned by ``joint_offset``; an uncertain
    ball far behind the robot (certified, never in the way)."""
    from scenes.distributions import parse_distribution
    from scenes.obstacle import UncertainObstacle
    from scenes.polynomial import parse_polynomial
    from scenes.scene import Scene

    robot = load_robot(robot_path)
    chain = robot.kinematic_chain()
    goal_q = np.array(start, dtype=np.float64)
    goal_q[0] += joint_offset
    goal = chain.forward_numpy(goal_q)[chain.link_index(robot.end_effector_link), :3, 3]
    pose = np.eye(4)
    pose[:3, 3] = [-0.6, -0.6, 0.3]
    ball = UncertainObstacle(
        name="/World/Obstacles/Ball",
        polynomial=parse_polynomial("x**2 + y**2 + z**2 - w**2", ("x", "y", "z", "w")),
        parameters=("w",),
        distributions=(parse_distribution("uniform(0.05, 0.06)"),),
        local_to_world=pose,
    )
    return Scene(robot=str(robot_path), start=start, delta=0.1, goal_position=goal, goal_radius=0.03,
                 obstacles=[ball], max_planning_cycles=100, motion_noise="normal(0.05, 0.05)")  # fmt: skip


@pytest.mark.parametrize(
    "robot_path, start",
    [
        ("xarm_description/urdf/xarm7.urdf", [0, -0.5, 0, 0.8, 0, 1.0, 0]),
        ("ur_description/urdf/ur5_robot.urdf", [0, -1.2, 1.2, -1.5, -1.5, 0]),
        ("toy", [0.0, 0.6, 0.8, 0.02]),
    ],
)
def test_gated_closed_loop_reaches_the_goal_on_the_cpu(robot_path, start, toy_urdf, tmp_path):
    """Two arms of example-robot-data and the toy URDF (primitives, a transmission and a mimic
    joint) plan with the safety gate on: every step certified, the goal reached."""
    from planner.loop.closed_loop import ClosedLoop
    from planner.loop.config import ClosedLoopConfig, RunConfig
    from planner.mpc.mppi import MPPIConfig

    path = str(toy_urdf) if robot_path == "toy" else str(_arm(robot_path))
    scene = _reach_scene(path, start, 0.4)
    cfg = ClosedLoopConfig(mppi=MPPIConfig(sample_count=32), run=RunConfig(max_steps=40, audit_draws=10))
    out = ClosedLoop(scene, cfg).run().outcome
    assert out["success"], out
    assert out["certified_steps"] == out["steps"] and out["uncertified_commands"] == 0


def test_newton_arm_drives_a_urdf_arm_with_a_locked_gripper_and_a_mimic_joint(toy_urdf):
    """SO-101 (transmissions, gripper locked at 0.3 rad): Newton's servo tracks q0 + t u on the
    planned joints and holds the gripper. The toy's finger follows its planned elbow."""
    from planner.dynamics.newton_arm import NewtonArm

    robot = load_robot(_arm("so_arm_description/urdf/so101.urdf"), locked_joints={"gripper": 0.3})
    arm = NewtonArm(robot, 2, 0.02)
    q0 = torch.tensor([0.0, 0.3, 0.3, 0.5, 0.0])
    arm.reset(q0)
    u = torch.tensor([0.5, -0.3, 0.2, 0.0, 0.4])
    for _ in range(10):
        q, _ = arm.step(u.expand(2, -1))
    torch.testing.assert_close(q, (q0 + 0.2 * u).expand(2, -1), atol=0.02, rtol=0)
    gripper = robot.newton_coordinates(_newton_builder(robot))[0].tolist().index(-1)
    assert abs(float(arm.state_a.joint_q.numpy()[gripper]) - 0.3) < 0.02
    toy = load_robot(toy_urdf)
    arm = NewtonArm(toy, 1, 0.02)
    q0 = torch.tensor([0.0, 0.6, 0.8, 0.02])
    arm.reset(q0)
    u = torch.tensor([0.3, -0.2, 0.5, 0.0])
    for _ in range(10):
        q, _ = arm.step(u[None])
    torch.testing.assert_close(q[0], q0 + 0.2 * u, atol=0.02, rtol=0)
    names = toy.newton_joint_names(_newton_builder(toy))
    joint_q = arm.state_a.joint_q.numpy()
    expected = -0.5 * joint_q[names.index("elbow")] + 0.1
    assert abs(joint_q[names.index("finger")] - expected) < 0.02


def _newton_builder(robot):
    import newton

    builder = newton.ModelBuilder()
    builder.add_urdf(**robot.newton_urdf_arguments())
    return builder


@pytest.mark.slow
@pytest.mark.parametrize("relative", ARM_URDFS)
def test_every_arm_gets_link_ellipsoids_that_contain_its_collision_geometry(relative, tmp_path, rng):
    """First-use ellipsoids of every arm (computed into a fresh cache) contain every collision
    vertex of their links at random configurations (posed by our FK, checked in the world)."""
    from planner.safety.link_ellipsoids import LinkEllipsoids, contains, ellipsoid_table

    robot = load_robot(_arm(relative))
    table = ellipsoid_table(robot, cache_dir=tmp_path)
    assert set(table) == set(robot.ellipsoid_links)
    ellipsoids = LinkEllipsoids(robot)
    chain = robot.kinematic_chain()
    q = _random_q(robot, 3, rng)
    centres, axes = ellipsoids.nominal(q)
    poses = chain.forward_numpy(q)
    for e, link in enumerate(robot.ellipsoid_links):
        T = poses[:, chain.link_index(link)]
        local = robot.ellipsoid_hull_vertices(link)
        world = np.einsum("bij,vj->bvi", T[:, :3, :3], local) + T[:, None, :3, 3]
        assert contains(centres[:, e], axes[:, e], world, slack=1e-6).all(), link


def test_cli_shows_a_urdf_scene_and_refuses_a_bad_one_in_one_line(toy_urdf, tmp_path, capsys):
    from planner.cli import main

    extra = '    custom string riskmppi:endEffector = "forearm"\n'
    assert main(["scene", str(_write_scene(tmp_path, toy_urdf, extra=extra))]) == 0
    assert "end effector: forearm" in capsys.readouterr().out
    bad = _write_scene(tmp_path, toy_urdf, extra='    custom string riskmppi:endEffector = "hand"\n')
    assert main(["scene", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "end effector: URDF has no link 'hand'" in err
    assert "Traceback" not in err


def test_a_scene_of_a_urdf_with_no_movable_joint_names_that_not_its_empty_start(tmp_path, toy_urdf, capsys):
    """A user's start of no angles for an arm of fixed joints only: the error is the URDF's (no
    movable joint), not the empty start's; an empty start for an arm with joints names the count."""
    from planner.cli import main

    fixed = tmp_path / "fixed.urdf"
    fixed.write_text(
        "<robot name='post'><link name='base'/><link name='top'/>"
        "<joint name='weld' type='fixed'><parent link='base'/><child link='top'/></joint></robot>"
    )
    for robot, expected in (
        (fixed, "URDF has no movable joint"),
        (toy_urdf, "0 values for the 4 joints of toy"),
    ):
        path = tmp_path / f"{pathlib.Path(robot).stem}.usda"
        path.write_text(TOY_SCENE.format(robot=robot, start="[]", extra=""))
        assert main(["scene", str(path)]) == 2
        err = capsys.readouterr().err.strip()
        assert expected in err and len(err.splitlines()) == 1 and "Traceback" not in err


def test_collect_rollouts_of_a_urdf_arm_with_newton():
    """``collect`` (the training data of a learned model) on an xArm7 scene with the Newton
    simulator: (N, H + 1, 2 nq) finite rollouts whose realised joint velocities follow the
    commands (Newton's servo lags, as on the Panda: correlation, not equality)."""
    from planner.dynamics.collect import CollectConfig, collect

    scene = _reach_scene(str(_arm("xarm_description/urdf/xarm7.urdf")), [0, -0.5, 0, 0.8, 0, 1.0, 0], 0.4)
    cfg = CollectConfig(waypoint_count=60, samples_per_waypoint=3, horizon=4, backend="newton", seed=1)
    data = collect(scene, cfg, log=None)
    assert data.states.shape == (180, 5, 14) and data.actions.shape == (180, 4, 7)
    assert np.all(np.isfinite(data.states))
    dq = (data.states[:, 1:, :7] - data.states[:, :-1, :7]) / cfg.dt
    assert np.corrcoef(dq.ravel(), data.actions.ravel())[0, 1] > 0.9


def test_an_unplanned_joint_without_limits_is_locked_at_zero(tmp_path):
    path = tmp_path / "two.urdf"
    path.write_text(
        "<robot name='two'><link name='a'/><link name='b'/><link name='c'/>"
        "<joint name='j' type='revolute'><parent link='a'/><child link='b'/><axis xyz='0 0 1'/>"
        "<limit lower='-1' upper='1' effort='1' velocity='1'/></joint>"
        "<joint name='k' type='revolute'><parent link='a'/><child link='c'/><axis xyz='0 0 1'/></joint></robot>"
    )
    robot = load_robot(path, end_effector="b")
    assert robot.joint_names == ("j",) and robot.locked_joints == {"k": 0.0}
    with pytest.raises(SceneError, match=r"joint 'k': revolute joint has no <limit lower=\.\.\. upper=\.\.\.>"):
        load_robot(path, end_effector="c")


def test_an_empty_or_garbled_collision_mesh_is_named(toy_urdf, tmp_path, capsys):
    """A collision mesh file that holds no solid (an empty STL, bytes that are no mesh) is refused
    naming the file when the link's shape is first needed (its ellipsoid), not as a bare
    "points: need at least 4" from deep in the link ellipsoids; `riskmppi scene` of a scene with
    obstacles flags it as a PROBLEM before any planning (a scene without obstacles builds no
    ellipsoid, so it says nothing)."""
    import shutil

    from planner.cli import main
    from planner.safety.link_ellipsoids import LinkEllipsoids

    root = tmp_path / "copy"  # the module's toy package stays whole for the other tests
    shutil.copytree(toy_urdf.parents[2], root)
    urdf = root / "toy_description/urdf/toy.urdf"
    stl = root / "elsewhere" / "arm.stl"
    urdf.write_text(urdf.read_text().replace(str(toy_urdf.parents[2] / "elsewhere"), str(root / "elsewhere")))
    obstacle = """    def Scope "Obstacles"
    {
        def Xform "Ball"
        {
            custom string[] riskmppi:distributions = ["uniform(0.05, 0.06)"]
            custom string[] riskmppi:parameters = ["w"]
            custom string riskmppi:polynomial = "x**2 + y**2 + z**2 - w**2"
            double3 xformOp:translate = (0.3, -0.3, 0.3)
            uniform token[] xformOpOrder = ["xformOp:translate"]
        }
    }
"""
    (tmp_path / "bare").mkdir()
    bare = _write_scene(tmp_path / "bare", urdf, start="[0, 0.5, 0.5, 0]")
    scene = _write_scene(tmp_path, urdf, start="[0, 0.5, 0.5, 0]", extra=obstacle)
    assert main(["scene", str(scene)]) == 0
    out = capsys.readouterr().out
    assert "obstacles: 1" in out and "PROBLEM" not in out, out
    for content, needle in ((b"", "too few for a solid"), (b"solid x\nnot facets\n" * 3, "collision mesh")):
        stl.write_bytes(content)
        with pytest.raises(SceneError) as info:
            LinkEllipsoids(load_robot(urdf))
        assert f"collision mesh {stl}: " in str(info.value) and needle in str(info.value), str(info.value)
        assert "link 'arm': " in str(info.value)  # plan's refusal names the link, as scene does
        assert main(["scene", str(scene)]) == 0
        out = capsys.readouterr().out
        assert "PROBLEM: link '" in out and f"collision mesh {stl}: " in out, out
        assert main(["scene", str(bare)]) == 0
        out = capsys.readouterr().out
        assert "obstacles: 0" in out and "PROBLEM" not in out, out


def test_ros_extension_elements_that_the_parser_refused_are_ignored(toy_urdf, tmp_path):
    """PR2's <transmission type="..."> blocks (with <rightActuator>, <flexJoint>) and iCub's empty
    <texture/> made urdf_parser_py refuse the whole robot; riskmppi reads neither, so both are
    dropped before parsing, and the robots of example-robot-data that carry them load."""
    extras = """
  <material name="metal"><color rgba="0.5 0.5 0.5 1"/><texture/></material>
  <transmission type="pr2_mechanism_model/WristTransmission" name="wrist_trans">
    <rightActuator name="r_motor" mechanicalReduction="60"/>
    <leftActuator name="l_motor" mechanicalReduction="60"/>
    <flexJoint name="elbow" mechanicalReduction="1"/>
    <rollJoint name="shoulder" mechanicalReduction="1"/>
  </transmission>
  <gazebo reference="forearm"><material>Gazebo/Grey</material></gazebo>
</robot>"""
    urdf = toy_urdf.parent / "toy_extensions.urdf"
    urdf.write_text(toy_urdf.read_text().replace("</robot>", extras))
    plain, extended = load_robot(toy_urdf), load_robot(urdf)
    assert extended.joint_names == plain.joint_names
    q = np.array([0.3, -0.4, 0.5, 0.01])[: plain.nq]
    np.testing.assert_allclose(
        extended.kinematic_chain().forward_numpy(q), plain.kinematic_chain().forward_numpy(q)
    )

    pr2 = load_robot(_arm("pr2_description/urdf/pr2.urdf"), end_effector="r_gripper_tool_frame")
    assert "r_elbow_flex_joint" in pr2.joint_names
    icub = load_robot(_arm("icub_description/robots/icub_reduced.urdf"))
    assert icub.nq > 0

    (tmp_path / "bad.urdf").write_text("<robot name='x'><link name='a'></robot>")
    with pytest.raises(SceneError, match="not a valid URDF"):
        load_robot(tmp_path / "bad.urdf")


def test_a_bad_joint_off_the_chosen_chain_does_not_refuse_the_scene(toy_urdf, tmp_path):
    """A joint that the default chain (to the deepest link) has and the scene's end effector does
    not, with an unusable limit (velocity 0, as on Romeo's left hand), no longer refuses a scene
    that plans the other chain; without the choice it is refused naming the joint, and a wrong
    end effector still names riskmppi:endEffector."""
    import scenes

    urdf = toy_urdf.parent / "toy_slow_slide.urdf"
    text = toy_urdf.read_text()
    slow = text.replace('upper="0.05" effort="10" velocity="0.2"', 'upper="0.05" effort="10" velocity="0"')
    assert slow != text
    urdf.write_text(slow)
    chosen = '    custom string riskmppi:endEffector = "forearm"\n'
    scene = scenes.load(_write_scene(tmp_path, urdf, extra=chosen))
    assert scene.end_effector == "forearm"
    with pytest.raises(SceneError, match=r"riskmppi:robot: cannot load robot .*joint 'slide'.*velocity") as info:
        scenes.load(_write_scene(tmp_path, urdf, start="[0, 0.5, 0.5, 0]"))
    assert "riskmppi:robot" in str(info.value)
    with pytest.raises(SceneError, match=r"riskmppi:endEffector.*no link 'hand'"):
        scenes.load(_write_scene(tmp_path, urdf, extra=chosen.replace("forearm", "hand")))


def test_scene_summary_names_the_default_joints_and_units_and_a_misspelling(toy_urdf, tmp_path, capsys):
    """`riskmppi scene` lists the planned joints also where the scene leaves them to the default
    chain, says which start values are metres (prismatic joints), and a misspelled end effector
    or joint is answered with the closest name."""
    import scenes
    from planner.cli import main

    assert main(["scene", str(_write_scene(tmp_path, toy_urdf, start="[0, 0.5, 0.5, 0.01]"))]) == 0
    out = capsys.readouterr().out
    assert "planned joints (the chain to the end effector): yaw, shoulder, elbow, slide" in out
    assert "] rad (m for the prismatic slide)" in out
    with pytest.raises(SceneError, match=r"no link 'forarm'; did you mean 'forearm'\?"):
        load_robot(toy_urdf, end_effector="forarm")
    with pytest.raises(SceneError, match=r"planned joint 'elbw' is not a joint of the URDF; did you mean 'elbow'\?"):
        load_robot(toy_urdf, joints=["yaw", "elbw"])
    with pytest.raises(SceneError, match=r"planned joint 'YAW' is not a joint of the URDF; did you mean 'yaw'\?"):
        load_robot(toy_urdf, joints=["YAW", "elbow"])
    # a start just outside a limit is shown with the digits that tell it from the limit
    with pytest.raises(SceneError, match=r"shoulder=-2\.0001 not in \[-2, 2\]"):
        scenes.load(_write_scene(tmp_path, toy_urdf, start="[0, -2.0001, 0.5, 0.01]"))


def test_a_file_uri_with_escaped_spaces_finds_its_mesh(toy_urdf, tmp_path):
    """``file:///path/my%20meshes/arm.stl`` is a URI (%20: a space): it was looked up verbatim."""
    import shutil
    import urllib.parse

    folder = tmp_path / "my meshes"
    folder.mkdir()
    shutil.copy(toy_urdf.parents[2] / "elsewhere" / "arm.stl", folder / "arm.stl")
    text = toy_urdf.read_text()
    plain = str(toy_urdf.parents[2] / "elsewhere" / "arm.stl")
    assert plain in text
    urdf = toy_urdf.parent / "toy_uri.urdf"
    urdf.write_text(text.replace(plain, urllib.parse.quote(str(folder / "arm.stl"))))
    assert "%20" in urdf.read_text()
    robot = load_robot(urdf)
    shapes = [s for link in robot.urdf.links for s in robot.collision_shapes(link) if s.mesh_path is not None]
    assert folder / "arm.stl" in [s.mesh_path for s in shapes]

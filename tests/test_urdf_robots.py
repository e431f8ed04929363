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

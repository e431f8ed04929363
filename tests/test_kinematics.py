"""Robot descriptions and Warp batched forward kinematics, against pytorch-kinematics and UR5e DH."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import warp as wp

from kernels.kinematics import BatchedKinematics
from planner.warp_bridge import to_torch, to_warp
from scenes.errors import SceneError
from scenes.robots import load_robot

ROBOTS = ["panda", "ur5e"]


def _random_q(robot, shape, rng):
    lower = np.maximum(robot.lower, -np.pi)
    upper = np.minimum(robot.upper, np.pi)
    return rng.uniform(lower, upper, size=shape + (robot.nq,))


def _pk_link_matrices(robot, q: np.ndarray) -> dict[str, np.ndarray]:
    """Link transforms (B, 4, 4) from pytorch-kinematics in float64 (locked joints at their value)."""
    import pytorch_kinematics as pk

    chain = pk.build_chain_from_urdf(robot.urdf_path.read_bytes()).to(dtype=torch.float64)
    values = {}
    for name in chain.get_joint_parameter_names():
        if name in robot.joint_names:
            values[name] = torch.as_tensor(q[:, robot.joint_names.index(name)])
        else:
            values[name] = torch.full((len(q),), robot.locked_joints[name], dtype=torch.float64)
    frames = chain.forward_kinematics(values)
    return {name: frames[name].get_matrix().numpy() for name in frames}


def _quat_to_matrix(quat):
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(quat.reshape(-1, 4)).as_matrix().reshape(quat.shape[:-1] + (3, 3))


@pytest.mark.parametrize("name", ROBOTS)
def test_numpy_reference_matches_pytorch_kinematics(name, rng):
    robot = load_robot(name)
    chain = robot.kinematic_chain()
    q = _random_q(robot, (16,), rng)
    ours = chain.forward_numpy(q)
    reference = _pk_link_matrices(robot, q)
    for l, link in enumerate(chain.link_names):
        np.testing.assert_allclose(ours[:, l], reference[link], atol=1e-7, err_msg=link)  # pk rounds origins


@pytest.mark.parametrize("name", ROBOTS)
def test_warp_fk_matches_pytorch_kinematics(name, device, rng):
    robot = load_robot(name)
    chain = robot.kinematic_chain()
    N, H = 5, 3
    q = _random_q(robot, (N, H), rng)
    ee = chain.link_index(robot.end_effector_link)
    fk = BatchedKinematics(chain, (N, H), device, end_effector_link=ee)
    link_poses, ee_pos, ee_quat = fk.forward(wp.array(q.astype(np.float32), dtype=wp.float32, device=device))
    poses = link_poses.numpy().reshape(N * H, chain.link_names.__len__(), 7)
    reference = _pk_link_matrices(robot, q.reshape(N * H, -1))
    for l, link in enumerate(chain.link_names):
        np.testing.assert_allclose(poses[:, l, :3], reference[link][:, :3, 3], atol=2e-5, err_msg=link)
        np.testing.assert_allclose(_quat_to_matrix(poses[:, l, 3:]), reference[link][:, :3, :3], atol=2e-5)
    ref_ee = reference[robot.end_effector_link]
    np.testing.assert_allclose(ee_pos.numpy().reshape(-1, 3), ref_ee[:, :3, 3], atol=2e-5)
    np.testing.assert_allclose(_quat_to_matrix(ee_quat.numpy().reshape(-1, 4)), ref_ee[:, :3, :3], atol=2e-5)


def test_warp_fk_base_pose(device, rng):
    robot = load_robot("ur5e")
    chain = robot.kinematic_chain()
    base = np.eye(4)
    base[:3, :3] = _quat_to_matrix(np.array([0.0, 0.0, np.sin(0.4), np.cos(0.4)]))
    base[:3, 3] = [0.3, -0.2, 0.5]
    q = _random_q(robot, (4, 2), rng)
    fk = BatchedKinematics(
        chain, (4, 2), device, end_effector_link=chain.link_index(robot.end_effector_link), base=base
    )
    _, ee_pos, _ = fk.forward(wp.array(q.astype(np.float32), dtype=wp.float32, device=device))
    expected = (base @ chain.forward_numpy(q)[..., chain.link_index(robot.end_effector_link), :, :])[
        ..., :3, 3
    ]
    np.testing.assert_allclose(ee_pos.numpy(), expected, atol=2e-5)


def test_ur5e_matches_published_dh(rng):
    """Standard DH T = prod Rz(theta) Tz(d) Tx(a) Rx(alpha) gives the flange (tool0) pose."""
    robot = load_robot("ur5e")
    chain = robot.kinematic_chain()
    d = [0.1625, 0, 0, 0.1333, 0.0997, 0.0996]
    a = [0, -0.425, -0.3922, 0, 0, 0]
    alpha = [np.pi / 2, 0, 0, np.pi / 2, -np.pi / 2, 0]
    for q in _random_q(robot, (20,), rng):
        T = np.eye(4)
        for i in range(6):
            c, s, ca, sa = np.cos(q[i]), np.sin(q[i]), np.cos(alpha[i]), np.sin(alpha[i])
            T = T @ np.array(
                [
                    [c, -s * ca, s * sa, a[i] * c],
                    [s, c * ca, -c * sa, a[i] * s],
                    [0, sa, ca, d[i]],
                    [0, 0, 0, 1],
                ]
            )
        tool0 = chain.forward_numpy(q)[chain.link_index("tool0")]
        np.testing.assert_allclose(tool0[:3, 3], T[:3, 3], atol=1e-12)
        np.testing.assert_allclose(tool0[:3, 2], T[:3, 2], atol=1e-12)  # flange normal


def test_fk_shares_memory_with_torch(device):
    """q written in torch is what the kernel reads; outputs seen from torch are the Warp buffers."""
    robot = load_robot("panda")
    chain = robot.kinematic_chain()
    fk = BatchedKinematics(chain, (3, 2), device, end_effector_link=chain.link_index(robot.end_effector_link))
    q_torch = torch.zeros((3, 2, robot.nq), dtype=torch.float32, device=device)
    q_wp = to_warp(q_torch, wp.float32, name="q")
    assert q_wp.ptr == q_torch.data_ptr()
    ee_torch = to_torch(fk.ee_position)
    assert ee_torch.data_ptr() == fk.ee_position.ptr and ee_torch.shape == (3, 2, 3)
    fk.forward(q_wp)
    at_zero = ee_torch.clone()
    q_torch[1, 1, 0] = 0.5  # joint 1 turns the arm about world z
    fk.forward(q_wp)
    wp.synchronize_device(device)
    moved = (ee_torch - at_zero).abs().sum(-1) > 1e-4
    assert moved[1, 1] and moved.sum() == 1
    expected = chain.forward_numpy(q_torch.cpu().double().numpy())[
        ..., chain.link_index(robot.end_effector_link), :3, 3
    ]
    np.testing.assert_allclose(ee_torch.cpu().numpy(), expected, atol=2e-5)


def test_check_input_rejects_wrong_shape(device):
    robot = load_robot("ur5e")
    fk = BatchedKinematics(robot.kinematic_chain(), (2, 2), device)
    with pytest.raises(ValueError, match=r"q: expected float32 array of shape \(2, 2, 6\)"):
        fk.check_input(wp.zeros((2, 2, 7), dtype=wp.float32, device=device))
    fk.check_input(wp.zeros((2, 2, 6), dtype=wp.float32, device=device))


@pytest.mark.skipif(not wp.is_cuda_available(), reason="needs CUDA")
def test_fk_graph_capture_replays():
    device = "cuda:0"
    robot = load_robot("panda")
    chain = robot.kinematic_chain()
    fk = BatchedKinematics(chain, (8, 4), device, end_effector_link=chain.link_index(robot.end_effector_link))
    q = wp.zeros((8, 4, robot.nq), dtype=wp.float32, device=device)
    fk.forward(q)  # compile before capture
    with wp.ScopedCapture(device) as capture:
        fk.forward(q)
    q_np = np.random.default_rng(0).uniform(-1, 1, (8, 4, robot.nq)).astype(np.float32)
    q.assign(q_np)
    wp.capture_launch(capture.graph)
    expected = chain.forward_numpy(q_np.astype(np.float64))[
        ..., chain.link_index(robot.end_effector_link), :3, 3
    ]
    np.testing.assert_allclose(fk.ee_position.numpy(), expected, atol=2e-5)


def test_robot_limits_and_newton_layout():
    ur5e = load_robot("ur5e")
    assert ur5e.nq == 6 and ur5e.end_effector_link == "nozzle_tcp"
    np.testing.assert_allclose(ur5e.velocity_limits, np.pi)
    np.testing.assert_allclose(ur5e.upper[2], np.pi)
    panda = load_robot("panda")
    import newton

    builder = newton.ModelBuilder()
    builder.add_urdf(**panda.newton_urdf_arguments())
    source, scale, offset = panda.newton_coordinates(builder)
    assert panda.nq == 7 and source.tolist() == [0, 1, 2, 3, 4, 5, 6, -1, -1]
    np.testing.assert_allclose(scale, [1.0] * 7 + [0.0, 0.0])
    np.testing.assert_allclose(offset, 0.0)
    np.testing.assert_allclose(panda.upper[3], -0.0698)
    args = panda.newton_urdf_arguments()
    assert args["floating"] is False and all(__import__("os").path.isdir(p) for p in args["package_dirs"])


def test_load_robot_from_path_and_errors(tmp_path):
    robot = load_robot("robots/ur5e.urdf", base_dir=load_robot("ur5e").urdf_path.parents[1])
    assert robot.nq == 6 and robot.end_effector_link == "nozzle_tcp"
    with pytest.raises(SceneError, match="expected one of panda, ur5e or a .urdf"):
        load_robot("kuka")
    with pytest.raises(SceneError, match="does not exist"):
        load_robot(tmp_path / "missing.urdf")
    bad = tmp_path / "bad.urdf"
    bad.write_text(
        "<robot><link name='a'/><link name='b'/><joint name='j' type='revolute'><parent link='a'/>"
        "<child link='b'/><axis xyz='0 0 1'/></joint></robot>"
    )
    with pytest.raises(SceneError, match="joint 'j': revolute joint has no <limit lower=\\.\\.\\. upper"):
        load_robot(bad)
    bad.write_text("<robot><link name='a'>")
    with pytest.raises(SceneError, match="not a valid URDF"):
        load_robot(bad)


def test_collision_urdf_text_has_no_visuals_and_absolute_meshes():
    import xml.etree.ElementTree as ET

    robot = load_robot("panda")
    root = ET.fromstring(robot.collision_urdf_text())
    assert not list(root.iter("visual"))
    meshes = [m.get("filename") for m in root.iter("mesh")]
    assert meshes and all(__import__("os").path.isfile(m) for m in meshes)
    assert len(list(root.iter("collision"))) == len(
        list(ET.parse(robot.urdf_path).getroot().iter("collision"))
    )

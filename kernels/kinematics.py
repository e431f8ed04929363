"""Batched forward kinematics of a serial/tree manipulator in Warp (float32).

For every predicted state (n, h) of a (N, H, nq) joint array, with segments in topological order
(see ``scenes.robots.KinematicChain``)::

    X_0 = base                                     (the robot's base pose in the world)
    X_s = X_parent(s) * origin_s * motion_s(scale_s * q[n, h, q_index_s] + offset_s)
    motion_s = rot(axis_s, q) (revolute) | trans(axis_s * q) (prismatic)
    link_l = X_segment(l) * offset_l
    end effector = link_ee (position (3,) [m], quaternion (x, y, z, w))

One thread per state; the segment poses are written to ``segment_poses`` (also an output) and read
back for the children. ``BatchedKinematics`` allocates every output in ``__init__``; ``forward``
launches one kernel and nothing else, so it can be captured in a CUDA graph.
"""

from __future__ import annotations

import numpy as np
import warp as wp
from scipy.spatial.transform import Rotation

__all__ = ["BatchedKinematics", "forward_kinematics_kernel", "matrix_to_transform"]


@wp.kernel
def forward_kinematics_kernel(
    # model
    segment_parent: wp.array(dtype=wp.int32),
    segment_origin: wp.array(dtype=wp.transform),
    segment_axis: wp.array(dtype=wp.vec3),
    segment_type: wp.array(dtype=wp.int32),
    segment_q_index: wp.array(dtype=wp.int32),
    segment_scale: wp.array(dtype=wp.float32),
    segment_offset: wp.array(dtype=wp.float32),
    link_segment: wp.array(dtype=wp.int32),
    link_offset: wp.array(dtype=wp.transform),
    base: wp.transform,
    ee_link: int,
    # inputs
    q_in: wp.array3d(dtype=wp.float32),
    # outputs
    segment_poses_out: wp.array3d(dtype=wp.transform),
    link_poses_out: wp.array3d(dtype=wp.transform),
    ee_position_out: wp.array2d(dtype=wp.vec3),
    ee_quaternion_out: wp.array2d(dtype=wp.quat),
):
    n, h = wp.tid()
    segment_poses_out[n, h, 0] = base
    for s in range(1, segment_parent.shape[0]):
        value = segment_scale[s] * q_in[n, h, segment_q_index[s]] + segment_offset[s]
        axis = segment_axis[s]
        motion = wp.transform_identity()
        if segment_type[s] == 1:
            motion = wp.transform(wp.vec3(0.0), wp.quat_from_axis_angle(axis, value))
        elif segment_type[s] == 2:
            motion = wp.transform(axis * value, wp.quat_identity())
        parent = segment_poses_out[n, h, segment_parent[s]]
        segment_poses_out[n, h, s] = wp.transform_multiply(
            wp.transform_multiply(parent, segment_origin[s]), motion
        )
    for l in range(link_segment.shape[0]):
        pose = wp.transform_multiply(segment_poses_out[n, h, link_segment[l]], link_offset[l])
        link_poses_out[n, h, l] = pose
        if l == ee_link:
            ee_position_out[n, h] = wp.transform_get_translation(pose)
            ee_quaternion_out[n, h] = wp.transform_get_rotation(pose)


def matrix_to_transform(T: np.ndarray) -> np.ndarray:
    """(..., 4, 4) rigid transforms -> (..., 7) [px, py, pz, qx, qy, qz, qw] (Warp's layout)."""
    T = np.asarray(T, dtype=np.float64)
    flat = T.reshape(-1, 4, 4)
    out = np.zeros((len(flat), 7))
    out[:, :3] = flat[:, :3, 3]
    out[:, 3:] = Rotation.from_matrix(flat[:, :3, :3]).as_quat()  # scalar-last, like Warp
    return out.reshape(T.shape[:-2] + (7,))


class BatchedKinematics:
    """Forward kinematics for a fixed batch of states on one Warp device.

    Args:
        chain: ``scenes.robots.KinematicChain`` (segments, links, offsets).
        batch_shape: (N, H): the shape of the leading axes of every q passed to ``forward``.
        device: Warp device string.
        end_effector_link: index into ``chain.link_names`` of the end-effector link.
        base: (4, 4) world pose of the robot's root link (identity when None).

    Outputs (allocated once, overwritten by each ``forward``; share them with torch through
    ``planner.warp_bridge.to_torch``):
        segment_poses (N, H, S) wp.transform; link_poses (N, H, L) wp.transform (world, [m]);
        ee_position (N, H) wp.vec3 [m]; ee_quaternion (N, H) wp.quat (x, y, z, w).
    """

    def __init__(
        self,
        chain,
        batch_shape: tuple[int, int],
        device: str,
        end_effector_link: int = -1,
        base: np.ndarray | None = None,
    ):
        N, H = (int(v) for v in batch_shape)
        if N < 1 or H < 1:
            raise ValueError(f"batch_shape must be two positive counts (N, H), got {batch_shape}")
        self.chain = chain
        self.device = device
        self.batch_shape = (N, H)
        self.nq = len(chain.joint_names)
        self.link_count = len(chain.link_names)
        self.ee_link = int(end_effector_link) % self.link_count
        S = chain.segment_count
        self.segment_parent = wp.array(chain.segment_parent, dtype=wp.int32, device=device)
        self.segment_origin = wp.array(
            matrix_to_transform(chain.segment_origin), dtype=wp.transform, device=device
        )
        self.segment_axis = wp.array(chain.segment_axis, dtype=wp.vec3, device=device)
        self.segment_type = wp.array(chain.segment_type, dtype=wp.int32, device=device)
        # Root segment reads q[.., 0] but never uses it: keep the index valid.
        self.segment_q_index = wp.array(np.maximum(chain.segment_q_index, 0), dtype=wp.int32, device=device)
        # scale_s q + offset_s: 1 and 0 for a planned joint, a mimic joint's multiplier and offset
        self.segment_scale = wp.array(chain.segment_scale, dtype=wp.float32, device=device)
        self.segment_offset = wp.array(chain.segment_offset, dtype=wp.float32, device=device)
        self.link_segment = wp.array(chain.link_segment, dtype=wp.int32, device=device)
        self.link_offset = wp.array(matrix_to_transform(chain.link_offset), dtype=wp.transform, device=device)
        self.base = wp.transform(*matrix_to_transform(np.eye(4) if base is None else base).tolist())
        self.segment_poses = wp.zeros((N, H, S), dtype=wp.transform, device=device)
        self.link_poses = wp.zeros((N, H, self.link_count), dtype=wp.transform, device=device)
        self.ee_position = wp.zeros((N, H), dtype=wp.vec3, device=device)
        self.ee_quaternion = wp.zeros((N, H), dtype=wp.quat, device=device)

    def check_input(self, q: wp.array) -> None:
        """Raise ValueError unless q is a float32 (N, H, nq) array on this device (host-side check,
        done once by callers outside the hot loop)."""
        expected = (*self.batch_shape, self.nq)
        if (
            q.dtype != wp.float32
            or tuple(q.shape) != expected
            or str(q.device) != str(wp.get_device(self.device))
        ):
            raise ValueError(
                f"q: expected float32 array of shape {expected} on {self.device}, "
                f"got {q.dtype.__name__} {tuple(q.shape)} on {q.device}"
            )

    def forward(self, q: wp.array) -> tuple[wp.array, wp.array, wp.array]:
        """q (N, H, nq) float32 [rad | m] -> (link_poses, ee_position, ee_quaternion) (see class)."""
        wp.launch(
            forward_kinematics_kernel,
            dim=self.batch_shape,
            inputs=[
                self.segment_parent,
                self.segment_origin,
                self.segment_axis,
                self.segment_type,
                self.segment_q_index,
                self.segment_scale,
                self.segment_offset,
                self.link_segment,
                self.link_offset,
                self.base,
                self.ee_link,
                q,
            ],
            outputs=[self.segment_poses, self.link_poses, self.ee_position, self.ee_quaternion],
            device=self.device,
        )
        return self.link_poses, self.ee_position, self.ee_quaternion

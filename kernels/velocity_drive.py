"""Joint-velocity drive of a batch of Newton arms: planned joints <-> Newton's flat joint arrays.

Newton keeps every world's joints in one flat array (world b, movable joint k at b * n + k). The
planner's arrays are (B, nq) over the planned joints; ``dof_of_joint`` (nq,) maps planned joint j
to its Newton index k, locked joints (Panda fingers) keep ``locked_value``.

Velocity control as a stiff joint servo (PD on an integrated target), per substep of length h::

    target_q  += h * u            target_qd = u          (planned joints)
    target_q   = locked_value     target_qd = 0          (locked joints)
    target_q   = c target_q[src] + o,  target_qd = c target_qd[src]   (mimic joints, follow_mimics)

Launchers take Warp arrays only (zero-copy torch views come from planner/warp_bridge.py) and
launch one kernel each, so a rollout of H steps can be captured in a CUDA graph.
"""

from __future__ import annotations

import warp as wp

__all__ = ["load_state", "drive_targets", "follow_mimics", "read_state"]


@wp.kernel
def _load_state_kernel(
    # model
    dof_of_joint: wp.array(dtype=wp.int32),
    locked_index: wp.array(dtype=wp.int32),
    locked_value: wp.array(dtype=wp.float32),
    dof_count: int,
    # inputs
    q_in: wp.array2d(dtype=wp.float32),
    qd_in: wp.array2d(dtype=wp.float32),
    # outputs
    joint_q_out: wp.array(dtype=wp.float32),
    joint_qd_out: wp.array(dtype=wp.float32),
    target_q_out: wp.array(dtype=wp.float32),
    target_qd_out: wp.array(dtype=wp.float32),
):
    b, j = wp.tid()
    # the state may be one row for every world (broadcast) or one row per world
    row = wp.min(b, q_in.shape[0] - 1)
    if j < dof_of_joint.shape[0]:
        k = b * dof_count + dof_of_joint[j]
        joint_q_out[k] = q_in[row, j]
        joint_qd_out[k] = qd_in[row, j]
        target_q_out[k] = q_in[row, j]
        target_qd_out[k] = qd_in[row, j]
    else:
        m = j - dof_of_joint.shape[0]
        if m < locked_index.shape[0]:
            k = b * dof_count + locked_index[m]
            joint_q_out[k] = locked_value[m]
            joint_qd_out[k] = 0.0
            target_q_out[k] = locked_value[m]
            target_qd_out[k] = 0.0


@wp.kernel
def _drive_targets_kernel(
    # model
    dof_of_joint: wp.array(dtype=wp.int32),
    dof_count: int,
    substep: float,
    # inputs
    velocity_in: wp.array2d(dtype=wp.float32),
    # outputs
    target_q_out: wp.array(dtype=wp.float32),
    target_qd_out: wp.array(dtype=wp.float32),
):
    b, j = wp.tid()
    k = b * dof_count + dof_of_joint[j]
    u = velocity_in[b, j]
    target_q_out[k] = target_q_out[k] + substep * u
    target_qd_out[k] = u


@wp.kernel
def _read_state_kernel(
    # model
    dof_of_joint: wp.array(dtype=wp.int32),
    dof_count: int,
    # inputs
    joint_q_in: wp.array(dtype=wp.float32),
    joint_qd_in: wp.array(dtype=wp.float32),
    # outputs
    q_out: wp.array2d(dtype=wp.float32),
    qd_out: wp.array2d(dtype=wp.float32),
):
    b, j = wp.tid()
    k = b * dof_count + dof_of_joint[j]
    q_out[b, j] = joint_q_in[k]
    qd_out[b, j] = joint_qd_in[k]


@wp.kernel
def _follow_mimics_kernel(
    # model
    mimic_dof: wp.array(dtype=wp.int32),
    source_dof: wp.array(dtype=wp.int32),
    scale: wp.array(dtype=wp.float32),
    offset: wp.array(dtype=wp.float32),
    dof_count: int,
    with_state: int,
    # outputs (read at the source dof, written at the mimic dof)
    joint_q_out: wp.array(dtype=wp.float32),
    joint_qd_out: wp.array(dtype=wp.float32),
    target_q_out: wp.array(dtype=wp.float32),
    target_qd_out: wp.array(dtype=wp.float32),
):
    b, m = wp.tid()
    k = b * dof_count + mimic_dof[m]
    src = b * dof_count + source_dof[m]
    target_q_out[k] = scale[m] * target_q_out[src] + offset[m]
    target_qd_out[k] = scale[m] * target_qd_out[src]
    if with_state != 0:
        joint_q_out[k] = scale[m] * joint_q_out[src] + offset[m]
        joint_qd_out[k] = scale[m] * joint_qd_out[src]


def follow_mimics(
    mimic_dof,
    source_dof,
    scale,
    offset,
    dof_count,
    world_count,
    with_state,
    joint_q,
    joint_qd,
    target_q,
    target_qd,
    device,
) -> None:
    """Mimic joints follow their planned joint: target (and with_state: joint) q of dof
    ``mimic_dof[m]`` = scale[m] * that of ``source_dof[m]`` + offset[m], qd = scale[m] * qd.
    Launch after ``load_state`` (with_state=True) and after each ``drive_targets``."""
    wp.launch(_follow_mimics_kernel, dim=(world_count, mimic_dof.shape[0]),
              inputs=[mimic_dof, source_dof, scale, offset, dof_count, int(bool(with_state))],
              outputs=[joint_q, joint_qd, target_q, target_qd], device=device)  # fmt: skip


def load_state(
    dof_of_joint,
    locked_index,
    locked_value,
    dof_count,
    world_count,
    q,
    qd,
    joint_q,
    joint_qd,
    target_q,
    target_qd,
    device,
) -> None:
    """Set every world's joints and servo targets to q, qd ((1 or B, nq) [rad], [rad/s])."""
    columns = dof_of_joint.shape[0] + locked_index.shape[0]
    wp.launch(_load_state_kernel, dim=(world_count, columns),
              inputs=[dof_of_joint, locked_index, locked_value, dof_count, q, qd],
              outputs=[joint_q, joint_qd, target_q, target_qd], device=device)  # fmt: skip


def drive_targets(dof_of_joint, dof_count, substep, velocity, target_q, target_qd, device) -> None:
    """Advance the servo targets by one substep of the commands velocity (B, nq) [rad/s]."""
    wp.launch(_drive_targets_kernel, dim=velocity.shape, inputs=[dof_of_joint, dof_count, float(substep), velocity],
              outputs=[target_q, target_qd], device=device)  # fmt: skip


def read_state(dof_of_joint, dof_count, joint_q, joint_qd, q, qd, device) -> None:
    """Gather the planned joints of every world into q, qd (B, nq)."""
    wp.launch(_read_state_kernel, dim=q.shape, inputs=[dof_of_joint, dof_count, joint_q, joint_qd],
              outputs=[q, qd], device=device)  # fmt: skip

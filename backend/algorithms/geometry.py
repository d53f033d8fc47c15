"""SE(2)/SE(3) helpers with one Euler convention for the whole project.

Convention: a 6D pose is (x, y, z, roll, pitch, yaw) in metres and radians, and its
rotation is R = Rz(yaw) @ Ry(pitch) @ Rx(roll) (intrinsic z-y'-x'', the aerospace
convention). Frames are right-handed, x forward, y left, z up. Quaternions are
(qx, qy, qz, qw) as in the TUM format. Every function is vectorised over a leading
axis where that makes sense.
"""

from __future__ import annotations

import numpy as np


def wrap_angle(a):
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_from_euler(roll, pitch, yaw):
    """Rotation matrices (..., 3, 3) from roll, pitch, yaw (broadcast)."""
    roll, pitch, yaw = np.broadcast_arrays(np.asarray(roll, float), np.asarray(pitch, float), np.asarray(yaw, float))
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    R = np.empty(roll.shape + (3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


def euler_from_rot(R):
    """(roll, pitch, yaw) arrays from rotation matrices (..., 3, 3)."""
    R = np.asarray(R, float)
    pitch = np.arcsin(np.clip(-R[..., 2, 0], -1.0, 1.0))
    roll = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    yaw = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    # Gimbal lock: cos(pitch) ~ 0, put everything into yaw.
    lock = np.abs(R[..., 2, 0]) > 1.0 - 1e-12
    if np.any(lock):
        roll = np.where(lock, 0.0, roll)
        yaw = np.where(lock, np.arctan2(-R[..., 0, 1], R[..., 1, 1]), yaw)
    return roll, pitch, yaw


def pose_to_matrix(poses):
    """(..., 6) poses -> (..., 4, 4) homogeneous matrices."""
    p = np.asarray(poses, float)
    T = np.zeros(p.shape[:-1] + (4, 4))
    T[..., :3, :3] = rot_from_euler(p[..., 3], p[..., 4], p[..., 5])
    T[..., :3, 3] = p[..., :3]
    T[..., 3, 3] = 1.0
    return T


def matrix_to_pose(T):
    """(..., 4, 4) matrices -> (..., 6) poses."""
    T = np.asarray(T, float)
    roll, pitch, yaw = euler_from_rot(T[..., :3, :3])
    return np.concatenate([T[..., :3, 3], np.stack([roll, pitch, yaw], axis=-1)], axis=-1)


def invert(T):
    """Inverse of rigid transforms (..., 4, 4)."""
    T = np.asarray(T, float)
    Ti = np.zeros_like(T)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    Ti[..., :3, :3] = Rt
    Ti[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    Ti[..., 3, 3] = 1.0
    return Ti


def relative(Ta, Tb):
    """Tb expressed in the frame of Ta: inv(Ta) @ Tb."""
    return invert(Ta) @ np.asarray(Tb, float)


def transform_points(T, points):
    """Apply one 4x4 transform to (N, 3) points."""
    T = np.asarray(T)
    return points @ T[:3, :3].T.astype(points.dtype) + T[:3, 3].astype(points.dtype)


def rot_from_quat(q):
    """(..., 4) quaternions (qx, qy, qz, qw) -> (..., 3, 3); normalises first."""
    q = np.asarray(q, float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - z * w)
    R[..., 0, 2] = 2 * (x * z + y * w)
    R[..., 1, 0] = 2 * (x * y + z * w)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - x * w)
    R[..., 2, 0] = 2 * (x * z - y * w)
    R[..., 2, 1] = 2 * (y * z + x * w)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def quat_from_rot(R):
    """(..., 3, 3) rotations -> (..., 4) unit quaternions (qx, qy, qz, qw), qw >= 0."""
    R = np.asarray(R, float)
    m = R.reshape(-1, 3, 3)
    q = np.empty((m.shape[0], 4))
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    # Choose the numerically largest component per matrix (Shepperd's method).
    cand = np.stack([tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
    k = np.argmax(cand, axis=1)
    for case in range(4):
        s = k == case
        if not np.any(s):
            continue
        a = m[s]
        if case == 0:
            t = np.sqrt(1.0 + tr[s]) * 2
            q[s] = np.stack([(a[:, 2, 1] - a[:, 1, 2]) / t, (a[:, 0, 2] - a[:, 2, 0]) / t,
                             (a[:, 1, 0] - a[:, 0, 1]) / t, 0.25 * t], axis=1)
        elif case == 1:
            t = np.sqrt(1.0 + a[:, 0, 0] - a[:, 1, 1] - a[:, 2, 2]) * 2
            q[s] = np.stack([0.25 * t, (a[:, 0, 1] + a[:, 1, 0]) / t,
                             (a[:, 0, 2] + a[:, 2, 0]) / t, (a[:, 2, 1] - a[:, 1, 2]) / t], axis=1)
        elif case == 2:
            t = np.sqrt(1.0 + a[:, 1, 1] - a[:, 0, 0] - a[:, 2, 2]) * 2
            q[s] = np.stack([(a[:, 0, 1] + a[:, 1, 0]) / t, 0.25 * t,
                             (a[:, 1, 2] + a[:, 2, 1]) / t, (a[:, 0, 2] - a[:, 2, 0]) / t], axis=1)
        else:
            t = np.sqrt(1.0 + a[:, 2, 2] - a[:, 0, 0] - a[:, 1, 1]) * 2
            q[s] = np.stack([(a[:, 0, 2] + a[:, 2, 0]) / t, (a[:, 1, 2] + a[:, 2, 1]) / t,
                             0.25 * t, (a[:, 1, 0] - a[:, 0, 1]) / t], axis=1)
    q[q[:, 3] < 0] *= -1
    return q.reshape(R.shape[:-2] + (4,))


def rotation_angle(R):
    """Angle (rad) of rotation matrices (..., 3, 3), in [0, pi]."""
    R = np.asarray(R, float)
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(c, -1.0, 1.0))


def se2_to_matrix(xyt):
    """(..., 3) (x, y, yaw) -> (..., 3, 3)."""
    p = np.asarray(xyt, float)
    c, s = np.cos(p[..., 2]), np.sin(p[..., 2])
    T = np.zeros(p.shape[:-1] + (3, 3))
    T[..., 0, 0], T[..., 0, 1], T[..., 0, 2] = c, -s, p[..., 0]
    T[..., 1, 0], T[..., 1, 1], T[..., 1, 2] = s, c, p[..., 1]
    T[..., 2, 2] = 1.0
    return T


def matrix_to_se2(T):
    T = np.asarray(T, float)
    return np.stack([T[..., 0, 2], T[..., 1, 2], np.arctan2(T[..., 1, 0], T[..., 0, 0])], axis=-1)


def se2_compose(a, b):
    """a ⊕ b for (..., 3) SE(2) poses."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack([a[..., 0] + c * b[..., 0] - s * b[..., 1],
                     a[..., 1] + s * b[..., 0] + c * b[..., 1],
                     wrap_angle(a[..., 2] + b[..., 2])], axis=-1)


def se2_relative(a, b):
    """b expressed in the frame of a (⊖a ⊕ b) for (..., 3) SE(2) poses."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack([c * dx + s * dy, -s * dx + c * dy, wrap_angle(b[..., 2] - a[..., 2])], axis=-1)


def interpolate_poses(t_query, t, poses):
    """Interpolate (N, 6) poses at times t_query: linear in position, slerp in rotation.

    Times outside [t[0], t[-1]] are clamped to the ends.
    """
    from scipy.spatial.transform import Rotation, Slerp

    t = np.asarray(t, float)
    poses = np.asarray(poses, float)
    tq = np.clip(np.asarray(t_query, float), t[0], t[-1])
    out = np.empty(tq.shape + (6,))
    for k in range(3):
        out[..., k] = np.interp(tq, t, poses[:, k])
    if len(t) == 1:
        out[..., 3:] = poses[0, 3:]
        return out
    rots = Rotation.from_matrix(rot_from_euler(poses[:, 3], poses[:, 4], poses[:, 5]))
    Rq = Slerp(t, rots)(tq.ravel()).as_matrix().reshape(tq.shape + (3, 3))
    r, p, y = euler_from_rot(Rq)
    out[..., 3], out[..., 4], out[..., 5] = r, p, y
    return out

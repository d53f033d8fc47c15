"""The uos / 3DTK coordinate frame and pose convention, converted to ours at the file boundary.

uos (3DTK) frame: centimetres, left-handed, y up:  x_uos = -y, y_uos = z, z_uos = x of our
right-handed x-forward / y-left / z-up frame in metres. As a matrix, p_uos = S @ p_ours
with S below; det(S) = -1 (the handedness flip).

3DTK pose convention (checked against 3DTK `globals.icc`, `EulerToMatrix4`): a `.pose`
file holds rPos (x, y, z in cm) and rPosTheta (theta_x, theta_y, theta_z in degrees; the
reader converts to radians) and the scan-to-world transform is

    p_world_uos = R_uos @ p_scan_uos + rPos,   R_uos = Rx(theta_x) @ Ry(theta_y) @ Rz(theta_z)

with the usual right-handed rotation matrices applied to the uos coordinate vectors.
`.frames` store that 4x4 matrix in OpenGL column-major order (translation at 12..14).

Ours: T = C @ T_uos @ C^-1 with C = diag(S^T, 1) and cm -> m, i.e.
R = S^T R_uos S (a proper rotation, since S appears twice), t = S^T rPos / 100;
then (roll, pitch, yaw) in our convention (geometry.py). Worked example: theta_y = +90 deg
turns the uos forward axis z_uos towards x_uos (= our right), so it is yaw = -90 deg.
"""

from __future__ import annotations

import numpy as np

from ..algorithms import geometry

# p_uos = S @ p_ours
S = np.array([[0.0, -1.0, 0.0],
              [0.0, 0.0, 1.0],
              [1.0, 0.0, 0.0]])
CM = 100.0


def points_uos_to_ours(points_cm: np.ndarray) -> np.ndarray:
    """(N, 3) uos points in cm -> (N, 3) float64 metres in our frame."""
    p = np.asarray(points_cm, dtype=np.float64)
    return np.stack([p[:, 2], -p[:, 0], p[:, 1]], axis=1) / CM


def points_ours_to_uos(points_m: np.ndarray) -> np.ndarray:
    """(N, 3) metres in our frame -> (N, 3) float64 uos cm."""
    p = np.asarray(points_m, dtype=np.float64)
    return np.stack([-p[:, 1], p[:, 2], p[:, 0]], axis=1) * CM


def rot_xyz(theta) -> np.ndarray:
    """3DTK's rotation Rx(tx) @ Ry(ty) @ Rz(tz) for (..., 3) angles in radians."""
    t = np.asarray(theta, dtype=np.float64)
    sx, cx = np.sin(t[..., 0]), np.cos(t[..., 0])
    sy, cy = np.sin(t[..., 1]), np.cos(t[..., 1])
    sz, cz = np.sin(t[..., 2]), np.cos(t[..., 2])
    R = np.empty(t.shape[:-1] + (3, 3))
    R[..., 0, 0] = cy * cz
    R[..., 0, 1] = -cy * sz
    R[..., 0, 2] = sy
    R[..., 1, 0] = sx * sy * cz + cx * sz
    R[..., 1, 1] = -sx * sy * sz + cx * cz
    R[..., 1, 2] = -sx * cy
    R[..., 2, 0] = -cx * sy * cz + sx * sz
    R[..., 2, 1] = cx * sy * sz + sx * cz
    R[..., 2, 2] = cx * cy
    return R


def xyz_from_rot(R) -> np.ndarray:
    """Inverse of rot_xyz: (..., 3) angles (theta_x, theta_y, theta_z) in radians."""
    R = np.asarray(R, dtype=np.float64)
    ty = np.arcsin(np.clip(R[..., 0, 2], -1.0, 1.0))
    tx = np.arctan2(-R[..., 1, 2], R[..., 2, 2])
    tz = np.arctan2(-R[..., 0, 1], R[..., 0, 0])
    lock = np.abs(R[..., 0, 2]) > 1.0 - 1e-12
    if np.any(lock):  # cos(ty) ~ 0: only tx +- tz is defined; put it all into tz
        tx = np.where(lock, 0.0, tx)
        tz = np.where(lock, np.arctan2(R[..., 1, 0], R[..., 1, 1]), tz)
    return np.stack([tx, ty, tz], axis=-1)


def matrix_uos_to_ours(T_uos) -> np.ndarray:
    """(..., 4, 4) uos transforms (cm) -> (..., 4, 4) ours (m)."""
    T_uos = np.asarray(T_uos, dtype=np.float64)
    T = np.zeros(T_uos.shape)
    T[..., :3, :3] = S.T @ T_uos[..., :3, :3] @ S
    T[..., :3, 3] = np.einsum("ij,...j->...i", S.T, T_uos[..., :3, 3]) / CM
    T[..., 3, 3] = 1.0
    return T


def matrix_ours_to_uos(T) -> np.ndarray:
    """(..., 4, 4) ours (m) -> (..., 4, 4) uos transforms (cm)."""
    T = np.asarray(T, dtype=np.float64)
    T_uos = np.zeros(T.shape)
    T_uos[..., :3, :3] = S @ T[..., :3, :3] @ S.T
    T_uos[..., :3, 3] = np.einsum("ij,...j->...i", S, T[..., :3, 3]) * CM
    T_uos[..., 3, 3] = 1.0
    return T_uos


def uos_pose_to_matrix(rpos_cm, theta_rad) -> np.ndarray:
    """3DTK rPos (cm) and rPosTheta (rad), (..., 3) each -> (..., 4, 4) uos transforms."""
    rpos_cm = np.asarray(rpos_cm, dtype=np.float64)
    R = rot_xyz(theta_rad)
    T = np.zeros(R.shape[:-2] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = rpos_cm
    T[..., 3, 3] = 1.0
    return T


def uos_pose_to_pose(rpos_cm, theta_rad) -> np.ndarray:
    """3DTK pose (cm, rad; uos frame) -> our (..., 6) pose (m, rad)."""
    return geometry.matrix_to_pose(matrix_uos_to_ours(uos_pose_to_matrix(rpos_cm, theta_rad)))


def pose_to_uos_pose(pose) -> tuple[np.ndarray, np.ndarray]:
    """Our (..., 6) pose -> (rPos cm, rPosTheta rad) of 3DTK."""
    T_uos = matrix_ours_to_uos(geometry.pose_to_matrix(pose))
    return T_uos[..., :3, 3], xyz_from_rot(T_uos[..., :3, :3])


def opengl_to_matrix(values16) -> np.ndarray:
    """(..., 16) column-major OpenGL numbers -> (..., 4, 4) matrices."""
    v = np.asarray(values16, dtype=np.float64)
    return np.swapaxes(v.reshape(v.shape[:-1] + (4, 4)), -1, -2)


def matrix_to_opengl(T) -> np.ndarray:
    """(..., 4, 4) -> (..., 16) column-major numbers."""
    T = np.asarray(T, dtype=np.float64)
    return np.swapaxes(T, -1, -2).reshape(T.shape[:-2] + (16,))

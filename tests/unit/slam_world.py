"""A small synthetic 3D world for the SLAM tests: ground, box buildings, poles.

Scans are the world's points within a range of the pose (no occlusion), in the robot
frame, with a little noise; different random samples per scan, so no two scans share
points exactly.
"""

from __future__ import annotations

import numpy as np

from backend.algorithms import geometry


def world_points(rng: np.random.Generator, size: float = 60.0, density: float = 40.0) -> np.ndarray:
    pts = []
    # ground with gentle relief
    g = rng.uniform(-size / 2, size / 2, size=(int(size * size * density / 40), 2))
    pts.append(np.c_[g, 0.02 * np.sin(g[:, 0] / 3) + 0.02 * np.cos(g[:, 1] / 5)])
    # box buildings: walls sampled on their faces
    for cx, cy, w, d, h in [(-15, 12, 10, 6, 8), (12, 14, 8, 8, 6), (14, -12, 12, 5, 10), (-14, -14, 6, 9, 7),
                            (0, 24, 20, 3, 5), (25, 0, 3, 14, 9), (-25, 2, 4, 10, 6)]:
        for sx, sy, lx, ly in [(1, 0, 0, d), (-1, 0, 0, d), (0, 1, w, 0), (0, -1, w, 0)]:
            m = int((lx + ly) * h * density / 4)
            u = rng.uniform(-0.5, 0.5, m)
            z = rng.uniform(0, h, m)
            x = cx + sx * w / 2 + u * lx
            y = cy + sy * d / 2 + u * ly
            pts.append(np.c_[x, y, z])
    # poles and a slanted roof-like plane for 3D structure
    for px, py in [(5, 5), (-6, 4), (4, -6), (-5, -5), (8, 0)]:
        z = rng.uniform(0, 4, 400)
        a = rng.uniform(0, 2 * np.pi, 400)
        pts.append(np.c_[px + 0.15 * np.cos(a), py + 0.15 * np.sin(a), z])
    return np.vstack(pts)


def square_path(n: int, side: float = 16.0) -> np.ndarray:
    """n 6D poses around a square loop (closed: the last pose is near the first)."""
    s = np.linspace(0, 4 * side, n, endpoint=False)
    poses = np.zeros((n, 6))
    for i, v in enumerate(s):
        leg, r = int(v // side), v % side
        corners = [(-side / 2, -side / 2), (side / 2, -side / 2), (side / 2, side / 2), (-side / 2, side / 2)]
        x0, y0 = corners[leg]
        yaw = leg * np.pi / 2
        poses[i, :2] = (x0 + r * np.cos(yaw), y0 + r * np.sin(yaw))
        poses[i, 5] = yaw
        poses[i, 2] = 0.5
    return poses


def make_scans(world: np.ndarray, poses: np.ndarray, rng, max_range: float = 25.0, keep: float = 0.5,
               noise: float = 0.005) -> list[np.ndarray]:
    scans = []
    for p in poses:
        T = geometry.pose_to_matrix(p)
        near = world[np.linalg.norm(world[:, :2] - p[:2], axis=1) < max_range]
        near = near[rng.random(len(near)) < keep]
        local = geometry.transform_points(geometry.invert(T), near) + rng.normal(0, noise, near.shape)
        scans.append(local.astype(np.float32))
    return scans


def drifting_odometry(poses: np.ndarray, rng, yaw_drift: float = 0.01, scale: float = 1.02) -> np.ndarray:
    """Odometry poses: the true increments with a scale error and a yaw bias per step."""
    T = geometry.pose_to_matrix(poses)
    out = [T[0]]
    for i in range(1, len(T)):
        inc = np.linalg.solve(T[i - 1], T[i])
        inc[:3, 3] *= scale
        inc = inc @ geometry.pose_to_matrix([0, 0, 0, 0, 0, yaw_drift + rng.normal(0, 0.002)])
        out.append(out[-1] @ inc)
    return geometry.matrix_to_pose(np.array(out))

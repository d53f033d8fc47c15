"""A smooth drivable path through waypoints, with a speed profile, as truth poses over time."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from ..algorithms import geometry


@dataclass
class SmoothPath:
    """Dense samples of a path (arc length s, x, y, yaw, curvature) and time <-> s from a speed profile."""

    s: np.ndarray
    xy: np.ndarray
    yaw: np.ndarray
    curvature: np.ndarray
    t_of_s: np.ndarray  # time at each sample

    @classmethod
    def through(cls, waypoints, corner_radius: float = 5.0, speed: float = 1.12, max_speed: float = 1.6,
                turn_slowdown: float = 3.0, accel_time: float = 3.0, step: float = 0.05) -> SmoothPath:
        """Polyline with rounded corners, smoothed again so the curvature is continuous.

        speed is the straight-line speed (m/s, 4 km/h = 1.11); in curves the robot slows
        to speed / (1 + turn_slowdown * |curvature|); it starts from rest over accel_time.
        """
        W = np.asarray(waypoints, float)
        dense = _fillet_polyline(W, corner_radius, step)
        sigma = max(1.0, corner_radius * 0.4) / step
        sm = np.c_[gaussian_filter1d(dense[:, 0], sigma, mode="nearest"), gaussian_filter1d(dense[:, 1], sigma, mode="nearest")]
        seg = np.hypot(*np.diff(sm, axis=0).T)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        # Resample uniformly in s, so derivatives are clean.
        su = np.arange(0.0, s[-1], step)
        xy = np.c_[np.interp(su, s, sm[:, 0]), np.interp(su, s, sm[:, 1])]
        dx, dy = np.gradient(xy[:, 0], step), np.gradient(xy[:, 1], step)
        yaw = np.unwrap(np.arctan2(dy, dx))
        curv = gaussian_filter1d(np.gradient(yaw, step), 0.5 / step, mode="nearest")
        v = np.minimum(speed / (1.0 + turn_slowdown * np.abs(curv)), max_speed)
        v = gaussian_filter1d(v, 2.0 / step, mode="nearest")
        # Accelerate from rest: v^2 = 2 a s with a = speed / accel_time.
        v = np.minimum(v, np.sqrt(2.0 * (speed / accel_time) * su + (0.05 * speed) ** 2))
        t = np.concatenate([[0.0], np.cumsum(step / (0.5 * (v[1:] + v[:-1])))])
        return cls(su, xy, yaw, curv, t)

    @property
    def length(self) -> float:
        return float(self.s[-1])

    @property
    def duration(self) -> float:
        return float(self.t_of_s[-1])

    def s_at(self, t):
        return np.interp(t, self.t_of_s, self.s)

    def planar_at(self, t):
        """(x, y, yaw) at times t (yaw continuous, not wrapped)."""
        s = self.s_at(t)
        return np.stack([np.interp(s, self.s, self.xy[:, 0]), np.interp(s, self.s, self.xy[:, 1]),
                         np.interp(s, self.s, self.yaw)], axis=-1)

    def poses_at(self, t, terrain) -> np.ndarray:
        """True 6D robot poses on the terrain at times t: z from the ground, roll and pitch from its slope."""
        p = self.planar_at(np.asarray(t, float))
        x, y, yaw = p[..., 0], p[..., 1], p[..., 2]
        gx, gy = terrain.gradient(x, y)
        g_fwd = gx * np.cos(yaw) + gy * np.sin(yaw)
        g_left = -gx * np.sin(yaw) + gy * np.cos(yaw)
        pitch = -np.arctan(g_fwd)  # nose up on a rising slope (R = Rz Ry Rx: +pitch tips x down)
        roll = np.arctan(g_left * np.cos(pitch))
        return np.stack([x, y, terrain.height(x, y), roll, pitch, geometry.wrap_angle(yaw)], axis=-1)

    def distance_to(self, pts) -> np.ndarray:
        """Distance of (N, 2) points to the path (to its dense samples)."""
        from scipy.spatial import cKDTree

        d, _ = cKDTree(self.xy).query(np.asarray(pts, float).reshape(-1, 2))
        return d


def _fillet_polyline(W: np.ndarray, r: float, step: float) -> np.ndarray:
    """Sample a polyline densely, replacing each inner corner by a circular arc of radius <= r."""
    out = [W[0]]
    cur = W[0]
    for i in range(1, len(W) - 1):
        a, b, c = W[i - 1], W[i], W[i + 1]
        u1 = (b - a) / np.linalg.norm(b - a)
        u2 = (c - b) / np.linalg.norm(c - b)
        turn = np.arctan2(u1[0] * u2[1] - u1[1] * u2[0], u1 @ u2)
        if abs(turn) < 1e-3:
            continue
        rr = min(r, 0.45 * np.linalg.norm(b - a) / max(np.tan(abs(turn) / 2), 1e-6),
                 0.45 * np.linalg.norm(c - b) / max(np.tan(abs(turn) / 2), 1e-6))
        d = rr * np.tan(abs(turn) / 2)
        p1, p2 = b - u1 * d, b + u2 * d
        out.append(_line(cur, p1, step))
        nrm = np.array([-u1[1], u1[0]]) * np.sign(turn)
        centre = p1 + nrm * rr
        a0 = np.arctan2(*(p1 - centre)[::-1])
        n = max(2, int(abs(turn) * rr / step))
        ang = a0 + np.sign(turn) * np.linspace(0, abs(turn), n)
        out.append(centre + rr * np.c_[np.cos(ang), np.sin(ang)])
        cur = p2
    out.append(_line(cur, W[-1], step))
    return np.concatenate([np.atleast_2d(o) for o in out])


def _line(a, b, step):
    n = max(2, int(np.linalg.norm(b - a) / step))
    return a + (b - a) * np.linspace(0, 1, n)[:, None]

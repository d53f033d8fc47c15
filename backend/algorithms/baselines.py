"""The paper's baselines as trajectories at the scan times: Odometry, OdometryGyro, GPS.

Odometry and OdometryGyro are the dataset's 10 Hz streams interpolated at the scan
timestamps (they stay in the odometry frame; metrics move paths into the map frame by
the start pose). GPS has no attitude: the position is the fixes interpolated to the
scan times (map frame, z = 0 since the paper scores in 2D), the heading the direction
of travel between successive fixes that lie at least `min_move` apart (a standing
robot keeps its last heading).
"""

from __future__ import annotations

import numpy as np

from .geometry import wrap_angle
from .strategy_names import BASELINES
from .trajectory import Trajectory


def stream_at_scans(stream: Trajectory, scan_times: np.ndarray, name: str) -> Trajectory:
    if stream is None or len(stream) == 0:
        raise ValueError(f"{name}: the dataset has no such stream")
    t = np.asarray(scan_times, dtype=np.float64)
    st, first = np.unique(stream.timestamps, return_index=True)  # logs repeat stamps (ACES)
    if len(st) < len(stream.timestamps) or np.any(np.diff(stream.timestamps) < 0):
        stream = Trajectory(st, stream.poses[first])
    return Trajectory(t, stream.at_times(t), indices=np.arange(len(t)), name=name,
                      meta={"frame": "odometry", "source": name})


def odometry(ds) -> Trajectory:
    return stream_at_scans(ds.odometry, ds.scan_timestamps, "odometry")


def odometry_gyro(ds) -> Trajectory:
    return stream_at_scans(ds.odometry_gyro, ds.scan_timestamps, "odometry-gyro")


def gps_trajectory(timestamps: np.ndarray, xy: np.ndarray, quality: np.ndarray, scan_times: np.ndarray,
                   min_move: float = 0.5) -> Trajectory:
    """GPS path at scan times from fixes (K,) times, (K, 2) map-frame xy, (K,) quality."""
    t = np.asarray(timestamps, float)
    xy = np.asarray(xy, float)
    ok = (np.asarray(quality) > 0) & np.all(np.isfinite(xy), axis=1)
    t, xy = t[ok], xy[ok]
    if len(t) < 2:
        raise ValueError("gps: fewer than two valid fixes")
    ts = np.asarray(scan_times, float)
    pos = np.stack([np.interp(ts, t, xy[:, 0]), np.interp(ts, t, xy[:, 1])], axis=1)
    # Heading: from each fix to the next one at least min_move away, at their mid time.
    h_t, h_yaw = [], []
    j = 0
    for i in range(len(t)):
        j = max(j, i + 1)
        while j < len(t) and np.hypot(*(xy[j] - xy[i])) < min_move:
            j += 1
        if j >= len(t):
            break
        d = xy[j] - xy[i]
        h_t.append(0.5 * (t[i] + t[j]))
        h_yaw.append(np.arctan2(d[1], d[0]))
    if not h_t:
        yaw = np.zeros(len(ts))
    else:
        h_t, h_yaw = np.asarray(h_t), np.unwrap(np.asarray(h_yaw))
        order = np.argsort(h_t, kind="stable")
        yaw = wrap_angle(np.interp(ts, h_t[order], h_yaw[order]))
    poses = np.zeros((len(ts), 6))
    poses[:, :2] = pos
    poses[:, 5] = yaw
    return Trajectory(ts, poses, indices=np.arange(len(ts)), name="gps", meta={"frame": "map", "source": "gps"})


def gps(ds, min_move: float = 0.5) -> Trajectory:
    if ds.gps is None:
        raise ValueError("gps: the dataset has no GPS fixes")
    g = ds.gps
    return gps_trajectory(g.timestamps, g.xy, g.quality, ds.scan_timestamps, min_move)


def baseline(ds, name: str) -> Trajectory:
    if name == "odometry":
        return odometry(ds)
    if name == "odometry-gyro":
        return odometry_gyro(ds)
    if name == "gps":
        return gps(ds)
    raise ValueError(f"baseline: {name!r}, expected one of {', '.join(BASELINES)}")

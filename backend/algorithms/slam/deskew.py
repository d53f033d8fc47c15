"""2D scans deskewed for the robot's turn during the laser's sweep, the turn rate from the odometry."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .. import geometry
from ..icp import deskew_turn

if TYPE_CHECKING:
    from .config import SlamConfig


def turn_rates(poses: np.ndarray, timestamps: np.ndarray, max_dt: float = 1.0, fixed_period: bool = False) -> np.ndarray:
    """Turn rate (rad/s) at each pose from its neighbours' headings (central differences; one
    side, or 0, where a neighbour is more than max_dt away or not later / earlier).

    fixed_period: the poses are taken as evenly spaced over the stamps' span, (max - min) / (n - 1)
    (for logs whose stamps are unreliable but whose records are in order, e.g. Intel's bursts of
    stamps 1 ms apart); the heading differences are then divided by that step.
    """
    yaw = np.asarray(poses, float)[:, 5]
    t = np.asarray(timestamps, float)
    n = len(yaw)
    if fixed_period and n > 1:
        period = float(t.max() - t.min()) / (n - 1)
        t = np.arange(n) * period if period > 0 else t
    w = np.zeros(n)
    for i in range(n):
        a, b = max(i - 1, 0), min(i + 1, n - 1)
        if a < i and not (0 < t[i] - t[a] <= max_dt):
            a = i
        if b > i and not (0 < t[b] - t[i] <= max_dt):
            b = i
        if b > a:
            w[i] = geometry.wrap_angle(yaw[b] - yaw[a]) / (t[b] - t[a])
    return w


def deskewed(scans, initial_poses, timestamps, cfg: SlamConfig) -> tuple[list, str | None]:
    """The scans deskewed for the turn during the sweep (cfg.deskew), or unchanged with the
    reason when the stamps cannot time them.

    Stamps that go back in processing order are not the acquisition times (Intel: 631 of
    13,631 records), and then even the fixed-period rates are wrong: every deskew of Intel
    made it worse (docs/benchmarks-radish-icp.md)."""
    d = cfg.deskew
    if timestamps is None:
        return list(scans), "deskew skipped: the scans have no timestamps to time the sweep"
    back = int(np.count_nonzero(np.diff(np.asarray(timestamps, float)) < 0))
    if back:
        return list(scans), (f"deskew skipped: {back} of {len(scans) - 1} timestamps go back in processing "
                             "order, so they do not time the scans")
    w = turn_rates(initial_poses, timestamps, fixed_period=d.deskew_fixed_period)
    if d.deskew_max_rate > 0:
        w[np.abs(w) > np.radians(d.deskew_max_rate)] = 0.0
    return [deskew_turn(s_, w[k] * d.deskew_sweep) for k, s_ in enumerate(scans)], None

"""The line sweep taken out of a rotating unit's points (virtual_scan.unsweep_points): a scan of
a box room assembled as the ScanDriveDuo's recorder does (each line at its instant, the drive
angle read at the first beam) while the beams were really measured one after the other, the
drive and the robot turning on. Compensated, the points are the unswept ones again."""

import numpy as np
import pytest

from backend.algorithms import reference_error as re_
from backend.algorithms import virtual_scan as vsm
from backend.algorithms.geometry import invert, pose_to_matrix
from backend.algorithms.map_registration import RegistrationConfig, register_scan

PERIOD, LINES, N_BEAMS = 1.2, 90, 181  # the ScanDriveDuo: 2 x 90 lines over a half turn, 181 beams a line
SWEEP = 0.5 / 75.0  # the LMS 291's half mirror turn
DRIVE = np.pi / PERIOD
ROOM = (-9.0, 11.0, -7.0, 6.0, 0.0, 7.0)  # x0, x1, y0, y1, floor, ceiling of the world's box room, m
WALLS = np.array([[ROOM[0], ROOM[2], ROOM[1], ROOM[2]], [ROOM[1], ROOM[2], ROOM[1], ROOM[3]],
                  [ROOM[1], ROOM[3], ROOM[0], ROOM[3]], [ROOM[0], ROOM[3], ROOM[0], ROOM[2]]])


def _cast(o, d):
    """Distance along unit rays d (K, 3) from o (K, 3) to the box room's faces (from inside)."""
    lo, hi = np.array(ROOM[0::2]), np.array(ROOM[1::2])
    with np.errstate(divide="ignore"):
        t = np.where(d > 0, (hi - o) / d, np.where(d < 0, (lo - o) / d, np.inf))
    return t.min(axis=1)


def _scan(start, speed, yaw_rate, mount, sweep=SWEEP, robot_turns_in_line=False, every=3):
    """(assembled points, true points) of one scan in the robot frame at its start, and the line
    motion (LINES, 4, 4). The robot drives at `speed` along its heading, turning at yaw_rate;
    mount: the unit in the robot frame (x, y, z, roll, pitch, yaw). robot_turns_in_line: the
    robot's pose at each beam's own time (a real robot); else at its line's instant."""
    x0, y0, yaw0 = start

    def pose(t):  # (K, 6) robot pose at times t: an arc
        t = np.atleast_1d(t)
        yaw = yaw0 + yaw_rate * t
        if yaw_rate:
            x = x0 + speed / yaw_rate * (np.sin(yaw) - np.sin(yaw0))
            y = y0 - speed / yaw_rate * (np.cos(yaw) - np.cos(yaw0))
        else:
            x, y = x0 + speed * t * np.cos(yaw0), y0 + speed * t * np.sin(yaw0)
        return np.column_stack([x, y, np.zeros_like(t), np.zeros_like(t), np.zeros_like(t), yaw])

    M = pose_to_matrix(np.asarray(mount, float))
    lines = np.arange(2 * LINES)[::every]  # both scanners, every few lines
    beams = np.arange(N_BEAMS)[::every]
    L, B = np.meshgrid(lines, beams, indexing="ij")
    L, B = L.ravel(), B.ravel()
    t_line = (L % LINES) * (PERIOD / LINES)
    delay = B / (N_BEAMS - 1) * sweep
    az = np.deg2rad(L * 2.0)  # the drive angle the recorder reads at the line's instant
    el = np.deg2rad(-90.0 + B)
    T_line = pose_to_matrix(pose(t_line))
    T_beam = pose_to_matrix(pose(t_line + delay)) if robot_turns_in_line else T_line
    U = T_beam @ M  # the unit at the time of measuring (the robot's pose then)

    def direction(a):
        return np.column_stack([np.cos(el) * np.cos(a), np.cos(el) * np.sin(a), np.sin(el)])

    d_true = np.einsum("kij,kj->ki", U[:, :3, :3], direction(az + DRIVE * delay))  # the beam really went here
    r = _cast(U[:, :3, 3], d_true)
    world = U[:, :3, 3] + r[:, None] * d_true
    T0i = invert(pose_to_matrix(pose(0.0))[0])
    true = world @ T0i[:3, :3].T + T0i[:3, 3]
    # the recorder: the range along the drive angle read at the line's instant, at the line's pose
    seen_unit = direction(az) * r[:, None]
    seen = np.einsum("kij,kj->ki", (T0i[None] @ T_line @ M)[:, :3, :3], seen_unit) + (T0i[None] @ T_line @ M)[:, :3, 3]
    motion = T0i[None] @ pose_to_matrix(pose(np.arange(LINES) * (PERIOD / LINES)))
    return seen, true, motion


def _sweep(mount=(0.0, 0.0, 0.8, 0.0, 0.0, 0.0), sweep=SWEEP):
    return vsm.LineSweep(sweep=sweep, drive_rate=DRIVE, period=PERIOD, lines=LINES, mount=mount)


@pytest.mark.parametrize("speed, yaw_rate", [(0.0, 0.0), (1.1, 0.0), (1.1, np.deg2rad(-12.0)), (0.8, np.deg2rad(20.0))])
def test_compensated_swept_points_are_the_unswept_ones(speed, yaw_rate):
    mount = (0.0, 0.0, 0.8, 0.0, 0.0, 0.0)
    seen, true, motion = _scan((0.5, -0.3, 0.4), speed, yaw_rate, mount)
    before = np.linalg.norm(seen - true, axis=1)
    assert np.median(before) > 0.01  # the sweep moves the points: 0.5 deg at the horizon, cm on the walls
    fixed = vsm.unsweep_points(seen, _sweep(mount), motion, 0.0)
    after = np.linalg.norm(fixed - true, axis=1)
    # every point back where it was; a point next to the unit's axis (the floor below it, the
    # ceiling above) may lie on two lines' planes as the robot drives on, and is turned about the
    # other line's axis: off by at most the sweep's turn times the drive's travel between them
    far = np.hypot(seen[:, 0], seen[:, 1]) > 2.0
    assert far.mean() > 0.5 and after[far].max() < 1e-9
    assert after.max() < np.deg2rad(1.0) * 1.1 * PERIOD * max(speed, 0.1)


def test_an_off_axis_unit_on_a_turning_robot():
    """The unit off the robot's origin and tilted about its own yaw; the robot really turning
    during each line (its pose at the beam's time): the drive turns the beam about the unit's
    axis, the robot about its own origin."""
    mount = (0.3, -0.1, 0.9, 0.0, 0.0, 0.2)
    rate = np.deg2rad(25.0)
    seen, true, motion = _scan((0.0, 0.0, 0.0), 0.0, rate, mount, robot_turns_in_line=True)
    fixed = vsm.unsweep_points(seen, _sweep(mount), motion, rate)
    after = np.linalg.norm(fixed - true, axis=1)
    far = np.hypot(seen[:, 0], seen[:, 1]) > 2.0
    assert after[far].max() < 1e-9 and after.max() < 0.01
    # without the robot's share it is not: its turn over the beam's delay is left
    partial = np.linalg.norm(vsm.unsweep_points(seen, _sweep(mount), motion, 0.0) - true, axis=1)
    assert np.median(partial) > 1e-3


def test_zero_sweep_is_the_identity():
    seen, _, motion = _scan((0.5, -0.3, 0.4), 1.1, 0.1, (0.0, 0.0, 0.8, 0.0, 0.0, 0.0))
    assert np.array_equal(vsm.unsweep_points(seen, _sweep(sweep=0.0), motion, 0.3), seen)
    assert vsm.unsweep_points(np.zeros((0, 3)), _sweep(), motion).shape == (0, 3)
    with pytest.raises(ValueError, match="line_poses"):
        vsm.unsweep_points(seen, _sweep(), motion[:10])
    with pytest.raises(ValueError, match="drive_rate"):
        vsm.LineSweep(sweep=SWEEP, drive_rate=0.0, period=PERIOD, lines=LINES)


def test_registration_of_compensated_points_has_no_yaw_bias():
    """The reference's pose from the wall points: as assembled, its yaw is off by the sweep
    (reference_error.sweep_yaw at the points' elevation); compensated, by nothing."""
    mount = (0.0, 0.0, 0.8, 0.0, 0.0, 0.0)
    pose = np.array([0.5, -0.3, 0.4])
    seen, _, motion = _scan(tuple(pose), 0.0, 0.0, mount, every=1)
    walls = (seen[:, 2] > 0.5) & (seen[:, 2] < 6.5)  # not the floor, not the ceiling
    cfg = RegistrationConfig(map_corner_sigma=0.0)
    est, _, ok, *_ = register_scan(seen[walls, :2], pose, WALLS, cfg)
    assert ok
    predicted = re_.sweep_yaw([0.0], re_.scan_elevations([seen[walls]], 0.8),
                              re_.ErrorModelConfig(line_sweep=SWEEP, drive_rate=DRIVE))[0]
    assert est[2] - pose[2] == pytest.approx(predicted, rel=0.1) and predicted > np.deg2rad(0.3)
    fixed = vsm.unsweep_points(seen, _sweep(mount), motion)
    est2, _, ok2, *_ = register_scan(fixed[walls, :2], pose, WALLS, cfg)
    assert ok2 and abs(est2[2] - pose[2]) < np.deg2rad(0.01)


class _Scans:
    def __init__(self, clouds):
        self.c = clouds

    def __len__(self):
        return len(self.c)

    def __getitem__(self, i):
        return self.c[i]


def test_extract_virtual_scans_compensates_only_when_asked_and_known():
    mount = (0.0, 0.0, 0.8, 0.0, 0.0, 0.0)
    seen, _, motion = _scan((0.5, -0.3, 0.4), 1.1, 0.0, mount)
    scans = _Scans([seen.astype(np.float32)])
    att = np.zeros((1, 2))
    cfg = vsm.VirtualScanConfig(n_points=0, thin_cell=0.0)
    plain = vsm.extract_virtual_scans(scans, att, cfg)
    kw = {"line_poses": motion[None], "turn_rates": [0.0]}
    off = vsm.extract_virtual_scans(scans, att, vsm.VirtualScanConfig(n_points=0, thin_cell=0.0, compensate_sweep=False),
                                    sweep=_sweep(mount), **kw)
    zero = vsm.extract_virtual_scans(scans, att, cfg, sweep=_sweep(mount, sweep=0.0), **kw)
    on = vsm.extract_virtual_scans(scans, att, cfg, sweep=_sweep(mount), **kw)
    # switched off or a sweep of 0: the virtual scans as before, bit for bit, and no compensation recorded
    for v in (off, zero):
        assert v.line_sweep is None and np.array_equal(v.scans[0], plain.scans[0])
    assert on.line_sweep is not None and on.line_sweep["sweep"] == SWEEP
    assert not np.array_equal(on.scans[0], plain.scans[0])
    with pytest.raises(ValueError, match="line motions"):
        vsm.extract_virtual_scans(scans, att, cfg, sweep=_sweep(mount), line_poses=motion[None][:0], turn_rates=[0.0])

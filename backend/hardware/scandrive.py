"""The RTS/ScanDriveDuo 3D scanner: two 2D line scanners on a continuously rotating drive.

Each SICK LMS 291 scans a vertical half plane (181 beams from straight down to straight
up, 1 deg apart). The two scanners sit back to back on a drive that turns about the
vertical axis, so while the drive turns 180 deg the pair sweeps the full circle: one 3D
scan is 180 lines x 181 beams = 32,580 beams in 1.2 s with 2 deg between lines. Both
scanners record a line at the same instant, so line i and line i + 90 share a timestamp.

Because the robot keeps driving while the drive turns, every line is taken from another
robot pose: a scan is skewed. `raw_to_points` undoes that with the robot poses at the
line times (motion compensation) and expresses all points in the robot frame at the
scan's reference time (the time of its first line).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from ..algorithms import geometry


@dataclass(frozen=True)
class ScanDriveConfig:
    n_lines: int = 180  # lines per 3D scan (both scanners together)
    n_beams: int = 181  # beams per line
    beam_resolution_deg: float = 1.0  # angle between beams inside a line
    first_beam_deg: float = -90.0  # elevation of beam 0 (straight down)
    scan_period: float = 1.2  # seconds per 3D scan (drive turns 180 deg)
    max_range: float = 80.0  # metres; no return beyond
    min_range: float = 0.9  # metres; closer hits are the robot itself, dropped
    range_noise: float = 0.01  # metres, 1 sigma (LMS 291: about 1 cm)
    mount_xyz: tuple[float, float, float] = (0.0, 0.0, 0.8)  # scanner centre in the robot frame
    mount_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def n_beams_per_scan(self) -> int:
        return self.n_lines * self.n_beams

    @property
    def line_step_deg(self) -> float:
        return 360.0 / self.n_lines

    @property
    def lines_per_scanner(self) -> int:
        return self.n_lines // 2

    def mount_matrix(self) -> np.ndarray:
        return geometry.pose_to_matrix(np.array([*self.mount_xyz, *self.mount_rpy], float))

    def drive_angles(self) -> np.ndarray:
        """Azimuth (rad) of each line in the sensor frame; line i looks at i * 2 deg."""
        return np.deg2rad(np.arange(self.n_lines) * self.line_step_deg)

    def beam_elevations(self) -> np.ndarray:
        return np.deg2rad(self.first_beam_deg + np.arange(self.n_beams) * self.beam_resolution_deg)

    def line_time_offsets(self) -> np.ndarray:
        """Seconds after the scan start at which each line is taken (scanner 2 mirrors scanner 1)."""
        k = np.arange(self.n_lines) % self.lines_per_scanner
        return k * (self.scan_period / self.lines_per_scanner)

    def beam_directions(self) -> np.ndarray:
        """(n_lines, n_beams, 3) unit directions in the sensor frame."""
        return _beam_directions(self).copy()


@functools.lru_cache(maxsize=8)
def _beam_directions(config: ScanDriveConfig) -> np.ndarray:
    """ScanDriveConfig.beam_directions, made once per configuration (read-only: every scan uses it)."""
    az = config.drive_angles()[:, None]
    el = config.beam_elevations()[None, :]
    ce = np.cos(el)
    d = np.stack(np.broadcast_arrays(ce * np.cos(az), ce * np.sin(az), np.sin(el)), axis=-1)
    d.flags.writeable = False
    return d


def _turned_beam_directions(config: ScanDriveConfig, beam_turn: np.ndarray) -> np.ndarray:
    """(n_lines, n_beams, 3) beam directions with each beam's azimuth turned on by beam_turn (rad)."""
    turn = np.asarray(beam_turn, float)
    if turn.shape != (config.n_lines, config.n_beams):
        raise ValueError(f"beam_turn: shape {turn.shape}, expected {(config.n_lines, config.n_beams)}")
    az = config.drive_angles()[:, None] + turn
    el = config.beam_elevations()[None, :]
    ce = np.cos(el)
    return np.stack(np.broadcast_arrays(ce * np.cos(az), ce * np.sin(az), np.sin(el)), axis=-1)


def _rotate_lines(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R[l] @ v[l, b] for (n_lines, 3, 3) and (n_lines, n_beams, 3): np.einsum("lij,lbj->lbi", R, v)
    bit for bit (einsum adds the j terms as (0 + 2) + 1), in a third of its time."""
    out = np.empty(np.broadcast_shapes(v.shape, (R.shape[0], 1, 3)))
    for i in range(3):
        out[..., i] = (R[:, None, i, 0] * v[..., 0] + R[:, None, i, 2] * v[..., 2]) + R[:, None, i, 1] * v[..., 1]
    return out


@dataclass
class RawScan:
    """What the scanner reports: per line its drive angle and time, per beam a range (and, from a
    synchronised recorder, each beam's turn since its line's angle).

    ranges are NaN where no echo came back (sky, beyond max range, the robot itself).
    """

    start_time: float
    line_times: np.ndarray  # (n_lines,) float64
    drive_angles: np.ndarray  # (n_lines,) float64 rad
    ranges: np.ndarray  # (n_lines, n_beams) float32 m
    classes: np.ndarray | None = None  # (n_lines, n_beams) uint8 true class (simulation only)
    config: ScanDriveConfig = field(default_factory=ScanDriveConfig)
    # (n_lines, n_beams) rad: the drive's turn since its line's angle at each beam, as a
    # synchronised recorder knows it (timing.ScanTiming.recorder_beam_turn); None: every beam
    # on its line's drive angle.
    beam_turn: np.ndarray | None = None

    @property
    def valid(self) -> np.ndarray:
        return np.isfinite(self.ranges)


def line_rays(config: ScanDriveConfig, line_poses: np.ndarray) -> np.ndarray:
    """World rays (n_lines, n_beams, 6) = origin + unit direction, from robot poses (n_lines, 6)."""
    T = geometry.pose_to_matrix(line_poses) @ config.mount_matrix()  # sensor pose per line
    d = _rotate_lines(T[:, :3, :3], _beam_directions(config))
    o = np.broadcast_to(T[:, None, :3, 3], d.shape)
    return np.concatenate([o, d], axis=-1)


def simulate_raw_scan(world, line_poses: np.ndarray, start_time: float, rng: np.random.Generator,
                      config: ScanDriveConfig = ScanDriveConfig()) -> RawScan:
    """Cast every beam of one scan into `world` from the true robot poses at the line times."""
    rays = line_rays(config, line_poses).reshape(-1, 6)
    t_hit, cls = world.cast(rays)
    r = t_hit + rng.standard_normal(t_hit.shape) * config.range_noise
    bad = ~np.isfinite(t_hit) | (t_hit > config.max_range) | (t_hit < config.min_range)
    r[bad] = np.nan
    cls = np.where(bad, 0, cls).astype(np.uint8)
    shape = (config.n_lines, config.n_beams)
    return RawScan(start_time, start_time + config.line_time_offsets(), config.drive_angles(),
                   r.reshape(shape).astype(np.float32), cls.reshape(shape), config)


def raw_to_points(raw: RawScan, line_poses: np.ndarray | None = None, ref_pose: np.ndarray | None = None,
                  keep_invalid: bool = False):
    """3D points (N, 3) float32 in the robot frame at the reference time, and the beam mask.

    line_poses (n_lines, 6) are the robot poses at the line times in any fixed frame
    (odometry is good enough: only the motion inside 1.2 s matters) and ref_pose the pose
    at the reference time in the same frame. Without poses the scan is assembled as if
    the robot stood still (no motion compensation).
    """
    cfg = raw.config
    d = _beam_directions(cfg) if raw.beam_turn is None else _turned_beam_directions(cfg, raw.beam_turn)
    M = cfg.mount_matrix()
    if line_poses is None:
        T = np.broadcast_to(M, (cfg.n_lines, 4, 4))
    else:
        ref = line_poses[0] if ref_pose is None else ref_pose
        T = geometry.invert(geometry.pose_to_matrix(ref))[None] @ geometry.pose_to_matrix(line_poses) @ M
    r = raw.ranges.astype(np.float64)
    p_sensor = d * r[..., None]
    p = _rotate_lines(T[:, :3, :3], p_sensor) + T[:, None, :3, 3]
    mask = np.isfinite(r)
    if keep_invalid:
        return p.reshape(-1, 3).astype(np.float32), mask.reshape(-1)
    return p[mask].astype(np.float32), mask.reshape(-1)

"""Drive a simulated robot through a world and record a Dataset (scans, odometry, gyro, GPS, map, truth).

Time runs from 0 at the first scan's first line; the scanner scans back to back, so
scan i starts at i * 1.2 s and its points are in the robot frame at that time. The
truth is the exact 6D robot pose at each scan's start. Every random stream is seeded
from (seed, stream id), so the same seed gives byte-identical arrays, and the first N
scans of a long run equal a run of N scans (the scans bit for bit; the streams except
their very last gyro sample, whose rate a shorter run takes from the step before).
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass, field

import numpy as np

from ..algorithms.trajectory import Trajectory
from ..dataset import Dataset, Manifest, Scans
from . import campus as campus_mod
from .gps import GpsConfig, gps_fixes
from .odometry import GyroConfig, OdometryConfig, fuse_odometry_gyro, simulate_gyro, simulate_wheel_odometry
from .realism import Realism, ideal
from .realism import profile as realism_profile
from .scandrive import ScanDriveConfig, raw_to_points, simulate_raw_scan
from .scenario import Scenario
from .vibration import BodyVibration, VibrationConfig

BUILTIN = ("campus", "campus-mini")
TRUTH_RATE = 100.0  # Hz, the sampling of the true motion the sensors see


@dataclass
class SimulationConfig:
    scanner: ScanDriveConfig = field(default_factory=ScanDriveConfig)
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    gyro: GyroConfig = field(default_factory=GyroConfig)
    gps: GpsConfig = field(default_factory=GpsConfig)
    vibration: VibrationConfig = field(default_factory=VibrationConfig)
    # m, bound of the surveyed map's corner error (the paper's ALK: <= 4 cm); 0: the exact outlines.
    # Stored in the manifest as map_accuracy_m, the survey accuracy the reference's error model takes.
    map_noise: float = 0.04
    # The real robot's error sources (realism.py): all of them by default; realism.ideal() for none.
    realism: Realism = field(default_factory=lambda: realism_profile("realistic"))

    @classmethod
    def ideal(cls, **kw) -> SimulationConfig:
        """The earlier simulator: no realistic source (its data byte for byte)."""
        return cls(realism=ideal(), **kw)


def builtin_scenario(name: str, map_noise: float = 0.04, surfaces=None) -> Scenario:
    if surfaces is None:
        world, layout = campus_mod.campus_world(survey_noise=float(map_noise))
    else:
        world, layout = campus_mod.campus_world(survey_noise=float(map_noise), surfaces=surfaces)
    streets = [layout.streets, campus_mod.mini_path()]
    if name == "campus":
        return Scenario("campus", world, layout.path, campus_mod.CAMPUS_SCANS, source="builtin:campus",
                        extra={"landmark_poor": list(campus_mod.LANDMARK_POOR),
                               "hill": list(campus_mod.HILL[:3]), "last_loop_after": 700}, streets=streets)
    if name == "campus-mini":
        return Scenario("campus-mini", world, campus_mod.mini_path(), campus_mod.MINI_SCANS, source="builtin:campus-mini",
                        streets=streets)
    raise ValueError(f"unknown built-in world {name!r} (choose one of {', '.join(BUILTIN)})")


def simulate(world_name_or_map, seed: int = 0, n_scans: int | None = None, progress=None,
             config: SimulationConfig | None = None, name: str | None = None, path_waypoints=None,
             with_scans: bool = True) -> Dataset:
    """Simulate a built-in world ('campus', 'campus-mini'), a Scenario, or a world on a ReferenceMap / MapFile.

    progress: callable(done, total) called after each scan. with_scans=False skips the
    3D scans (the streams, map and truth only: quick, for calibrating the sensors).
    """
    cfg = config or SimulationConfig()
    if not (np.isfinite(cfg.map_noise) and 0 <= cfg.map_noise <= 1.0):
        raise ValueError(f"map_noise: {cfg.map_noise} m must be in [0, 1]")
    if isinstance(world_name_or_map, Scenario):
        sc = world_name_or_map
    elif isinstance(world_name_or_map, str):
        sc = builtin_scenario(world_name_or_map, cfg.map_noise, cfg.realism.surfaces)
    else:
        from .mapworld import map_scenario

        sc = map_scenario(world_name_or_map, seed=seed, n_scans=n_scans, path_waypoints=path_waypoints,
                          survey_noise=cfg.map_noise, surfaces=cfg.realism.surfaces)
    n = sc.n_scans if n_scans is None else int(n_scans)
    period = cfg.scanner.scan_period
    max_scans = int((sc.path.duration - 1e-6) // period)
    if n < 1 or n > max_scans:
        raise ValueError(f"n_scans: {n} outside 1..{max_scans} (the path of {sc.name!r} lasts {sc.path.duration:.0f} s)")
    t_end = n * period
    # The recorder stamps lines late (timing): the streams run on a little, so the last lines'
    # stamps lie inside them and a shorter run's scans stay those of a longer one.
    t_streams = t_end + (0.2 if cfg.realism.timing is not None else 0.0)
    scan_t = np.arange(n) * period

    # The true motion, densely sampled: every sensor derives from it.
    truth_t = np.arange(0.0, t_streams + 1e-9, 1.0 / TRUTH_RATE)
    poses_at = _true_poses(sc, cfg, seed)
    truth_p = poses_at(truth_t)

    motion = cfg.realism.motion
    mkw = {} if motion is None else {"motion": motion, "motion_rng": _rng(seed, 54)}
    odo, wheel_ds = simulate_wheel_odometry(truth_t, truth_p, _rng(seed, 1), cfg.odometry, **mkw)
    imu = simulate_gyro(truth_t, truth_p, _rng(seed, 2), cfg.gyro)
    fkw = {} if motion is None else {"motion": motion, "motion_rng": _rng(seed, 55)}
    og = fuse_odometry_gyro(odo.timestamps, wheel_ds, imu, truth_t, truth_p, _rng(seed, 3), cfg.gyro, **fkw)

    gps_t = np.arange(0.0, t_end + 1e-9, 1.0 / cfg.gps.rate)
    gps_true = poses_at(gps_t)
    blockage = sc.world.sky_blockage(gps_true[:, :2], gps_true[:, 2])
    gps = gps_fixes(gps_t, gps_true[:, :3], blockage, _rng(seed, 4), cfg.gps, sc.crs, sc.offset)

    clouds, classes = [], []
    offs = cfg.scanner.line_time_offsets()
    scanner = _realistic_scanner(sc, cfg, seed) if with_scans and cfg.realism.scanner_sources else None
    stamps = scan_t.copy()  # the recorder's stamp of each scan's first line
    for i in range(n if with_scans else 0):
        line_t = scan_t[i] + offs
        if scanner is None:
            raw = simulate_raw_scan(sc.world, poses_at(line_t), scan_t[i], _rng(seed, 100 + i), cfg.scanner)
        else:
            raw = scanner.scan(poses_at, scan_t[i], i)
            stamps[i] = raw.line_times[0]
        # Motion compensation with the robot's own estimate (OdometryGyro) at the recorded
        # line stamps, as on the real robot.
        est = _at_times_near(og, np.r_[raw.line_times[0], raw.line_times])
        pts, mask = raw_to_points(raw, est[1:], est[0])
        clouds.append(pts)
        classes.append(raw.classes.reshape(-1)[mask])
        if progress is not None:
            progress(i + 1, n)

    # The truth: the exact pose at the true time of each scan's first line, filed under its stamp.
    truth = Trajectory(stamps, poses_at(scan_t), indices=np.arange(n), name="truth",
                       meta={"source": "simulation"})
    s_cfg = cfg.scanner
    manifest = Manifest(
        name=name or sc.name, n_scans=n, crs=sc.crs, offset=tuple(sc.offset), simulated=True,
        provenance={"source": sc.source or sc.name, "seed": int(seed), "generator": "refpath simulator",
                    "created": dt.datetime.now(dt.UTC).isoformat(timespec="seconds")},
        extra={**sc.extra, "points_per_scan": s_cfg.n_beams_per_scan, "lines_per_scan": s_cfg.n_lines,
               "beams_per_line": s_cfg.n_beams, "scan_period": s_cfg.scan_period,
               "scan_reference": "start of the scan (first line)", "start_pose": truth.poses[0].tolist(),
               "path_length_m": float(sc.path.s_at(t_end)), "scanner": _cfg_dict(s_cfg),
               "map_accuracy_m": float(sc.extra.get("map_accuracy_m", cfg.map_noise)),
               **({"vibration": _cfg_dict(cfg.vibration)} if cfg.vibration.rms_deg > 0 else {}),
               **_line_sweep_extra(cfg.realism.timing),
               "realism": cfg.realism.to_json()},
    )
    ds = Dataset(manifest, stamps, Scans.from_list(clouds, classes) if with_scans else None, odometry=odo, odometry_gyro=og,
                 imu=imu, gps=gps, map=sc.world.reference_map, truth=truth)
    ds.validate()
    return ds


def _line_sweep_extra(timing) -> dict:
    """The manifest's line_sweep_s (the sweep the points still hold, for the reference pipeline):
    0 from a recorder that took it out itself (synchronised); else not written, as before."""
    left = None if timing is None else timing.sweep_left_in_points_s
    return {} if left is None else {"line_sweep_s": float(left)}


def _at_times_near(tr: Trajectory, t: np.ndarray) -> np.ndarray:
    """tr.at_times(t) from the samples around t only: each pose is interpolated between its two
    neighbouring samples, so the numbers are the same, without converting the whole trajectory."""
    ts = tr.timestamps
    i0 = max(int(np.searchsorted(ts, t.min(), side="right")) - 2, 0)
    i1 = min(int(np.searchsorted(ts, t.max(), side="left")) + 2, len(ts))
    return tr.subset(slice(i0, i1)).at_times(t)


def _true_poses(sc: Scenario, cfg: SimulationConfig, seed: int):
    """The true 6D robot pose at any times: the path on the terrain, plus the body's vibration
    and, realistic, the ride's jolts (kerb ramps, cobbles, grass edges)."""
    vib = BodyVibration(cfg.vibration, _rng(seed, 5))
    if cfg.realism.motion is None:
        return lambda t: vib.apply(t, sc.path.poses_at(t, sc.world.terrain))
    from .motion import RideDisturbance

    ride = RideDisturbance(cfg.realism.motion, sc.path, float(sc.path.duration), _rng(seed, 53))
    return lambda t: ride.apply(t, vib.apply(t, sc.path.poses_at(t, sc.world.terrain)))


def _realistic_scanner(sc: Scenario, cfg: SimulationConfig, seed: int):
    from .recording import RealisticScanner

    dyn = None
    if cfg.realism.dynamics is not None:
        from .dynamic import DynamicWorld

        dyn = DynamicWorld(cfg.realism.dynamics, sc.world, sc.streets or [sc.path], sc.path,
                           float(sc.path.duration), _rng(seed, 56))
    return RealisticScanner(cfg.scanner, cfg.realism, lambda stream: _rng(seed, stream), sc.world, dyn)


def _rng(seed: int, stream: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), int(stream)])


def _cfg_dict(c) -> dict:
    from dataclasses import asdict

    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(c).items()}


def raw_scan(world_name: str, seed: int, index: int, config: SimulationConfig | None = None):
    """Scan `index` (0-based) of a built-in run as the scanner saw it: (RawScan, true line poses (n_lines, 6)).

    The same numbers the dataset's scan was made from (same seed stream), before motion
    compensation; raw_to_points(raw, line_poses, line_poses_at_start) gives the exact points.
    Calls for the same run share its recording (world, true motion, scanner, moving objects).
    """
    cfg = config or SimulationConfig()
    sc, poses_at, scanner = _recording(world_name, seed, cfg)
    t0 = index * cfg.scanner.scan_period
    poses = poses_at(t0 + cfg.scanner.line_time_offsets())
    if scanner is not None:
        return scanner.scan(poses_at, t0, index), poses
    return simulate_raw_scan(sc.world, poses, t0, _rng(seed, 100 + index), cfg.scanner), poses


_RECORDING: dict = {}  # the last run raw_scan re-made: (world, seed, repr(config)) -> its parts


def _recording(world_name: str, seed: int, cfg: SimulationConfig):
    """(scenario, true poses at times, realistic scanner or None) of a built-in run, kept for the next call."""
    key = (world_name, int(seed), repr(cfg))  # the config's repr spells out every parameter
    if key not in _RECORDING:
        _RECORDING.clear()
        sc = builtin_scenario(world_name, cfg.map_noise, cfg.realism.surfaces)
        scanner = _realistic_scanner(sc, cfg, seed) if cfg.realism.scanner_sources else None
        _RECORDING[key] = (sc, _true_poses(sc, cfg, seed), scanner)
    return _RECORDING[key]

"""The scanner of one realistic recording: true rays, moving objects, the LMS's range physics, stamps.

`scandrive.simulate_raw_scan` is the ideal scanner (nominal calibration, instantaneous
lines, Gaussian noise on a static world). This one holds what is fixed for a recording
(the drawn miscalibration, latency, range bias, the moving agents) and makes each scan
from it. The RawScan it returns carries the recorder's line stamps, the nominal geometry
and, from a synchronised recorder, each beam's drive turn as the recorder knows it, so
`raw_to_points` assembles it as the recorder would: with the nominal calibration and the
stamped times.
"""

from __future__ import annotations

import numpy as np

from .realism import Realism
from .scandrive import RawScan, ScanDriveConfig, line_rays


class RealisticScanner:
    def __init__(self, config: ScanDriveConfig, realism: Realism, rng_for, world, dynamic_world=None):
        """rng_for(stream) -> a seeded Generator; streams 50-52 are this recording's, scans use their own."""
        self.config, self.realism, self.world, self.dynamic, self._rng = config, realism, world, dynamic_world, rng_for
        self.calibration = self.timing = self.range_model = None
        if realism.calibration is not None:
            from .scanner_calibration import ScannerCalibration

            self.calibration = ScannerCalibration.draw(realism.calibration, rng_for(50))
        if realism.timing is not None:
            from .timing import ScanTiming

            self.timing = ScanTiming(realism.timing, rng_for(51))
        if realism.range is not None:
            from .lidar import LidarRangeModel

            self.range_model = LidarRangeModel(realism.range, rng_for(52))

    def true_rays(self, line_poses: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """(n_lines, n_beams, 6) rays as the real unit casts them, and each beam's delay after its line."""
        cfg = self.config
        beam_dt = self.timing.beam_time_offsets(cfg) if self.timing is not None else None
        if self.calibration is not None:
            return self.calibration.sensor_rays(cfg, line_poses, beam_dt), beam_dt
        if beam_dt is not None:
            from .scanner_calibration import ScannerCalibration

            return ScannerCalibration().sensor_rays(cfg, line_poses, beam_dt), beam_dt
        return line_rays(cfg, line_poses), None

    def scan(self, poses_at, start_time: float, index: int) -> RawScan:
        cfg = self.config
        line_t = start_time + cfg.line_time_offsets()
        rays, beam_dt = self.true_rays(poses_at(line_t))
        rays = rays.reshape(-1, 6)
        dt = np.zeros((1, cfg.n_beams)) if beam_dt is None else beam_dt
        times = (line_t[:, None] + dt).reshape(-1)  # each beam's own time
        hits = self.world.cast_hits(rays)
        if self.dynamic is not None:  # the crowns sway first: a beam into a crown may still meet a walker
            hits = self.dynamic.perturb(hits, rays, times, self._rng(3_000_000 + index))
            hits = hits.nearer(self.dynamic.cast(rays, times))
        shape = (cfg.n_lines, cfg.n_beams)
        if self.range_model is not None:
            scanner_of_line = (np.arange(cfg.n_lines) >= cfg.lines_per_scanner).astype(np.int64)
            ranges, classes = self.range_model.measure(hits, shape, self._rng(1_000_000 + index), scanner_of_line)
        else:  # the ideal measurement on these hits, from the ideal scanner's stream
            t = hits.t
            r = t + self._rng(100 + index).standard_normal(t.shape) * cfg.range_noise
            bad = ~np.isfinite(t) | (t > cfg.max_range) | (t < cfg.min_range)
            r[bad] = np.nan
            ranges, classes = r.reshape(shape), np.where(bad, 0, hits.cls).astype(np.uint8).reshape(shape)
        stamps = self.timing.stamp_lines(line_t, self._rng(2_000_000 + index)) if self.timing is not None else line_t
        turn = self.timing.recorder_beam_turn(cfg) if self.timing is not None else None
        return RawScan(float(stamps[0]), np.asarray(stamps, float), cfg.drive_angles(),
                       np.asarray(ranges, np.float32), np.asarray(classes, np.uint8), cfg, beam_turn=turn)

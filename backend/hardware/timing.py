"""When the ScanDriveDuo's beams are really measured, and when the recorder says they were.

Two effects the ideal simulation leaves out:

1. A line is not instantaneous. The SICK LMS 291's mirror turns at 75 Hz (13.3 ms per
   revolution, LMS 200/211/221/291 technical description, "scanning frequency 75 Hz",
   "response time 13 ms" at 180 deg / 1 deg); the 181 beams of the 180 deg field take half
   a revolution, 6.7 ms, 37 us per 1 deg step. The ScanDrive turns 180 deg per 1.2 s, so
   during one line it turns on by about 1 deg (90 lines of 13.3 ms each fill the 1.2 s:
   one line per mirror revolution). beam_time_offsets gives each beam's delay after its
   line's instant (the instant the drive angle is read, taken as the first beam, straight
   down); scanner_calibration.ScannerCalibration.sensor_rays turns the beams accordingly.

2. The recorder: which time it stamps a line with, and whether it knows each beam's own
   drive angle. Two recorders (TimingConfig.recorder):

   "synchronised" (the default of the realistic profile): the paper's RTS/ScanDrive. The
   paper (Sect. II-A) names as its most important optimisation "the precise synchronization
   between the 2D laser data, servo drive data and the wheel odometry. Having this good
   synchronization, it is possible to compensate systematic measurement errors and to
   measure accurate 3D point clouds even with a moving robot" (details in its ref. [26],
   Wulf & Wagner 2003). So:
   - stamps come from the hardware synchronisation: the line's true time plus a small
     residual error, Gaussian with sync_sigma_s per line. Its magnitude: of the order of a
     real-time system's interrupt latency, tens of us (RTEMS 4.6, i386 supplement, sect.
     10.3: below 25 us worst case), plus the reception of the LMS telegram's first
     character, 20 us at 500 kBd; taken as 50 us (1 sigma), the order of these, as the
     paper gives no figure. The latency of the telegram (the rest of the sweep, the
     transfer) is fixed by the protocol and taken out by the synchronisation;
   - the recorder knows each beam's time and the drive's angle, so its own 3D point
     computation turns each beam by the drive's turn since the line's instant
     (recorder_beam_turn): the line sweep is compensated in the points. What it misses is
     the drive's deviation from its nominal speed inside a line, which it cannot see
     between two encoder readings: sweep_residual of the turn stays in the points, 1 %
     (of the order of a servo drive's speed regulation; an assumption, the paper gives no
     figure). The manifest then says the points hold no line sweep (extra.line_sweep_s =
     0), so a pipeline does not take it out twice.

   "host-stamped": a generic host that stamps a line when its data arrive, not when it was
   measured, and assembles every beam of a line on the line's drive angle (the line sweep
   stays in the points; extra.line_sweep_s is not written, and a pipeline that knows the
   mirror's timing takes it out):
   - a constant latency per recording: the rest of the sweep after the first beam
     (6.7 ms), the serial transfer of a 181-value telegram (about 370 bytes at 500 kBd
     with 10 bits a byte: 7.4 ms, LMS telegram listing), and the host's buffering (a
     USB-serial adapter's latency timer: 16 ms by default, settable down to 1 ms, FTDI
     application note AN232B-04); together of
     the order of 15..30 ms, drawn uniformly per recording inside latency_range_s;
   - per-line jitter from the operating system's scheduling: of the order of 1..5 ms
     sigma on a non-real-time host (Olson 2010, "A passive solution to the sensor
     synchronization problem", IROS; Harrison & Newman 2011, "TICSync: knowing when
     things happened", ICRA, both report ms-level jitter of host receive stamps);
     Gaussian with jitter_sigma_s (default 2 ms).
   The serial data of one scanner arrive in order (FIFO), so a line is never stamped
   before the one before it of the same scanner (running maximum), nor before it was
   measured (stamp >= true time). Both scanners share one latency (same host and interface
   type) and draw their own jitter.

Both recorders stamp each scanner's lines in order (FIFO) and per scan, stateless, so one
scan's stamps do not depend on which scans were simulated before it. Motion compensation
then takes the robot poses at the stamped times (OdometryGyro): host-stamped, about 20 ms
late (at 1.1 m/s, 2 cm of skew); synchronised, within 0.05 ms.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scandrive import ScanDriveConfig
from .scanner_calibration import drive_rate

RECORDERS = ("synchronised", "host-stamped")


@dataclass(frozen=True)
class TimingConfig:
    mirror_rate_hz: float = 75.0  # LMS 291 mirror revolutions per second (datasheet: 75 Hz)
    beam_sweep: bool = True  # beams measured one after the other during the mirror's half turn
    recorder: str = "synchronised"  # the paper's ScanDrive, or "host-stamped" (a generic host)
    # synchronised: s, 1 sigma of the residual stamp error (order of a real-time interrupt latency)
    sync_sigma_s: float = 0.00005
    # synchronised: fraction of the line sweep left in the points (order of the servo's speed regulation)
    sweep_residual: float = 0.01
    latency_range_s: tuple[float, float] = (0.015, 0.030)  # host-stamped: s, constant latency per recording
    jitter_sigma_s: float = 0.002  # host-stamped: s, 1 sigma of the per-line stamp jitter (order of 1..5 ms)

    def __post_init__(self):
        lo, hi = self.latency_range_s
        if not (np.isfinite(self.mirror_rate_hz) and self.mirror_rate_hz > 0):
            raise ValueError(f"timing mirror_rate_hz: {self.mirror_rate_hz} must be > 0")
        if self.recorder not in RECORDERS:
            raise ValueError(f"timing recorder: {self.recorder!r} (choose one of {', '.join(RECORDERS)})")
        if not (np.isfinite(self.sync_sigma_s) and self.sync_sigma_s >= 0):
            raise ValueError(f"timing sync_sigma_s: {self.sync_sigma_s} must be >= 0")
        if not (np.isfinite(self.sweep_residual) and 0 <= self.sweep_residual <= 1):
            raise ValueError(f"timing sweep_residual: {self.sweep_residual} must be in [0, 1]")
        if not (np.isfinite(lo) and np.isfinite(hi) and 0 <= lo <= hi):
            raise ValueError(f"timing latency_range_s: {self.latency_range_s} must be 0 <= low <= high")
        if not (np.isfinite(self.jitter_sigma_s) and self.jitter_sigma_s >= 0):
            raise ValueError(f"timing jitter_sigma_s: {self.jitter_sigma_s} must be >= 0")

    @property
    def synchronised(self) -> bool:
        return self.recorder == "synchronised"

    @property
    def sweep_left_in_points_s(self) -> float | None:
        """The manifest's line_sweep_s: 0 where the recorder took the sweep out of its points
        (synchronised; its residual is unknown to it), None (not written) where it left it in."""
        return 0.0 if self.synchronised else None


class ScanTiming:
    """One recording's timing: a host-stamped recorder's latency is drawn here, the stamp errors per scan."""

    def __init__(self, cfg: TimingConfig, rng_recording: np.random.Generator):
        self.cfg = cfg
        lo, hi = cfg.latency_range_s
        # lo when the range is a single value; the synchronisation leaves no latency to draw
        self.latency_s = 0.0 if cfg.synchronised else float(rng_recording.uniform(lo, hi))

    def beam_time_offsets(self, config: ScanDriveConfig) -> np.ndarray:
        """(n_lines, n_beams) seconds after its line's instant at which each beam is measured."""
        shape = (config.n_lines, config.n_beams)
        if not self.cfg.beam_sweep:
            return np.zeros(shape)
        # The mirror turns 360 deg per 1 / mirror_rate_hz; beam j lies j * resolution past beam 0.
        per_beam = config.beam_resolution_deg / 360.0 / self.cfg.mirror_rate_hz
        return np.tile(np.arange(config.n_beams) * per_beam, (config.n_lines, 1))

    def recorder_beam_turn(self, config: ScanDriveConfig) -> np.ndarray | None:
        """(n_lines, n_beams) rad the recorder turns each beam by in its 3D point computation
        (the drive's turn since the line's instant as it knows it), or None: every beam on its
        line's drive angle (host-stamped, or no sweep)."""
        if not (self.cfg.synchronised and self.cfg.beam_sweep):
            return None
        return (1.0 - self.cfg.sweep_residual) * drive_rate(config) * self.beam_time_offsets(config)

    def stamp_lines(self, true_line_times: np.ndarray, rng: np.random.Generator,
                    lines_per_scanner: int | None = None) -> np.ndarray:
        """(n_lines,) the times the recorder stamps.

        synchronised: true time + the residual sync error; host-stamped: true time + latency
        + jitter, never before the true time. Lines 0..lines_per_scanner-1 are scanner 0's,
        the rest scanner 1's (default: half each, as in RawScan); each scanner's stamps are
        non-decreasing.
        """
        t = np.asarray(true_line_times, float)
        if t.ndim != 1:
            raise ValueError(f"true_line_times: expected (n_lines,), got shape {t.shape}")
        n = len(t)
        half = n // 2 if lines_per_scanner is None else int(lines_per_scanner)
        if self.cfg.synchronised:
            stamps = t + rng.standard_normal(n) * self.cfg.sync_sigma_s
        else:
            jitter = rng.standard_normal(n) * self.cfg.jitter_sigma_s
            stamps = np.maximum(t + self.latency_s + jitter, t)  # never stamped before it was measured
        for part in (slice(0, half), slice(half, n)):  # FIFO: in order per scanner
            stamps[part] = np.maximum.accumulate(stamps[part]) if stamps[part].size else stamps[part]
        return stamps

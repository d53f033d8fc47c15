"""Body vibration: the roll and pitch jitter of a robot on rough pavement.

The path's poses follow the terrain's slope only; a real robot on cobblestones also
shakes. The jitter here is a sum of sinusoids at random frequencies inside a band, so it
is a fixed function of time (a shorter run sees the same jitter as the start of a longer
one) with the requested RMS per axis. The 10 Hz OdometryGyro that compensates the 3D
scans' motion follows little of it, so the scans come out warped, as on the real robot.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class VibrationConfig:
    rms_deg: float = 0.0  # roll and pitch jitter, 1 sigma per axis (0 = a smooth ride)
    band_hz: tuple[float, float] = (1.0, 6.0)  # its frequencies
    n_tones: int = 32  # sinusoids per axis; many enough that the sum looks like band-limited noise

    def __post_init__(self):
        lo, hi = self.band_hz
        if not (np.isfinite(self.rms_deg) and self.rms_deg >= 0):
            raise ValueError(f"vibration rms_deg: {self.rms_deg} must be >= 0")
        if not (0 < lo < hi):
            raise ValueError(f"vibration band_hz: {self.band_hz} must be 0 < low < high")
        if self.n_tones < 1:
            raise ValueError(f"vibration n_tones: {self.n_tones} must be >= 1")


class BodyVibration:
    """Adds the jitter to 6D poses (x, y, z, roll, pitch, yaw) at their times."""

    def __init__(self, cfg: VibrationConfig, rng: np.random.Generator):
        self.cfg = cfg
        lo, hi = cfg.band_hz
        k = cfg.n_tones
        self._freq = rng.uniform(lo, hi, size=(2, k))
        self._phase = rng.uniform(0.0, 2 * np.pi, size=(2, k))
        # A sinusoid of amplitude a has RMS a / sqrt(2); k of them with random phases add in power.
        self._amp = np.radians(cfg.rms_deg) * np.sqrt(2.0 / k)

    def offsets(self, t) -> np.ndarray:
        """(..., 2) roll and pitch offsets (rad) at times t (s)."""
        t = np.asarray(t, float)[..., None]
        roll = self._amp * np.sin(2 * np.pi * self._freq[0] * t + self._phase[0]).sum(-1)
        pitch = self._amp * np.sin(2 * np.pi * self._freq[1] * t + self._phase[1]).sum(-1)
        return np.stack([roll, pitch], axis=-1)

    def apply(self, t, poses: np.ndarray) -> np.ndarray:
        if self.cfg.rms_deg == 0:
            return poses
        out = np.array(poses, float, copy=True)
        out[..., 3:5] += self.offsets(t)
        return out

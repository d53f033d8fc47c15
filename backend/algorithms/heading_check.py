"""The heading check: the scanner's constant yaw offset of a recording, estimated from the data.

A scanner turned by delta about the vertical against the robot turns every scan's points by
delta, so every pose estimated from those scans (MCL, the map registration, the smoother) has
its yaw off by delta while its position is not (about the scanner's centre: see `lever`). The
robot drives where it points, so the reference's own track tells its heading apart from its
yaw: over a straight stretch the direction of the reference's chord is the robot's true
direction of travel, while the reference's yaw is that plus delta.

Per window of consecutive valid scans i..j on a straight stretch (the odometry turns little
and the chord is long), in the odometry's frame:

    psi   = mean_k wrap(yaw_ref_k - yaw_odo_k)       the odometry-to-reference turn by the yaws
    phi   = dir(p_ref_j - p_ref_i) - dir(p_odo_j - p_odo_i)   ... by the chords
    delta_w = wrap(psi - phi)

The odometry's chord carries the robot's own small turns within the window, so the robot need
not drive exactly straight. Its variance is derived from the reference's predicted
covariances (without the scanner's yaw term, the thing measured): the chord's direction moves
by the ends' position errors across it over the chord's length, and psi by the yaw's error
(not averaged over the window: neighbouring scans share theirs). The windows do not overlap
and are combined by their inverse variances. Where they scatter more than those variances
allow, the combined variance is scaled by chi^2 / (N - 1) (the Particle Data Group's scale
factor for inconsistent measurements), so the check's uncertainty is the larger of what the
model predicts and what the windows show.

The check is then combined with what was known before it, the scanner term's prior
N(0, prior_sigma^2) (datasheet / tolerance: reference_error.sensor_covariances): posterior mean
delta_hat prior^2 / (prior^2 + sigma^2), variance prior^2 sigma^2 / (prior^2 + sigma^2). Without
a prior (a scanner with no stated yaw error) nothing is taken out. It assumes no side slip: a
real robot's steady crab angle would be taken for the scanner's.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .geometry import wrap_angle


@dataclass
class HeadingCheckConfig:
    window: int = 7  # scans per window
    min_chord: float = 4.0  # m: shorter chords give the direction too loosely
    max_turn: float = float(np.deg2rad(3.0))  # rad, the odometry's yaw range over a window: a straight stretch

    def to_json(self) -> dict:
        return asdict(self)


@dataclass
class HeadingCheck:
    offset: float  # rad, the posterior offset taken out of the reference (0: nothing taken out)
    sigma: float  # rad, its posterior 1 sigma: the scanner's yaw term after the check
    measured: float  # rad, the windows' combined offset (NaN without windows)
    measured_sigma: float  # rad, its 1 sigma (internal x scale factor; NaN without windows)
    prior_sigma: float  # rad
    n_windows: int
    scale: float  # chi^2 / (N - 1) where > 1, else 1
    windows: np.ndarray  # (N, 2) first and last scan of each window
    window_offsets: np.ndarray  # (N,) rad
    window_sigmas: np.ndarray  # (N,) rad

    def to_json(self) -> dict:
        return {"offset_deg": float(np.rad2deg(self.offset)), "sigma_deg": float(np.rad2deg(self.sigma)),
                "measured_deg": _deg(self.measured), "measured_sigma_deg": _deg(self.measured_sigma),
                "prior_sigma_deg": float(np.rad2deg(self.prior_sigma)), "n_windows": self.n_windows,
                "scale": float(self.scale), "windows": self.windows.tolist()}


def _deg(v: float):
    return float(np.rad2deg(v)) if np.isfinite(v) else None


def straight_windows(estimates, odometry, valid, cfg: HeadingCheckConfig | None = None) -> np.ndarray:
    """(N, 2) first and last scan of non-overlapping windows of cfg.window valid scans where the
    odometry turns by at most max_turn and the reference's chord is at least min_chord long;
    taken greedily from the start."""
    cfg = cfg or HeadingCheckConfig()
    est = np.asarray(estimates, np.float64).reshape(-1, 3)
    odo = np.asarray(odometry, np.float64).reshape(-1, 3)
    ok = np.asarray(valid, bool) & np.all(np.isfinite(est), axis=1) & np.all(np.isfinite(odo), axis=1)
    out, i, n, w = [], 0, len(est), max(2, int(cfg.window))
    while i + w <= n:
        j = i + w - 1
        turn = np.ptp(np.unwrap(odo[i:j + 1, 2]))
        if ok[i:j + 1].all() and turn <= cfg.max_turn and np.hypot(*(est[j, :2] - est[i, :2])) >= cfg.min_chord:
            out.append((i, j))
            i = j + 1
        else:
            i += 1
    return np.array(out, np.int64).reshape(-1, 2)


def window_offsets(estimates, covariances, odometry, windows) -> tuple[np.ndarray, np.ndarray]:
    """(offsets, sigmas) rad of each window (module docstring): yaw-implied minus chord-implied
    turn from the odometry to the reference, and its sigma from the predicted covariances."""
    est = np.asarray(estimates, np.float64).reshape(-1, 3)
    odo = np.asarray(odometry, np.float64).reshape(-1, 3)
    C = np.asarray(covariances, np.float64).reshape(-1, 3, 3)
    off, sig = np.zeros(len(windows)), np.zeros(len(windows))
    for k, (i, j) in enumerate(windows):
        psi = np.mean(wrap_angle(est[i:j + 1, 2] - odo[i:j + 1, 2]))
        d_ref, d_odo = est[j, :2] - est[i, :2], odo[j, :2] - odo[i, :2]
        phi = wrap_angle(np.arctan2(d_ref[1], d_ref[0]) - np.arctan2(d_odo[1], d_odo[0]))
        off[k] = wrap_angle(psi - phi)
        L = float(np.hypot(*d_ref))
        nrm = np.array([-d_ref[1], d_ref[0]]) / L
        across = nrm @ C[i, :2, :2] @ nrm + nrm @ C[j, :2, :2] @ nrm
        sig[k] = np.sqrt(max(across, 0.0) / L ** 2 + max(float(np.mean(C[i:j + 1, 2, 2])), 0.0))
    return off, sig


def heading_check(estimates, covariances, odometry, valid, prior_sigma: float,
                  cfg: HeadingCheckConfig | None = None) -> HeadingCheck:
    """The recording's scanner yaw offset from the reference's own track (module docstring).

    estimates (n, 3) x, y, yaw of the reference; covariances (n, 3, 3) its predicted error
    without the scanner's yaw term; odometry (n, 3) the robot's own x, y, yaw at the same scans;
    valid (n,) scans the check may use; prior_sigma rad, the scanner term's sigma before it."""
    cfg = cfg or HeadingCheckConfig()
    prior = float(prior_sigma) if np.isfinite(prior_sigma) and prior_sigma > 0 else 0.0
    win = straight_windows(estimates, odometry, valid, cfg)
    off, sig = window_offsets(estimates, covariances, odometry, win)
    use = np.isfinite(off) & np.isfinite(sig) & (sig > 0)
    win, off, sig = win[use], off[use], sig[use]
    n = len(off)
    if n == 0:  # nothing measured: the prior stays
        return HeadingCheck(0.0, prior, float("nan"), float("nan"), prior, 0, 1.0, win, off, sig)
    m, s, scale = _combined(off, sig)
    if prior == 0.0:  # no yaw error stated for the scanner: none is taken out
        return HeadingCheck(0.0, 0.0, m, s, prior, n, scale, win, off, sig)
    k = prior ** 2 / (prior ** 2 + s ** 2)
    return HeadingCheck(float(k * m), float(np.sqrt(k) * s), m, s, prior, n, scale, win, off, sig)


def _combined(off: np.ndarray, sig: np.ndarray) -> tuple[float, float, float]:
    """Inverse-variance mean, its sigma scaled by sqrt(chi^2 / (N - 1)) where that exceeds 1, the scale."""
    w = 1.0 / sig ** 2
    m = float(np.sum(w * off) / np.sum(w))
    s = float(np.sqrt(1.0 / np.sum(w)))
    scale = 1.0
    if len(off) > 1:
        scale = max(1.0, float(np.sum(w * (off - m) ** 2)) / (len(off) - 1))
    return m, s * np.sqrt(scale), scale


def lever(yaws, mount_xy) -> np.ndarray:
    """(n, 3) how a scanner yaw of 1 rad about its centre mount_xy (robot frame) moves each pose:
    (R(yaw) (m_y, -m_x), 1), as reference_error.sensor_covariances."""
    yaw = np.asarray(yaws, np.float64).reshape(-1)
    mx, my = mount_xy
    c, s = np.cos(yaw), np.sin(yaw)
    return np.column_stack([c * my + s * mx, s * my - c * mx, np.ones_like(yaw)])


def take_out(estimates, offset: float, mount_xy=(0.0, 0.0)) -> np.ndarray:
    """The estimates with a scanner yaw offset taken out (yaw wrapped)."""
    est = np.array(estimates, np.float64).reshape(-1, 3)
    if offset == 0.0:
        return est
    est -= offset * lever(est[:, 2], mount_xy)
    est[:, 2] = wrap_angle(est[:, 2])
    return est

"""A low-cost GPS receiver at 1 Hz: slow bias, noise, and multipath and outages near buildings.

Where walls block much of the sky, the receiver tracks reflected signals: the error grows
by tens of metres and fixes drop out. The fixes are formatted as NMEA sentences and parsed
back, in memory, by backend.formats.nmea, so the dataset holds exactly what a real log would
give (lat/lon rounded to NMEA's precision, projected with pyproj).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..dataset import PAPER_CRS, PAPER_OFFSET, GpsFixes

NMEA_DATE = "2007-06-27"  # the simulated recording's day (NMEA carries the time of day + RMC date)
START_TIME_OF_DAY = 10 * 3600.0  # dataset time 0 is 10:00:00 UTC on that day


@dataclass(frozen=True)
class GpsConfig:
    rate: float = 1.0
    bias_sigma: float = 2.0  # m, slow Gauss-Markov error (atmosphere, orbits)
    bias_tau: float = 120.0  # s
    noise: float = 0.25  # m, white
    multipath_scale: float = 80.0  # m of multipath error sigma at a fully blocked sky
    multipath_tau: float = 15.0  # s
    multipath_exponent: float = 2.5
    excursion_rate: float = 0.02  # per second at half the sky blocked: a reflection taken for the signal
    excursion_size: tuple[float, float] = (15.0, 90.0)  # m at half the sky blocked
    excursion_tau: float = 6.0  # s, how fast an excursion fades
    outage_threshold: float = 0.25  # sky blockage above which fixes start to drop out
    outage_rate: float = 2.0  # probability of no fix per unit blockage above the threshold
    altitude_msl: float = 55.0  # m, height of the map frame's zero above sea level


def simulate_gps_errors(t: np.ndarray, blockage: np.ndarray, rng: np.random.Generator,
                        cfg: GpsConfig = GpsConfig()):
    """Horizontal errors (K, 2), vertical errors (K,), fix mask (K,), hdop (K,) for sky blockage per fix."""
    k = len(t)
    dt = np.diff(t, prepend=t[0] - 1.0 / cfg.rate)
    # One child stream per error source: a shorter run draws a prefix of the same numbers.
    g_b, g_n, g_m, g_o, g_h, g_u, g_x = rng.spawn(7)
    e_bias = _gauss_markov(k, dt, cfg.bias_sigma, cfg.bias_tau, g_b, dims=2)
    e_noise = g_n.standard_normal((k, 2)) * cfg.noise
    mp_sigma = cfg.multipath_scale * np.clip(blockage, 0, 1) ** cfg.multipath_exponent
    e_mp = _gauss_markov(k, dt, 1.0, cfg.multipath_tau, g_m, dims=2) * mp_sigma[:, None]
    e_ex = _excursions(t, blockage, g_x, cfg)
    err = e_bias + e_noise + e_mp + e_ex
    # Outages come in runs: a two-state chain whose drop probability grows with blockage.
    p_drop = np.clip((blockage - cfg.outage_threshold) * cfg.outage_rate, 0, 0.9)
    fix = np.ones(k, bool)
    out = False
    u = g_o.random(k)
    for i in range(k):
        out = (u[i] < 0.7) if out and p_drop[i] > 0 else (u[i] < p_drop[i] * 0.3)
        fix[i] = not out
    hdop = 0.9 + 8.0 * blockage ** 1.5 + 0.1 * g_h.random(k)
    e_up = 1.8 * e_bias[:, 0] + g_u.standard_normal(k) * 1.5 + 1.5 * e_mp[:, 1]
    return err, e_up, fix, hdop


def _excursions(t, blockage, rng, cfg: GpsConfig):
    """Rare large jumps where the sky is blocked: the receiver locks onto a reflection for seconds."""
    k = len(t)
    b = np.clip(blockage, 0, 1) / 0.5
    u, size, ang = rng.random(k), rng.uniform(*cfg.excursion_size, k), rng.uniform(0, 2 * np.pi, k)
    starts = np.flatnonzero((blockage > 0.2) & (u < cfg.excursion_rate * b ** 2 / cfg.rate))
    out = np.zeros((k, 2))
    for i in starts:
        j = np.arange(i, min(k, i + int(6 * cfg.excursion_tau * cfg.rate)))
        amp = size[i] * min(b[i], 1.5) * np.exp(-(t[j] - t[i]) / cfg.excursion_tau)
        out[j] += amp[:, None] * [np.cos(ang[i]), np.sin(ang[i])]
    return out


def _gauss_markov(k, dt, sigma, tau, rng, dims=1):
    x = np.zeros((k, dims))
    a = np.exp(-dt / tau)
    q = sigma * np.sqrt(1 - a ** 2)
    z = rng.standard_normal((k, dims))
    x[0] = z[0] * sigma
    for i in range(1, k):
        x[i] = a[i] * x[i - 1] + q[i] * z[i]
    return x


def gps_fixes(t: np.ndarray, true_xyz: np.ndarray, blockage: np.ndarray, rng: np.random.Generator,
              cfg: GpsConfig = GpsConfig(), crs: str = PAPER_CRS, offset=PAPER_OFFSET) -> GpsFixes:
    """Simulated fixes, as NMEA sentences parsed back by the formats module."""
    from ..formats.crs import map_to_lonlat
    from ..formats.nmea import nmea_text, parse_nmea_lines

    err, e_up, fix, hdop = simulate_gps_errors(t, blockage, rng, cfg)
    xy = true_xyz[:, :2] + err
    lonlat = np.asarray(map_to_lonlat(xy[:, 0], xy[:, 1], crs, offset))
    latlon = np.c_[lonlat[:, 1], lonlat[:, 0]]
    latlon[~fix] = np.nan
    alt = cfg.altitude_msl + true_xyz[:, 2] + e_up
    alt[~fix] = np.nan
    text = nmea_text(START_TIME_OF_DAY + t, latlon, altitude=alt, quality=fix.astype(int),
                     hdop=np.where(fix, hdop, np.nan), date=NMEA_DATE)
    fixes = parse_nmea_lines(enumerate(text.splitlines(), 1), "simulated GPS", date=NMEA_DATE)
    g = fixes.to_gps(crs, offset)
    # NMEA carries UTC; the dataset's clock counts from the recording's start.
    import datetime as dt

    midnight = dt.datetime.fromisoformat(NMEA_DATE).replace(tzinfo=dt.UTC).timestamp()
    g.timestamps = np.round((g.timestamps - midnight - START_TIME_OF_DAY) * 100) / 100
    return g

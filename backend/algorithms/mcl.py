"""2D Monte Carlo Localization of virtual 2D scans against the reference map.

A particle filter over (x, y, yaw), vectorised over particles and scan points:

- motion model: the SE(2) odometry increment between two scan times, perturbed per
  particle with Gaussian noise whose standard deviation grows with the distance and
  the turn of the increment (plus a floor, so particles never collapse);
- sensor model: a likelihood field; each virtual-scan point at distance d from the
  nearest mapped wall contributes log((1 - w) exp(-d^2 / 2 sigma^2) + w), where w is
  the outlier term for points on unmapped objects (sigma 0.30 m as in the paper);
- low-variance (systematic) resampling whenever the effective sample size drops below
  a fraction of the particle count, optionally with a KLD-adaptive particle count;
- start from a known pose with a spread, or globally over the map's free space.

Per scan it keeps what a supervisor needs: the estimate (weighted mean, circular mean
for yaw), covariance, the weighted particle set, effective sample size, number of
modes, landmark count and match distances.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from .geometry import se2_relative, wrap_angle
from .refmap import TILE, DistanceField, sample_free_space


@dataclass
class MclConfig:
    n_particles: int = 200
    sigma: float = 0.30  # m, sensor model standard deviation
    outlier_weight: float = 0.1  # floor of the per-point likelihood (relative to a perfect hit)
    # Virtual-scan points are not independent (neighbours hit the same wall, errors are
    # correlated), so the summed log-likelihood is scaled; 1.0 is the textbook model.
    likelihood_exponent: float = 1.0
    # Motion noise: std of the increment = a * |motion| + floor (per scan increment).
    noise_trans_per_m: float = 0.05  # m of translation noise per m driven
    noise_trans_per_rad: float = 0.05  # m per rad turned
    noise_yaw_per_rad: float = 0.05  # rad per rad turned
    noise_yaw_per_m: float = 0.005  # rad per m driven
    noise_floor_xy: float = 0.02  # m
    noise_floor_yaw: float = 0.003  # rad
    resample_threshold: float = 0.5  # resample when ESS < threshold * N
    # Adaptive tempering: scale one scan's log-likelihood down so that the ESS stays at
    # least this fraction of N (0: off, the textbook filter).
    min_ess: float = 0.0
    global_min_ess: float = 0.2  # the same during global localisation
    # KLD-adaptive particle count (Fox 2003).
    kld: bool = False
    kld_epsilon: float = 0.05
    kld_z: float = 2.326  # upper 0.99 quantile of the standard normal
    kld_bin: tuple[float, float, float] = (0.5, 0.5, np.deg2rad(10.0))
    kld_min: int = 100
    kld_max: int = 20000
    # Start.
    init_pose: tuple[float, float, float] | None = None  # None: global localisation
    init_spread: tuple[float, float, float] = (0.3, 0.3, np.deg2rad(3.0))
    global_particles: int = 30000
    global_clearance: float = 0.3  # m from walls
    global_max_wall_distance: float | None = 25.0  # only start where some wall is this near
    # Global localisation: the sensor sigma starts wide and shrinks to `sigma` as the
    # particle cloud contracts (annealing keeps the right hypothesis alive early on).
    global_sigma: float = 1.0
    global_roughening: tuple[float, float, float] = (0.3, 0.3, np.deg2rad(3.0))  # per scan at global_sigma
    global_min_particles: int = 2000  # never fewer while the global phase lasts
    global_boost: int = 10  # candidate poses per particle tried against the first scan
    global_inject: float = 0.05  # share of particles replaced by free-space guesses per scan
    global_settle: int = 6  # scans of one concentrated mode that end the global phase
    global_settle_spread: float = 0.5  # m
    global_settle_fit: float = 0.5  # share of virtual-scan points on mapped walls at the estimate
    # Diagnostics.
    landmark_tolerance: float = 0.5  # m: a point at most this far from a wall is a landmark
    mode_cell: float = 1.0  # m: particles in touching cells of this size are one mode
    mode_min_weight: float = 0.05  # a mode needs at least this share of the weight
    keep_particles: bool = True
    seed: int = 0

    def to_json(self) -> dict:
        d = asdict(self)
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}


@dataclass
class McResult:
    estimates: np.ndarray  # (n, 3) x, y, yaw
    covariances: np.ndarray  # (n, 3, 3)
    ess: np.ndarray  # (n,) effective sample size after the measurement update
    n_particles: np.ndarray  # (n,) particles used at each scan
    n_modes: np.ndarray  # (n,) clusters holding >= mode_min_weight
    landmarks: np.ndarray  # (n,) virtual-scan points within landmark_tolerance at the estimate
    n_points: np.ndarray  # (n,) virtual-scan points
    match_distance: np.ndarray  # (n,) mean distance of the landmark points to the map (NaN if none)
    mean_distance: np.ndarray  # (n,) mean distance of all points (clipped at the field's max)
    resampled: np.ndarray  # (n,) bool
    beta: np.ndarray  # (n,) likelihood exponent applied (1 unless tempered)
    particles: np.ndarray | None  # (P, 3) float32, all scans concatenated (after the update)
    weights: np.ndarray | None  # (P,) float32 normalised per scan
    particle_offsets: np.ndarray | None  # (n + 1,) scan i is particles[o[i]:o[i+1]]
    filter_seconds: float = 0.0
    config: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.estimates)

    def particles_of(self, i: int):
        if self.particles is None:
            raise ValueError("this MCL run did not keep its particles (keep_particles=False)")
        a, b = self.particle_offsets[i], self.particle_offsets[i + 1]
        return self.particles[a:b], self.weights[a:b]


def odometry_increments(poses_xyyaw) -> np.ndarray:
    """(n, 3) increments: row i is pose i in the frame of pose i-1; row 0 is zero."""
    p = np.asarray(poses_xyyaw, dtype=np.float64).reshape(-1, 3)
    inc = np.zeros_like(p)
    if len(p) > 1:
        inc[1:] = se2_relative(p[:-1], p[1:])
    return inc


class _SensorModel:
    """Per-point log-likelihood looked up by integer millimetres of wall distance."""

    def __init__(self, field_: DistanceField, sigma: float, outlier: float, exponent: float):
        self.field = field_
        self.tile_flat = field_.tile_index.astype(np.int32).ravel()
        self.tiles_flat = field_.tiles.ravel()
        self.set_sigma(sigma, outlier, exponent)

    def set_sigma(self, sigma, outlier, exponent):
        d = np.arange(self.field.max_mm + 1, dtype=np.float64) * 0.001
        p = (1.0 - outlier) * np.exp(-0.5 * (d / sigma) ** 2) + outlier
        self.table = (exponent * np.log(p)).astype(np.float32)
        self.sigma = sigma

    def log_likelihood(self, particles: np.ndarray, points: np.ndarray) -> np.ndarray:
        """(N,) summed log-likelihood of (K, 2) points seen from (N, 3) particles."""
        f = self.field
        inv = 1.0 / f.resolution
        c = np.cos(particles[:, 2]).astype(np.float32)[:, None]
        s = np.sin(particles[:, 2]).astype(np.float32)[:, None]
        px = (points[:, 0] * inv).astype(np.float32)[None]
        py = (points[:, 1] * inv).astype(np.float32)[None]
        # cell coordinates directly: ((R p + t) - origin) / resolution
        tx = ((particles[:, 0] - f.origin[0]) * inv).astype(np.float32)[:, None]
        ty = ((particles[:, 1] - f.origin[1]) * inv).astype(np.float32)[:, None]
        u = c * px
        u -= s * py
        u += tx
        v = s * px
        v += c * py
        v += ty
        # Clamp onto the grid (its outer ring is far, see refmap); then truncation is floor.
        np.clip(u, 0, f.shape[1] - 1, out=u)
        np.clip(v, 0, f.shape[0] - 1, out=v)
        col = u.astype(np.int32)
        row = v.astype(np.int32)
        tidx = (row >> 5) * np.int32(f.tile_index.shape[1]) + (col >> 5)  # TILE == 32
        cell = (self.tile_flat.take(tidx) << 10) + ((row & 31) << 5) + (col & 31)
        mm = self.tiles_flat.take(cell)
        return self.table.take(mm).sum(axis=1, dtype=np.float64)


assert TILE == 32, "_SensorModel.log_likelihood shifts and masks assume 32-cell tiles"


def _normalise(logw: np.ndarray) -> np.ndarray:
    w = np.exp(logw - logw.max())
    return w / w.sum()


def _temper(logw: np.ndarray, ll: np.ndarray, min_ess: float) -> float:
    """Largest exponent beta in (0, 1] of the likelihood that keeps the ESS >= min_ess.

    Adaptive tempering (as in SMC samplers): when one scan would leave a single
    surviving particle, only part of its evidence is applied now, the rest comes with
    the next scans. Keeps the right hypothesis alive during global localisation.
    """
    def ess(b):
        w = _normalise(logw + b * ll)
        return 1.0 / float(w @ w)

    if ess(1.0) >= min_ess:
        return 1.0
    lo, hi = 0.0, 1.0
    for _ in range(14):
        mid = 0.5 * (lo + hi)
        if ess(mid) >= min_ess:
            lo = mid
        else:
            hi = mid
    return max(lo, 1e-4)


def _systematic(weights: np.ndarray, m: int, rng: np.random.Generator) -> np.ndarray:
    """Low-variance resampling: m indices drawn with one random offset."""
    c = np.cumsum(weights)
    c[-1] = 1.0
    pos = (rng.random() + np.arange(m)) / m
    return np.minimum(np.searchsorted(c, pos, side="right"), len(weights) - 1)


def kld_bound(k: int, epsilon: float, z: float) -> int:
    """Particles needed so that the KL divergence stays below epsilon with quantile z."""
    if k <= 1:
        return 1
    a = 2.0 / (9.0 * (k - 1))
    return int(np.ceil((k - 1) / (2.0 * epsilon) * (1.0 - a + np.sqrt(a) * z) ** 3))


def _n_bins(particles: np.ndarray, bin_size) -> int:
    b = np.floor(particles / np.asarray(bin_size)).astype(np.int64)
    b -= b.min(axis=0)
    dims = b.max(axis=0) + 1
    key = (b[:, 0] * dims[1] + b[:, 1]) * dims[2] + b[:, 2]
    return len(np.unique(key))


def estimate(particles: np.ndarray, weights: np.ndarray):
    """Weighted mean (circular for yaw) and covariance (yaw residuals wrapped)."""
    w = weights / weights.sum()
    mx = w @ particles[:, 0]
    my = w @ particles[:, 1]
    yaw = np.arctan2(w @ np.sin(particles[:, 2]), w @ np.cos(particles[:, 2]))
    d = np.column_stack([particles[:, 0] - mx, particles[:, 1] - my, wrap_angle(particles[:, 2] - yaw)])
    cov = (d * w[:, None]).T @ d
    return np.array([mx, my, yaw]), cov


def count_modes(particles: np.ndarray, weights: np.ndarray, cell: float, min_weight: float) -> int:
    """Clusters of particles in 8-connected occupied xy cells holding >= min_weight."""
    ij = np.floor(particles[:, :2] * (1.0 / cell)).astype(np.int64)
    lo = ij.min(axis=0)
    ext = ij.max(axis=0) - lo + 1
    if ext[0] <= 2 and ext[1] <= 2:
        return 1  # every occupied cell touches every other
    ij -= lo
    total = float(weights.sum())
    if ext[0] * ext[1] <= 250_000:  # small bounding box: label a dense grid
        occ = np.zeros((int(ext[0]), int(ext[1])), dtype=bool)
        occ[ij[:, 0], ij[:, 1]] = True
        labels, k = ndimage.label(occ, structure=np.ones((3, 3), dtype=bool))
        comp_mass = np.bincount(labels[ij[:, 0], ij[:, 1]], weights=weights, minlength=k + 1)
        return max(1, int(np.count_nonzero(comp_mass >= min_weight * total)))
    ij += 1
    width = int(ij[:, 1].max()) + 2
    key = ij[:, 0] * width + ij[:, 1]
    cells, inv = np.unique(key, return_inverse=True)
    mass = np.bincount(inv, weights=weights, minlength=len(cells))
    rows, cols = [], []
    for d in (1, width - 1, width, width + 1):  # right, and the three neighbours above
        j = np.minimum(np.searchsorted(cells, cells + d), len(cells) - 1)
        hit = cells[j] == cells + d
        rows.append(np.flatnonzero(hit))
        cols.append(j[hit])
    r, c = np.concatenate(rows), np.concatenate(cols)
    g = coo_matrix((np.ones(len(r), dtype=np.int8), (r, c)), shape=(len(cells), len(cells)))
    _, labels = connected_components(g, directed=False)
    comp_mass = np.bincount(labels, weights=mass)
    return max(1, int(np.count_nonzero(comp_mass >= min_weight * total)))


def _initial_particles(cfg: MclConfig, field_: DistanceField, rng: np.random.Generator) -> np.ndarray:
    if cfg.init_pose is not None:
        n = cfg.n_particles
        p = np.asarray(cfg.init_pose, dtype=np.float64)[None] + rng.standard_normal((n, 3)) * np.asarray(
            cfg.init_spread, dtype=np.float64)
        p[:, 2] = wrap_angle(p[:, 2])
        return p
    if field_.building_ids is None:
        bids = np.zeros(len(field_.segments), dtype=np.int64)
    else:
        bids = field_.building_ids
    xy = sample_free_space(field_.segments, bids, cfg.global_particles, rng, clearance=cfg.global_clearance,
                           max_wall_distance=cfg.global_max_wall_distance)
    return np.column_stack([xy, rng.uniform(-np.pi, np.pi, len(xy))])


def _boost(particles, pts, sensor: _SensorModel, cfg: MclConfig, rng) -> np.ndarray:
    """Prior boosting for global localisation: try global_boost times more poses (jittered
    copies of the free-space sample with fresh yaws) against a subsample of the first
    scan and keep the particle count, drawn by their tempered likelihood."""
    k = int(cfg.global_boost)
    cand = np.repeat(particles, k, axis=0)
    cand[:, :2] += rng.normal(0.0, 0.5, (len(cand), 2))
    cand[:, 2] = rng.uniform(-np.pi, np.pi, len(cand))
    sub = pts[rng.choice(len(pts), min(len(pts), 40), replace=False)]
    ll = np.concatenate([sensor.log_likelihood(cand[j:j + 100_000], sub) for j in range(0, len(cand), 100_000)])
    zero = np.zeros(len(cand))
    beta = _temper(zero, ll, cfg.global_min_ess * len(particles))
    return cand[_systematic(_normalise(beta * ll), len(particles), rng)]


def _motion(particles: np.ndarray, u: np.ndarray, cfg: MclConfig, rng: np.random.Generator) -> np.ndarray:
    """Apply increment u = (dx, dy, dyaw) in each particle's frame, with noise."""
    n = len(particles)
    trans = float(np.hypot(u[0], u[1]))
    rot = float(abs(u[2]))
    s_xy = cfg.noise_trans_per_m * trans + cfg.noise_trans_per_rad * rot + cfg.noise_floor_xy
    s_yaw = cfg.noise_yaw_per_rad * rot + cfg.noise_yaw_per_m * trans + cfg.noise_floor_yaw
    e = rng.standard_normal((n, 3))
    dx = u[0] + e[:, 0] * s_xy
    dy = u[1] + e[:, 1] * s_xy
    dth = u[2] + e[:, 2] * s_yaw
    c, s = np.cos(particles[:, 2]), np.sin(particles[:, 2])
    out = np.empty_like(particles)
    out[:, 0] = particles[:, 0] + c * dx - s * dy
    out[:, 1] = particles[:, 1] + s * dx + c * dy
    out[:, 2] = wrap_angle(particles[:, 2] + dth)
    return out


def _scan_diagnostics(field_: DistanceField, est: np.ndarray, pts: np.ndarray, tol: float):
    if len(pts) == 0:
        return 0, np.nan, np.nan
    c, s = np.cos(est[2]), np.sin(est[2])
    world = np.column_stack([est[0] + c * pts[:, 0] - s * pts[:, 1], est[1] + s * pts[:, 0] + c * pts[:, 1]])
    d = field_.lookup(world, "nearest")
    hit = d <= tol
    n_hit = int(hit.sum())
    return n_hit, (float(d[hit].mean()) if n_hit else np.nan), float(d.mean())


def run_mcl(virtual_scans: Sequence[np.ndarray], odometry_increments: np.ndarray, map_field: DistanceField,
            config: MclConfig | None = None, progress: Callable[[int], None] | None = None) -> McResult:
    """Localise every virtual scan; increments[i] is the motion from scan i-1 to scan i.

    `odometry_increments` may have n rows (row 0 ignored) or n-1 rows.

    Global localisation (config.init_pose None) runs a *global phase* first: many
    particles over the free space, a wide annealed sensor sigma, tempered updates and
    roughening noise; it ends once the belief is one concentrated mode for
    `global_settle` scans, and the filter continues with n_particles.
    """
    cfg = config or MclConfig()
    n = len(virtual_scans)
    inc = np.asarray(odometry_increments, dtype=np.float64).reshape(-1, 3)
    if len(inc) == n - 1:
        inc = np.vstack([np.zeros((1, 3)), inc])
    if len(inc) != n:
        raise ValueError(f"odometry increments: {len(inc)} rows for {n} virtual scans")
    if cfg.n_particles < 1 or cfg.sigma <= 0:
        raise ValueError("MCL config: n_particles must be >= 1 and sigma > 0")
    rng = np.random.default_rng(cfg.seed)
    t0 = time.perf_counter()
    global_phase = cfg.init_pose is None
    particles = _initial_particles(cfg, map_field, rng)
    pool = particles[:, :2].copy() if global_phase else None  # free-space positions for injection
    logw = np.zeros(len(particles))
    sensor = _SensorModel(map_field, cfg.global_sigma if global_phase else cfg.sigma, cfg.outlier_weight,
                          cfg.likelihood_exponent)
    settled = 0
    if global_phase and cfg.global_boost > 1 and n and len(virtual_scans[0]):
        particles = _boost(particles, np.asarray(virtual_scans[0], np.float64).reshape(-1, 2), sensor, cfg, rng)

    est = np.zeros((n, 3))
    cov = np.zeros((n, 3, 3))
    ess = np.zeros(n)
    npart = np.zeros(n, dtype=np.int64)
    modes = np.zeros(n, dtype=np.int64)
    lms = np.zeros(n, dtype=np.int64)
    npts = np.zeros(n, dtype=np.int64)
    match = np.full(n, np.nan)
    meand = np.full(n, np.nan)
    resampled = np.zeros(n, dtype=bool)
    betas = np.ones(n)
    kept_p, kept_w = [], []

    for i in range(n):
        if i > 0:
            particles = _motion(particles, inc[i], cfg, rng)
            if global_phase:  # roughening: let every hypothesis explore its surroundings
                k = sensor.sigma / cfg.global_sigma
                particles += rng.standard_normal(particles.shape) * (np.asarray(cfg.global_roughening) * k)
                # and fresh guesses from the free space, so a hypothesis lost early comes back
                m_new = int(cfg.global_inject * len(particles))
                if m_new:
                    j = rng.choice(len(particles), m_new, replace=False)
                    pick = pool[rng.integers(0, len(pool), m_new)]
                    particles[j, :2] = pick + rng.normal(0, 0.5, (m_new, 2))
                    particles[j, 2] = rng.uniform(-np.pi, np.pi, m_new)
                    logw[j] = logw.min()  # (the global phase resamples every scan: all equal)
                particles[:, 2] = wrap_angle(particles[:, 2])
        pts = np.asarray(virtual_scans[i], dtype=np.float64).reshape(-1, 2)
        beta = 1.0
        if len(pts):
            ll = sensor.log_likelihood(particles, pts)
            floor = cfg.global_min_ess if global_phase else cfg.min_ess
            if floor > 0:
                beta = _temper(logw, ll, floor * len(particles))
            logw = logw + beta * ll
        w = _normalise(logw)
        betas[i] = beta
        ess[i] = 1.0 / float(w @ w)
        npart[i] = len(particles)
        est[i], cov[i] = estimate(particles, w)
        modes[i] = count_modes(particles, w, cfg.mode_cell, cfg.mode_min_weight)
        npts[i] = len(pts)
        lms[i], match[i], meand[i] = _scan_diagnostics(map_field, est[i], pts, cfg.landmark_tolerance)
        if cfg.keep_particles:
            kept_p.append(particles.astype(np.float32))
            kept_w.append(w.astype(np.float32))

        if global_phase:
            spread = float(np.sqrt(max(cov[i, 0, 0] + cov[i, 1, 1], 0.0)))
            # anneal: the sensor sigma follows the spread of the cloud down to cfg.sigma
            new_sigma = float(np.clip(0.5 * spread, cfg.sigma, cfg.global_sigma))
            if abs(new_sigma - sensor.sigma) > 0.05 * sensor.sigma or (new_sigma == cfg.sigma != sensor.sigma):
                sensor.set_sigma(new_sigma, cfg.outlier_weight, cfg.likelihood_exponent)
            # settled: one concentrated mode whose scan fits the map (a wrong mode fits worse)
            fits = npts[i] > 0 and lms[i] >= cfg.global_settle_fit * npts[i]
            concentrated = modes[i] == 1 and spread < cfg.global_settle_spread and fits
            settled = settled + 1 if concentrated else 0
            cand = particles[_systematic(w, len(particles), rng)]
            if settled >= cfg.global_settle:
                global_phase = False
                sensor.set_sigma(cfg.sigma, cfg.outlier_weight, cfg.likelihood_exponent)
                m = cfg.n_particles
            else:
                need = kld_bound(_n_bins(cand, cfg.kld_bin), cfg.kld_epsilon, cfg.kld_z)
                # shrink at most by half per scan: alternatives survive a few more scans
                m = int(np.clip(need, max(cfg.global_min_particles, len(particles) // 2), len(particles)))
            particles = cand[rng.choice(len(cand), m, replace=False)] if m < len(cand) else cand
            logw = np.zeros(len(particles))
            resampled[i] = True
        elif cfg.kld or ess[i] < cfg.resample_threshold * len(particles):
            if cfg.kld:
                cand = particles[_systematic(w, cfg.kld_max, rng)]
                m = int(np.clip(kld_bound(_n_bins(cand, cfg.kld_bin), cfg.kld_epsilon, cfg.kld_z),
                                cfg.kld_min, cfg.kld_max))
                particles = cand[rng.choice(len(cand), m, replace=False)] if m < len(cand) else cand
            else:
                particles = particles[_systematic(w, cfg.n_particles, rng)]
            logw = np.zeros(len(particles))
            resampled[i] = True
        else:
            logw = np.log(np.maximum(w, 1e-300))
        if progress is not None:
            progress(1)

    seconds = time.perf_counter() - t0
    if cfg.keep_particles:
        counts = np.array([len(p) for p in kept_p], dtype=np.int64)
        offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        P, W = np.concatenate(kept_p), np.concatenate(kept_w)
    else:
        offsets = P = W = None
    return McResult(est, cov, ess, npart, modes, lms, npts, match, meand, resampled, betas, P, W, offsets,
                    filter_seconds=seconds, config=cfg.to_json())

"""A 2D pose-graph smoother: per-scan absolute pose estimates fused with the odometry.

The per-scan estimates (the MCL estimates, or the map registrations) are independent
measurements of each pose, noisy from scan to scan; the OdometryGyro increments between
neighbouring scans are far more precise over one scan (millimetres, a few thousandths of
a degree) but drift. Their least-squares combination over the whole recording, a chain
pose graph, keeps the absolute accuracy of the map and the smoothness of the odometry.

Unknowns per scan: the pose (x, y, yaw) and the gyro's yaw bias b (rad per increment), a
random walk: a gyro bias of a few hundredths of a degree per scan is the largest error of
the simulated OdometryGyro, and without it the increments could not be trusted in yaw.
Factors:
- absolute: pose_i - z_i with the measurement's covariance (yaw difference wrapped);
- odometry: R(yaw_{i-1})' (p_i - p_{i-1}) - u_xy, and (yaw_i - yaw_{i-1}) - (u_yaw - b_i),
  with a noise growing with the distance driven and the angle turned;
- bias: b_i - b_{i-1} with the bias random walk per scan.
Solved by Gauss-Newton on the sparse normal equations (scipy.sparse); marginal
covariances from the inverse's diagonal blocks.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy import sparse
from scipy.sparse.linalg import splu

from .geometry import wrap_angle

_NV = 4  # unknowns per scan: x, y, yaw, yaw bias


@dataclass
class OdometryNoise:
    """Standard deviations per increment (one scan period) of the OdometryGyro.

    Defaults: the simulated robot's sensors (hardware/odometry.py): wheel odometry with
    ~0.2 % scale error and slip, a gyro with 0.05 deg/s white noise at 100 Hz (0.006 deg
    per 1.2 s scan) and a bias random walk of 0.0006 deg/s/sqrt(s), rounded up.
    """

    trans_floor: float = 0.003  # m
    trans_per_m: float = 0.004  # m per m driven
    yaw_floor: float = np.deg2rad(0.01)  # rad
    yaw_per_rad: float = 0.002  # rad per rad turned
    bias_walk: float = np.deg2rad(0.002)  # rad per increment, change of the bias from one scan to the next

    def to_json(self) -> dict:
        return asdict(self)


@dataclass
class SmootherResult:
    poses: np.ndarray  # (n, 3)
    covariances: np.ndarray  # (n, 3, 3) marginal
    bias: np.ndarray  # (n,) rad per increment
    iterations: int
    cost: float  # final sum of squared whitened residuals
    n_absolute: int
    noise_scales: np.ndarray  # (3,) variance factors estimated: absolute, odometry translation, odometry yaw


def odometry_covariances(increments, noise: OdometryNoise | None = None) -> np.ndarray:
    """(n, 3, 3) diagonal covariances of the increments (row 0, the start, is unused)."""
    nz = noise or OdometryNoise()
    inc = np.asarray(increments, np.float64).reshape(-1, 3)
    d = np.hypot(inc[:, 0], inc[:, 1])
    st = nz.trans_floor + nz.trans_per_m * d
    sy = nz.yaw_floor + nz.yaw_per_rad * np.abs(inc[:, 2])
    cov = np.zeros((len(inc), 3, 3))
    cov[:, 0, 0] = cov[:, 1, 1] = st ** 2
    cov[:, 2, 2] = sy ** 2
    return cov


def _whiteners(cov: np.ndarray) -> np.ndarray:
    """(m, k, k) W with W' W = inverse(cov): residual r whitened is W r."""
    info = np.linalg.inv(cov)
    L = np.linalg.cholesky(0.5 * (info + np.swapaxes(info, 1, 2)))  # info = L L'
    return np.swapaxes(L, 1, 2)


def smooth(measurements, measurement_covariances, increments, increment_covariances, ok=None,
           noise: OdometryNoise | None = None, iterations: int = 5, full: bool = False, adapt: int = 20,
           deskew: float = 0.0):
    """Smoothed (n, 3) poses of a chain of scans.

    measurements (n, 3) absolute poses with (n, 3, 3) covariances, used where `ok` (default:
    every finite covariance); increments (n, 3) as mcl.odometry_increments (row i: scan i in
    the frame of scan i-1) with (n, 3, 3) covariances. full=True returns a SmootherResult
    with marginal covariances and the bias.

    adapt: rounds of variance-component estimation (Foerstner). A noise model that is off
    (an odometry noisier than the defaults, registrations whose covariance is too wide or
    too narrow) would weigh the two sides wrongly; each round rescales the covariances of
    each group of factors (absolute, odometry translation, odometry yaw) by the group's
    squared whitened residuals over its redundancy, and solves again.

    deskew: the scans were motion-compensated with the same biased gyro, so each measurement's
    yaw is off by -deskew * b_i (the mean line time of a sweep over the scan period, e.g. 0.5:
    a line taken t after the scan's start is rotated by the bias over t). The absolute factor
    then reads yaw_i - deskew * b_i - z_i: the bias the odometry factors estimate corrects
    the yaw too. 0: measurements without that error (e.g. an instantaneous scan).
    """
    nz = noise or OdometryNoise()
    z = np.asarray(measurements, np.float64).reshape(-1, 3)
    C = np.asarray(measurement_covariances, np.float64).reshape(-1, 3, 3)
    u = np.asarray(increments, np.float64).reshape(-1, 3)
    Q = np.asarray(increment_covariances, np.float64).reshape(-1, 3, 3)
    n = len(z)
    if not (len(C) == len(u) == len(Q) == n):
        raise ValueError(f"smoother: {len(z)} measurements, {len(C)} covariances, {len(u)} increments, "
                         f"{len(Q)} increment covariances")
    use = np.all(np.isfinite(C.reshape(n, -1)), axis=1) & np.all(np.isfinite(z), axis=1)
    if ok is not None:
        use &= np.asarray(ok, bool)
    if not use.any():
        raise ValueError("smoother: no absolute measurement to anchor the chain")
    ia = np.flatnonzero(use)
    C, Q = C.copy(), Q.copy()
    x = _initial(z, use, ia, u)
    scales = np.ones(3)
    wb = 1.0 / nz.bias_walk
    for rnd in range(adapt + 1):
        Wa = _whiteners(C[ia])
        Wo = _whiteners(Q[1:]) if n > 1 else np.zeros((0, 3, 3))
        x, it, r = _solve(x, z, ia, Wa, u, Wo, wb, iterations, deskew)
        if rnd == adapt or n < 2:
            break
        J, r = _linearise(x, z, ia, Wa, u, Wo, wb, deskew)
        m = len(ia)
        rows = [np.arange(3 * m), 3 * m + np.flatnonzero(np.arange(3 * (n - 1)) % 3 < 2),
                3 * m + np.flatnonzero(np.arange(3 * (n - 1)) % 3 == 2)]
        red = _redundancies(J, rows)
        f = np.array([float(r[g] @ r[g]) / max(rd, 1e-9) for g, rd in zip(rows, red)])
        f = np.clip(f, 1e-3, 1e3)
        if np.all(np.abs(np.log(f)) < 0.05):
            break
        scales *= f
        C[ia] *= f[0]
        Q[:, :2, :2] *= f[1]
        Q[:, 2, 2] *= f[2]
    if not full:
        return x[:, :3].copy()
    J, r = _linearise(x, z, ia, Wa, u, Wo, wb, deskew)
    lu = splu((J.T @ J).tocsc())
    covs = np.zeros((n, 3, 3))
    step = 64  # scans per block of unit columns
    for i0 in range(0, n, step):
        i1 = min(n, i0 + step)
        cols = np.arange(i0 * _NV, i1 * _NV)
        E = np.zeros((n * _NV, len(cols)))
        E[cols, np.arange(len(cols))] = 1.0
        X = lu.solve(E)
        for i in range(i0, i1):
            a = (i - i0) * _NV
            covs[i] = X[i * _NV:i * _NV + 3, a:a + 3]
    return SmootherResult(x[:, :3].copy(), covs, x[:, 3].copy(), it, float(r @ r), len(ia), scales)


def _redundancies(J, groups, chunk: int = 256) -> list[float]:
    """Redundancy of each group of rows (Foerstner): len(g) - trace(H^-1 J_g' J_g), H = J' J."""
    H = (J.T @ J).tocsc()
    lu = splu(H + sparse.identity(H.shape[0], format="csc") * 1e-12)
    A = [(J[g].T @ J[g]).tocoo() for g in groups]
    tr = [0.0] * len(groups)
    nv = H.shape[0]
    for c0 in range(0, nv, chunk):
        c1 = min(nv, c0 + chunk)
        E = np.zeros((nv, c1 - c0))
        E[np.arange(c0, c1), np.arange(c1 - c0)] = 1.0
        X = lu.solve(E)  # columns c0..c1 of H^-1
        for k, a in enumerate(A):
            sel = (a.col >= c0) & (a.col < c1)
            tr[k] += float(a.data[sel] @ X[a.row[sel], a.col[sel] - c0])
    return [len(g) - t for g, t in zip(groups, tr)]


def _initial(z, use, ia, u):
    """Start: the measurements, bridged by the odometry where there is none."""
    n = len(z)
    x = np.zeros((n, _NV))
    x[:, :3] = z
    first = ia[0]
    for i in range(first - 1, -1, -1):  # before the first measurement: odometry backwards
        x[i, :3] = _compose_inverse(x[i + 1, :3], u[i + 1])
    for i in range(first + 1, n):
        if not use[i]:
            x[i, :3] = _compose(x[i - 1, :3], u[i])
    return x


def _solve(x, z, ia, Wa, u, Wo, wb, iterations, deskew=0.0):
    """Gauss-Newton from x; returns (x, iterations, whitened residuals at the start of the last step)."""
    n = len(x)
    x = x.copy()
    it, r = 0, None
    for it in range(1, iterations + 1):
        J, r = _linearise(x, z, ia, Wa, u, Wo, wb, deskew)
        H = (J.T @ J).tocsc()
        lu = splu(H + sparse.identity(H.shape[0], format="csc") * 1e-12)
        dx = -lu.solve(J.T @ r).reshape(n, _NV)
        x += dx
        x[:, 2] = wrap_angle(x[:, 2])
        if np.abs(dx[:, :2]).max() < 1e-7 and np.abs(dx[:, 2]).max() < 1e-9:
            break
    _, r = _linearise(x, z, ia, Wa, u, Wo, wb, deskew)
    return x, it, r


def _compose(p, d):
    c, s = np.cos(p[2]), np.sin(p[2])
    return np.array([p[0] + c * d[0] - s * d[1], p[1] + s * d[0] + c * d[1], wrap_angle(p[2] + d[2])])


def _compose_inverse(p, d):
    """The pose q with q (+) d = p."""
    yaw = wrap_angle(p[2] - d[2])
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([p[0] - (c * d[0] - s * d[1]), p[1] - (s * d[0] + c * d[1]), yaw])


def _linearise(x, z, ia, Wa, u, Wo, wb, deskew=0.0):
    """Whitened residuals r and their sparse Jacobian J over the unknowns (n * 4)."""
    n = len(x)
    rows, cols, vals, res = [], [], [], []
    k = 0
    # absolute factors: r = W (x_i - z_i), yaw wrapped
    ra = x[ia, :3] - z[ia]
    ra[:, 2] = wrap_angle(ra[:, 2] - deskew * x[ia, 3])
    res.append(np.einsum("mij,mj->mi", Wa, ra).ravel())
    m = len(ia)
    rr = k + np.repeat(np.arange(m) * 3, 9) + np.tile(np.repeat(np.arange(3), 3), m)
    cc = np.repeat(ia * _NV, 9) + np.tile(np.tile(np.arange(3), 3), m)
    rows.append(rr), cols.append(cc), vals.append(Wa.ravel())
    if deskew:  # d r / d b_i = W[:, 2] * -deskew
        rows.append(k + np.repeat(np.arange(m) * 3, 3) + np.tile(np.arange(3), m))
        cols.append(np.repeat(ia * _NV + 3, 3))
        vals.append((-deskew * Wa[:, :, 2]).ravel())
    k += 3 * m
    if n > 1:
        a, b = x[:-1], x[1:]
        c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
        dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
        e = np.column_stack([c * dx + s * dy - u[1:, 0], -s * dx + c * dy - u[1:, 1],
                             wrap_angle(b[:, 2] - a[:, 2] - (u[1:, 2] - b[:, 3]))])
        # d e / d (a: x, y, yaw, bias ; b: x, y, yaw, bias), per factor a 3 x 8 block
        G = np.zeros((n - 1, 3, 2 * _NV))
        G[:, 0, 0], G[:, 0, 1], G[:, 0, 2] = -c, -s, -s * dx + c * dy
        G[:, 1, 0], G[:, 1, 1], G[:, 1, 2] = s, -c, -c * dx - s * dy
        G[:, 0, 4], G[:, 0, 5] = c, s
        G[:, 1, 4], G[:, 1, 5] = -s, c
        G[:, 2, 2], G[:, 2, 6], G[:, 2, 7] = -1.0, 1.0, 1.0
        WG = np.einsum("mij,mjk->mik", Wo, G)
        res.append(np.einsum("mij,mj->mi", Wo, e).ravel())
        mo = n - 1
        rr = k + np.repeat(np.arange(mo) * 3, 3 * 2 * _NV) + np.tile(np.repeat(np.arange(3), 2 * _NV), mo)
        base = np.arange(mo) * _NV
        cc = np.repeat(base, 3 * 2 * _NV) + np.tile(np.arange(2 * _NV), 3 * mo)
        rows.append(rr), cols.append(cc), vals.append(WG.ravel())
        k += 3 * mo
        # bias random walk: r = wb (b_i - b_{i-1})
        res.append(wb * (x[1:, 3] - x[:-1, 3]))
        rr = k + np.repeat(np.arange(mo), 2)
        cc = np.column_stack([base + 3, base + _NV + 3]).ravel()
        rows.append(rr), cols.append(cc), vals.append(np.tile([-wb, wb], mo))
        k += mo
    # a weak prior on the first bias keeps the system regular before any turn is seen
    res.append(np.array([x[0, 3] * 1e-3]))
    rows.append(np.array([k])), cols.append(np.array([3])), vals.append(np.array([1e-3]))
    k += 1
    J = sparse.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(k, n * _NV))
    return J, np.concatenate(res)

"""Scores of a trajectory against a reference: the paper's metric and the ones peers use.

Pure numpy. Everything is vectorised so that a 1 M pose APE stays well under a second.

- `associate`: pairs poses by scan index or by timestamp. By time it reproduces evo's
  `sync.associate_trajectories` (nearest_time): the trajectory with fewer poses drives,
  each of its stamps takes the closest stamp of the other within `max_diff`, ties go to
  the earlier stamp. Like evo, a pose of the longer trajectory may be taken twice when
  two stamps of the shorter one lie within max_diff of it (`unique=True` drops the
  second of such pairs).
- `align`: 'start' (the paper's way = evo's align_origin: move the estimate rigidly so
  that its first pose equals the reference's first pose), 'se2' (Umeyama in the x-y plane:
  rotation about z and x-y translation), 'se3', 'sim3' (evo's `umeyama_alignment`,
  including its scale c = trace(D S) / sigma_x^2), 'none'.
- `paper_scores`: Wulf et al. 2008, Eq. 4-7: per scan e_i = 2D distance, e_theta_i = |yaw
  difference|; sigma = sqrt(1/(n+1) sum_{k=0..n} e_k^2), i.e. the RMS over the n+1 counted
  scans, and the maximum.
- `ape`, `rpe`: evo's APE/RPE (translation part and rotation angle).
- `kitti_segments`: the KITTI odometry devkit metric.
- `relation_errors`: Kümmerle et al. 2009.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from . import geometry
from .trajectory import Trajectory

ALIGN_METHODS = ("start", "se2", "se3", "sim3", "none")
KITTI_LENGTHS = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)


# --------------------------------------------------------------------------- statistics

def summary(errors) -> dict:
    """evo's statistics of an error array (rmse, mean, median, std (ddof 0), min, max, sse) and n."""
    e = np.asarray(errors, float).reshape(-1)
    if e.size == 0:
        nan = float("nan")
        return {"rmse": nan, "mean": nan, "median": nan, "std": nan, "min": nan, "max": nan, "sse": 0.0, "n": 0}
    sq = e * e
    return {"rmse": float(np.sqrt(sq.mean())), "mean": float(e.mean()), "median": float(np.median(e)),
                "std": float(e.std()), "min": float(e.min()), "max": float(e.max()), "sse": float(sq.sum()), "n": int(e.size)}


def rotation_angles(R) -> np.ndarray:
    """Angles (rad, [0, pi]) of rotation matrices (..., 3, 3).

    atan2 of sine and cosine parts instead of arccos of the trace: arccos loses half the
    digits near 0, where good estimates live.
    """
    R = np.asarray(R, float)
    s = 0.5 * np.sqrt((R[..., 2, 1] - R[..., 1, 2]) ** 2 + (R[..., 0, 2] - R[..., 2, 0]) ** 2
                      + (R[..., 1, 0] - R[..., 0, 1]) ** 2)
    c = 0.5 * (R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1.0)
    return np.arctan2(s, c)


def yaw_errors(yaw_est, yaw_ref, wrap: bool = True) -> np.ndarray:
    """|yaw difference| in rad: wrapped to [0, pi] by default, else the plain |difference|."""
    d = np.asarray(yaw_est, float) - np.asarray(yaw_ref, float)
    if wrap:
        d = geometry.wrap_angle(d)
    return np.abs(d)


# --------------------------------------------------------------------------- association

def match_time_indices(stamps_1, stamps_2, max_diff: float = 0.01, offset_2: float = 0.0):
    """evo's `sync.matching_time_indices`, vectorised: indices (i1, i2) of the best matches."""
    s1 = np.asarray(stamps_1, float)
    s2 = np.asarray(stamps_2, float) + offset_2
    if s1.size == 0 or s2.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    if np.any(np.diff(s2) < 0):
        # Unsorted: evo falls back to a linear argmin per stamp (first minimum wins).
        i1, i2 = [], []
        for k, t in enumerate(s1):
            d = np.abs(s2 - t)
            j = int(np.argmin(d))
            if d[j] <= max_diff:
                i1.append(k)
                i2.append(j)
        return np.asarray(i1, np.int64), np.asarray(i2, np.int64)
    inside = (s1 >= s2[0] - max_diff) & (s1 <= s2[-1] + max_diff)
    idx = np.minimum(np.searchsorted(s2, s1, side="right"), s2.size - 1)
    diff_ub = s2[idx] - s1
    diff_lb = np.where(idx > 0, s1 - s2[np.maximum(idx - 1, 0)], np.inf)
    take_ub = (diff_ub <= max_diff) & (diff_ub < diff_lb)
    take_lb = ~take_ub & (diff_lb <= max_diff) & (diff_lb <= diff_ub)
    ok = inside & (take_ub | take_lb)
    best = np.where(take_ub, idx, idx - 1)
    return np.flatnonzero(ok).astype(np.int64), best[ok].astype(np.int64)


MIN_MATCHED = 0.5  # default least share of the shorter trajectory's poses that must be paired


class AssociationError(ValueError):
    """Too few poses paired: a score over them would describe a few, possibly wrong, pairs.

    Keeps the counts so that callers can add their own hint (a CLI flag, an API field)."""

    def __init__(self, message: str, n_matched: int, n_ref: int, n_est: int, by: str, min_matched: float):
        super().__init__(message)
        self.n_matched, self.n_ref, self.n_est, self.by, self.min_matched = n_matched, n_ref, n_est, by, min_matched


def check_matched(n_matched_ref: int, n_matched_est: int, n_ref: int, n_est: int, by: str, max_diff: float,
                  min_matched: float | None = MIN_MATCHED, ref_name: str = "", est_name: str = "") -> None:
    """Raise AssociationError when fewer than `min_matched` of the shorter trajectory's poses are paired.

    The shorter one is the measure: a 100 Hz reference against a 10 Hz estimate pairs every
    estimate pose and 10 % of the reference, which is right; stamps of another clock (a 3DTK
    folder stamped 0, 1, 2, ... against a truth every 1.2 s) pair a few poses of both, by
    coincidence. None or 0 turns the check off.
    """
    if not min_matched:
        return
    if not 0.0 < min_matched <= 1.0:
        raise ValueError(f"min_matched {min_matched}: a share of the poses in (0, 1]")
    n_short = min(n_ref, n_est)
    matched = min(n_matched_ref, n_matched_est)
    if n_short and matched < min_matched * n_short:
        how = f"time (stamps within {max_diff} s)" if by == "time" else "scan index"
        hint = (" The timestamps may not share a clock (a 3DTK .frames/.pose folder is stamped by scan "
                "index)." if by == "time" else "")
        raise AssociationError(
            f"associating by {how} paired {n_matched_ref} of the {n_ref} poses of {ref_name or 'the reference'} "
            f"and {n_matched_est} of the {n_est} poses of {est_name or 'the estimate'}: fewer than "
            f"{min_matched:.0%} of the shorter trajectory's {n_short} poses, so a score would describe only "
            f"those pairs.{hint}", matched, n_ref, n_est, by, min_matched)


def associate_indices(ref: Trajectory, est: Trajectory, by: str = "time", max_diff: float = 0.01,
                      offset: float = 0.0, unique: bool = False, min_matched: float | None = MIN_MATCHED):
    """Index arrays (i_ref, i_est) of associated poses.

    Raises AssociationError when fewer than `min_matched` of the shorter trajectory's poses
    are paired (see check_matched).
    """
    if by == "time":
        # Like evo: start from the trajectory with fewer poses so that none of its poses is lost.
        second_longer = len(est) > len(ref)
        if second_longer:
            i_ref, i_est = match_time_indices(ref.timestamps, est.timestamps, max_diff, offset)
        else:
            i_est, i_ref = match_time_indices(est.timestamps, ref.timestamps, max_diff, -offset)
        if unique:
            long_side = i_est if second_longer else i_ref
            _, first = np.unique(long_side, return_index=True)
            keep = np.sort(first)
            i_ref, i_est = i_ref[keep], i_est[keep]
    elif by == "index":
        a = ref.indices if ref.indices is not None else np.arange(len(ref))
        b = est.indices if est.indices is not None else np.arange(len(est))
        _, i_ref, i_est = np.intersect1d(a, b, assume_unique=False, return_indices=True)
    else:
        raise ValueError(f"association {by!r}: use 'index' or 'time'")
    if len(i_ref) == 0:
        what = f"timestamps within {max_diff} s" if by == "time" else "scan indices"
        raise ValueError(f"no matching {what} between {ref.name or 'reference'} and {est.name or 'estimate'}")
    check_matched(np.unique(i_ref).size, np.unique(i_est).size, len(ref), len(est), by, max_diff, min_matched,
                  ref.name, est.name)
    return i_ref, i_est


def associate(ref: Trajectory, est: Trajectory, by: str = "time", max_diff: float = 0.01,
              offset: float = 0.0, unique: bool = False,
              min_matched: float | None = MIN_MATCHED) -> tuple[Trajectory, Trajectory]:
    """The associated sub-trajectories (same length, pose k of one belongs to pose k of the other)."""
    i_ref, i_est = associate_indices(ref, est, by, max_diff, offset, unique, min_matched)
    return ref.subset(i_ref), est.subset(i_est)


# --------------------------------------------------------------------------- alignment

def umeyama(x, y, with_scale: bool = False):
    """evo's `geometry.umeyama_alignment`: (R, t, c) minimising ||y - (c R x + t)||; x, y are (m, n).

    Raises ValueError on a degenerate covariance (fewer than m-1 non-zero singular values).
    """
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    if x.shape != y.shape:
        raise ValueError("data matrices must have the same shape")
    m, n = x.shape
    mean_x = x.mean(axis=1)
    mean_y = y.mean(axis=1)
    xc = x - mean_x[:, None]
    yc = y - mean_y[:, None]
    sigma_x = np.linalg.norm(xc) ** 2 / n
    cov_xy = yc @ xc.T / n
    u, d, v = np.linalg.svd(cov_xy)
    if np.count_nonzero(d > np.finfo(d.dtype).eps) < m - 1:
        raise ValueError("degenerate covariance rank, Umeyama alignment is not possible")
    s = np.eye(m)
    if np.linalg.det(u) * np.linalg.det(v) < 0.0:
        s[m - 1, m - 1] = -1.0  # a proper rotation, not a reflection (Kabsch)
    r = u @ s @ v
    c = np.trace(np.diag(d) @ s) / sigma_x if with_scale else 1.0
    t = mean_y - c * (r @ mean_x)
    return r, t, float(c)


def apply_sim3(traj: Trajectory, R, t, scale: float = 1.0) -> Trajectory:
    """Positions -> scale * R p + t, rotations -> R Ri (evo: scale translations, then transform)."""
    T = traj.matrices()
    out = np.empty_like(T)
    out[:, :3, :3] = np.asarray(R) @ T[:, :3, :3]
    out[:, :3, 3] = scale * T[:, :3, 3] @ np.asarray(R).T + np.asarray(t)
    out[:, 3] = (0.0, 0.0, 0.0, 1.0)
    return Trajectory.from_matrices(traj.timestamps, out, indices=traj.indices, name=traj.name, meta=dict(traj.meta))


def alignment_transform(ref: Trajectory, est: Trajectory, method: str = "se3", n: int | None = None):
    """(R (3,3), t (3,), scale) moving `est` onto `ref`; both associated (same length).

    `n` uses only the first n poses for the Umeyama fit (evo's --n_to_align).
    """
    if len(ref) != len(est):
        raise ValueError(f"alignment needs associated trajectories, got {len(ref)} and {len(est)} poses")
    return _transform_from_columns(ref.poses.T, est.poses.T, method, n)


def _transform_from_columns(ref_cols, est_cols, method: str, n: int | None = None):
    """alignment_transform on (6, N) pose columns (contiguous rows make Umeyama fast)."""
    if method not in ALIGN_METHODS:
        raise ValueError(f"alignment {method!r}: use one of {', '.join(ALIGN_METHODS)}")
    if est_cols.shape[1] == 0:
        raise ValueError("cannot align an empty trajectory")
    if method == "none":
        return np.eye(3), np.zeros(3), 1.0
    if method == "start":
        T = geometry.pose_to_matrix(ref_cols[:, 0]) @ geometry.invert(geometry.pose_to_matrix(est_cols[:, 0]))
        return T[:3, :3], T[:3, 3], 1.0
    k = est_cols.shape[1] if n is None or n < 0 else n
    if method == "se2":
        r2, t2, _ = umeyama(est_cols[:2, :k], ref_cols[:2, :k], False)
        R = np.eye(3)
        R[:2, :2] = r2
        return R, np.array([t2[0], t2[1], 0.0]), 1.0
    return umeyama(est_cols[:3, :k], ref_cols[:3, :k], method == "sim3")


def align(ref: Trajectory, est: Trajectory, method: str = "se3", n: int | None = None) -> Trajectory:
    """`est` moved onto `ref` by `method` (see the module doc); meta['alignment'] keeps the transform."""
    R, t, c = alignment_transform(ref, est, method, n)
    out = apply_sim3(est, R, t, c)
    M = np.eye(4)
    M[:3, :3], M[:3, 3] = c * R, t
    out.meta["alignment"] = {"method": method, "matrix": M, "scale": c}
    return out


def _prepare(ref, est, align_method, by, max_diff, n_to_align=None, min_matched=MIN_MATCHED):
    ref_a, est_a = associate(ref, est, by, max_diff, min_matched=min_matched)
    return ref_a, align(ref_a, est_a, align_method, n_to_align)


# --------------------------------------------------------------------------- the paper's metric

N_FIRST_ALIGN = 20  # poses of the SE(2) fit where no start pose is known


@dataclass(frozen=True)
class StartPose:
    """The known start pose of a recording, independent of any estimate (surveyed, or the
    simulator's): 6 values (x, y, z, roll, pitch, yaw) or 3 (x, y, yaw; planar: the
    estimate keeps its own height and tilt). `index` is its scan, `timestamp` that scan's
    stamp (for association by time)."""

    pose: tuple
    index: int = 0
    timestamp: float | None = None
    source: str = "dataset start pose"

    def __post_init__(self):
        if len(self.pose) not in (3, 6) or not np.all(np.isfinite(self.pose)):
            raise ValueError(f"start pose: expected 3 (x, y, yaw) or 6 finite values, got {list(self.pose)}")


def paper_alignment(est: Trajectory, start: StartPose | None) -> str:
    """The paper's alignment rule: paths in the map frame stay; others are moved by the known
    start pose; where none is known, by an SE(2) fit on the first valid poses (named so)."""
    if est.meta.get("frame") == "map":
        return "none"
    return "start-pose" if start is not None else "se2-first"


def _pose_at_start(est: Trajectory, start: StartPose, by: str, max_diff: float) -> np.ndarray | None:
    if by == "index":  # as associate_indices: no indices means 0..n-1
        idx = est.indices if est.indices is not None else np.arange(len(est))
        hit = np.flatnonzero(idx == start.index)
    elif start.timestamp is not None:
        d = np.abs(est.timestamps - start.timestamp)
        hit = np.flatnonzero(d <= max_diff)
        hit = hit[np.argsort(d[hit], kind="stable")]
    else:
        hit = np.arange(0)
    return est.poses[hit[0]] if len(hit) else None


def start_pose_transform(est0: np.ndarray, start: StartPose) -> np.ndarray:
    """4x4 transform moving the estimate's pose at the start scan onto the known start pose."""
    sp = np.asarray(start.pose, float)
    if sp.size == 3:  # planar: rotate about z and shift in x-y only
        sp = np.array([sp[0], sp[1], est0[2], est0[3], est0[4], sp[2]])
    return geometry.pose_to_matrix(sp) @ geometry.invert(geometry.pose_to_matrix(est0))


def _paper_align(r: Trajectory, e: Trajectory, est: Trajectory, method: str, start: StartPose | None,
                 valid: np.ndarray, by: str, max_diff: float, n_first: int) -> Trajectory:
    reason = None
    if method == "start-pose":
        if start is None:
            raise ValueError("alignment 'start-pose' needs the dataset's start pose")
        est0 = _pose_at_start(est, start, by, max_diff)
        if est0 is not None:
            T = start_pose_transform(est0, start)
            out = apply_sim3(e, T[:3, :3], T[:3, 3])
            out.meta["alignment"] = {"method": "start-pose", "matrix": T, "scale": 1.0, "source": start.source}
            return out
        # An estimate that starts later cannot be moved by the start pose: say so, and fit.
        method, reason = "se2-first", f"{est.name or 'the estimate'} has no pose at the start pose's scan"
    if method == "se2-first":
        first = np.flatnonzero(valid)[:n_first]
        if len(first) < 2:
            raise ValueError(f"alignment se2-first: {len(first)} valid associated poses, need at least 2")
        R, t, _ = alignment_transform(r.subset(first), e.subset(first), "se2")
        out = apply_sim3(e, R, t)
        M = np.eye(4)
        M[:3, :3], M[:3, 3] = R, t
        out.meta["alignment"] = {"method": f"se2-first-{len(first)}", "matrix": M, "scale": 1.0,
                                 **({"source": reason} if reason else {})}
        return out
    return align(r, e, method)


def paper_scores(ref: Trajectory, est: Trajectory, valid_mask=None, wrap_yaw: bool = True,
                 align_method: str = "auto", by: str = "index", max_diff: float = 0.01,
                 min_matched: float | None = MIN_MATCHED, start: StartPose | None = None,
                 n_first: int = N_FIRST_ALIGN) -> dict:
    """Wulf et al. 2008: per-scan e_pos (2D, m) and e_yaw (rad) and their scores over valid scans.

    `valid_mask` is over the reference's poses (the supervised scans); poses of the reference
    without an estimate count as not covered. Alignment ("auto" = `paper_alignment`): the
    estimate's pose at the known `start` scan is moved onto the start pose ("start-pose", the
    paper's way: the start pose is known independently of the reference, whose own first
    estimate may be off before the filter converged); without a start pose, an SE(2) fit on
    the first `n_first` valid associated poses ("se2-first-N"); "none" for map-frame paths;
    or any of ALIGN_METHODS ("start" = the reference's first associated pose). Returns per-scan
    arrays over the associated reference poses (`ref_index`, position in ref) and `valid`
    (mask over those), and the scores rms_pos (the paper's sigma), max_pos, mean_pos,
    median_pos, rms_yaw_deg, max_yaw_deg, mean_yaw_deg, median_yaw_deg, n (counted scans),
    n_valid (valid scans of the reference) and coverage = n / n_valid, n_matched (associated
    pairs, valid or not) of n_ref and n_est poses; `aligned_xy` are the estimate's aligned
    positions; `alignment` names the method (and its transform).
    wrap_yaw=False follows the yaw difference continuously along the scans instead of
    wrapping it (the paper's Odometry yaw error reaches 256.6 deg).
    """
    if valid_mask is None:
        full = np.ones(len(ref), bool)
    else:
        full = np.asarray(valid_mask, bool).reshape(-1)
        if full.size != len(ref):
            raise ValueError(f"valid_mask has {full.size} entries for a reference of {len(ref)} poses")
    i_ref, i_est = associate_indices(ref, est, by, max_diff, min_matched=min_matched)
    r, e = ref.subset(i_ref), est.subset(i_est)
    method = paper_alignment(est, start) if align_method == "auto" else align_method
    e = _paper_align(r, e, est, method, start, full[i_ref], by, max_diff, n_first)
    e_pos = np.hypot(e.poses[:, 0] - r.poses[:, 0], e.poses[:, 1] - r.poses[:, 1])
    d_yaw = geometry.wrap_angle(e.poses[:, 5] - r.poses[:, 5])
    if not wrap_yaw:
        # The paper's unwrapped variant: follow the yaw difference continuously along the
        # scans (in scan order), so accumulated drift can exceed 180 degrees.
        order = np.argsort(i_ref, kind="stable")
        d_yaw[order] = np.unwrap(d_yaw[order])
    e_yaw = np.abs(d_yaw)
    valid = full[i_ref]
    p, y = e_pos[valid], np.degrees(e_yaw[valid])
    n, n_valid = int(valid.sum()), int(full.sum())
    nan = float("nan")

    def _s(a, f):
        return float(f(a)) if a.size else nan

    return {
        "e_pos": e_pos, "e_yaw": e_yaw, "ref_index": i_ref, "est_index": i_est, "valid": valid, "aligned_xy": e.poses[:, :2],
        "rms_pos": _s(p, lambda a: np.sqrt(np.mean(a * a))), "max_pos": _s(p, np.max),
        "mean_pos": _s(p, np.mean), "median_pos": _s(p, np.median),
        "rms_yaw_deg": _s(y, lambda a: np.sqrt(np.mean(a * a))), "max_yaw_deg": _s(y, np.max),
        "mean_yaw_deg": _s(y, np.mean), "median_yaw_deg": _s(y, np.median),
        "n": n, "n_valid": n_valid, "coverage": (n / n_valid) if n_valid else nan,
        "n_matched": len(i_ref), "n_ref": len(ref), "n_est": len(est),
        "wrap_yaw": wrap_yaw, "alignment": e.meta["alignment"],
    }


# --------------------------------------------------------------------------- APE / RPE (evo)

APE_CHUNK = 32768  # poses per block of the rotation part: its temporaries stay in cache (~40 % faster)


def ape(ref: Trajectory, est: Trajectory, align_method: str = "se3", by: str = "time",
        max_diff: float = 0.01, n_to_align: int | None = None, rotation: bool = True,
        min_matched: float | None = MIN_MATCHED) -> dict:
    """Absolute pose error as evo_ape: translation part (m) and rotation angle (deg).

    Returns {'n' (pairs scored), 'n_ref', 'n_est' (poses of each), 'translation': summary +
    'errors', 'rotation_deg': summary + 'errors' (None when rotation=False), 'alignment',
    'timestamps'}. Computed on pose columns and
    quaternions (no per-pose 4x4 matrices), so that 1 M poses take about a second.
    """
    i_ref, i_est = associate_indices(ref, est, by, max_diff, min_matched=min_matched)
    # Positions as contiguous rows (3, M): fast means and products for Umeyama.
    Xr = np.ascontiguousarray(ref.poses.T[:3, i_ref])
    Xe = np.ascontiguousarray(est.poses.T[:3, i_est])
    if align_method == "start":
        R, t, c = _transform_from_columns(ref.poses[i_ref[:1]].T, est.poses[i_est[:1]].T, "start")
    else:
        R, t, c = _transform_from_columns(Xr, Xe, align_method, n_to_align)
    d = (c * R) @ Xe + t[:, None] - Xr
    t_err = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    rot = None
    if rotation:
        q_a = geometry.quat_from_rot(R)[[3, 0, 1, 2], None]  # (w, x, y, z) column
        r_err = np.empty(len(i_ref))
        for k in range(0, len(i_ref), APE_CHUNK):
            ar = ref.poses[i_ref[k:k + APE_CHUNK], 3:].T
            ae = est.poses[i_est[k:k + APE_CHUNK], 3:].T
            q_est = _quat_mul_cols(q_a, quat_from_euler(ae[0], ae[1], ae[2]))
            r_err[k:k + APE_CHUNK] = _quat_angles_cols(quat_from_euler(ar[0], ar[1], ar[2]), q_est)
        r_err = np.degrees(r_err, out=r_err)
        rot = dict(summary(r_err), errors=r_err)
    M = np.eye(4)
    M[:3, :3], M[:3, 3] = c * R, t
    return {"n": len(i_ref), "n_ref": len(ref), "n_est": len(est),
            "translation": dict(summary(t_err), errors=t_err), "rotation_deg": rot,
                "alignment": {"method": align_method, "matrix": M, "scale": c}, "timestamps": est.timestamps[i_est]}


def quat_from_euler(roll, pitch, yaw) -> np.ndarray:
    """(4, N) unit quaternion rows (w, x, y, z) of Rz(yaw) Ry(pitch) Rx(roll), without matrices."""
    cr, sr = np.cos(0.5 * roll), np.sin(0.5 * roll)
    cp, sp = np.cos(0.5 * pitch), np.sin(0.5 * pitch)
    cy, sy = np.cos(0.5 * yaw), np.sin(0.5 * yaw)
    cycp, sysp, cysp, sycp = cy * cp, sy * sp, cy * sp, sy * cp
    return np.stack([cycp * cr + sysp * sr, cycp * sr - sysp * cr, cysp * cr + sycp * sr, sycp * cr - cysp * sr])


def _quat_mul_cols(a, b):
    """Hamilton product of (4, N) quaternion rows (w, x, y, z); either may be (4, 1)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw])


def _quat_angles_cols(q_ref, q_est) -> np.ndarray:
    """Angles (rad) of conj(q_ref) * q_est: 2 atan2(|v|, |w|), exact near 0 and near pi."""
    rw, rx, ry, rz = q_ref
    ew, ex, ey, ez = q_est
    w = rw * ew + rx * ex + ry * ey + rz * ez
    x = rw * ex - rx * ew - ry * ez + rz * ey
    y = rw * ey + rx * ez - ry * ew - rz * ex
    z = rw * ez - rx * ey + ry * ex - rz * ew
    return 2.0 * np.arctan2(np.sqrt(x * x + y * y + z * z), np.abs(w))


def rpe_pairs(poses_xyz, delta: float, delta_unit: str = "frames", all_pairs: bool = False,
              rel_delta_tol: float = 0.1):
    """evo's id pairs: (i, j) arrays for a delta in frames or metres of travelled path."""
    n = len(poses_xyz)
    if delta_unit == "frames":
        d = int(delta)
        if d != delta or d <= 0:
            raise ValueError(f"delta {delta} frames: must be a positive integer")
        if all_pairs:
            i = np.arange(max(n - d, 0))
            j = i + d
        else:
            ids = np.arange(0, n, d)
            i, j = ids[:-1], ids[1:]
    elif delta_unit in ("m", "meters", "metres"):
        if delta <= 0:
            raise ValueError(f"delta {delta} m: must be positive")
        step = np.linalg.norm(np.diff(poses_xyz, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(step)])
        if all_pairs:
            # For each i the j > i whose path distance is closest to delta, within tolerance.
            tol = delta * rel_delta_tol
            i = np.arange(n - 1)
            target = cum[i] + delta
            k = np.searchsorted(cum, target)
            # argmin takes the first of equal distances: go to the start of a plateau (standstill).
            lo = np.clip(np.searchsorted(cum, cum[np.clip(k - 1, 0, n - 1)], side="left"), i + 1, n - 1)
            hi = np.clip(k, i + 1, n - 1)
            pick_hi = np.abs(cum[hi] - target) < np.abs(cum[lo] - target)
            j = np.where(pick_hi, hi, lo)
            ok = np.abs(cum[j] - cum[i] - delta) <= tol
            i, j = i[ok], j[ok]
        else:
            # Consecutive pairs: a new pair each time the path since the last pick reaches delta.
            ids = [0]
            while True:
                k = int(np.searchsorted(cum, cum[ids[-1]] + delta, side="left"))
                if k >= n:
                    break
                ids.append(max(k, ids[-1] + 1))
            ids = np.asarray(ids)
            i, j = ids[:-1], ids[1:]
    else:
        raise ValueError(f"delta unit {delta_unit!r}: use 'frames' or 'm'")
    if len(i) == 0:
        raise ValueError(f"delta = {delta} ({delta_unit}) produced no pairs - try a lower value")
    return np.asarray(i, np.int64), np.asarray(j, np.int64)


def rpe(ref: Trajectory, est: Trajectory, delta: float = 1, delta_unit: str = "frames",
        all_pairs: bool = False, rel_delta_tol: float = 0.1, pairs_from_reference: bool = False,
        align_method: str = "none", by: str = "time", max_diff: float = 0.01,
        min_matched: float | None = MIN_MATCHED) -> dict:
    """Relative pose error as evo_rpe: E = inv(Q_i^-1 Q_j) (P_i^-1 P_j); translation (m), angle (deg).

    'n' is the number of pose pairs, 'n_matched' the associated poses they are drawn from,
    of 'n_ref' and 'n_est'.
    """
    r, e = _prepare(ref, est, align_method, by, max_diff, min_matched=min_matched)
    i, j = rpe_pairs((r if pairs_from_reference else e).xyz, delta, delta_unit, all_pairs, rel_delta_tol)
    Q, P = r.matrices(), e.matrices()
    Qrel = geometry.invert(Q[i]) @ Q[j]
    Prel = geometry.invert(P[i]) @ P[j]
    E = geometry.invert(Qrel) @ Prel
    t_err = np.linalg.norm(E[:, :3, 3], axis=1)
    r_err = np.degrees(rotation_angles(E[:, :3, :3]))
    return {"n": len(i), "n_matched": len(r), "n_ref": len(ref), "n_est": len(est), "pairs": np.stack([i, j], axis=1), "translation": dict(summary(t_err), errors=t_err),
                "rotation_deg": dict(summary(r_err), errors=r_err), "alignment": e.meta["alignment"]}


# --------------------------------------------------------------------------- KITTI

def kitti_segments(ref: Trajectory, est: Trajectory, lengths: Sequence[float] = KITTI_LENGTHS,
                   step: int = 10, by: str = "index", max_diff: float = 0.01,
                   min_matched: float | None = MIN_MATCHED) -> dict:
    """The KITTI odometry devkit metric (calcSequenceErrors), no alignment.

    Every `step`-th frame starts a segment of each length (path length on the reference);
    its end is the first frame whose reference path distance exceeds start + length. Per
    segment: E = inv(inv(P_a) P_b) (inv(Q_a) Q_b), t_err = |t(E)| / length, r_err =
    angle(E) / length. Returns t_err_pct (mean t_err * 100), r_err_deg_per_m, the same per
    length, and n_segments.
    """
    r, e = associate(ref, est, by, max_diff, min_matched=min_matched)
    counts = {"n_matched": len(r), "n_ref": len(ref), "n_est": len(est)}
    Q, P = r.matrices(), e.matrices()
    step_len = np.linalg.norm(np.diff(r.xyz, axis=0), axis=1)
    dist = np.concatenate([[0.0], np.cumsum(step_len)])
    first = np.arange(0, len(r), step)
    t_all, r_all, per_length = [], [], {}
    for L in lengths:
        last = np.searchsorted(dist, dist[first] + L, side="right")  # first index with dist > start + L
        ok = last < len(r)
        a, b = first[ok], last[ok]
        if a.size == 0:
            per_length[float(L)] = {"n": 0, "t_err_pct": float("nan"), "r_err_deg_per_m": float("nan")}
            continue
        dq = geometry.invert(Q[a]) @ Q[b]
        dp = geometry.invert(P[a]) @ P[b]
        E = geometry.invert(dp) @ dq
        te = np.linalg.norm(E[:, :3, 3], axis=1) / L
        re = rotation_angles(E[:, :3, :3]) / L
        t_all.append(te)
        r_all.append(re)
        per_length[float(L)] = {"n": int(a.size), "t_err_pct": float(te.mean() * 100),
                                    "r_err_deg_per_m": float(np.degrees(re.mean()))}
    if not t_all:
        return {"n_segments": 0, **counts, "t_err_pct": float("nan"), "r_err_deg_per_m": float("nan"),
                    "r_err_deg_per_100m": float("nan"), "per_length": per_length, "path_length": float(dist[-1])}
    te, re = np.concatenate(t_all), np.concatenate(r_all)
    return {"n_segments": int(te.size), **counts, "t_err_pct": float(te.mean() * 100),
                "r_err_deg_per_m": float(np.degrees(re.mean())), "r_err_deg_per_100m": float(np.degrees(re.mean()) * 100),
                "per_length": per_length, "path_length": float(dist[-1])}


# --------------------------------------------------------------------------- relations (Kümmerle 2009)

def _relation_arrays(relations):
    if hasattr(relations, "t1"):
        t1, t2, rel = relations.t1, relations.t2, relations.rel
    else:
        t1, t2, rel = relations
    t1 = np.asarray(t1, float).reshape(-1)
    t2 = np.asarray(t2, float).reshape(-1)
    rel = np.asarray(rel, float).reshape(-1, 6)
    if not (len(t1) == len(t2) == len(rel)):
        raise ValueError(f"relations: {len(t1)} t1, {len(t2)} t2 and {len(rel)} motions")
    return t1, t2, rel


def poses_at(traj: Trajectory, t, lookup: str = "interpolate", max_diff: float = 0.01):
    """Poses of `traj` at times t and a mask of the times it can answer.

    'interpolate': linear in position, slerp in rotation, only inside the trajectory's time
    span (no extrapolation). 'nearest': the closest pose within max_diff.
    """
    t = np.asarray(t, float)
    ts = traj.timestamps
    order = np.argsort(ts, kind="stable")
    ts_sorted, poses_sorted = ts[order], traj.poses[order]
    if lookup == "interpolate":
        ok = (t >= ts_sorted[0]) & (t <= ts_sorted[-1])
        out = np.full((len(t), 6), np.nan)
        if ok.any():
            out[ok] = geometry.interpolate_poses(t[ok], ts_sorted, poses_sorted)
        return out, ok
    if lookup == "nearest":
        k = np.clip(np.searchsorted(ts_sorted, t), 1, len(ts_sorted) - 1) if len(ts_sorted) > 1 else np.zeros(len(t), int)
        if len(ts_sorted) > 1:
            k = np.where(np.abs(ts_sorted[k - 1] - t) <= np.abs(ts_sorted[k] - t), k - 1, k)
        ok = np.abs(ts_sorted[k] - t) <= max_diff
        out = np.where(ok[:, None], poses_sorted[k], np.nan)
        return out, ok
    raise ValueError(f"lookup {lookup!r}: use 'interpolate' or 'nearest'")


def relation_errors(traj: Trajectory, relations, lookup: str = "interpolate", max_diff: float = 0.01) -> dict:
    """The relation metric of Kümmerle et al. 2009.

    For each relation (t1, t2, x y z roll pitch yaw): the estimate's relative motion is
    pose(t2) in the frame of pose(t1); the error E = inv(relation) @ estimate gives the
    translational error |t(E)| (m; equal to |t_est - t_rel|) and the rotational error
    angle(E) (for planar motion |wrap(yaw_est - yaw_rel)|). Reported: mean and std
    (ddof 0) of the absolute and of the squared errors, rotations in degrees.

    Poses at t1/t2 are interpolated by default: a relation refers to the robot's pose at
    exactly that time, and a trajectory sampled at other times (e.g. ODOM records) would
    otherwise add the motion of up to half a sampling period as error. When the trajectory
    holds the relation's timestamps (the laser records, a SLAM path at scan times) this
    returns exactly those poses. Relations outside the trajectory's span are skipped and
    counted in n_skipped.
    """
    t1, t2, rel = _relation_arrays(relations)
    p1, ok1 = poses_at(traj, t1, lookup, max_diff)
    p2, ok2 = poses_at(traj, t2, lookup, max_diff)
    ok = ok1 & ok2
    T1, T2 = geometry.pose_to_matrix(p1[ok]), geometry.pose_to_matrix(p2[ok])
    est_rel = geometry.invert(T1) @ T2
    E = geometry.invert(geometry.pose_to_matrix(rel[ok])) @ est_rel
    te = np.linalg.norm(E[:, :3, 3], axis=1)
    re = np.degrees(rotation_angles(E[:, :3, :3]))
    n = int(ok.sum())
    nan = float("nan")

    def ms(a):
        return (float(a.mean()), float(a.std())) if a.size else (nan, nan)

    tm, tsd = ms(te)
    rm, rsd = ms(re)
    t2m, t2sd = ms(te * te)
    r2m, r2sd = ms(re * re)
    return {"n": n, "n_skipped": int(len(t1) - n), "trans_mean": tm, "trans_std": tsd, "rot_mean_deg": rm, "rot_std_deg": rsd,
                "trans2_mean": t2m, "trans2_std": t2sd, "rot2_mean_deg2": r2m, "rot2_std_deg2": r2sd,
                "trans_max": float(te.max()) if n else nan, "rot_max_deg": float(re.max()) if n else nan,
                "lookup": lookup, "trans_errors": te, "rot_errors_deg": re}


def planar_trajectory(timestamps, xytheta, name: str = "") -> Trajectory:
    """A 6D Trajectory from (K, 3) x, y, theta (z, roll, pitch = 0)."""
    p = np.asarray(xytheta, float).reshape(-1, 3)
    poses = np.zeros((len(p), 6))
    poses[:, 0], poses[:, 1], poses[:, 5] = p[:, 0], p[:, 1], p[:, 2]
    return Trajectory(timestamps, poses, name=name)

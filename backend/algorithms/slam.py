"""The paper's SLAM strategies: pairwise ICP, metascan ICP, pairwise LUM, metascan LUM.

Every strategy starts each scan at the previous corrected pose moved by the odometry
increment, registers the scan with ICP (icp.py) against
- pairwise: the previous scan (the last graph node; with `local_nodes` > 1 the scans of the
  last few nodes, a sliding window, still without loop closing);
- metascan: the union of all registered scans before it. To keep the cost per scan
  flat, the union lives in a voxel hash map (`VoxelMap`: tiles of `tile` metres, at
  most `max_per_voxel` points per `map_voxel` cell, as KISS-ICP keeps its map) and ICP
  searches only the tiles that can hold a closest point of the current scan (its
  bounding box grown by the distance limit and a margin). `exact_metascan=True` keeps
  every point and one k-d tree over all of them (the paper's literal metascan, for tests).
LUM strategies add an edge for every pair of poses closer than `loop_dist` (3D
distance as in the paper, or 2D with `loop_2d`) and relax all scans so far (lum.py)
each time a loop is detected (a new edge to a scan at least `loop_min_gap` scans back),
or once at the end with `relax="end"`.

Every scan's pose history (ICP, then every relaxation that moved it) and per-scan
timings are recorded, like 3DTK's .frames files.
"""

from __future__ import annotations

import numbers
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace

import numpy as np
from scipy.spatial import cKDTree

from . import correlative, geometry, lum
from .icp import build_tree, densify_line, deskew_turn, estimate_normals, icp, voxel_reduce
from .strategy_names import STRATEGIES
from .voxel_map import LocalModel, VoxelMap

# History type codes as in 3DTK's .frames files.
FRAME_ICP, FRAME_LUM = 1, 3


@dataclass
class SlamConfig:
    voxel: float = 0.25  # data (source) reduction, m; 0 = none
    model_voxel: float = 0.1  # reduction of each scan as a model (pairwise target, LUM, map), m
    model_densify: float = 0.0  # 2D: model scan as a polyline, a point every this many m (0 = beams only)
    model_densify_gap: float = 0.3  # ... along segments between consecutive beams at most this far apart, m
    # 2D: scans deskewed for the robot's turn during the laser's sweep (from -90 deg over 180 deg)
    # lasting this many s, the turn rate from the odometry (needs timestamps; 0 = off; negative = a
    # sweep from +90 to -90 deg, e.g. a laser mounted upside down)
    deskew_sweep: float = 0.0
    deskew_fixed_period: bool = False  # turn rates from the heading change per scan over the mean time step (stamps unreliable)
    deskew_max_rate: float = 0.0  # a turn rate above this (deg/s) is a timing artefact: that scan is not deskewed (0 = no limit)
    stages: tuple = ((0.5, 50),)  # ICP (distance limit m, iteration cap), coarse to fine
    # Where each scan starts: "odometry" (the previous corrected pose moved by the odometry
    # increment) or "constant-velocity" (moved by the last corrected increment, for runs
    # without odometry; the initial poses then give only the first pose)
    prediction: str = "odometry"
    tol: float = 1e-4  # ICP convergence: change of the transform (m + rad)
    method: str = "point"  # "point" (paper) or "plane"
    normal_k: int = 10  # model normals (plane): neighbours per PCA
    normal_planarity: float = 0.0  # ... no normal where eigenvalue 0 > this x eigenvalue 1 (0 = keep all)
    lum_normal_planarity: float = -1.0  # the same gate for LUM's plane edges (negative = normal_planarity)
    degeneracy: float = 0.0  # plane ICP: eigenvalue per pair below which a direction keeps the odometry (0 = off)
    icp_robust: float = 0.0  # point ICP: Cauchy scale of the pair weights, m (0 = all pairs within the limit weigh 1)
    yaw_seeds: tuple = ()  # extra ICP starts turned by these angles (deg) from the odometry; () = none
    yaw_seed_margin: float = 0.05  # a turned start must find this many more pairs (relative) to win
    yaw_seed_max_dist: float = 1.0  # distance limit that pulls each seed in before it is scored, m
    yaw_seed_min_turn: float = 2.0  # seeds only when the odometry turned this much since the last scan, deg
    # correlative scan matching (2D pairwise strategies): a brute-force start for ICP (correlative.py)
    correlative: bool = False
    csm_win_xy: float = 0.5  # search window around the prediction, +- m
    csm_win_yaw: float = 30.0  # +- deg
    csm_res: float = 0.05  # likelihood grid cell, m
    csm_sigma: float = 0.1  # likelihood smoothing, m
    csm_min_gain: float = 0.0  # use the matcher's pose only if its score beats the prediction's by this much
    csm_cover_prev: bool = True  # stretch the window over the previous scan's pose (no motion) too
    # Olson's motion model: prior sigma = base + fraction of the odometry increment (0/0 = flat prior).
    csm_prior_xy: tuple = (0.0, 0.0)  # (m, m per m moved)
    csm_prior_yaw: tuple = (0.0, 0.0)  # (deg, deg per deg turned)
    # pairwise: where ICP fails (too few pairs), retry from the correlative matcher's best pose
    # within +- this many deg (and csm_win_xy) of the prediction, with the motion prior if one is
    # set (csm_prior_*) (0 = keep the prediction)
    recover_yaw: float = 0.0
    # pairwise, in turns (the odometry turned >= hyp_min_turn deg since the last node; 0 = off):
    # ICP also from the correlative matcher's best pose; the result with the better fitness
    # (fraction of the scan's points within hyp_inlier m of the model) wins, but it must beat the
    # odometry start by hyp_margin (absolute fraction), so that ties keep the odometry start
    hyp_min_turn: float = 0.0
    hyp_win_yaw: float = 30.0  # a start from the correlative matcher's best pose in +- this (deg; 0 = none)
    hyp_inlier: float = 0.05
    hyp_margin: float = 0.02
    hyp_max_overlap: float = 1.01  # ... only where the odometry start paired less than this fraction of the scan
    # pairwise model: the scans of the last N graph nodes, in the last node's frame (1 = the last node only)
    local_nodes: int = 1
    # metascan model
    exact_metascan: bool = False
    map_voxel: float = 0.1  # cell of the capped voxel hash map, m
    max_per_voxel: int = 20
    tile: float = 10.0  # map tile size, m
    margin: float = 2.0  # extra search range around the scan's box (motion during ICP), m
    model_refresh: int = 10  # rebuild the large k-d tree of the map near the scan every N scans (1 = every scan)
    # loop closing and LUM
    loop_dist: float = 5.0
    loop_2d: bool = False
    loop_min_gap: int = 20
    relax: str = "loop"  # "loop" (each detected loop, the paper) or "end" (once, at the end)
    relax_every: int = 10  # while a loop stays closed, relax again at most every N scans
    lum_max_dist: float = 0.5
    lum_max_dist_start: float = 2.0  # pairing distance of the first LUM iteration (shrinks to lum_max_dist)
    lum_voxel: float = 0.5  # LUM data points per scan, m
    lum_max_points: int = 1500  # at most this many LUM data points per scan (evenly spread subsample)
    lum_max_iter: int = 10
    lum_tol: float = 1e-4
    lum_min_pairs: int = 30
    lum_method: str = "auto"  # LUM edges: "point" (Borrmann et al.), "plane", or "auto" = ICP's method
    lum_point_weight: float = 1e-2  # plane edges: weight of the point-to-point terms that keep full rank
    lum_reuse_dist: float = 0.002  # LUM keeps an edge's pairs while its scans' relative motion moves no point more, m (0 = search all)
    lum_min_overlap: float = 0.0  # a loop edge needs this fraction of its scan's LUM points paired, else dropped (0 = off)
    lum_robust: float = 0.0  # Cauchy scale (m) re-weighting loop edges by their misalignment with the solution (0 = off)
    lum_settled: bool = False  # pair already aligned edges (sequential, used at the last relaxation's end) at lum_max_dist from the start
    min_pairs: int = 20  # below this ICP is not trusted: keep the odometry prediction
    min_move: float = 0.0  # a scan becomes a graph node after this much motion (m) ...
    min_turn: float = 0.0  # ... or turn (rad) from the last node; 0/0 = every scan (paper)
    node_min_overlap: float = 0.0  # ... or when ICP paired less than this fraction of its points (0 = off)

    @classmethod
    def for_scan_kind(cls, kind: str, **kw) -> SlamConfig:
        """Defaults for 3D scans or 2D laser lines (z = 0, 180 beams, cm accuracy), as benchmarked."""
        kw = cls.check_overrides(kw)
        if kind == "2d":
            base = dict(voxel=0.05, model_voxel=0.0, stages=((0.3, 50), (0.1, 50)), map_voxel=0.05,
                        max_per_voxel=5, tile=5.0, margin=1.0, loop_dist=3.0, lum_max_dist=0.2,
                        lum_voxel=0.05, lum_min_pairs=20, loop_min_gap=30, loop_2d=True, lum_max_dist_start=1.0,
                        min_move=0.5, min_turn=np.radians(25.0), relax_every=20,
                        # Loop edges pairing < 50 % of their points are dropped, aligned edges skip
                        # the wide first pairing: Radish pairwise LUM 0.146 -> 0.051 m (ACES) and
                        # 0.125 -> 0.023 m (Intel); docs/benchmarks-radish-lum.md.
                        lum_min_overlap=0.5, lum_settled=True,
                        # The model scan as a 2 cm polyline (beam aliasing in turns), Cauchy pair
                        # weights, a correlative restart where ICP pairs too few points and a second
                        # start at weak matches in turns, the SICK's 6.7 ms half-mirror sweep deskewed
                        # where the stamps time it. Radish through `run slam`, every scan: pairwise ICP
                        # ACES 0.169 / Intel 0.223 m (2D defaults before: 0.270 / 0.541), pairwise LUM
                        # 0.037 / 0.017 m (0.044 / 0.022); chosen on these two logs, no third one held
                        # out (docs/benchmarks-radish-icp.md).
                        model_densify=0.02, icp_robust=0.05, recover_yaw=30.0, hyp_min_turn=2.0,
                        hyp_max_overlap=0.5, deskew_sweep=0.0067, deskew_fixed_period=True)
            base.update(kw)
            return cls(**base)
        # 3D: point-to-plane, since point-to-point is biased by the scanner's sampling
        # (docs/benchmarks-slam.md); method="point" is the paper's variant. The map keeps
        # 2 points per 0.2 m voxel: over the first 100 campus scans within 8 mm / 0.02 deg
        # of the exact metascan at a quarter of its points (0.1 m / 20 kept them all).
        # Model normals from 20 neighbours, none where the neighbourhood is no plane (eigenvalue
        # ratio): the few % of wrong normals (edges, foliage, single scan lines) biased each
        # match's yaw by ~+0.07 deg (metascan ICP on campus 0.200 -> 0.02 m). ICP gates at 0.03,
        # LUM's plane edges at 0.01: 0.01 for both left metascan ICP at 0.15 m on the rough ride
        # (warped scans pass the strict gate less), 0.03 for both left pairwise LUM at 0.19 m on
        # campus instead of 0.10 (docs/benchmarks-slam.md). LUM's plane edges with a weak point
        # term (1e-4): pairwise LUM 0.21 -> 0.10 m. 30 neighbours did better on campus (0.06 m)
        # but fail sparse scans.
        base = dict(method="plane", voxel=0.5, map_voxel=0.2, max_per_voxel=2, normal_k=20, normal_planarity=0.03,
                    lum_normal_planarity=0.01, lum_point_weight=1e-4)
        base.update(kw)
        return cls(**base)

    @classmethod
    def check_overrides(cls, overrides: dict) -> dict:
        """overrides with each key a field and each value of its field's kind; a ValueError names the field."""
        defaults = cls()
        out = {}
        for key, value in overrides.items():
            if key not in cls.__dataclass_fields__:
                raise ValueError(f"{key}: not a SLAM setting (SlamConfig has no such field)")
            want = type(getattr(defaults, key))
            if isinstance(value, bool) or want is bool:
                pass
            elif want is float and isinstance(value, numbers.Real):
                value = float(value)
            elif want is int and isinstance(value, numbers.Integral):
                value = int(value)
            elif want is tuple and isinstance(value, list):
                value = tuple(value)
            if not isinstance(value, want) or (want is not bool and isinstance(value, bool)):
                raise ValueError(f"{key}: expected {want.__name__}, got {value!r}")
            out[key] = value
        return out

    def to_json(self) -> dict:
        d = asdict(self)
        d["stages"] = [list(s) for s in self.stages]
        return d


@dataclass
class SlamResult:
    strategy: str
    poses: np.ndarray  # (n, 6) final poses
    history_scan: np.ndarray  # (H,) scan index of each history entry
    history_step: np.ndarray  # (H,) the scan being processed when it was written
    history_poses: np.ndarray  # (H, 6)
    history_type: np.ndarray  # (H,) FRAME_ICP | FRAME_LUM
    timings: dict  # per-scan arrays (n,): icp, lum, total seconds
    edges: np.ndarray  # (E, 2) pose graph edges (j, k)
    icp_stats: dict  # per-scan arrays: iterations, pairs, rmse, converged
    relaxations: list = field(default_factory=list)  # per relaxation: step, iterations, seconds, ...
    config: dict = field(default_factory=dict)
    nodes: np.ndarray | None = None  # scan indices that are graph nodes (all, unless min_move > 0)
    notes: list = field(default_factory=list)  # what the run did not do as configured, and why

    def reindexed(self, scan_ids: np.ndarray) -> SlamResult:
        """This result with processing position k renamed to scan scan_ids[k] (distinct ids):
        scan indices in history, edges, nodes and relaxations mapped, per-scan arrays (poses,
        timings, stats) sorted by scan id."""
        ids = np.asarray(scan_ids, np.int64)
        by_id = np.argsort(ids, kind="stable")

        def per_scan(d: dict) -> dict:
            return {k: np.asarray(v)[by_id] for k, v in d.items()}

        return replace(self, poses=self.poses[by_id], history_scan=ids[self.history_scan],
                       history_step=ids[self.history_step], timings=per_scan(self.timings),
                       edges=ids[self.edges], icp_stats=per_scan(self.icp_stats),
                       relaxations=[{**r, "step": int(ids[r["step"]])} for r in self.relaxations],
                       nodes=None if self.nodes is None else ids[self.nodes])


# ---------------------------------------------------------------- helpers

def _moved(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ T[:3, :3].T + T[:3, 3]


def lum_points(scan: np.ndarray, cfg: SlamConfig) -> np.ndarray:
    """A scan's LUM data points: reduced by lum_voxel, at most lum_max_points evenly spread."""
    lp = voxel_reduce(scan, cfg.lum_voxel)
    if len(lp) > cfg.lum_max_points:
        lp = lp[np.linspace(0, len(lp) - 1, cfg.lum_max_points).astype(int)]
    return lp


def _lum_planarity(cfg: SlamConfig) -> float:
    return cfg.normal_planarity if cfg.lum_normal_planarity < 0 else cfg.lum_normal_planarity


def _normals(pts: np.ndarray, cfg: SlamConfig, at: np.ndarray | None = None) -> np.ndarray:
    return estimate_normals(pts, k=cfg.normal_k, at=at, planarity=cfg.normal_planarity)


def _yaw_seeded(src: np.ndarray, tree: cKDTree, init: np.ndarray, cfg: SlamConfig, normals=None) -> np.ndarray:
    """The start of ICP among init turned by each of cfg.yaw_seeds (deg, about the scan's origin).

    Odometry heading can be tens of degrees off in a fast turn (Intel), beyond what a
    0.3 m distance limit can pull back. Each seed is pulled in with the wider limit
    `yaw_seed_max_dist` (seeds 10 deg apart leave at most 5 deg, 0.5 m at 6 m range), then
    scored by its pairs within the first stage's limit; the best wins, and a turned seed
    must beat the unturned one by `yaw_seed_margin` (relative), so that ties and noise
    keep the odometry. Returns the start for the regular stages (the seed's wide result).
    """
    dl, n = cfg.stages[0]
    kw = dict(tol=cfg.tol, method=cfg.method, min_pairs=cfg.min_pairs, target_normals=normals,
              degeneracy=cfg.degeneracy)
    best, best_pairs, base_pairs = init, -1, 0
    for deg in (0.0, *[d for d in cfg.yaw_seeds if d != 0]):
        Ti = init @ geometry.pose_to_matrix([0, 0, 0, 0, 0, np.radians(deg)])
        wide = icp(src, tree=tree, init=Ti, max_dist=cfg.yaw_seed_max_dist, max_iter=n, **kw)
        r = icp(src, tree=tree, init=wide.transform, max_dist=dl, max_iter=n, **kw)
        if deg == 0.0:
            base_pairs = best_pairs = r.pairs
            continue
        if r.pairs > best_pairs and r.pairs > (1 + cfg.yaw_seed_margin) * base_pairs:
            best, best_pairs = wide.transform, r.pairs
    return best


def _motion_sigma(cfg: SlamConfig, odo_inc: np.ndarray) -> tuple[float, float] | None:
    """(m, rad) of the odometry increment's error, growing with its motion; None = no prior."""
    if not (cfg.csm_prior_xy[0] > 0 and cfg.csm_prior_yaw[0] > 0):
        return None
    move = float(np.hypot(odo_inc[0, 3], odo_inc[1, 3]))
    turn = geometry.rotation_angle(odo_inc[:3, :3])
    return (cfg.csm_prior_xy[0] + cfg.csm_prior_xy[1] * move,
            np.radians(cfg.csm_prior_yaw[0]) + cfg.csm_prior_yaw[1] * turn)


def _correlative_start(src: np.ndarray, grid, init: np.ndarray, cfg: SlamConfig,
                       prev: np.ndarray | None = None, prior_sigma=None) -> np.ndarray:
    """init with x, y and yaw replaced by the correlative matcher's best pose near it (2D scans).

    The search window covers both init (the odometry's prediction) and `prev` (the previous
    scan's pose, i.e. no motion): Intel's interpolated odometry jumps by 40-50 deg between
    scans 0.1 s apart in fast turns, beyond any fixed window around the prediction.
    """
    r = correlative.match(grid, src, init, win_xy=cfg.csm_win_xy, win_yaw=cfg.csm_win_yaw, also=prev,
                          prior_sigma=prior_sigma)
    if r.score < r.prior_score + cfg.csm_min_gain:
        return init
    out = init @ geometry.pose_to_matrix([0, 0, 0, 0, 0, r.yaw - np.arctan2(init[1, 0], init[0, 0])])
    out[0, 3], out[1, 3] = r.x, r.y
    return out


def _recover(src: np.ndarray, grid, tree: cKDTree, normals, init: np.ndarray, cfg: SlamConfig, odo_turn: float,
             prior_sigma=None):
    """ICP from the correlative matcher's best pose in a wide yaw window, for a scan whose ICP
    from the prediction failed: there the odometry is doubtful (ACES, after a 3 s gap in the
    log: -22 then -61 deg in 0.16 s), and keeping it puts a wrong turn into every later pose.
    Without a motion prior a wide window can also pick a wrong match where the scan overlaps
    the model little (ACES with nodes every 10 deg: a 72 deg error)."""
    if grid is None:
        grid = correlative.LikelihoodGrid(tree.data, cfg.csm_res, cfg.csm_sigma)
    r = correlative.match(grid, src, init, win_xy=cfg.csm_win_xy, win_yaw=cfg.recover_yaw, prior_sigma=prior_sigma)
    start = init @ geometry.pose_to_matrix([0, 0, 0, 0, 0, r.yaw - np.arctan2(init[1, 0], init[0, 0])])
    start[0, 3], start[1, 3] = r.x, r.y
    res, _ = _register(src, tree, start, cfg, normals, odo_turn)
    return res


def _register(src: np.ndarray, tree: cKDTree, init: np.ndarray, cfg: SlamConfig, normals=None,
              odo_turn: float = 0.0):
    """ICP through cfg.stages from init; yaw seeds only where the odometry turned (`odo_turn`, rad)."""
    seeded = cfg.yaw_seeds and odo_turn >= np.radians(cfg.yaw_seed_min_turn)
    T = _yaw_seeded(src, tree, init, cfg, normals) if seeded else init
    its = 0
    res = None
    for dl, n in cfg.stages:
        res = icp(src, tree=tree, init=T, max_dist=dl, max_iter=n, tol=cfg.tol, method=cfg.method,
                  min_pairs=cfg.min_pairs, target_normals=normals, degeneracy=cfg.degeneracy,
                  robust=cfg.icp_robust)
        if res.pairs < cfg.min_pairs:
            return None, its
        T = res.transform
        its += res.iterations
    res.iterations = its
    return res, its


def _fitness(src: np.ndarray, tree: cKDTree, T: np.ndarray, inlier: float) -> float:
    """Fraction of src's points (moved by T) within `inlier` m of the model."""
    d, _ = tree.query(_moved(T, src), k=1, distance_upper_bound=inlier)
    return float(np.mean(d < np.inf))


def _yaw_of(T: np.ndarray) -> float:
    return float(np.arctan2(T[1, 0], T[0, 0]))


def _hypotheses(src: np.ndarray, tree: cKDTree, grid, normals, init: np.ndarray, res0, cfg: SlamConfig,
                odo_turn: float, stats: dict | None = None, i: int = 0):
    """The better-fitting of two ICP results for a scan in a turn (cfg.hyp_*).

    res0: ICP from `init` (the odometry's prediction), or None where it failed; the other
    start is the correlative matcher's best pose in +-hyp_win_yaw. Where consecutive scans
    are whole-beam shifts of each other, single matches jump to an alias beam steps away; the
    dense polyline model separates the aliases by fitness better than by pairs. The other
    result must beat res0's fitness by hyp_margin, so that ties keep the odometry start.
    """
    cands = [res0] if res0 is not None else []
    if cfg.hyp_win_yaw > 0:
        if grid is None:
            grid = correlative.LikelihoodGrid(tree.data, cfg.csm_res, cfg.csm_sigma)
        r = correlative.match(grid, src, init, win_xy=cfg.csm_win_xy, win_yaw=cfg.hyp_win_yaw)
        start = init @ geometry.pose_to_matrix([0, 0, 0, 0, 0, r.yaw - _yaw_of(init)])
        start[0, 3], start[1, 3] = r.x, r.y
        rc, _ = _register(src, tree, start, cfg, normals, odo_turn)
        if rc is not None:
            cands.append(rc)
    if not cands:
        return None
    fit = [_fitness(src, tree, c.transform, cfg.hyp_inlier) for c in cands]
    best = 1 if len(cands) == 2 and fit[1] > fit[0] + cfg.hyp_margin else 0
    if stats is not None:
        stats["hyp_switch"][i] = cands[best] is not res0
        if res0 is not None:
            stats["hyp_dyaw"][i] = np.degrees(_yaw_of(cands[best].transform) - _yaw_of(res0.transform))
            stats["hyp_dfit"][i] = fit[best] - fit[0]
    return cands[best]


def detect_loop_edges(T: np.ndarray, i: int, cfg: SlamConfig) -> list[tuple[int, int]]:
    """Edges (j, i) to every earlier pose closer than loop_dist (3D, or 2D)."""
    if i == 0:
        return []
    d = T[:i, :3, 3] - T[i, :3, 3]
    if cfg.loop_2d:
        d = d[:, :2]
    near = np.flatnonzero(np.linalg.norm(d, axis=1) < cfg.loop_dist)
    return [(int(j), i) for j in near if j != i - 1]


# ---------------------------------------------------------------- the strategies

def turn_rates(poses: np.ndarray, timestamps: np.ndarray, max_dt: float = 1.0, fixed_period: bool = False) -> np.ndarray:
    """Turn rate (rad/s) at each pose from its neighbours' headings (central differences; one
    side, or 0, where a neighbour is more than max_dt away or not later / earlier).

    fixed_period: the poses are taken as evenly spaced over the stamps' span, (max - min) / (n - 1)
    (for logs whose stamps are unreliable but whose records are in order, e.g. Intel's bursts of
    stamps 1 ms apart); the heading differences are then divided by that step.
    """
    yaw = np.asarray(poses, float)[:, 5]
    t = np.asarray(timestamps, float)
    n = len(yaw)
    if fixed_period and n > 1:
        period = float(t.max() - t.min()) / (n - 1)
        t = np.arange(n) * period if period > 0 else t
    w = np.zeros(n)
    for i in range(n):
        a, b = max(i - 1, 0), min(i + 1, n - 1)
        if a < i and not (0 < t[i] - t[a] <= max_dt):
            a = i
        if b > i and not (0 < t[b] - t[i] <= max_dt):
            b = i
        if b > a:
            w[i] = geometry.wrap_angle(yaw[b] - yaw[a]) / (t[b] - t[a])
    return w


def _deskewed(scans, initial_poses, timestamps, cfg: SlamConfig) -> tuple[list, str | None]:
    """The scans deskewed for the turn during the sweep (cfg.deskew_*), or unchanged with the
    reason when the stamps cannot time them.

    Stamps that go back in processing order are not the acquisition times (Intel: 631 of
    13,631 records), and then even the fixed-period rates are wrong: every deskew of Intel
    made it worse (docs/benchmarks-radish-icp.md)."""
    if timestamps is None:
        return list(scans), "deskew skipped: the scans have no timestamps to time the sweep"
    back = int(np.count_nonzero(np.diff(np.asarray(timestamps, float)) < 0))
    if back:
        return list(scans), (f"deskew skipped: {back} of {len(scans) - 1} timestamps go back in processing "
                             "order, so they do not time the scans")
    w = turn_rates(initial_poses, timestamps, fixed_period=cfg.deskew_fixed_period)
    if cfg.deskew_max_rate > 0:
        w[np.abs(w) > np.radians(cfg.deskew_max_rate)] = 0.0
    return [deskew_turn(s_, w[k] * cfg.deskew_sweep) for k, s_ in enumerate(scans)], None


def run_strategy(scans: Sequence[np.ndarray], initial_poses: np.ndarray, strategy: str,
                 config: SlamConfig | None = None, progress: Callable[[int], None] | None = None,
                 timestamps: np.ndarray | None = None) -> SlamResult:
    """Run one strategy over scans (robot-frame (N, 3) arrays) from odometry poses (n, 6).

    The first pose stays at initial_poses[0]; each later scan starts from the previous
    corrected pose moved by the odometry increment.
    """
    if strategy not in STRATEGIES:
        raise ValueError(f"strategy: {strategy!r}, expected one of {', '.join(STRATEGIES)}")
    cfg = config or SlamConfig()
    n = len(scans)
    if len(initial_poses) != n:
        raise ValueError(f"initial_poses: {len(initial_poses)} poses for {n} scans")
    if n == 0:
        raise ValueError("no scans")
    if cfg.prediction not in ("odometry", "constant-velocity"):
        raise ValueError(f"prediction: {cfg.prediction!r}, expected 'odometry' or 'constant-velocity'")
    notes: list[str] = []
    if cfg.deskew_sweep != 0:
        scans, note = _deskewed(scans, initial_poses, timestamps, cfg)
        notes += [note] if note else []
    metascan = strategy.startswith("metascan")
    use_lum = strategy.endswith("lum")
    O = geometry.pose_to_matrix(np.asarray(initial_poses, dtype=np.float64))
    T = np.zeros((n, 4, 4))
    T[0] = O[0]
    hist: list[tuple[int, int, np.ndarray, int]] = [(0, 0, T[0].copy(), FRAME_ICP)]
    t_icp, t_lum, t_tot = np.zeros(n), np.zeros(n), np.zeros(n)
    stats = {"iterations": np.zeros(n, np.int32), "pairs": np.zeros(n, np.int64),
             "rmse": np.full(n, np.nan), "converged": np.zeros(n, bool), "fallback": np.zeros(n, bool),
             "degenerate": np.zeros(n, np.int8)}
    if cfg.hyp_min_turn > 0:
        stats.update(hyp_used=np.zeros(n, bool), hyp_switch=np.zeros(n, bool), hyp_dyaw=np.zeros(n),
                     hyp_dfit=np.zeros(n))
    hyp_grid: dict = {}
    max_dl = max(dl for dl, _ in cfg.stages)
    # Graph nodes: scans that moved at least min_move / min_turn from the last node (all
    # scans by default, as in the paper). Other scans are registered against the last node
    # (or the map) and then ride on it rigidly, so the graph of a slow 2D log stays small.
    nodes: list[int] = []
    attached: dict[int, tuple[int, np.ndarray]] = {}  # scan -> (node number, pose relative to the node)
    model_pts: list[np.ndarray] = []  # per node: its scan as a model, own frame
    model_trees: list[cKDTree] = []
    model_normals: list = []  # per node, own frame (point-to-plane only)
    lum_normals: list = []  # per node, own frame, for LUM's plane edges (the same arrays unless gated apart)
    model_grids: list = []  # per node: its likelihood grid (correlative start only)
    lum_pts: list[np.ndarray] = []
    edges: list[tuple[int, int]] = []  # node numbers
    seq_edges: set = set()
    settled: set = set()  # loop edges the last relaxation used at its end (lum_settled)
    relaxations = []
    vmap = VoxelMap(cfg.map_voxel, cfg.max_per_voxel, cfg.tile) if metascan and not cfg.exact_metascan else None
    local_model = LocalModel(vmap, cfg.model_refresh) if vmap is not None else None
    exact_all: list[np.ndarray] = []
    last_relax = -10 ** 9
    loop_open = False

    def add_node(i: int):
        nodes.append(i)
        # densify from the raw scan: before any reduction reorders it, it is in beam order
        mp = (densify_line(scans[i], cfg.model_densify, cfg.model_densify_gap) if cfg.model_densify > 0
              else voxel_reduce(scans[i], cfg.model_voxel))
        model_pts.append(mp)
        tree = build_tree(mp) if (not metascan or use_lum) else None
        model_trees.append(tree)
        need_nrm = cfg.method == "plane" or (use_lum and _lum_method(cfg) == "plane")
        # metascan ICP needs normals only where the capped map keeps a point (LUM needs all).
        lazy = need_nrm and vmap is not None and not use_lum
        nrm = lnrm = None
        if need_nrm and not lazy:
            lum_gate = _lum_planarity(cfg) if use_lum else cfg.normal_planarity  # no second gate unless LUM runs
            nrm, lnrm = estimate_normals(mp, k=cfg.normal_k, planarity=(cfg.normal_planarity, lum_gate))
        model_normals.append(nrm)
        lum_normals.append(lnrm)
        model_grids.append(correlative.LikelihoodGrid(mp, cfg.csm_res, cfg.csm_sigma)
                           if cfg.correlative and not metascan and cfg.local_nodes <= 1 else None)
        if use_lum:
            lum_pts.append(lum_points(scans[i], cfg))
        if metascan:
            g = _moved(T[i], mp)
            R = T[i][:3, :3]
            if lazy:
                vmap.add(g, lambda at: _normals(mp, cfg, at) @ R.T)
            elif vmap is not None:
                vmap.add(g, None if nrm is None else nrm @ R.T)
            else:
                exact_all.append((g, None if nrm is None else nrm @ R.T))

    def relax_now(step: int):
        nonlocal T
        Tn = _relax(T[nodes], edges, lum_pts, model_trees, seq_edges, cfg, relaxations, step, hist, nodes,
                    lum_normals, settled)
        T[nodes] = Tn
        for s_, (k_, rel) in attached.items():
            T[s_] = Tn[k_] @ rel
        if metascan:  # the map follows the relaxed poses
            _rebuild_map(vmap, exact_all, Tn, model_pts, model_normals, cfg)

    local_cache: dict = {}

    def pairwise_model():
        """(tree, normals, grid) to register against: the last node, or the last local_nodes nodes."""
        if cfg.local_nodes <= 1:
            return model_trees[-1], model_normals[-1], model_grids[-1]
        if local_cache.get("n") != len(nodes):  # nodes only move when one is added (or relaxed then)
            ks = range(max(0, len(nodes) - cfg.local_nodes), len(nodes))
            to_kf = [np.linalg.solve(T[nodes[-1]], T[nodes[k]]) for k in ks]
            pts = np.vstack([_moved(R, model_pts[k]) for R, k in zip(to_kf, ks)])
            nrm = (None if model_normals[-1] is None
                   else np.vstack([model_normals[k] @ R[:3, :3].T for R, k in zip(to_kf, ks)]))
            grid = correlative.LikelihoodGrid(pts, cfg.csm_res, cfg.csm_sigma) if cfg.correlative else None
            local_cache.update(n=len(nodes), model=(build_tree(pts), nrm, grid))
        return local_cache["model"]

    def pair_match(i, kf, src, pred, odo_inc, odo_turn):
        """ICP of scan i (src) against the pairwise model of node scan kf from the prediction."""
        rel0 = np.linalg.solve(T[kf], pred)
        m_tree, m_nrm, m_grid = pairwise_model()
        if m_grid is not None:
            prev = np.linalg.solve(T[kf], T[i - 1]) if cfg.csm_cover_prev else None
            rel0 = _correlative_start(src, m_grid, rel0, cfg, prev, _motion_sigma(cfg, odo_inc))
        res, _ = _register(src, m_tree, rel0, cfg, m_nrm, odo_turn)
        if res is None and cfg.recover_yaw > 0:
            res = _recover(src, m_grid, m_tree, m_nrm, rel0, cfg, odo_turn, _motion_sigma(cfg, odo_inc))
        elif (cfg.hyp_min_turn > 0 and cfg.method == "point"
              and geometry.rotation_angle(np.linalg.solve(O[kf], O[i])[:3, :3]) >= np.radians(cfg.hyp_min_turn)
              and (res is None or res.pairs < cfg.hyp_max_overlap * len(src))):
            if m_grid is None and cfg.hyp_win_yaw > 0:
                if hyp_grid.get("n") != len(nodes):
                    hyp_grid.update(n=len(nodes), grid=correlative.LikelihoodGrid(m_tree.data, cfg.csm_res,
                                                                                  cfg.csm_sigma))
                m_grid = hyp_grid["grid"]
            stats["hyp_used"][i] = True
            res = _hypotheses(src, m_tree, m_grid, m_nrm, rel0, res, cfg, odo_turn, stats, i)
        return res

    t0 = time.perf_counter()
    add_node(0)
    t_tot[0] = time.perf_counter() - t0
    if progress:
        progress(1)
    for i in range(1, n):
        t_start = time.perf_counter()
        if cfg.prediction == "constant-velocity":
            odo_inc = np.linalg.solve(T[i - 2], T[i - 1]) if i >= 2 else np.eye(4)
        else:
            odo_inc = np.linalg.solve(O[i - 1], O[i])
        pred = T[i - 1] @ odo_inc
        odo_turn = geometry.rotation_angle(odo_inc[:3, :3])  # odometry heading fails in turns
        src = voxel_reduce(scans[i], cfg.voxel)
        kf = nodes[-1]
        if metascan:
            g = _moved(pred, src)
            grow = max_dl + cfg.margin
            if vmap is not None:
                tree, lnrm = local_model.around(g.min(axis=0) - grow, g.max(axis=0) + grow)
            else:
                tree = build_tree(np.vstack([e[0] for e in exact_all]))
                lnrm = np.vstack([e[1] for e in exact_all]) if cfg.method == "plane" else None
            res = None
            if tree is not None and tree.n >= cfg.min_pairs:
                res, _ = _register(src, tree, pred, cfg, lnrm, odo_turn)
            Ti = res.transform if res is not None else pred
        else:
            res = pair_match(i, kf, src, pred, odo_inc, odo_turn)
            Ti = T[kf] @ res.transform if res is not None else pred
        T[i] = Ti
        if res is not None:
            stats["iterations"][i], stats["pairs"][i] = res.iterations, res.pairs
            stats["rmse"][i], stats["converged"][i] = res.rmse, res.converged
            stats["degenerate"][i] = res.degenerate
        else:
            stats["fallback"][i] = True
        hist.append((i, i, Ti.copy(), FRAME_ICP))
        rel = np.linalg.solve(T[kf], Ti)
        # Overlap: a scan that sees little of the last node's starts a new node before the next
        # one would have too little to match (open space allows long gaps, rooms short ones).
        overlap = res.pairs / max(len(src), 1) if res is not None else 0.0
        is_node = (np.linalg.norm(rel[:3, 3]) >= cfg.min_move
                   or geometry.rotation_angle(rel[:3, :3]) >= cfg.min_turn
                   or (cfg.node_min_overlap > 0 and overlap < cfg.node_min_overlap))
        if not is_node:
            attached[i] = (len(nodes) - 1, rel)
        else:
            add_node(i)
            m = len(nodes) - 1
            edges.append((m - 1, m))
            seq_edges.add((m - 1, m))
        t_icp[i] = time.perf_counter() - t_start
        if use_lum and is_node:
            new = detect_loop_edges(T[nodes], m, cfg)
            known = set(edges)
            new = [e for e in new if e not in known]
            edges.extend(new)
            is_loop = any(m - j >= cfg.loop_min_gap for j, _ in new)
            if cfg.relax == "loop" and is_loop and (not loop_open or m - last_relax >= cfg.relax_every):
                t1 = time.perf_counter()
                relax_now(i)
                last_relax = m
                t_lum[i] = time.perf_counter() - t1
            loop_open = is_loop
        t_tot[i] = time.perf_counter() - t_start
        if progress:
            progress(1)
    if use_lum and cfg.relax == "end" and len(nodes) > 1:
        t1 = time.perf_counter()
        relax_now(n - 1)
        dt = time.perf_counter() - t1
        t_lum[-1] += dt
        t_tot[-1] += dt
    if relaxations:  # scans riding on a node: their final pose closes their history
        for s_ in attached:
            hist.append((s_, n - 1, T[s_].copy(), FRAME_LUM))
    node_arr = np.array(nodes, np.int64)
    return SlamResult(
        strategy=strategy, poses=geometry.matrix_to_pose(T),
        history_scan=np.array([h[0] for h in hist], np.int64), history_step=np.array([h[1] for h in hist], np.int64),
        history_poses=geometry.matrix_to_pose(np.array([h[2] for h in hist])),
        history_type=np.array([h[3] for h in hist], np.int8),
        timings={"icp": t_icp, "lum": t_lum, "total": t_tot},
        edges=node_arr[np.array(edges, np.int64).reshape(-1, 2)], icp_stats=stats, relaxations=relaxations,
        config=cfg.to_json(), nodes=node_arr, notes=notes)


def _lum_method(cfg: SlamConfig) -> str:
    m = cfg.method if cfg.lum_method == "auto" else cfg.lum_method
    if m not in ("point", "plane"):
        raise ValueError(f"lum_method: {cfg.lum_method!r}, expected 'auto', 'point' or 'plane'")
    return m


def _relax(Tn, edges, lum_pts, model_trees, seq_edges, cfg, relaxations, step, hist, nodes, model_normals,
           settled=None):
    """LUM over all nodes so far; records the relaxation and the moved node poses.

    With cfg.lum_settled, `settled` (updated here) holds the loop edges this relaxation used at
    its end: with the sequential edges they start the next relaxation at lum_max_dist."""
    t0 = time.perf_counter()
    r = lum.relax(Tn, edges, lum_pts, model_trees, max_dist=cfg.lum_max_dist, max_iter=cfg.lum_max_iter,
                  tol=cfg.lum_tol, min_pairs=cfg.lum_min_pairs, keep_edges=seq_edges,
                  max_dist_start=cfg.lum_max_dist_start,
                  normals=model_normals if _lum_method(cfg) == "plane" else None, reuse_dist=cfg.lum_reuse_dist,
                  min_overlap=cfg.lum_min_overlap, robust=cfg.lum_robust, point_weight=cfg.lum_point_weight,
                  settled=(seq_edges | settled) if cfg.lum_settled and settled is not None else None)
    if cfg.lum_settled and settled is not None:
        settled.clear()
        settled.update((e.j, e.k) for e in r.last_estimates if np.isfinite(e.rmse))
    relaxations.append({"step": int(step), "nodes": len(Tn), "edges": len(edges), "edges_used": r.edges_used,
                        "iterations": r.iterations, "converged": r.converged, "changes": r.changes,
                        "seconds": time.perf_counter() - t0, "solve_seconds": r.solve_seconds,
                        "corr_seconds": r.corr_seconds, "edges_reused": r.edges_reused})
    for k, i in enumerate(nodes):
        hist.append((i, step, r.poses[k].copy(), FRAME_LUM))
    return r.poses


def _rebuild_map(vmap, exact_all, Tn, model_pts, model_normals, cfg):
    def nrm(k):
        return None if model_normals[k] is None else model_normals[k] @ Tn[k][:3, :3].T

    if vmap is not None:
        # One batch in node order keeps the same points as adding the nodes one by one.
        vmap.clear()
        normals = [nrm(k) for k in range(len(Tn))]
        vmap.add(np.vstack([_moved(Tn[k], model_pts[k]) for k in range(len(Tn))]),
                 None if any(v is None for v in normals) else np.vstack(normals))
    else:
        exact_all[:] = [(_moved(Tn[k], model_pts[k]), nrm(k)) for k in range(len(Tn))]

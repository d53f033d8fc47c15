"""Validating the reference path with 3D scan matching against the extruded map
(the journal version's Tables III and IV).

The 2D map is extruded into cuboid walls (refmap.extrude_points) and each 3D scan,
started at its MCL pose (x, y, yaw from MCL; z, roll, pitch from the gyro odometry), is
registered with the project's ICP (icp.icp; point-to-plane by default, `method="point"`
for the paper's point-to-point):

- `map_icp`: every scan against the map alone, for the scans the map covers (enough
  scan points near mapped walls);
- `metascan_map_icp`: every scan against the map plus all scans registered before it
  (cropped around the scan, so the k-d tree stays small);
- both optionally without ground points (pointcloud.classify).

The poses are then compared with MCL (`compare`): an independent check, since map ICP
uses the full 3D scans and no particle filter.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import numpy as np

from . import icp as icp_mod
from .classes import CLASS_GROUND
from .geometry import matrix_to_pose, pose_to_matrix, wrap_angle
from .pointcloud import ClassifyConfig, classify, voxel_reduce
from .refmap import extrude_points, point_segment_distance


@dataclass
class MapIcpConfig:
    voxel: float = 0.25  # m, scan reduction before ICP
    map_spacing: float = 0.25  # m, sampling of the extruded walls
    default_height: float = 10.0  # m, for buildings without a height
    wall_bottom: float = -5.0  # m, extrude walls from here (the terrain height is not mapped)
    max_dist: float = 1.0  # m, ICP distance limit (weights 0/1)
    max_iter: int = 60
    # point-to-plane: walls are planes, and point-to-point slides only slowly along them
    # (the slam developer measured the same on real scans); "point" is the paper's ICP
    method: str = "plane"
    min_coverage: float = 0.2  # share of (reduced) scan points within max_dist of a mapped wall
    remove_ground: bool = False
    metascan_radius: float = 40.0  # m, crop of the metascan around the scan's start pose
    metascan_voxel: float = 0.3  # m, reduction of the accumulated metascan

    def to_json(self) -> dict:
        return asdict(self)


@dataclass
class MapIcpResult:
    poses: np.ndarray  # (n, 6) registered poses (NaN where not registered)
    covered: np.ndarray  # (n,) bool: the map covers the scan (registered)
    coverage: np.ndarray  # (n,) share of scan points near a mapped wall at the start pose
    rmse: np.ndarray  # (n,) ICP rmse
    iterations: np.ndarray  # (n,)
    seconds: float = 0.0


def _prepare(points, cfg: MapIcpConfig) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if cfg.remove_ground and len(p):
        p = p[classify(p, ClassifyConfig()) != CLASS_GROUND]
    cent, _, _ = voxel_reduce(p, cfg.voxel)
    return cent


def map_points(segments, building_ids, building_heights, cfg: MapIcpConfig, return_normals: bool = False):
    """Points on the extruded walls, from cfg.wall_bottom up to each building's height
    (and their wall normals)."""
    lift = -cfg.wall_bottom
    bh = None if building_heights is None else np.asarray(building_heights, dtype=float) + lift
    return extrude_points(segments, building_ids, bh, cfg.default_height + lift, cfg.map_spacing,
                          ground_z=cfg.wall_bottom, return_normals=return_normals)


def _coverage(world_xy: np.ndarray, segments, max_dist: float) -> float:
    if len(world_xy) == 0:
        return 0.0
    sub = world_xy[:: max(1, len(world_xy) // 400)]
    d, _ = point_segment_distance(sub, segments)
    return float(np.mean(d <= max_dist))


def _run(scans: Sequence[np.ndarray], init_poses: np.ndarray, segments, building_ids, building_heights,
         cfg: MapIcpConfig, metascan: bool, progress: Callable[[int], None] | None) -> MapIcpResult:
    t0 = time.perf_counter()
    n = len(scans)
    init = np.asarray(init_poses, dtype=np.float64).reshape(n, 6)
    mp, mn = map_points(segments, building_ids, building_heights, cfg, return_normals=True)
    map_tree = icp_mod.build_tree(mp)
    plane = cfg.method == "plane"
    poses = np.full((n, 6), np.nan)
    covered = np.zeros(n, dtype=bool)
    coverage = np.zeros(n)
    rmse = np.full(n, np.nan)
    iters = np.zeros(n, dtype=np.int64)
    registered: list[np.ndarray] = []  # world points of registered scans (metascan)
    registered_n: list[np.ndarray] = []  # and their normals (point-to-plane)
    for i in range(n):
        src = _prepare(scans[i], cfg)
        T0 = pose_to_matrix(init[i])
        world = src @ T0[:3, :3].T + T0[:3, 3]
        coverage[i] = _coverage(world[:, :2], segments, cfg.max_dist)
        if len(src) >= 10 and coverage[i] >= cfg.min_coverage:
            tree, tn = map_tree, mn
            if metascan and registered:
                c = T0[:3, 3]
                acc, accn = np.concatenate(registered), np.concatenate(registered_n)
                near = np.hypot(acc[:, 0] - c[0], acc[:, 1] - c[1]) <= cfg.metascan_radius
                mnear = np.hypot(mp[:, 0] - c[0], mp[:, 1] - c[1]) <= cfg.metascan_radius
                if near.any():
                    tree = icp_mod.build_tree(np.concatenate([mp[mnear], acc[near]]))
                    tn = np.concatenate([mn[mnear], accn[near]])
            r = icp_mod.icp(src, None, init=T0, max_dist=cfg.max_dist, max_iter=cfg.max_iter, tree=tree,
                            method=cfg.method, target_normals=tn if plane else None)
            poses[i] = matrix_to_pose(r.transform)
            covered[i] = True
            rmse[i] = r.rmse
            iters[i] = r.iterations
            if metascan:
                T = r.transform
                w = src @ T[:3, :3].T + T[:3, 3]
                w = voxel_reduce(w, cfg.metascan_voxel)[0]
                registered.append(w)
                registered_n.append(icp_mod.estimate_normals(w) if plane else np.zeros_like(w))
        if progress is not None:
            progress(1)
    return MapIcpResult(poses, covered, coverage, rmse, iters, time.perf_counter() - t0)


def map_icp(scans, init_poses, segments, building_ids=None, building_heights=None,
            cfg: MapIcpConfig | None = None, progress=None) -> MapIcpResult:
    """Each scan against the extruded map, for the scans the map covers."""
    return _run(scans, init_poses, segments, building_ids, building_heights, cfg or MapIcpConfig(), False, progress)


def metascan_map_icp(scans, init_poses, segments, building_ids=None, building_heights=None,
                     cfg: MapIcpConfig | None = None, progress=None) -> MapIcpResult:
    """Each scan against the extruded map plus all scans registered before it."""
    return _run(scans, init_poses, segments, building_ids, building_heights, cfg or MapIcpConfig(), True, progress)


def compare(reference_xyyaw: np.ndarray, poses6: np.ndarray, mask=None) -> dict:
    """The paper's scores of registered poses against a 2D reference (MCL or truth):
    sigma (RMS of the 2D position difference), e_max, and the same for yaw (deg)."""
    ref = np.asarray(reference_xyyaw, dtype=np.float64)
    p = np.asarray(poses6, dtype=np.float64)
    ok = np.isfinite(p).all(axis=1)
    if mask is not None:
        ok &= np.asarray(mask, bool)
    if not ok.any():
        return {"n": 0, "sigma_m": float("nan"), "max_m": float("nan"), "sigma_yaw_deg": float("nan"),
                "max_yaw_deg": float("nan")}
    e = np.hypot(p[ok, 0] - ref[ok, 0], p[ok, 1] - ref[ok, 1])
    ey = np.degrees(np.abs(wrap_angle(p[ok, 5] - ref[ok, 2])))
    return {"n": int(ok.sum()), "sigma_m": float(np.sqrt(np.mean(e ** 2))), "max_m": float(e.max()),
            "sigma_yaw_deg": float(np.sqrt(np.mean(ey ** 2))), "max_yaw_deg": float(ey.max())}

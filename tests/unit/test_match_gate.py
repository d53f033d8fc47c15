"""The prediction gate of slam.matching.register (icp.gate_*): point-to-plane ICP sliding along a
direction its pairs barely see is not trusted; a genuine correction of a wrong prediction is."""

import numpy as np

from backend.algorithms import geometry as g
from backend.algorithms import icp
from backend.algorithms.slam import SlamConfig
from backend.algorithms.slam.matching import register
from backend.algorithms.slam.nodes import node_model


def _plane(rng, origin, u, v, size_u, size_v, n):
    a, b = rng.uniform(0, size_u, n), rng.uniform(0, size_v, n)
    return np.asarray(origin) + a[:, None] * np.asarray(u) + b[:, None] * np.asarray(v)


def _world(rng, cross_wall: bool, van_x: float):
    """One draw of the scene's points (a scan's sampling): ground, a facade along x (normal y),
    trees and posts (lines and crowns: no normal passes the planarity gate), a van's side
    (normal x) at van_x and, if cross_wall, a second facade across x (normal x)."""
    parts = [_plane(rng, (-12, -12, 0), (1, 0, 0), (0, 1, 0), 24, 24, 10000),
             _plane(rng, (-15, 10, 0), (1, 0, 0), (0, 0, 1), 30, 8, 5000)]
    place = np.random.default_rng(3)  # the same trees and posts in every draw
    for x, y in place.uniform(-10, 2, (30, 2)):  # trunks and posts: lines, away from the van
        parts.append(np.column_stack([np.full(300, x), np.full(300, y), rng.uniform(0, 3, 300)]))
    for x, y in place.uniform(-10, 2, (8, 2)):  # crowns
        parts.append(np.array([x, y, 4.0]) + rng.normal(0, 0.8, (1500, 3)))
    parts.append(_plane(rng, (van_x, -5, 0.3), (0, 1, 0), (0, 0, 1), 2.0, 1.5, 800))
    if cross_wall:
        parts.append(_plane(rng, (-12, -10, 0), (0, 1, 0), (0, 0, 1), 20, 8, 3000))
    pts = np.vstack(parts)
    return pts + rng.normal(0, 0.01, pts.shape)


def _match(T_true: np.ndarray, pred: np.ndarray, cross_wall: bool, van_move: float, **cfg_kw):
    """register() of a second scan (taken at T_true in the first scan's frame) against the
    first, from pred; (result or None, cfg)."""
    rng = np.random.default_rng(7)
    cfg = SlamConfig.for_scan_kind("3d", **cfg_kw)
    first = _world(rng, cross_wall, 5.0)
    second_world = _world(rng, cross_wall, 5.0 + van_move)
    second = g.transform_points(g.invert(T_true), second_world)
    m = node_model(first, cfg, with_tree=True, with_normals=True, lum_gate=cfg.icp.normal_planarity,
                   with_grid=False, for_lum=False)
    src = icp.voxel_reduce(second, cfg.scan.voxel)
    res, _ = register(src, m.tree, pred, cfg, m.normals)
    return res, cfg


def test_icp_slides_along_the_facade_without_the_gate():
    """The failure mode: the van's side, moved 0.4 m between the scans, is the only pair across
    the facade; point-to-plane ICP follows it, the trees (no normals) do not hold it back."""
    T = g.pose_to_matrix([1.4, 0, 0, 0, 0, 0])
    res, _ = _match(T, T, cross_wall=False, van_move=0.4, gate_sigma=(0.0, 1.0))
    E = np.linalg.solve(T, res.transform)
    assert abs(E[0, 3]) > 0.2  # the match moved the (right) prediction by the van's motion


def test_gate_keeps_the_prediction_where_icp_slides():
    T = g.pose_to_matrix([1.4, 0, 0, 0, 0, 0])
    res, _ = _match(T, T, cross_wall=False, van_move=0.4, gate_sigma=(0.05, 1.0))
    assert res is None  # not trusted: the engine keeps the prediction


def test_gate_keeps_a_correction_the_whole_scan_confirms():
    """A wrong prediction (wheel slip of 0.3 m) in a scene that fixes x: the move fails the
    chi-square test, but it lowers the truncated point cost of the whole scan, so it stands."""
    T = g.pose_to_matrix([1.4, 0, 0, 0, 0, 0])
    pred = g.pose_to_matrix([1.7, 0, 0, 0, 0, 0])
    res, _ = _match(T, pred, cross_wall=True, van_move=0.0, gate_sigma=(0.05, 1.0))
    assert res is not None
    E = np.linalg.solve(T, res.transform)
    assert np.hypot(E[0, 3], E[1, 3]) < 0.05


def test_gate_passes_small_corrections():
    T = g.pose_to_matrix([1.4, 0, 0, 0, 0, 0])
    pred = g.pose_to_matrix([1.43, 0.02, 0, 0, 0, np.radians(0.3)])
    res, _ = _match(T, pred, cross_wall=True, van_move=0.0)
    assert res is not None
    E = np.linalg.solve(T, res.transform)
    assert np.hypot(E[0, 3], E[1, 3]) < 0.03

"""icp.register's defaults on pairs with known transforms (issue 21, item 8).

The street pair is a 16-ring lidar ray-cast in a street of boxes (bench/register_pairs.py):
points centimetres apart along a ring and decimetres to metres between rings, as on an
outdoor lidar. Normals from the k = 10 nearest raw points lie across one ring there, and
the settings before issue 21 ended a metre off; the defaults take each normal from the
finest voxel grid whose neighbourhood there spans rings (icp.surface_normals).
"""

from __future__ import annotations

import numpy as np

from backend.algorithms import geometry as g
from backend.algorithms import icp
from bench import register_pairs as rp
from tests.conftest import real_file


def _err(T_true, T):
    E = np.linalg.solve(T_true, T)
    return float(np.linalg.norm(E[:3, 3])), float(np.degrees(g.rotation_angle(E[:3, :3])))


def test_defaults_register_a_ring_lidar_pair_that_raw_k10_normals_miss():
    src, tgt, T = rp.street_pair(np.random.default_rng(5))
    dt, dr = _err(T, icp.register(src, tgt).transform)
    assert dt < 0.01 and dr < 0.05, (dt, dr)
    # the previous settings on the same pair: measured 1.3 m / 1.2 deg
    dt_old, dr_old = _err(T, icp.register(src, tgt, **icp.PREVIOUS_SETTINGS).transform)
    assert dt_old > 0.1 and dr_old > 0.3, (dt_old, dr_old)


def test_defaults_register_two_rescans_of_the_real_uos_scan():
    from backend.formats.pointclouds import read_pointcloud

    pts = read_pointcloud(real_file("uos/scan000.3d")).points.astype(np.float64)
    src, tgt, T = rp.viewpoint_pair(pts, np.random.default_rng(31))
    res = icp.register(src, tgt)
    dt, dr = _err(T, res.transform)
    assert dt < 0.005 and dr < 0.05, (dt, dr)
    assert res.converged and len(res.stages) == len(icp.DEFAULT_SCHEDULE)


def test_surface_normals_go_coarser_where_the_fine_neighbourhood_is_a_line():
    rng = np.random.default_rng(4)
    # a floor sampled densely in x and in rows 0.3 m apart in y: at 5 cm the neighbourhoods
    # lie on one row (a line), at 0.5 m they span rows
    x = rng.uniform(-5, 5, 20000)
    y = rng.integers(-10, 11, 20000) * 0.3
    pts = np.c_[x, y, rng.normal(0, 0.005, 20000)]
    n = icp.surface_normals(pts, pts[:500], (0.05, 0.5), k=10)
    assert np.median(np.abs(n[:, 2])) > 0.99
    n_fine = icp.surface_normals(pts, pts[:500], (0.05,), k=10)  # the only grid: taken as it is
    assert np.median(np.abs(n_fine[:, 2])) < 0.9


def test_register_without_normal_scales_uses_each_stages_target():
    src, tgt, _ = rp.street_pair(np.random.default_rng(2))
    sched = ((0.5, 2.0, 10), (0.25, 1.0, 10))
    a = icp.register(src, tgt, schedule=sched, normal_scales=()).transform
    b = icp.register(src, tgt, schedule=sched, normal_scales=(0.01,)).transform  # finer than every stage: unused
    np.testing.assert_allclose(a, b, atol=1e-12)

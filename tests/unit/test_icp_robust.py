"""Weighted Horn and Cauchy-weighted point-to-point ICP (`icp(robust=c)`)."""

import numpy as np
import pytest

from backend.algorithms import geometry as g
from backend.algorithms.icp import horn, icp


def test_weighted_horn_equals_horn_on_the_pairs_repeated_by_their_weights():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(30, 3))
    T = g.pose_to_matrix([0.3, -0.2, 0.1, 0.05, -0.02, 0.4])
    dst = src @ T[:3, :3].T + T[:3, 3] + rng.normal(0, 0.05, src.shape)
    w = rng.integers(1, 4, len(src))
    rep = np.repeat(np.arange(len(src)), w)
    np.testing.assert_allclose(horn(src, dst, w.astype(float)), horn(src[rep], dst[rep]), atol=1e-10)
    np.testing.assert_allclose(horn(src, dst, np.ones(len(src))), horn(src, dst), atol=1e-12)


def test_cauchy_weights_resist_pairs_of_a_surface_the_model_does_not_hold():
    # Two walls; the data also sees a box 0.2 m in front of the wall (not in the model), whose
    # points pair with the wall inside the 0.3 m limit and pull the unweighted solution.
    xs = np.arange(-4.0, 4.0, 0.05)
    model = np.vstack([np.column_stack([xs, np.full_like(xs, 2.0)]), np.column_stack([np.full_like(xs, 4.0), xs])])
    box = np.column_stack([np.arange(-2.0, 2.0, 0.02), np.full(200, 1.8)])
    data = np.vstack([model, box])
    data = np.column_stack([data, np.zeros(len(data))])
    model = np.column_stack([model, np.zeros(len(model))])
    init = g.pose_to_matrix([0.05, -0.04, 0.0, 0.0, 0.0, np.radians(1.0)])
    err = {}
    for c in (0.0, 0.03):
        r = icp(data, model, init=init, max_dist=0.3, max_iter=100, tol=1e-8, robust=c)
        err[c] = np.linalg.norm(r.transform[:2, 3])
    assert err[0.0] > 0.05, err
    assert err[0.03] < 0.04, err


def test_robust_weights_need_point_to_point():
    pts = np.random.default_rng(1).normal(size=(50, 3))
    with pytest.raises(ValueError):
        icp(pts, pts, method="plane", robust=0.1)

import numpy as np
import pytest

from backend.algorithms import refmap as rm

SQUARE = np.array([[0, 0, 10, 0], [10, 0, 10, 10], [10, 10, 0, 10], [0, 10, 0, 0]], float)


def test_point_segment_distance_exact():
    d, j = rm.point_segment_distance([[5, -3], [12, 5], [5, 5], [-1, -1], [20, 20]], SQUARE)
    assert d == pytest.approx([3, 2, 5, 2 ** 0.5, (200) ** 0.5])
    assert j[0] == 0 and j[1] == 1


def test_distance_field_matches_exact_distance_within_half_a_cell():
    rng = np.random.default_rng(0)
    segs = np.vstack([SQUARE, [[20, 3, 27, 9.5]]])  # one diagonal wall
    f = rm.distance_field(segs, resolution=0.05, max_distance=2.0)
    q = rng.uniform(-5, 32, (20000, 2))
    exact = np.minimum(rm.point_segment_distance(q, segs)[0], 2.0)
    near = f.lookup(q, "nearest")
    bil = f.lookup(q, "bilinear")
    assert np.abs(near - exact).max() <= 0.05 * np.sqrt(0.5) + 1e-3
    assert np.abs(bil - exact).max() <= 0.04
    assert np.abs(bil - exact).mean() < np.abs(near - exact).mean()
    # Far away and outside the grid: max_distance.
    assert f.lookup([[500.0, -300.0], [13.0, 5.0]]) == pytest.approx([2.0, 2.0])
    assert f.dense().shape == f.shape


def test_distance_field_rejects_bad_input():
    with pytest.raises(ValueError):
        rm.distance_field(SQUARE, resolution=0)
    with pytest.raises(ValueError):
        rm.distance_field(np.array([[0, 0, np.nan, 1.0]]))
    with pytest.raises(ValueError):
        rm.distance_field(SQUARE, building_ids=[1, 2])


def test_free_space_outside_buildings_and_clear_of_walls():
    rng = np.random.default_rng(1)
    segs = np.vstack([SQUARE, SQUARE + [20, 0, 20, 0]])
    ids = np.array([0] * 4 + [1] * 4)
    assert rm.inside_buildings([[5, 5], [25, 5], [15, 5], [-1, 5]], segs, ids).tolist() == [True, True, False, False]
    xy = rm.sample_free_space(segs, ids, 500, rng, bounds=(-5, -5, 35, 15), clearance=0.5)
    assert len(xy) == 500
    assert not rm.inside_buildings(xy, segs, ids).any()
    assert rm.point_segment_distance(xy, segs)[0].min() >= 0.5


def test_extrusion_heights_from_buildings():
    segs = np.vstack([SQUARE, SQUARE + [20, 0, 20, 0]])
    ids = np.array([0] * 4 + [1] * 4)
    pts = rm.extrude_points(segs, ids, building_heights=np.array([5.0, np.nan]), default_height=12.0, spacing=0.5)
    left = pts[pts[:, 0] <= 10]
    right = pts[pts[:, 0] >= 20]
    assert left[:, 2].max() == pytest.approx(5.0) and right[:, 2].max() == pytest.approx(12.0)
    # every point lies on a wall
    assert rm.point_segment_distance(pts[:, :2], segs)[0].max() < 1e-9
    v, t = rm.extrude_mesh(segs, ids, np.array([5.0, 8.0]))
    assert v.shape == (32, 3) and t.shape == (16, 3) and t.max() == 31

"""The 3D view's scene: scans placed at the poses, class colours, loopback only."""

import numpy as np
import pytest

from backend.dataset import CLASS_GROUND, CLASS_OTHER, CLASS_WALL, Scans
from backend.viewer3d import CLASS_COLOURS, scene_data, show


class _Ds:
    def __init__(self):
        clouds = [np.array([[1.0, 0, 0], [0, 1.0, 0]], np.float32), np.array([[1.0, 0, 0]], np.float32)]
        classes = [np.array([CLASS_GROUND, CLASS_WALL], np.uint8), np.array([CLASS_OTHER], np.uint8)]
        self.scans = Scans.from_list(clouds, classes=classes)


def test_scans_are_placed_at_their_poses_and_coloured_by_class():
    poses = np.array([[10, 0, 0, 0, 0, 0], [0, 5, 0, 0, 0, np.pi / 2]], float)
    d = scene_data(_Ds(), poses, 1, 2, {"ref": poses})
    assert d.points.dtype == np.float32
    np.testing.assert_allclose(d.points, [[11, 0, 0], [10, 1, 0], [0, 6, 0]], atol=1e-6)
    assert [tuple(c) for c in d.colours] == [CLASS_COLOURS[CLASS_GROUND], CLASS_COLOURS[CLASS_WALL],
                                             CLASS_COLOURS[CLASS_OTHER]]
    assert d.paths["ref"].shape == (2, 3)


def test_range_outside_the_scans_is_refused():
    with pytest.raises(ValueError, match="outside 1..2"):
        scene_data(_Ds(), np.zeros((2, 6)), 2, 3, {})


def test_binds_to_loopback_only():
    d = scene_data(_Ds(), np.zeros((2, 6)), 1, 1, {})
    with pytest.raises(ValueError, match="loopback only"):
        show(d, host="0.0.0.0")

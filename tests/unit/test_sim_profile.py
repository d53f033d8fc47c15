"""The simulator's profiles: `ideal` reproduces the earlier simulator byte for byte, `realistic`
has every source, `without` switches single sources off, bad names are named."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from backend.hardware import realism
from backend.hardware.simulate import SimulationConfig, simulate

# sha256 over every array of `simulate("campus-mini", seed=0)` made by the simulator before the
# realistic sources existed (commit 2f973af), so `--profile ideal` is held to it.
IDEAL_CAMPUS_MINI = "e6112eef178bc14c052ab45b43e073ba5d74267b0be5a623ee2d11d28307af95"


def dataset_digest(ds) -> str:
    h = hashlib.sha256()

    def add(a):
        a = np.ascontiguousarray(a)
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())

    add(ds.scan_timestamps)
    add(ds.scans.points)
    add(ds.scans.offsets)
    add(ds.scans.classes)
    for tr in (ds.odometry, ds.odometry_gyro, ds.truth):
        add(tr.timestamps)
        add(tr.poses)
    add(ds.imu.timestamps)
    add(ds.imu.angular_velocity)
    for part in (ds.gps, ds.map):
        for _, v in sorted(vars(part).items()):
            if isinstance(v, np.ndarray):
                add(v)
    extra = {k: v for k, v in ds.manifest.extra.items() if k != "realism"}
    h.update(json.dumps(extra, sort_keys=True).encode())
    return h.hexdigest()


@pytest.mark.x86_v3_digest
def test_ideal_profile_is_byte_identical_to_the_earlier_simulator():
    ds = simulate("campus-mini", seed=0, config=SimulationConfig.ideal())
    assert ds.manifest.extra["realism"] == {"profile": "ideal"}
    assert dataset_digest(ds) == IDEAL_CAMPUS_MINI


def test_realistic_is_the_default_and_has_every_source():
    r = SimulationConfig().realism
    assert r.enabled() == list(realism.SOURCES)
    assert r.profile == "realistic"
    assert set(r.to_json()) == {"profile", *realism.SOURCES}


def test_without_switches_single_sources_off():
    r = realism.profile("realistic", "timing,calibration")
    assert r.timing is None and r.calibration is None
    assert r.range is not None and r.dynamics is not None
    assert r.profile == "realistic without calibration,timing"


@pytest.mark.parametrize("name,without,message", [
    ("best", (), "--profile: unknown profile 'best'"),
    ("realistic", "timing,wind", "--without: unknown source 'wind'"),
    ("ideal", "timing", "--without: the ideal profile"),
])
def test_bad_profile_or_source_is_named(name, without, message):
    with pytest.raises(ValueError, match=message):
        realism.profile(name, without)


def test_a_source_switched_off_leaves_the_others_streams_alone():
    """Each source draws from its own stream: the scans of 'without dynamics' differ from the
    full profile only where a moving object was hit."""
    full = simulate("campus-mini", seed=3, n_scans=3)
    nodyn = simulate("campus-mini", seed=3, n_scans=3, config=SimulationConfig(realism=realism.profile("realistic", "dynamics")))
    np.testing.assert_array_equal(full.odometry_gyro.poses, nodyn.odometry_gyro.poses)
    np.testing.assert_array_equal(full.truth.poses, nodyn.truth.poses)

"""`refpath simulate --map-noise`: the surveyed map's corner error bound, stored as the manifest's
map_accuracy_m (what the reference's error model is told)."""

import numpy as np
import pytest
from typer.testing import CliRunner

from backend.hardware import simulate as sim
from backend.hardware.campus import campus_world


def test_map_noise_sets_the_map_and_the_manifest():
    exact = sim.simulate("campus-mini", n_scans=2, with_scans=False, config=sim.SimulationConfig(map_noise=0.0))
    default = sim.simulate("campus-mini", n_scans=2, with_scans=False)
    assert exact.manifest.extra["map_accuracy_m"] == 0.0 and default.manifest.extra["map_accuracy_m"] == 0.04
    true_map = campus_world(survey_noise=0.0)[0].reference_map
    assert np.array_equal(exact.map.segments, true_map.segments)
    d = np.hypot(*(default.map.segments[:, :2] - true_map.segments[:, :2]).T)
    assert 0 < d.max() <= 0.04 + 1e-9
    # the same recording: the map is drawn last
    assert np.array_equal(exact.truth.poses, default.truth.poses)
    with pytest.raises(ValueError, match="map_noise"):
        sim.simulate("campus-mini", n_scans=2, with_scans=False, config=sim.SimulationConfig(map_noise=-0.01))


def test_cli_rejects_a_bad_map_noise(tmp_path):
    from backend.cli import app

    res = CliRunner().invoke(app, ["simulate", "campus-mini", "--scans", "2", "--map-noise", "nan",
                                   "--out", str(tmp_path / "x"), "--quiet"])
    assert res.exit_code != 0 and "--map-noise" in res.output

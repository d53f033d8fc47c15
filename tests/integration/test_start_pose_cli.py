"""`refpath start-pose` and `import --start-pose`: the known start pose that scores align by."""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_report import make_dataset
from typer.testing import CliRunner

from backend.cli import app
from backend.store import Store


@pytest.fixture
def store(tmp_path, monkeypatch):
    monkeypatch.setenv("REFPATH_DATA_DIR", str(tmp_path))
    from backend.settings import get_settings

    get_settings.cache_clear()
    st = Store(tmp_path / "datasets")
    ds, _ = make_dataset(40)
    st.write_dataset(ds)
    yield st
    get_settings.cache_clear()


def test_set_show_and_refuse(store):
    r = CliRunner().invoke(app, ["start-pose", "loop", "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["source"] == "truth of scan 1"  # simulated, no start pose in its manifest
    r = CliRunner().invoke(app, ["start-pose", "loop", "12.5,-3,90", "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert d["start_pose"] == pytest.approx([12.5, -3.0, np.pi / 2]) and d["source"] == "dataset start pose (given by a user)"
    m = store.read_manifest("loop")
    assert m.extra["start_pose"] == pytest.approx([12.5, -3.0, np.pi / 2])
    sp = store.read_dataset("loop", parts=[]).start_pose()
    assert sp.pose == pytest.approx((12.5, -3.0, np.pi / 2)) and sp.timestamp is not None
    bad = CliRunner().invoke(app, ["start-pose", "loop", "12.5,x,90"])
    assert bad.exit_code != 0 and "expected x,y,yaw" in bad.output
    assert store.read_manifest("loop").extra["start_pose"] == pytest.approx([12.5, -3.0, np.pi / 2])  # unchanged
    assert CliRunner().invoke(app, ["start-pose", "nope", "1,2,3"]).exit_code != 0


def test_report_names_the_alignment(store, tmp_path):
    truth0 = store.read_dataset("loop", parts=["truth"]).truth.poses[0]
    r = CliRunner().invoke(app, ["start-pose", "loop", f"{truth0[0]},{truth0[1]},{np.degrees(truth0[5])}"])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(app, ["report", "loop", "--out", str(tmp_path / "rep"), "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert any("known start pose (dataset start pose (given by a user))" in n for n in d["notes"]), d["notes"]
    assert d["scores"]["truth"]["Odometry"]["alignment"] == "start-pose"

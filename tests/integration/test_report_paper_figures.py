"""`refpath report` writes the paper's Figures 3 and 4: one position-error and one yaw-error
plot over the scan number with every method, the scans outside the reference's mask shaded,
linked from report.md. Checked on the data each figure plots (its spec) and on the drawn
figure's artists, not on pixels."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

import backend.store as store_mod
from backend.algorithms import geometry as g
from backend.algorithms.trajectory import Trajectory
from backend.dataset import Dataset, Manifest, ReferenceMap

N = 90
INVALID = [(20, 24), (61, 70)]  # 1-based inclusive: the supervisor's rejected scans


def loop_dataset(n=N):
    """A robot on a 30 m square loop in the map frame; odometry with a yaw drift."""
    s = np.linspace(0, 120, n)
    side = (s // 30).astype(int) % 4
    corners = np.array([[0, 0], [30, 0], [30, 30], [0, 30]], float)
    dirs = np.array([[1, 0], [0, 1], [-1, 0], [0, -1]], float)
    xy = corners[side] + dirs[side] * (s % 30)[:, None]
    t = np.arange(n) * 1.0
    truth = np.zeros((n, 6))
    truth[:, :2], truth[:, 5] = xy + [50.0, 80.0], np.arctan2(dirs[side, 1], dirs[side, 0])
    T = g.pose_to_matrix(truth)
    od = [np.eye(4)]
    for r in g.relative(T[:-1], T[1:]):
        od.append(od[-1] @ r @ g.pose_to_matrix([0, 0, 0, 0, 0, np.radians(0.4)]))
    odo = Trajectory.from_matrices(t, np.array(od), name="odometry")
    segs = np.array([[45, 75, 85, 75], [85, 75, 85, 115], [85, 115, 45, 115], [45, 115, 45, 75]], float)
    ds = Dataset(Manifest(name="sq", n_scans=n, simulated=True), t, odometry=odo, odometry_gyro=odo,
                 map=ReferenceMap(segs, np.zeros(4, np.int32)),
                 truth=Trajectory(t, truth, indices=np.arange(n), name="truth"))
    return ds, truth


@pytest.fixture
def stored(tmp_path):
    """The dataset with an MCL run (its mask rejects INVALID) and two SLAM runs in their own frame."""
    st = store_mod.Store(tmp_path / "store")
    ds, truth = loop_dataset()
    st.write_dataset(ds)
    rng = np.random.default_rng(3)
    mcl = truth.copy()
    mcl[1:, :2] += rng.normal(0, 0.05, (N - 1, 2))
    valid = np.ones(N, bool)
    for a, b in INVALID:
        valid[a - 1:b] = False
    st.write_artifact("sq", "mcl", "m1", {"poses": mcl, "valid": valid}, {"name": "MCL", "frame": "map"})
    own = g.matrix_to_pose(np.linalg.inv(g.pose_to_matrix(truth[0])) @ g.pose_to_matrix(truth))
    for rid, dx in (("a", 0.3), ("b", 0.8)):
        p = own.copy()
        p[1:, 0] += dx
        p[1:, 5] += np.radians(dx)
        st.write_artifact("sq", "slam", rid, {"poses": p}, {"strategy": f"slam-{rid}"})
    return st


def test_report_writes_figures_3_and_4_linked_from_the_markdown(stored, tmp_path):
    from backend.cli import app

    out = tmp_path / "report"
    r = CliRunner().invoke(app, ["report", str(stored.path("sq")), "--out", str(out), "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    names = {p.split("/")[-1] for p in d["files"]}
    md = (out / "report.md").read_text()
    methods = set(d["scores"]["MCL"])
    assert {"slam-a (a)", "slam-b (b)", "Odometry"} <= methods
    for stem in ("fig3-position-errors", "fig4-yaw-errors"):
        assert {f"{stem}.png", f"{stem}.svg"} <= names
        assert (out / f"{stem}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert b"<svg" in (out / f"{stem}.svg").read_bytes()[:500]
        assert f"![{stem}]({stem}.png)" in md
        fig = d["paper_figures"][stem]
        assert fig["reference"] == "MCL" and set(fig["methods"]) == methods and len(fig["methods"]) == len(methods)
        assert fig["invalid_ranges"] == [list(x) for x in INVALID]
    # the paper's two figures come first in the report
    assert md.index("fig3-position-errors.png") < md.index("fig4-yaw-errors.png") < md.index("fig-trajectories-")
    assert "Figure 3 (fig3-position-errors.png" in md and "shaded: 20-24, 61-70" in md


def test_figures_plot_every_method_once_with_its_errors_and_shade_the_mask(stored):
    from backend.reports import figures
    from backend.runs import build_report

    rep = build_report(stored.path("sq"))
    scores = rep.scores["MCL"]
    for stem, key, to_unit, unit in (("fig3-position-errors", "e_pos", lambda v: v, "[m]"),
                                     ("fig4-yaw-errors", "e_yaw", np.degrees, "[deg]")):
        spec = rep.figure_specs[stem]
        assert isinstance(spec, figures.ErrorFigureSpec) and unit in spec.ylabel
        # one series per method, each with that method's per-scan errors at its scan numbers
        assert [s.name for s in spec.series] == list(scores)
        for s in spec.series:
            sc = scores[s.name]
            np.testing.assert_array_equal(s.scans, sc["ref_index"] + 1)
            np.testing.assert_allclose(s.values, to_unit(sc[key]))
        assert spec.invalid_ranges == INVALID
        # the drawn figure: one labelled line per method in the spec's colour, one span per range
        ax = rep.figures[stem].axes[0]
        lines = [ln for ln in ax.get_lines() if not ln.get_label().startswith("_")]
        assert [ln.get_label() for ln in lines] == [s.name for s in spec.series]
        assert [ln.get_color() for ln in lines] == [s.colour for s in spec.series]
        assert len({s.colour for s in spec.series}) == len(spec.series)
        spans = sorted(p.get_x() for p in ax.patches)
        widths = sorted(p.get_width() for p in ax.patches)
        assert spans == [a - 0.5 for a, _ in INVALID] and widths == sorted(b - a + 1.0 for a, b in INVALID)
        assert rep.figures[stem].axes[-1].get_xlabel() == "scan index"  # below the zoom panel when there is one
    # the errors in the figures are the scored ones: the worse SLAM run lies above the better one
    pos = {s.name: s for s in rep.figure_specs["fig3-position-errors"].series}
    assert np.median(pos["slam-b (b)"].values) > np.median(pos["slam-a (a)"].values) + 0.3
    # the same colour for a method in every figure of the report
    other = {s.name: s.colour for s in rep.figure_specs["fig-position-errors-mcl"].series}
    assert all(other[s.name] == s.colour for s in rep.figure_specs["fig4-yaw-errors"].series)


def test_without_mcl_the_truth_is_the_figures_reference_and_nothing_is_shaded(tmp_path):
    from backend.runs import build_report

    st = store_mod.Store(tmp_path / "store")
    ds, _ = loop_dataset(40)
    st.write_dataset(ds)
    rep = build_report(st.path("sq"))
    for stem in ("fig3-position-errors", "fig4-yaw-errors"):
        spec = rep.figure_specs[stem]
        assert spec.reference == "truth" and spec.invalid_ranges == []
        assert [s.name for s in spec.series] == list(rep.scores["truth"]) and spec.series
        assert len(rep.figures[stem].axes[0].patches) == 0
    assert list(rep.figures)[:2] == ["fig3-position-errors", "fig4-yaw-errors"]

"""`refpath report` beside the scores against the MCL reference: the reference's predicted error and
the resolvable verdict (as `refpath compare` shows them), the truth's tables over the same valid
scans as well as over all scans, `--reference refined`, and significant digits in report.md."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

import backend.store as store_mod
from backend.algorithms import geometry as g
from tests.integration.test_report_paper_figures import INVALID, N, loop_dataset

SIG_M, SIG_YAW_DEG = 0.05, 0.2  # the MCL run's predicted error per scan
REFINED_SIG_M = 0.01


def _cov(sig_m, sig_yaw_deg, n=N):
    # sigmas(): the 2D position sigma is sqrt(var x + var y)
    return np.tile(np.diag([sig_m ** 2 / 2, sig_m ** 2 / 2, np.radians(sig_yaw_deg) ** 2]), (n, 1, 1))


@pytest.fixture
def stored(tmp_path):
    st = store_mod.Store(tmp_path / "store")
    ds, truth = loop_dataset()
    st.write_dataset(ds)
    rng = np.random.default_rng(5)
    mcl = truth.copy()
    mcl[1:, :2] += rng.normal(0, 0.05, (N - 1, 2))
    refined = truth.copy()
    refined[1:, :2] += rng.normal(0, 0.01, (N - 1, 2))
    valid = np.ones(N, bool)
    for a, b in INVALID:
        valid[a - 1:b] = False
    st.write_artifact("sq", "mcl", "m1", {"poses": mcl, "valid": valid, "refined_poses": refined,
                                          "predicted_covariances": _cov(SIG_M, SIG_YAW_DEG),
                                          "refined_predicted_covariances": _cov(REFINED_SIG_M, SIG_YAW_DEG)},
                      {"name": "MCL", "frame": "map"})
    own = g.matrix_to_pose(np.linalg.inv(g.pose_to_matrix(truth[0])) @ g.pose_to_matrix(truth))
    # "a": 1 m off (resolvable at 10x of 0.05 m), "b": 0.02 m off (not), "c": drifts far on the
    # scans the MCL reference rejects only (its maximum over all scans is not its maximum over the valid ones)
    for rid, dx in (("a", 1.0), ("b", 0.02), ("c", 0.1)):
        p = own.copy()
        p[1:, 0] += dx
        if rid == "c":
            p[61:70, 0] += 5.0
        st.write_artifact("sq", "slam", rid, {"poses": p}, {"strategy": f"slam-{rid}"})
    return st


def _report(st, out, *args):
    from backend.cli import app

    r = CliRunner().invoke(app, ["report", str(st.path("sq")), "--out", str(out), "--json", *args])
    assert r.exit_code == 0, r.output
    return json.loads(r.stdout)


def _md_table(md: str, caption_start: str) -> tuple[list[str], dict[str, list[str]]]:
    """(header, method -> cells) of the report.md table whose caption begins so."""
    lines = md.splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.startswith(caption_start))
    head = [c.strip() for c in lines[i + 2].strip("|").split("|")]
    rows = {}
    for ln in lines[i + 4:]:
        if not ln.startswith("|"):
            break
        cells = [c.strip() for c in ln.strip("|").split("|")]
        rows[cells[0]] = cells
    return head, rows


def test_report_md_carries_the_reference_error_and_the_verdicts(stored, tmp_path):
    d = _report(stored, tmp_path / "r")
    md = (tmp_path / "r" / "report.md").read_text()
    head, rows = _md_table(md, "**TABLE I** Position errors [m] against MCL.")
    assert head[:6] == ["method", "σ [m]", "e_max [m]", "ref. predicted σ [m]", "σ / ref. σ", "resolvable (≥ 10x)"]
    verdicts = d["reference_error"]["methods"]  # the --json fields stay as they were
    for name, cells in rows.items():
        v = verdicts[name]
        assert float(cells[3]) == pytest.approx(v["reference_sigma_m"], rel=5e-3)
        assert float(cells[3]) == pytest.approx(SIG_M, rel=5e-3)
        assert float(cells[4]) == pytest.approx(v["sigma_m"] / v["reference_sigma_m"], rel=5e-3)
        assert cells[5] == ("yes" if v["resolvable"] else "NOT resolvable")
    assert rows["slam-a (a)"][5] == "yes" and rows["slam-b (b)"][5] == "NOT resolvable"
    head2, rows2 = _md_table(md, "**TABLE II** Orientation errors [deg] against MCL.")
    assert head2[3:6] == ["ref. predicted σθ [deg]", "σθ / ref. σθ", "resolvable (≥ 10x)"]
    assert float(rows2["slam-a (a)"][3]) == pytest.approx(SIG_YAW_DEG, rel=5e-3)
    # three significant digits, not a fixed 0.1: the 0.02 m run keeps its digits
    sigma_b = d["scores"]["MCL"]["slam-b (b)"]["rms_pos"]
    assert 0.01 < sigma_b < 0.1 and rows["slam-b (b)"][1] == f"{sigma_b:.{2 - int(np.floor(np.log10(sigma_b)))}f}"
    # the CSV keeps the verdict as a word and the numbers in full
    csv = (tmp_path / "r" / "table1-position-mcl.csv").read_text().splitlines()
    assert csv[0].split(",")[:6] == ["method", "rms_pos", "max_pos", "reference_sigma", "ratio", "resolvable"]


def test_truth_tables_also_over_the_mcl_valid_scans(stored, tmp_path):
    d = _report(stored, tmp_path / "r")
    md = (tmp_path / "r" / "report.md").read_text()
    n_valid = N - sum(b - a + 1 for a, b in INVALID)
    _, all_rows = _md_table(md, f"**TABLE I** Position errors [m] against truth, all {N} scans.")
    _, same_rows = _md_table(md, f"**TABLE I** Position errors [m] against truth, over the {n_valid} scans valid in MCL")
    _, mcl_rows = _md_table(md, "**TABLE I** Position errors [m] against MCL.")
    assert all(r[3] == str(N) for r in all_rows.values()) and all(r[3] == str(n_valid) for r in same_rows.values())
    assert all(r[-2] == str(n_valid) for r in mcl_rows.values())
    # slam-c's 5 m excursion lies in the rejected scans: its maximum against truth over all scans
    # shows it, over the valid scans (like against MCL) not
    sc = d["scores"]
    assert sc["truth"]["slam-c (c)"]["max_pos"] > 4.0
    assert sc["truth (MCL valid scans)"]["slam-c (c)"]["max_pos"] < 0.5
    assert sc["MCL"]["slam-c (c)"]["max_pos"] < 0.5
    assert sc["truth (MCL valid scans)"]["slam-c (c)"]["n"] == sc["MCL"]["slam-c (c)"]["n"] == n_valid
    for stem in ("table1-position-truth-mcl-valid", "table2-orientation-truth-mcl-valid"):
        assert stem in d["tables"]
    # the valid-scan truth table stands beside the MCL table in report.md
    assert md.index(f"over the {n_valid} scans valid in MCL") < md.index("against MCL.")


def test_reference_refined_scores_against_the_refined_path(stored, tmp_path):
    plain = _report(stored, tmp_path / "m")
    d = _report(stored, tmp_path / "r", "--reference", "refined")
    assert d["reference_error"]["reference"] == "MCL refined"
    # the refined path is closer to the truth than the MCL estimates: slam-b's error against it differs
    assert d["scores"]["MCL"]["slam-b (b)"]["rms_pos"] != plain["scores"]["MCL"]["slam-b (b)"]["rms_pos"]
    md = (tmp_path / "r" / "report.md").read_text()
    _, rows = _md_table(md, "**TABLE I** Position errors [m] against MCL refined.")
    assert float(rows["slam-a (a)"][3]) == pytest.approx(REFINED_SIG_M, rel=5e-3)
    assert "--reference refined" in md


def test_report_rejects_an_unknown_reference(stored, tmp_path):
    from backend.cli import app

    r = CliRunner().invoke(app, ["report", str(stored.path("sq")), "--out", str(tmp_path / "x"),
                                 "--reference", "nonsense"])
    assert r.exit_code != 0 and "nonsense" in r.output


def test_the_web_report_job_builds_the_same_report_as_the_cli(stored, tmp_path):
    """The job kind and the CLI share runs.build_report: the verdict columns and --reference reach the web report."""
    from backend.formats.report_files import write_report
    from backend.jobs.kinds import ReportParams
    from backend.runs import build_report

    p = ReportParams(dataset="sq", reference="refined", factor=10.0)
    rep = build_report(p.dataset, store=stored, reference=p.reference, factor=p.factor)
    assert rep.reference_error["reference"] == "MCL refined"
    write_report(rep, tmp_path / "job")
    cli = _report(stored, tmp_path / "cli", "--reference", "refined")
    assert (tmp_path / "job" / "report.md").read_text() == (tmp_path / "cli" / "report.md").read_text()
    assert rep.reference_error["methods"] == cli["reference_error"]["methods"]
    with pytest.raises(ValueError):
        ReportParams(dataset="sq", factor=0)

"""Leaderboard ranking with the reference's uncertainty: ties instead of ranks it cannot resolve."""

import numpy as np

from backend.api.results.service import _best_per_author_and_method, _rank_with_ties
from backend.jobs.scoring import reference_error


def _row(user, method, sigma, ref_sigma, sid):
    return {"submission_id": sid, "trajectory_id": None, "score_id": sid, "created_at": sid, "user": user,
            "method": method, "scores": {"rms_pos": sigma, "reference_sigma_m": ref_sigma}}


def test_rows_inside_the_references_interval_are_tied():
    rows = [_row("a", "x", 0.020, 0.015, 1), _row("b", "y", 0.030, 0.015, 2), _row("c", "z", 0.500, 0.015, 3)]
    out = _rank_with_ties(_best_per_author_and_method(rows))
    assert [(r["rank"], r["tied"]) for r in out] == [(1, True), (1, True), (3, False)]
    assert np.allclose(out[0]["interval"], [0.005, 0.035])
    # without a predicted error (an older reference run) every row has its own rank
    plain = _rank_with_ties([_row("a", "x", 0.02, None, 1), _row("b", "y", 0.03, None, 2)])
    assert [(r["rank"], r["tied"], r["interval"]) for r in plain] == [(1, False, None), (2, False, None)]


def test_one_row_per_user_and_method_with_the_others_behind_it():
    rows = [_row("a", "x", 0.1, None, 1), _row("a", "x", 0.2, None, 2), _row("a", "y", 0.3, None, 3)]
    out = _best_per_author_and_method(rows)
    assert [(r["method"], r["submission_id"], [o["submission_id"] for o in r["others"]]) for r in out] == \
        [("x", 1, [2]), ("y", 3, [])]


def test_reference_error_over_the_counted_scans():
    cov = np.zeros((4, 3, 3))
    cov[:, 0, 0] = cov[:, 1, 1] = [0.01 ** 2, 0.01 ** 2, 1.0, 0.01 ** 2]  # scan 3 is not counted
    cov[:, 2, 2] = np.radians(0.1) ** 2
    s = {"ref_index": np.arange(4), "valid": np.array([True, True, False, True]), "rms_pos": 0.5, "rms_yaw_deg": 0.5}
    out = reference_error(s, cov)
    assert np.isclose(out["reference_sigma_m"], 0.01 * np.sqrt(2)) and np.isclose(out["reference_sigma_yaw_deg"], 0.1)
    assert out["resolvable"] is True and out["resolvable_yaw"] is False
    assert reference_error(s, None)["resolvable"] is None


def test_an_interval_never_reaches_below_zero():
    """A score smaller than the reference's sigma: the interval starts at 0 (an RMS error is never negative)."""
    out = _rank_with_ties([_row("a", "x", 0.05, 0.07, 1), _row("b", "y", 0.84, 0.07, 2)])
    assert np.allclose(out[0]["interval"], [0.0, 0.12]) and np.allclose(out[1]["interval"], [0.77, 0.91])
    assert [(r["rank"], r["tied"]) for r in out] == [(1, False), (2, False)]

"""Consensus of scan-range labels: quorum, majority, agreement figures."""

from __future__ import annotations

import numpy as np
import pytest

from backend.api.supervision.consensus import INVALID, UNMARKED, VALID, consensus, fleiss_kappa, labels


def R(first, last, label="valid"):
    return {"first": first, "last": last, "label": label, "comment": ""}


def test_labels_are_inclusive_and_one_based():
    lab = labels([R(1, 3), R(5, 5, "invalid")], 6)
    assert lab.tolist() == [VALID, VALID, VALID, UNMARKED, INVALID, UNMARKED]
    with pytest.raises(ValueError, match="outside scans 1..6"):
        labels([R(5, 7)], 6)


def test_quorum_and_majority():
    a = [R(1, 10)]
    b = [R(1, 6), R(7, 10, "invalid")]
    c = [R(3, 10)]
    one = consensus([a, b, c], 10, quorum=1)
    # scans 7..10: valid by a and c, invalid by b -> 2 > 1 -> valid
    assert one["ranges"] == [[1, 10]]
    two = consensus([a, b, c], 10, quorum=2)
    assert two["ranges"] == [[1, 10]]  # scans 1-2: a and b valid; 3-6: all three; 7-10: a, c
    three = consensus([a, b, c], 10, quorum=3)
    assert three["ranges"] == [[3, 6]]
    assert two["agreement"]["contested_ranges"] == [[7, 10]]
    assert two["votes_valid"][:3] == [2, 2, 3] and two["votes_invalid"][9] == 1


def test_tie_is_not_valid_and_unmarked_is_no_vote():
    out = consensus([[R(1, 4)], [R(1, 2, "invalid")]], 5, quorum=1)
    assert out["ranges"] == [[3, 4]]  # 1-2 tie, 5 unmarked by both
    assert out["n_valid"] == 2


def test_agreement_figures():
    same = consensus([[R(1, 5)], [R(1, 5)]], 10, quorum=2)["agreement"]
    assert same["unanimous_fraction"] == 1.0 and same["pairwise_mean"] == 1.0
    assert same["fleiss_kappa"] == pytest.approx(1.0)
    half = consensus([[R(1, 10)], [R(1, 5)]], 10, quorum=1)["agreement"]
    assert half["unanimous_fraction"] == 0.5 and half["pairwise_mean"] == 0.5
    assert "fleiss_kappa" not in consensus([[R(1, 2)]], 4, quorum=1)["agreement"]


def test_fleiss_kappa_textbook_example():
    # Fleiss (1971) / Wikipedia worked example: 10 items, 14 raters, 5 categories -> kappa 0.210
    table = np.array([[0, 0, 0, 0, 14], [0, 2, 6, 4, 2], [0, 0, 3, 5, 6], [0, 3, 9, 2, 0], [2, 2, 8, 1, 1],
                      [7, 7, 0, 0, 0], [3, 2, 6, 3, 0], [2, 5, 3, 2, 2], [6, 5, 2, 1, 0], [0, 2, 2, 3, 7]])
    assert fleiss_kappa(table) == pytest.approx(0.210, abs=1e-3)


def test_no_annotations():
    out = consensus([], 5, quorum=1)
    assert out["ranges"] == [] and out["agreement"]["n_annotations"] == 0

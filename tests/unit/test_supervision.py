import numpy as np
import pytest

from backend.algorithms import supervision as sv


def _signals(n, landmarks=80, spread=0.1, modes=1):
    return {
        "landmarks": np.full(n, landmarks), "landmark_fraction": np.full(n, landmarks / 100.0),
        "n_points": np.full(n, 100), "spread_m": np.full(n, spread, float), "yaw_std_deg": np.full(n, 0.5),
        "n_modes": np.full(n, modes), "ess_ratio": np.full(n, 0.5), "match_distance_m": np.full(n, 0.1),
        "mean_distance_m": np.full(n, 0.2), "n_particles": np.full(n, 200),
    }


def test_suggests_the_landmark_poor_stretch_until_reconvergence():
    s = _signals(100)
    s["landmarks"][40:55] = 3
    s["landmark_fraction"][40:55] = 0.03
    s["spread_m"][50:60] = 2.0  # particles still spread after landmarks return
    s["n_modes"][58] = 2
    s["landmarks"][80] = 5  # a single bad scan: dropped by min_length
    s["landmark_fraction"][80] = 0.05
    assert sv.suggest_invalid(s, sv.SupervisionConfig(pad_after=0)) == [(41, 60)]  # 0-based 40..59
    assert sv.suggest_invalid(s) == [(41, 63)]  # three scans to converge again


def test_hysteresis_and_merging():
    bad = np.zeros(30, bool)
    bad[[5, 6, 8, 20]] = True
    assert sv.hysteresis(bad, enter=1, exit=3).nonzero()[0].tolist() == [5, 6, 7, 8, 20]
    assert sv.hysteresis(bad, enter=2, exit=3).nonzero()[0].tolist() == [5, 6, 7, 8]
    s = _signals(30)
    s["n_modes"][[5, 6, 12, 13]] = 3
    assert sv.suggest_invalid(s, sv.SupervisionConfig(merge_gap=5, exit=1, pad_after=0)) == [(6, 14)]
    assert sv.suggest_invalid(s, sv.SupervisionConfig(merge_gap=2, exit=1, pad_after=0)) == [(6, 7), (13, 14)]
    assert sv.suggest_invalid(s, sv.SupervisionConfig(merge_gap=2, exit=1, pad_after=2)) == [(6, 9), (13, 16)]


def test_quality_signals_from_a_result():
    class R:
        covariances = np.array([np.diag([0.04, 0.01, 1e-4]), np.diag([4.0, 1.0, 0.01])])
        n_points = np.array([100, 0])
        landmarks = np.array([90, 0])
        n_modes = np.array([1, 2])
        ess = np.array([100.0, 20.0])
        n_particles = np.array([200, 200])
        match_distance = np.array([0.1, np.nan])
        mean_distance = np.array([0.2, np.nan])

    s = sv.quality_signals(R())
    assert s["spread_m"] == pytest.approx([0.2, 2.0])
    assert s["landmark_fraction"].tolist() == [0.9, 0.0]
    assert s["yaw_std_deg"][0] == pytest.approx(np.degrees(0.01))
    bad = sv.bad_scans(s)
    assert bad["any"].tolist() == [False, True] and bad["modes"].tolist() == [False, True]


def test_consensus_with_a_quorum():
    a = [[(1, 10)], [(5, 12)], [(8, 20)]]
    c = sv.consensus(a, 30, quorum=2)
    assert c["ranges"] == [(5, 12)] and c["votes"][7] == 3 and c["needed"] == 2
    assert sv.consensus(a, 30, quorum=0.5)["needed"] == 2
    assert sv.consensus(a, 30, quorum=1)["ranges"] == [(1, 20)]
    assert sv.consensus(a, 30, quorum=3)["ranges"] == [(8, 10)]
    with pytest.raises(ValueError):
        sv.consensus(a, 30, quorum=4)
    with pytest.raises(ValueError):
        sv.consensus([[(5, 40)]], 30)


def test_agreement_measures():
    same = sv.agreement([[(3, 7)], [(3, 7)]], 20)
    assert same["mean_iou"] == 1.0 and same["mean_kappa"] == pytest.approx(1.0) and same["fleiss_kappa"] == pytest.approx(1.0)
    half = sv.agreement([[(1, 10)], [(6, 15)]], 20)
    assert half["pairwise_iou"][0, 1] == pytest.approx(5 / 15)
    # po = 10/20, pa = pb = 0.5 -> pe = 0.5 -> kappa 0
    assert half["pairwise_kappa"][0, 1] == pytest.approx(0.0)
    assert half["votes"].tolist()[:12] == [1] * 5 + [2] * 5 + [1] * 2
    none = sv.agreement([[], []], 10)
    assert none["mean_iou"] == 1.0 and none["mean_kappa"] == 1.0
    three = sv.agreement([[(1, 5)], [(1, 5)], [(1, 4)]], 10)
    assert 0 < three["fleiss_kappa"] < 1 and three["unanimous_fraction"] == 0.9

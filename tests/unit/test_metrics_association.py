"""Association that pairs too few poses is an error, not a score over a few (wrong) pairs;
every score says how many poses it used out of how many (issue 21, item 3)."""

import numpy as np
import pytest

from backend.algorithms import metrics as m
from backend.algorithms.trajectory import Trajectory


def _traj(t, n, indices=None, name=""):
    p = np.zeros((n, 6))
    p[:, 0], p[:, 1], p[:, 5] = np.arange(n) * 0.8, np.sin(np.arange(n) / 5), np.linspace(0, 2, n)
    return Trajectory(np.asarray(t, float), p, indices=indices, name=name)


def test_index_stamped_folder_against_a_truth_every_1_2_s_is_an_error_naming_both_counts():
    n = 120
    truth = _traj(np.arange(n) * 1.2, n, name="truth")
    frames = _traj(np.arange(n), n, indices=np.arange(n), name="slam")  # 3DTK: stamped by scan index
    with pytest.raises(m.AssociationError) as e:
        m.ape(truth, frames)
    msg = str(e.value)
    assert "paired 20 of the 120 poses of truth" in msg and "20 of the 120 poses of slam" in msg
    assert e.value.n_matched == 20 and (e.value.n_ref, e.value.n_est) == (120, 120)
    for f in (lambda: m.rpe(truth, frames), lambda: m.paper_scores(truth, frames, by="time"),
              lambda: m.kitti_segments(truth, frames, by="time")):
        with pytest.raises(m.AssociationError):
            f()
    # by index every pose pairs; an explicit lower share accepts the 20 pairs
    assert m.ape(truth, frames, by="index")["n"] == n
    r = m.ape(truth, frames, min_matched=0.1)
    assert (r["n"], r["n_ref"], r["n_est"]) == (20, 120, 120)
    assert m.ape(truth, frames, min_matched=None)["n"] == 20
    with pytest.raises(ValueError, match="min_matched 1.5"):
        m.ape(truth, frames, min_matched=1.5)


def test_a_denser_reference_is_fine_the_shorter_trajectory_is_the_measure():
    ref = _traj(np.arange(1000) * 0.01, 1000)  # 100 Hz
    est = _traj(np.arange(100) * 0.1, 100)  # 10 Hz, every pose has a partner
    r = m.ape(ref, est)
    assert (r["n"], r["n_ref"], r["n_est"]) == (100, 1000, 100)
    # an estimate over a third of a reference's scans, by index: all of its poses pair
    s = m.paper_scores(_traj(np.arange(90), 90, indices=np.arange(90)),
                       _traj(np.arange(30), 30, indices=np.arange(30, 60)))
    assert (s["n_matched"], s["n_ref"], s["n_est"]) == (30, 90, 30)


def test_counts_in_every_score():
    a = _traj(np.arange(50) * 0.1, 50, indices=np.arange(50))
    b = _traj(np.arange(40) * 0.1, 40, indices=np.arange(40))
    r = m.rpe(a, b)
    assert (r["n_matched"], r["n_ref"], r["n_est"]) == (40, 50, 40) and r["n"] == 39
    k = m.kitti_segments(a, b, lengths=(1.0,), step=1)
    assert (k["n_matched"], k["n_ref"], k["n_est"]) == (40, 50, 40)
    # half of the shorter one paired is still enough; one fewer is not
    c = _traj(np.arange(40) * 0.1 + np.where(np.arange(40) < 20, 0.0, 100.0), 40)
    assert m.ape(a, c)["n"] == 20
    d = _traj(np.arange(40) * 0.1 + np.where(np.arange(40) < 19, 0.0, 100.0), 40)
    with pytest.raises(m.AssociationError, match="fewer than 50% of the shorter trajectory's 40 poses"):
        m.ape(a, d)

"""The incremental relaxation schedule (issue 25): relaxations while a loop stays closed move
only the new nodes and their neighbours (lum_local_hops), every relaxation starts from the
earlier ones' closest-point searches, and the loop still closes."""

import numpy as np
import pytest

from backend.algorithms import slam
from backend.algorithms.slam.loops import local_nodes

try:
    from .slam_world import drifting_odometry, make_scans, square_path, world_points
except ImportError:  # tests/unit imported as a plain folder
    from slam_world import drifting_odometry, make_scans, square_path, world_points


def test_local_nodes_are_the_new_ones_and_their_neighbours():
    edges = [(0, 1), (1, 2), (2, 3), (3, 4), (0, 4), (1, 3)]
    np.testing.assert_array_equal(local_nodes(5, 4, edges, 0), [0, 0, 0, 0, 1])
    np.testing.assert_array_equal(local_nodes(5, 4, edges, 1), [1, 0, 0, 1, 1])
    np.testing.assert_array_equal(local_nodes(5, 4, edges, 2), [1, 1, 1, 1, 1])


@pytest.fixture(scope="module")
def runs():
    rng = np.random.default_rng(1)
    W = world_points(rng, density=10)
    lap = square_path(16)
    P = np.vstack([lap, lap[:12]])  # a lap and most of a second: the loop closes at 16 and stays closed
    scans = make_scans(W, P, rng, keep=0.3)
    O = drifting_odometry(P, rng)
    kw = dict(loop_min_gap=8, lum_voxel=0.25, relax_every=3)  # relax every 3 nodes while it does
    out = {h: slam.run_strategy(scans, O, "pairwise-lum", slam.SlamConfig(lum_local=h > 0, lum_local_hops=h, **kw))
           for h in (0, 1)}
    return P, O, out


def test_local_relaxations_move_part_of_the_graph_and_close_the_loop(runs):
    P, O, out = runs
    whole, local = out[0].relaxations, out[1].relaxations
    assert len(whole) == len(local) >= 3
    assert all(r["free_nodes"] == r["nodes"] for r in whole)
    assert whole[0]["free_nodes"] == local[0]["free_nodes"]  # the first relaxation of a loop: the whole graph
    part = [r for r in local if r["free_nodes"] < r["nodes"]]
    assert part and all(r["edges_held"] > 0 for r in part)
    err = {h: np.linalg.norm(r.poses[:, :2] - P[:, :2], axis=1).max() for h, r in out.items()}
    odo = np.linalg.norm(O[:, :2] - P[:, :2], axis=1).max()
    assert err[1] < 0.1 < odo and err[1] < err[0] + 0.02, (err, odo)


def test_relaxations_start_from_the_last_ones_searches(runs):
    """The engine's edge cache: a relaxation after the first reuses searches in its first
    iteration (the old nodes did not move in between), and a history entry is written for
    the moved nodes only."""
    _, _, out = runs
    r = out[1]
    assert all(x["edges_reused"] > 0 for x in r.relaxations[1:])
    n_lum = int(np.count_nonzero(r.history_type == slam.FRAME_LUM))
    attached = len(r.poses) - len(r.nodes)
    assert n_lum == sum(x["free_nodes"] for x in r.relaxations) + attached

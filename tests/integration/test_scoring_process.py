"""Small submissions scored in the spawned scoring process (`refpath serve`'s default):
the same scores as the metric, the same errors (422 naming the line, 429), large files
handed back to the cluster, and a dead scoring process replaced without losing a request."""

from __future__ import annotations

import os
import pickle
import signal

import numpy as np
import pytest
from server_fixtures import *
from server_fixtures import add_reference_run, bearer, make_client, wait_for, write_small_dataset

from backend.algorithms.metrics import paper_scores
from backend.algorithms.ranges import mask_from_ranges
from backend.algorithms.trajectory import Trajectory
from backend.api.errors import ApiError

N = 60
MASK = [[1, 40], [46, 60]]


@pytest.fixture
def world(server_settings, tokens, executor, fast_password_hashing):
    write_small_dataset(server_settings, "loop", N)
    ref_id, ref = add_reference_run(server_settings, "loop")
    with make_client(server_settings, executor=executor, score_in_subprocess=True) as c:
        assert c.app.state.scoring_process is not None
        h = {role: bearer(t) for role, t in tokens.items()}
        r = c.post("/api/datasets/loop/masks", headers=h["admin"], json={"trajectory_id": ref_id, "ranges": MASK})
        assert r.status_code == 201, r.text
        yield c, h, ref


def _submit(c, h, data: bytes, method="my-slam", filename="run.tum"):
    return c.post("/api/datasets/loop/submissions", headers={**h, "Content-Type": "application/octet-stream"},
                  params={"method": method, "filename": filename}, content=data)


def _tum(traj: Trajectory, path) -> bytes:
    from backend.formats.trajectories import write_trajectory

    return write_trajectory(traj, path, fmt="tum").read_bytes()


def _child_pid(c) -> int:
    (pid,) = c.app.state.scoring_process._pool._processes.keys()
    return pid


def test_api_error_survives_the_process_boundary():
    e = pickle.loads(pickle.dumps(ApiError(429, "quota used up", "quota", {"Retry-After": "60"}, left=0)))
    assert (e.status, e.message, e.code, e.headers, e.extra) == (429, "quota used up", "quota",
                                                                 {"Retry-After": "60"}, {"left": 0})


def _start(settings):
    from backend.store import Store

    return Store(settings.datasets_dir).read_dataset("loop", parts=["truth"]).start_pose()


def test_scored_in_the_child_like_the_metric(world, server_settings, tmp_path):
    c, h, ref = world
    rng = np.random.default_rng(3)
    poses = ref.poses.copy()
    poses[:, :2] += np.cumsum(rng.normal(0, 0.1, (N, 2)), axis=0)
    data = _tum(Trajectory(ref.timestamps, poses), tmp_path / "run.tum")

    r = _submit(c, h["submitter"], data)
    assert r.status_code == 201, r.text
    sub = r.json()
    assert sub["status"] == "scored", sub  # in the upload's own response: no polling
    job = c.get(f"/api/jobs/{sub['job_id']}", headers=h["admin"]).json()
    child = _child_pid(c)
    assert child != os.getpid() and job["worker"].endswith(f"pid {child}"), job["worker"]

    from backend.formats.trajectories import read_trajectory

    want = paper_scores(ref, read_trajectory(tmp_path / "run.tum", "tum"),
                        valid_mask=mask_from_ranges([tuple(m) for m in MASK], N), by="time",
                        start=_start(server_settings))
    got = sub["score"]["scores"]
    for k in ("rms_pos", "max_pos", "rms_yaw_deg", "max_yaw_deg", "coverage"):
        assert got[k] == pytest.approx(want[k], rel=1e-9, abs=1e-12), k


def test_errors_come_back_as_the_api_answers_them(world, tmp_path):
    c, h, _ref = world
    bad = b"# tum\n1.0 0 0 0 0 0 0 1\n2.0 0 0 zero 0 0 0 1\n"
    r = _submit(c, h["submitter"], bad)
    assert r.status_code == 422, r.text
    assert r.json()["detail"].startswith("run.tum:3: column 4") and r.json()["field"] == "file"
    r = c.post("/api/datasets/nowhere/submissions", headers={**h["submitter"], "Content-Type": "text/plain"},
               params={"method": "m", "filename": "run.tum"}, content=b"1 0 0 0 0 0 0 1\n")
    assert r.status_code == 404, r.text


def test_large_files_go_to_the_cluster(world, tmp_path):
    from backend.api.submissions.service import INLINE_SCORE_MAX_POSES

    c, h, ref = world
    n = INLINE_SCORE_MAX_POSES + 1
    t = np.linspace(ref.timestamps[0], ref.timestamps[-1], n)
    poses = np.zeros((n, 6))
    poses[:, 0] = np.interp(t, ref.timestamps, ref.poses[:, 0])
    poses[:, 1] = np.interp(t, ref.timestamps, ref.poses[:, 1])
    poses[:, 5] = np.interp(t, ref.timestamps, np.unwrap(ref.poses[:, 5]))
    r = _submit(c, h["submitter"], _tum(Trajectory(t, poses), tmp_path / "big.tum"), filename="big.tum")
    assert r.status_code == 201, r.text
    assert r.json()["status"] == "received"
    done = wait_for(lambda: (s := c.get(f"/api/submissions/{r.json()['id']}", headers=h["submitter"]).json())
                    ["status"] in ("scored", "failed") and s, timeout=90, what="the cluster's score")
    assert done["status"] == "scored", done


def test_a_dead_scoring_process_is_replaced(world, tmp_path):
    c, h, ref = world
    data = _tum(ref, tmp_path / "run.tum")
    assert _submit(c, h["submitter"], data, method="before").json()["status"] == "scored"
    old = _child_pid(c)
    os.kill(old, signal.SIGKILL)
    wait_for(lambda: c.app.state.scoring_process._pool._broken, timeout=20, what="the pool to notice")
    r = _submit(c, h["submitter"], data, method="after")  # nothing of it had started: served by a new child
    assert r.status_code == 201 and r.json()["status"] == "scored", r.text
    assert _child_pid(c) != old

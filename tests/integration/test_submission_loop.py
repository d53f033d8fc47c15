"""The submission loop a new user meets: a submission before any released mask waits (and does
not use up the quota), is scored once a mask is released; the leaderboard shows one row per
user and method; an admin's start pose re-scores what was scored."""

from __future__ import annotations

import numpy as np
import pytest
from server_fixtures import *
from server_fixtures import add_reference_run, bearer, make_client, wait_for, write_small_dataset

from backend.algorithms.trajectory import Trajectory

N = 40


@pytest.fixture
def loop(server_settings, tokens, executor, fast_password_hashing):
    write_small_dataset(server_settings, "loop", N)
    ref_id, ref = add_reference_run(server_settings, "loop")
    with make_client(server_settings, executor=executor) as c:
        yield c, {role: bearer(t) for role, t in tokens.items()}, ref_id, ref


def _tum(traj: Trajectory) -> bytes:
    return "".join(f"{t:.6f} {p[0]:.9f} {p[1]:.9f} {p[2]:.9f} 0 0 {np.sin(p[5] / 2):.12f} {np.cos(p[5] / 2):.12f}\n"
                   for t, p in zip(traj.timestamps, traj.poses, strict=True)).encode()


def _submit(c, h, traj, method):
    r = c.post("/api/datasets/loop/submissions", headers={**h, "Content-Type": "application/octet-stream"},
               params={"method": method, "filename": "run.tum"}, content=_tum(traj))
    assert r.status_code == 201, r.text
    return r.json()


def _status(c, h, sub_id, want):
    return wait_for(lambda: (s := c.get(f"/api/submissions/{sub_id}", headers=h).json())["status"] in want and s,
                    timeout=90, what=f"submission {sub_id} to be {want}")


def test_waiting_for_a_mask_then_scored_and_one_row_per_method(loop):
    c, h, ref_id, ref = loop
    sub = h["submitter"]
    assert c.patch("/api/admin/users/submitter1", headers=h["admin"], json={"submission_quota": 2}).status_code == 200
    first = _status(c, sub, _submit(c, sub, ref, "my-slam")["id"], ("waiting", "failed", "scored"))
    assert first["status"] == "waiting", first
    assert "waiting for the first released mask" in first["error"] and "Error" not in first["error"]
    assert first["score"] is None
    # waiting does not use the quota up: with a quota of 2, two more may wait ...
    second = _status(c, sub, _submit(c, sub, ref, "my-slam")["id"], ("waiting", "failed", "scored"))
    assert second["status"] == "waiting"
    # ... but no more than the quota may wait at a time
    r = c.post("/api/datasets/loop/submissions", headers={**sub, "Content-Type": "application/octet-stream"},
               params={"method": "my-slam", "filename": "run.tum"}, content=_tum(ref))
    assert r.status_code == 429 and "waiting" in r.json()["detail"], r.text

    r = c.post("/api/datasets/loop/masks", headers=h["admin"], json={"trajectory_id": ref_id, "ranges": [[1, N]]})
    assert r.status_code == 201, r.text
    for s in (first, second):
        done = _status(c, sub, s["id"], ("scored", "failed"))
        assert done["status"] == "scored" and done["error"] is None, done
        assert done["score"]["scores"]["alignment"]["method"] == "start-pose"
    board = c.get("/api/datasets/loop/leaderboard", headers=h["viewer"]).json()
    assert [(r["user"], r["method"]) for r in board["rows"]] == [("submitter1", "my-slam")], board
    assert len(board["rows"][0]["others"]) == 1 and board["rows"][0]["rank"] == 1

    # an admin sets a start pose 1 m off: everything scored is scored again under it
    before = board["rows"][0]["scores"]["rms_pos"]
    truth0 = ref.poses[0]
    r = c.put("/api/datasets/loop/start-pose", headers=h["admin"],
              json={"x": truth0[0] + 1.0, "y": truth0[1], "yaw_deg": float(np.degrees(truth0[5]))})
    assert r.status_code == 200, r.text
    assert r.json()["source"] == "dataset start pose (set by admin1)" and len(r.json()["rescore_job_ids"]) == 2
    assert c.get("/api/datasets/loop", headers=h["admin"]).json()["manifest"]["extra"]["start_pose_source"] \
        == "set by admin1"

    def rescored():
        rows = c.get("/api/datasets/loop/leaderboard", headers=h["viewer"]).json()["rows"]
        return rows and rows[0]["scores"]["rms_pos"] > before + 0.5 and rows[0]

    row = wait_for(rescored, timeout=90, what="the re-score under the new start pose")
    assert row["scores"]["rms_pos"] == pytest.approx(1.0, abs=0.05)
    assert c.put("/api/datasets/loop/start-pose", headers=h["submitter"], json={"x": 0, "y": 0, "yaw_deg": 0}
                 ).status_code == 403

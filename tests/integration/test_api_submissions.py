"""Submissions end to end over HTTP with API tokens: upload, scoring job on the cluster,
the same numbers as the metric computed directly, leaderboard, quota, malformed files,
rescoring on a new mask, and hidden datasets never showing their reference or truth."""

from __future__ import annotations

import io
import zipfile

import numpy as np
import pytest
from server_fixtures import *
from server_fixtures import add_reference_run, bearer, make_client, wait_for, write_small_dataset

from backend.algorithms.metrics import paper_scores
from backend.algorithms.ranges import mask_from_ranges
from backend.algorithms.trajectory import Trajectory

N = 60
MASK = [[1, 40], [46, 60]]


def _tum(traj: Trajectory, tmp_path, name="run.tum") -> bytes:
    from backend.formats.trajectories import write_trajectory

    p = write_trajectory(traj, tmp_path / name, fmt="tum")
    return p.read_bytes()


@pytest.fixture
def world(server_settings, tokens, executor, fast_password_hashing, tmp_path):
    write_small_dataset(server_settings, "loop", N)
    ref_id, ref = add_reference_run(server_settings, "loop")
    with make_client(server_settings, executor=executor) as c:
        h = {role: bearer(t) for role, t in tokens.items()}
        r = c.post("/api/datasets/loop/masks", headers=h["admin"], json={"trajectory_id": ref_id, "ranges": MASK})
        assert r.status_code == 201, r.text
        yield c, h, ref_id, ref


def _submit(c, h, data: bytes, method="my-slam", filename="run.tum", **params):
    return c.post("/api/datasets/loop/submissions", headers={**h, "Content-Type": "application/octet-stream"},
                  params={"method": method, "filename": filename, **params}, content=data)


def _scored(c, h, sub_id):
    return wait_for(lambda: (s := c.get(f"/api/submissions/{sub_id}", headers=h).json())["status"]
                    in ("scored", "failed") and s, timeout=90, what=f"submission {sub_id} to be scored")


def test_submission_scored_like_the_metric(world, server_settings, tmp_path):
    from backend.store import Store

    c, h, ref_id, ref = world
    stored = Store(server_settings.datasets_dir).read_dataset("loop", parts=["truth"])
    truth, start = stored.truth, stored.start_pose()
    rng = np.random.default_rng(5)
    est_poses = truth.poses.copy()
    est_poses[:, :2] += np.cumsum(rng.normal(0, 0.1, (N, 2)), axis=0)
    est_poses[:, 5] += np.cumsum(rng.normal(0, 0.002, N))
    est = Trajectory(truth.timestamps, est_poses, name="est")

    r = _submit(c, h["submitter"], _tum(est, tmp_path))
    assert r.status_code == 201, r.text
    sub = r.json()
    assert sub["file_format"] == "tum" and sub["n_poses"] == N and sub["job_id"]
    done = _scored(c, h["submitter"], sub["id"])
    assert done["status"] == "scored", done
    got = done["score"]["scores"]

    # the same numbers as the metric itself on the file as read back (TUM keeps ~1e-9 m)
    from backend.formats.trajectories import read_trajectory

    est_file = read_trajectory(tmp_path / "run.tum", "tum")
    want = paper_scores(ref, est_file, valid_mask=mask_from_ranges([tuple(m) for m in MASK], N), by="time",
                        start=start)
    assert got["alignment"]["method"] == "start-pose"
    for k in ("rms_pos", "max_pos", "rms_yaw_deg", "max_yaw_deg", "coverage"):
        assert got[k] == pytest.approx(want[k], rel=1e-9, abs=1e-12), k
    assert got["n"] == 55 and got["mask_version"] == 1 and done["score"]["metric_version"] == "paper2008-v2"

    # per-scan errors as a binary table
    e = c.get(done["score"]["errors_url"], headers=h["submitter"])
    assert e.status_code == 200 and e.headers["x-array-shape"] == f"{N},4"
    table = np.frombuffer(e.content, "<f8").reshape(N, 4)
    assert table[0, 0] == 1 and np.allclose(table[:, 1], want["e_pos"])
    assert table[:, 3].sum() == 55
    assert c.get(done["score"]["errors_url"], headers={**h["submitter"], "If-None-Match": e.headers["etag"]}
                 ).status_code == 304

    # a worse second method ranks below
    worse_poses = est.poses.copy()
    worse_poses[:, 1] += np.linspace(0, 3, N)
    worse = Trajectory(est.timestamps, worse_poses, name="worse")
    s2 = _submit(c, h["submitter"], _tum(worse, tmp_path, "worse.tum"), method="worse", filename="worse.tum").json()
    _scored(c, h["submitter"], s2["id"])
    board = c.get("/api/datasets/loop/leaderboard", headers=h["viewer"]).json()
    assert [r["method"] for r in board["rows"]] == ["my-slam", "worse"] and board["mask_version"] == 1

    # a new mask release rescores both
    r = c.post("/api/datasets/loop/masks", headers=h["admin"], json={"trajectory_id": ref_id, "ranges": [[1, 60]]})
    assert r.status_code == 201
    board = wait_for(lambda: len((b := c.get("/api/datasets/loop/leaderboard", headers=h["viewer"]).json())["rows"])
                     == 2 and b, timeout=90, what="rescored leaderboard")
    assert board["mask_version"] == 2 and all(r["scores"]["n"] == N for r in board["rows"])


def test_uploads_quota_and_formats(world, tmp_path):
    c, h, _ref_id, ref = world
    bad = b"0.0 1 2 3 0 0 0 1\n2.0 1 2 3 0 0 0 1\n4.0 1 2 x 0 0 0 1\n"
    r = _submit(c, h["submitter"], bad, filename="broken.tum")
    assert r.status_code == 422
    msg = r.json()["detail"]
    assert "broken.tum" in msg and "3" in msg and "refpath-upload" not in msg
    assert _submit(c, h["submitter"], b"", filename="empty.tum").status_code == 422
    assert _submit(c, h["viewer"], bad).status_code == 403
    assert _submit(c, h["supervisor"], bad).status_code == 403

    # a zip of 3DTK .pose files
    from backend.formats.trajectories import write_trajectory

    folder = write_trajectory(Trajectory(ref.timestamps, ref.poses, indices=ref.indices), tmp_path / "poses",
                              fmt="pose")
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for f in sorted(folder.iterdir()):
            zf.write(f, f"run/{f.name}")
    r = _submit(c, h["submitter"], buf.getvalue(), method="pose-zip", filename="run.zip")
    assert r.status_code == 201, r.text
    assert r.json()["file_format"] == "pose" and r.json()["n_poses"] == N
    done = _scored(c, h["submitter"], r.json()["id"])
    done_scores = done["score"]["scores"]
    assert done["status"] == "scored" and done_scores["rms_pos"] < 1e-3  # the reference itself
    assert done_scores["alignment"]["method"] == "start-pose"

    evil = io.BytesIO()
    with zipfile.ZipFile(evil, "w") as zf:
        zf.writestr("../../escape.pose", "0 0 0\n0 0 0\n")
    assert _submit(c, h["submitter"], evil.getvalue(), filename="evil.zip").status_code == 422

    # quota
    c.patch("/api/admin/users/submitter1", headers=h["admin"], json={"submission_quota": 1})
    r = _submit(c, h["submitter"], buf.getvalue(), method="again", filename="run.zip")
    assert r.status_code == 429 and r.json()["code"] == "quota"
    # submitters see only their own submissions
    assert c.get("/api/submissions", headers=h["viewer"]).json() == []
    assert len(c.get("/api/submissions", headers=h["supervisor"]).json()) == 1


def test_hidden_dataset_shows_scores_only(world, tmp_path):
    c, h, ref_id, ref = world
    drifted = ref.poses.copy()
    drifted[:, 0] += np.linspace(0, 2, N)  # a constant offset would vanish in the start alignment
    sub = _submit(c, h["submitter"], _tum(Trajectory(ref.timestamps, drifted), tmp_path))
    sub = _scored(c, h["submitter"], sub.json()["id"])
    assert c.patch("/api/datasets/loop", headers=h["submitter"], json={"hidden": True}).status_code == 403
    assert c.patch("/api/datasets/loop", headers=h["admin"], json={"hidden": True}).json()["hidden"] is True

    c.post("/api/datasets/sync", headers=h["admin"])
    for role in ("submitter", "viewer"):
        hh = h[role]
        kinds = {t["kind"] for t in c.get("/api/datasets/loop/trajectories", headers=hh).json()}
        assert not kinds & {"reference", "truth"}, role
        assert c.get(f"/api/trajectories/{ref_id}", headers=hh).status_code == 404
        assert c.get(f"/api/trajectories/{ref_id}/poses.bin", headers=hh).status_code == 404
        assert c.get("/api/datasets/loop/truth.bin", headers=hh).status_code == 403
    s = h["submitter"]
    assert c.get(sub["score"]["errors_url"], headers=s).status_code == 403
    assert c.get(f"/api/scores/{sub['score']['id']}", headers=s).json()["scores"]["rms_pos"] > 0.4
    assert c.get("/api/datasets/loop/leaderboard", headers=s).json()["rows"][0]["scores"]["rms_pos"] > 0.4
    # the submitter's own trajectory stays theirs
    assert c.get(f"/api/trajectories/{sub['trajectory_id']}/poses.bin", headers=s).status_code == 200
    # supervisors still see everything
    sup = h["supervisor"]
    kinds = {t["kind"] for t in c.get("/api/datasets/loop/trajectories", headers=sup).json()}
    assert {"reference", "submission"} <= kinds
    r = c.get(f"/api/trajectories/{ref_id}/poses.bin", headers=sup)
    assert r.status_code == 200 and r.headers["x-array-shape"] == f"{N},7"
    assert np.allclose(np.frombuffer(r.content, "<f8").reshape(N, 7)[:, 1:], ref.poses)
    assert c.get("/api/datasets/loop/truth.bin", headers=sup).status_code == 200
    assert c.get("/api/datasets/loop/map.bin", headers=s).headers["x-array-shape"] == "2,4"


def test_small_submission_scored_in_the_request_large_one_on_the_cluster(world, tmp_path, monkeypatch):
    """Up to INLINE_SCORE_MAX_POSES the upload's response carries the score (its job row
    was claimed and run by the server process, attempt 1); above it the row is queued for
    the cluster and scored there, with the same numbers."""
    import os

    from backend.api.submissions import service

    c, h, _ref_id, ref = world
    data = _tum(ref, tmp_path)
    r = _submit(c, h["submitter"], data, method="inline")
    assert r.status_code == 201, r.text
    sub = r.json()
    assert sub["status"] == "scored" and sub["score"]["scores"]["rms_pos"] < 1e-3, sub
    job = c.get(f"/api/jobs/{sub['job_id']}", headers=h["admin"]).json()
    assert (job["status"], job["attempts"], job["kind"]) == ("succeeded", 1, "score")
    assert job["worker"].endswith(f"pid {os.getpid()}")  # this (the server's) process

    monkeypatch.setattr(service, "INLINE_SCORE_MAX_POSES", N - 1)
    r = _submit(c, h["submitter"], data, method="on-cluster")
    assert r.status_code == 201 and r.json()["status"] == "received", r.text
    done = _scored(c, h["submitter"], r.json()["id"])
    assert done["status"] == "scored" and done["score"]["scores"] == sub["score"]["scores"]
    job = c.get(f"/api/jobs/{done['job_id']}", headers=h["admin"]).json()
    assert job["status"] == "succeeded" and not job["worker"].endswith(f"pid {os.getpid()}")


def test_submission_paired_by_another_clock_fails_naming_both_counts(world, tmp_path):
    """A file stamped by another clock pairs a few poses by coincidence: the submission fails
    with both counts instead of a score over those few; a good one reports its counts."""
    c, h, _ref_id, ref = world
    odd = Trajectory(np.arange(N) * 0.4, ref.poses, name="other-clock")  # the scans are 2 s apart
    sub = _submit(c, h["submitter"], _tum(odd, tmp_path, "odd.tum"), method="odd", filename="odd.tum").json()
    done = _scored(c, h["submitter"], sub["id"])
    assert done["status"] == "failed" and done["score"] is None, done
    assert "AssociationError" in done["error"] and f"paired 12 of the {N} poses" in done["error"], done["error"]
    assert f"12 of the {N} poses of the estimate" in done["error"] or "12 of the 60" in done["error"]
    assert "timestamp" in done["error"]
    good = _submit(c, h["submitter"], _tum(ref, tmp_path, "good.tum"), method="good", filename="good.tum").json()
    got = _scored(c, h["submitter"], good["id"])["score"]["scores"]
    assert (got["n_matched"], got["n_ref"], got["n_est"]) == (N, N, N) and got["n"] == 55
    # a TUM file has no scan numbers: its poses pair by time, not by their line in the file
    keep = np.r_[0:20, 30:N]  # a gap: lines 20.. of the file are scans 31..
    gap = Trajectory(ref.timestamps[keep], ref.poses[keep], name="gap")
    sub = _submit(c, h["submitter"], _tum(gap, tmp_path, "gap.tum"), method="gap", filename="gap.tum").json()
    done = _scored(c, h["submitter"], sub["id"])
    assert done["status"] == "scored", done
    got = done["score"]["scores"]
    assert (got["n_matched"], got["n_ref"], got["n_est"]) == (N - 10, N, N - 10) and got["rms_pos"] < 1e-3, got

"""End to end on the simulated campus (first scans of campus-mini): simulate and SLAM as
jobs on the cluster, release a mask, submit the SLAM result through the REST API with an
API token, and get the scores the pipeline gives when run directly."""

from __future__ import annotations

import numpy as np
import pytest
from server_fixtures import *
from server_fixtures import bearer, make_client, wait_for

N_SCANS = 12


def _done(c, h, job_id, timeout=400):
    job = wait_for(lambda: (j := c.get(f"/api/jobs/{job_id}", headers=h).json())["status"]
                   in ("succeeded", "failed", "cancelled") and j, timeout, interval=0.5, what=f"job {job_id}")
    assert job["status"] == "succeeded", job["error"]
    return job


@pytest.mark.slow
@pytest.mark.parametrize("migrated_db_url", ["postgresql"], indirect=True)
def test_campus_mini_slam_submitted_over_rest(server_settings, tokens, executor, fast_password_hashing, tmp_path):
    from backend.algorithms.metrics import paper_scores
    from backend.algorithms.trajectory import Trajectory
    from backend.formats.trajectories import write_trajectory
    from backend.pipelines.slam import run_slam_on_dataset
    from backend.store import Store

    with make_client(server_settings, executor=executor) as c:
        sup, sub = bearer(tokens["supervisor"]), bearer(tokens["submitter"])
        sim = c.post("/api/jobs", headers=sup, json={"kind": "simulate",
                                                     "parameters": {"world": "campus-mini", "n_scans": N_SCANS}})
        assert sim.status_code == 201, sim.text
        res = _done(c, sup, sim.json()["id"])["result"]
        truth_id = res["trajectory_ids"][0]
        slam = c.post("/api/jobs", headers=sup, json={"kind": "slam", "parameters": {
            "dataset": "campus-mini", "strategy": "pairwise-icp"}}).json()
        slam_traj = _done(c, sup, slam["id"])["result"]["trajectory_id"]
        r = c.post("/api/datasets/campus-mini/masks", headers=bearer(tokens["admin"]),
                   json={"trajectory_id": truth_id, "ranges": [[1, N_SCANS]], "note": "simulated truth"})
        assert r.status_code == 201, r.text

        poses = np.frombuffer(c.get(f"/api/trajectories/{slam_traj}/poses.bin", headers=sub).content,
                              "<f8").reshape(-1, 7)
        path = write_trajectory(Trajectory(poses[:, 0], poses[:, 1:]), tmp_path / "slam.tum", fmt="tum")
        r = c.post("/api/datasets/campus-mini/submissions", headers={**sub, "Content-Type": "application/octet-stream"},
                   params={"method": "pairwise-icp", "filename": "slam.tum"}, content=path.read_bytes())
        assert r.status_code == 201, r.text
        scored = wait_for(lambda: (s := c.get(f"/api/submissions/{r.json()['id']}", headers=sub).json())["status"]
                          in ("scored", "failed") and s, 120, what="the submission's score")
        assert scored["status"] == "scored", scored["error"]
        got = scored["score"]["scores"]

    # the pipeline run directly, as `refpath run slam` does, scored against the truth
    ds = Store(server_settings.datasets_dir).read_dataset("campus-mini")
    tr, _ = run_slam_on_dataset(ds, "pairwise-icp")
    want = paper_scores(ds.truth, tr, by="time", start=ds.start_pose())
    assert got["n"] == N_SCANS
    for k in ("rms_pos", "max_pos", "rms_yaw_deg", "max_yaw_deg"):
        assert got[k] == pytest.approx(want[k], rel=1e-6, abs=1e-6), k

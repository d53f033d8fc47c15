"""`refpath demo` end to end on a few simulated scans: accounts, every pipeline as a job on a
real LocalCluster, scores against truth — the same path `make demo` takes, only shorter."""

import os
import sqlite3
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_demo_runs_every_pipeline_as_jobs(tmp_path):
    env = {**os.environ, "REFPATH_DATA_DIR": str(tmp_path), "REFPATH_STORE_FSYNC": "0", "COLUMNS": "160"}
    refpath = Path(sys.executable).with_name("refpath")
    r = subprocess.run([str(refpath), "demo", "--no-serve", "--scans", "8"], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=900, check=False)
    assert r.returncode == 0, r.stderr[-3000:] + r.stdout[-3000:]
    out = r.stdout + r.stderr
    for account in ("admin", "alice", "bob", "carol", "dave"):
        assert account in out
    db = sqlite3.connect(tmp_path / "refpath.db")
    jobs = db.execute("select kind, status from jobs").fetchall()
    assert jobs and all(status == "succeeded" for _, status in jobs), jobs
    kinds = [k for k, _ in jobs]
    assert kinds.count("simulate") == 1 and kinds.count("mcl") == 1 and kinds.count("slam") == 7
    # 8 runs against the truth, then the 7 SLAM runs and baselines against the released MCL reference
    assert kinds.count("score") == 15 and kinds.count("map-icp") == 1
    # the supervision loop: alice and bob annotated from the suggestion, approved each other, released
    states = db.execute("select u.username, a.state, a.reviewer_id from annotations a join users u on u.id = a.user_id"
                        ).fetchall()
    assert sorted((name, state) for name, state, _ in states) == [("alice", "approved"), ("bob", "approved")]
    assert db.execute("select version, quorum from mask_releases").fetchall() == [(1, 2)]
    assert "released mask version 1" in out and "against the released MCL reference" in out
    methods = {m for (m,) in db.execute("select method from trajectories")}
    assert {"mcl", "odometry", "odometry-gyro", "gps", "pairwise-icp", "metascan-icp", "pairwise-lum",
            "metascan-lum"} <= methods
    assert "metascan-lum" in out and "sigma" in out  # the score table was printed
    # A second run finds everything and runs no pipeline again.
    r2 = subprocess.run([str(refpath), "demo", "--no-serve", "--scans", "8"], cwd=tmp_path, env=env,
                        capture_output=True, text=True, timeout=600, check=False)
    assert r2.returncode == 0, r2.stderr[-3000:]
    assert db.execute("select count(*) from jobs where kind in ('mcl', 'slam', 'simulate', 'map-icp')").fetchone()[0] == 10
    assert db.execute("select count(*) from mask_releases").fetchone()[0] == 1  # released once

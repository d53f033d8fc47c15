"""Jobs on a real Dask LocalCluster (two worker processes): progress in the database and
as server-sent events, failure, retry, cancel, a killed worker, a server restart."""

from __future__ import annotations

import json
import os
import re
import signal
from datetime import timedelta

import pytest
import sqlalchemy as sa
from server_fixtures import *
from server_fixtures import bearer, make_client, wait_for

from backend.db import create_engine, session_scope
from backend.db.base import utcnow
from backend.db.models import Job
from backend.jobs import service


def _job(c, h, job_id):
    return c.get(f"/api/jobs/{job_id}", headers=h).json()


def _final(c, h, job_id, timeout=90):
    return wait_for(lambda: (j := _job(c, h, job_id))["status"] in ("succeeded", "failed", "cancelled") and j,
                    timeout, what=f"job {job_id} to end")


def test_job_runs_on_cluster_with_progress_stream(server_settings, tokens, executor, fast_password_hashing):
    with make_client(server_settings, executor=executor) as c:
        h = bearer(tokens["supervisor"])
        health = c.get("/api/health").json()
        assert health["scheduler"]["ok"] and health["scheduler"]["n_workers"] == 2
        assert {k["name"] for k in c.get("/api/jobs/kinds", headers=h).json()} >= {"selftest", "simulate", "slam",
                                                                                   "score", "import"}
        r = c.post("/api/jobs", headers=h, json={"kind": "selftest", "parameters": {"seconds": 1.0}})
        assert r.status_code == 201, r.text
        job_id = r.json()["id"]
        events = []
        with c.stream("GET", f"/api/jobs/{job_id}/events", headers=h) as s:
            assert s.headers["content-type"].startswith("text/event-stream")
            kind = None
            for line in s.iter_lines():
                if line.startswith("event: "):
                    kind = line[7:]
                elif line.startswith("data: ") and kind == "job":
                    events.append(json.loads(line[6:]))
                elif line.startswith("data: ") and kind == "end":
                    break
        assert events[-1]["status"] == "succeeded" and events[-1]["progress"] == 1.0
        progress = [e["progress"] for e in events if e["status"] == "running"]
        assert len(progress) >= 2 and progress == sorted(progress) and 0 < max(progress) < 1
        done = _job(c, h, job_id)
        assert done["result"]["pid"] != os.getpid() and done["attempts"] == 1
        assert done["started_at"] and done["finished_at"] and done["worker"].startswith("tcp://")

        # bad parameters are refused before anything runs
        r = c.post("/api/jobs", headers=h, json={"kind": "selftest", "parameters": {"seconds": -1}})
        assert r.status_code == 422 and "seconds" in r.json()["detail"]
        assert c.post("/api/jobs", headers=h, json={"kind": "nope"}).status_code == 422
        r = c.post("/api/jobs", headers=h, json={"kind": "slam", "parameters": {
            "dataset": "campus-mini", "strategy": "pairwise-icp", "overrides": {"normal_k": 2.5}}})
        assert r.status_code == 422 and "normal_k: expected int" in str(r.json()["detail"]), r.text
        assert c.post("/api/jobs", headers=bearer(tokens["submitter"]),
                      json={"kind": "selftest"}).status_code == 403


def test_failure_retry_and_cancel(server_settings, tokens, executor, fast_password_hashing):
    with make_client(server_settings, executor=executor) as c:
        h = bearer(tokens["supervisor"])
        fid = c.post("/api/jobs", headers=h, json={"kind": "selftest", "parameters": {"fail": True}}).json()["id"]
        failed = _final(c, h, fid)
        assert failed["status"] == "failed" and "selftest asked to fail" in failed["error"]
        r = c.post(f"/api/jobs/{fid}/retry", headers=h)
        assert r.status_code == 200 and r.json()["status"] in ("queued", "running")
        again = _final(c, h, fid)
        assert again["status"] == "failed" and again["attempts"] == 2

        lid = c.post("/api/jobs", headers=h, json={"kind": "selftest", "parameters": {"seconds": 60}}).json()["id"]
        wait_for(lambda: _job(c, h, lid)["status"] == "running", what="the long job to start")
        assert c.post(f"/api/jobs/{lid}/cancel", headers=h).json()["cancel_requested"] is True
        cancelled = _final(c, h, lid, timeout=30)
        assert cancelled["status"] == "cancelled"
        assert c.post(f"/api/jobs/{lid}/cancel", headers=h).status_code == 409
        assert c.post(f"/api/jobs/{lid}/retry", headers=bearer(tokens["viewer"])).status_code == 403


# One backend is enough here: what is tested is Dask's and the runner's handling of a dead
# worker process (the SQL of claim/recover runs on both backends in the other tests).
@pytest.mark.parametrize("migrated_db_url", ["postgresql"], indirect=True)
def test_killed_worker_ends_in_rerun_or_failure(server_settings, tokens, executor, dask_client,
                                                fast_password_hashing):
    with make_client(server_settings, executor=executor) as c:
        h = bearer(tokens["admin"])
        jid = c.post("/api/jobs", headers=h, json={"kind": "selftest", "parameters": {"seconds": 3}}).json()["id"]
        running = wait_for(lambda: (j := _job(c, h, jid))["status"] == "running" and j["progress"] > 0 and j,
                           what="the job to run")
        pid = int(re.search(r"pid (\d+)", running["worker"]).group(1))
        assert pid != os.getpid()
        os.kill(pid, signal.SIGKILL)  # the worker process this test's cluster started
        end = _final(c, h, jid, timeout=120)
        if end["status"] == "succeeded":
            assert end["attempts"] == 2 and str(pid) not in end["worker"]
        else:
            assert end["status"] == "failed" and "worker" in end["error"].lower()
        # the nanny brings the worker back, so later tests again have two
        wait_for(lambda: len(dask_client.scheduler_info()["workers"]) == 2, timeout=120, what="two workers again")


def test_restart_recovers_jobs_left_running(server_settings, tokens, executor, fast_password_hashing):
    eng = create_engine(server_settings.effective_database_url)
    try:
        with session_scope(eng) as s:
            a = Job(kind="selftest", parameters={"seconds": 0.0, "fail": False}, status="running", attempts=1,
                    max_attempts=2, worker="tcp://10.9.9.9:1 pid 1", heartbeat_at=utcnow())
            b = Job(kind="selftest", parameters={"seconds": 0.0, "fail": False}, status="running", attempts=2,
                    max_attempts=2, worker="tcp://10.9.9.9:1 pid 1", heartbeat_at=utcnow())
            s.add_all([a, b])
            s.flush()
            ids = a.id, b.id
    finally:
        eng.dispose()
    # a new server process starts on this database: the lifespan recovers both rows
    with make_client(server_settings, executor=executor) as c:
        h = bearer(tokens["admin"])
        ra = _final(c, h, ids[0])
        rb = _job(c, h, ids[1])
        assert ra["status"] == "succeeded" and ra["attempts"] == 2
        assert rb["status"] == "failed" and "server restarted during attempt 2 of 2" in rb["error"]


def test_stale_heartbeat_and_queued_cancel_without_cluster(client, server_settings, tokens):
    """The watchdog's rule (no cluster needed): running rows with an old heartbeat are
    re-queued; queued jobs cancel at once."""
    h = bearer(tokens["supervisor"])
    jid = client.post("/api/jobs", headers=h, json={"kind": "selftest"}).json()["id"]
    assert client.get(f"/api/jobs/{jid}", headers=h).json()["status"] == "queued"  # no executor here
    r = client.post(f"/api/jobs/{jid}/cancel", headers=h)
    assert r.json()["status"] == "cancelled"

    eng = create_engine(server_settings.effective_database_url)
    try:
        with session_scope(eng) as s:
            old = Job(kind="selftest", parameters={}, status="running", attempts=1, max_attempts=2,
                      heartbeat_at=utcnow() - timedelta(minutes=5))
            fresh = Job(kind="selftest", parameters={}, status="running", attempts=1, max_attempts=2,
                        heartbeat_at=utcnow())
            s.add_all([old, fresh])
            s.flush()
            ids = old.id, fresh.id
        with session_scope(eng) as s:
            out = service.recover_interrupted(s, "lost", stale_after=timedelta(seconds=30))
        assert out == {"requeued": [ids[0]], "failed": []}
        with session_scope(eng) as s:
            st = dict(s.execute(sa.select(Job.id, Job.status).where(Job.id.in_(ids))).all())
        assert st == {ids[0]: "queued", ids[1]: "running"}
    finally:
        eng.dispose()
    # submitters only see their own jobs
    assert client.get("/api/jobs", headers=bearer(tokens["submitter"])).json() == []
    assert client.get(f"/api/jobs/{jid}", headers=bearer(tokens["submitter"])).status_code == 404


@pytest.mark.slow
def test_external_scheduler_with_refpath_worker(tmp_path):
    """REFPATH_SCHEDULER: the executor connects to an existing scheduler, and a
    `refpath worker` process started for it runs the job."""
    import subprocess
    import sys
    from pathlib import Path

    from distributed import LocalCluster

    from backend.db import migrate
    from backend.jobs.executor import JobExecutor
    from backend.settings import Settings

    url = f"sqlite:///{tmp_path / 'x.db'}"
    migrate.upgrade(url)
    scheduler = LocalCluster(n_workers=0, processes=True, dashboard_address=None)
    worker = subprocess.Popen([str(Path(sys.executable).parent / "refpath"), "worker", scheduler.scheduler_address],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ex = None
    try:
        s = Settings(data_dir=tmp_path, database_url=url, scheduler=scheduler.scheduler_address)
        ex = JobExecutor(url, s, watch_interval_s=0.5).start()
        assert ex.cluster is None  # no LocalCluster of its own
        wait_for(lambda: ex.state()["n_workers"] == 1, timeout=120, what="the refpath worker to join")
        eng = create_engine(url)
        with session_scope(eng) as db:
            jid = service.create_job(db, "selftest", {"seconds": 0.2}).id
        ex.submit(jid)

        def finished():
            with session_scope(eng) as db:
                j = db.get(Job, jid)
                return j.status in ("succeeded", "failed") and (j.status, j.worker, j.result)

        status, worker_name, result = wait_for(finished, timeout=60, what="the job")
        eng.dispose()
        assert status == "succeeded" and result["pid"] == worker.pid and str(worker.pid) in worker_name
    finally:
        if ex is not None:
            ex.close()
        worker.terminate()
        worker.wait(30)
        scheduler.close()

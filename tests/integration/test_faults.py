"""Faults, the quick versions (the long ones, with a PostgreSQL restart, are
bench/reliability_faults.py): a full disk during store writes and during a job, a worker
killed on every attempt, the server killed mid-job and restarted, the database going away
under the API and under a running job. Nothing is lost, nothing half-written remains,
no job is left 'running'."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import sqlalchemy as sa
from server_fixtures import *
from server_fixtures import add_user, bearer, make_client, wait_for, write_small_dataset

from backend.db import create_engine, session_scope
from backend.db.models import Job
from backend.errors import DatasetError
from backend.jobs import runner, service
from backend.settings import Settings
from backend.store import Store

UNREACHABLE_PG = "postgresql+psycopg://postgres@127.0.0.1:1/refpath_nowhere"


def _leftovers(root: Path) -> list[str]:
    return [str(p.relative_to(root)) for p in root.rglob("*") if p.name.startswith((".tmp-", ".old-"))]


@pytest.fixture
def small_disk(tmp_path):
    """A 3 MB tmpfs (a disk that fills up); needs root for mount."""
    if os.geteuid() != 0:
        pytest.skip("mounting a size-limited tmpfs needs root")
    mnt = tmp_path / "small-disk"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=3m", "tmpfs", str(mnt)], capture_output=True, text=True,
                       check=False)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    try:
        yield mnt
    finally:
        import gc

        gc.collect()  # memory-mapped arrays of the test keep the mount busy
        if subprocess.run(["umount", str(mnt)], check=False, capture_output=True).returncode != 0:
            subprocess.run(["umount", "-l", str(mnt)], check=False)  # detached now, freed when unused


def _free(p: Path) -> int:
    st = os.statvfs(p)
    return st.f_bavail * st.f_frsize


# --- a full disk -------------------------------------------------------------------------------

def test_full_disk_store_writes_fail_cleanly(small_disk, tmp_path):
    big = write_small_dataset(Settings(data_dir=tmp_path / "elsewhere", database_url="sqlite://"), "keep", n=20_000)
    settings = Settings(data_dir=small_disk, database_url="sqlite://")
    write_small_dataset(settings, "keep", n=40)
    store = Store(settings.datasets_dir)
    free = _free(small_disk)
    with pytest.raises(DatasetError, match=r"keep/artifacts/big/r1: not written, the disk is full") as e:
        store.write_artifact("keep", "big", "r1", {"a": np.ones(8_000_000 // 8)})
    assert str(small_disk) in str(e.value) and "MB free of" in str(e.value)
    # a bigger new version of the dataset does not fit: the old one stays, whole
    with pytest.raises(DatasetError, match="datasets/keep: not written, the disk is full"):
        store.write_dataset(big, overwrite=True)
    big.manifest.name = "new"
    with pytest.raises(DatasetError, match="datasets/new: not written, the disk is full"):
        store.write_dataset(big)
    assert _leftovers(small_disk) == [] and _free(small_disk) == free
    assert store.names() == ["keep"] and store.list_artifacts("keep") == []
    ds = store.read_dataset("keep")
    ds.validate()
    assert ds.manifest.n_scans == 40
    # with space freed (nothing to free here: the failed writes took none), writes work again
    store.write_artifact("keep", "small", "r1", {"a": np.ones(10)})
    assert store.read_artifact("keep", "small", "r1")[0]["a"].shape == (10,)


@pytest.mark.slow
@pytest.mark.parametrize("migrated_db_url", ["sqlite"], indirect=True)
def test_full_disk_fails_the_job_with_a_reason(small_disk, migrated_db_url, dask_client):
    """A simulate job whose dataset does not fit: failed, naming the disk; nothing left behind."""
    from backend.jobs.executor import JobExecutor

    settings = Settings(data_dir=small_disk, database_url=migrated_db_url)
    write_small_dataset(settings, "keep", n=40)
    ex = JobExecutor(migrated_db_url, settings, client=dask_client, watch_interval_s=0.5).start()
    eng = create_engine(migrated_db_url)
    try:
        with session_scope(eng) as db:
            jid = service.create_job(db, "simulate", {"world": "campus-mini", "n_scans": 20, "name": "big"}).id
        ex.submit(jid)

        def ended():
            with session_scope(eng) as db:
                j = db.get(Job, jid)
                return j.status in ("succeeded", "failed") and (j.status, j.error)

        status, error = wait_for(ended, timeout=120, what="the simulate job")
    finally:
        eng.dispose()
        ex.close()
    assert status == "failed"
    assert error.startswith("DatasetError: ") and "datasets/big: not written, the disk is full" in error
    assert str(small_disk) in error
    assert _leftovers(small_disk) == []
    store = Store(settings.datasets_dir)
    assert store.names() == ["keep"]
    store.read_dataset("keep").validate()


# --- workers and the server dying --------------------------------------------------------------

def _worker_pid(worker: str) -> int:
    return int(re.search(r"pid (\d+)", worker).group(1))


@pytest.mark.slow
@pytest.mark.parametrize("migrated_db_url", ["sqlite"], indirect=True)
def test_worker_killed_on_every_attempt_fails_with_reason(server_settings, tokens, executor, dask_client,
                                                          fast_password_hashing):
    with make_client(server_settings, executor=executor) as c:
        h = bearer(tokens["admin"])
        jid = c.post("/api/jobs", headers=h, json={"kind": "selftest", "parameters": {"seconds": 30}}).json()["id"]
        for attempt in (1, 2):
            run = wait_for(lambda a=attempt: (j := c.get(f"/api/jobs/{jid}", headers=h).json())["status"] ==
                           "running" and j["attempts"] == a and j["progress"] > 0 and j, timeout=120,
                           what=f"attempt {attempt}")
            os.kill(_worker_pid(run["worker"]), signal.SIGKILL)
        end = wait_for(lambda: (j := c.get(f"/api/jobs/{jid}", headers=h).json())["status"] != "running" and j,
                       timeout=120, what="the job to end")
        assert end["status"] == "failed" and end["attempts"] == 2
        assert re.search(r"worker .* was lost during attempt 2 of 2", end["error"])
    wait_for(lambda: len(dask_client.scheduler_info()["workers"]) == 2, timeout=120, what="two workers again")


def _serve(env: dict, port: int, log: Path) -> subprocess.Popen:
    import httpx

    with open(log, "ab") as out:
        proc = subprocess.Popen([str(Path(sys.executable).parent / "refpath"), "serve", "--port", str(port),
                                 "--log-level", "warning"], env=env, stdout=out, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        assert proc.poll() is None, f"refpath serve exited: {log.read_text()[-2000:]}"
        try:
            if httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=2).json()["scheduler"]["ok"]:
                return proc
        except (httpx.TransportError, KeyError, ValueError):
            pass
        time.sleep(0.2)
    proc.kill()
    raise AssertionError(f"refpath serve not healthy in 120 s: {log.read_text()[-2000:]}")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
        return not Path(f"/proc/{pid}/stat").read_text().split(") ", 1)[1].startswith("Z")
    except (ProcessLookupError, FileNotFoundError):
        return False


@pytest.mark.slow
def test_server_killed_mid_job_recovers_it_on_restart(tmp_path, fast_password_hashing):
    """kill -9 of `refpath serve` (SQLite, its LocalCluster): its worker goes with it, the
    row stays 'running'; the next start re-queues and runs it and sweeps half-written folders."""
    import socket

    import httpx

    from backend.db import migrate

    data = tmp_path / "data"
    url = f"sqlite:///{tmp_path / 'refpath.db'}"
    migrate.upgrade(url)
    settings = Settings(data_dir=data, database_url=url)
    token = add_user(settings, "admin1", "admin")
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    env = {**os.environ, "REFPATH_DATABASE_URL": url, "REFPATH_DATA_DIR": str(data), "REFPATH_N_WORKERS": "1",
           "REFPATH_SECRET_KEY": "test"}
    base, h = f"http://127.0.0.1:{port}", bearer(token)
    proc = _serve(env, port, tmp_path / "serve.log")
    try:
        jid = httpx.post(f"{base}/api/jobs", headers=h, json={"kind": "selftest", "parameters": {"seconds": 4}}).json()["id"]
        run = wait_for(lambda: (j := httpx.get(f"{base}/api/jobs/{jid}", headers=h).json())["status"] == "running"
                       and j["progress"] > 0 and j, timeout=60, what="the job to run")
        half_written = data / "datasets" / ".tmp-lost-0123456789ab"  # as a write killed with the server leaves
        half_written.mkdir(parents=True)
        import psutil

        descendants = psutil.Process(proc.pid).children(recursive=True)  # the cluster, the scoring process
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
        _gone, alive = psutil.wait_procs(descendants, timeout=30)
        assert not alive, [p.cmdline() for p in alive]  # nothing of the killed server is left running
        pid = _worker_pid(run["worker"])
        wait_for(lambda: not _alive(pid), timeout=30, what="the killed server's worker to exit")
        eng = create_engine(url)
        with eng.connect() as c:
            assert c.execute(sa.select(Job.status).where(Job.id == jid)).scalar() == "running"
        eng.dispose()
        proc = _serve(env, port, tmp_path / "serve.log")
        end = wait_for(lambda: (j := httpx.get(f"{base}/api/jobs/{jid}", headers=h).json())["status"] in
                       ("succeeded", "failed") and j, timeout=90, what="the recovered job")
        assert end["status"] == "succeeded" and end["attempts"] == 2 and str(pid) not in end["worker"]
        assert not half_written.exists()
    finally:
        proc.terminate()
        proc.wait(30)


# --- the database going away -------------------------------------------------------------------

def test_database_outage_is_503_not_500(server_settings, tokens, fast_password_hashing):
    """Requests while the database cannot be reached get 503 with Retry-After, not a 500
    (nor a hang); once it is back they work again."""
    from backend.db import session_factory

    with make_client(server_settings) as c:
        h = bearer(tokens["supervisor"])
        assert c.get("/api/datasets", headers=h).status_code == 200
        good = c.app.state.sessions
        down = create_engine(UNREACHABLE_PG)
        c.app.state.sessions = session_factory(down)
        try:
            t0 = time.monotonic()
            for method, path, body in [("GET", "/api/datasets", None), ("GET", "/api/annotations/1", None),
                                       ("PUT", "/api/annotations/1", {"version": 1, "ranges": []})]:
                r = c.request(method, path, headers=h, json=body)
                assert r.status_code == 503, (path, r.status_code, r.text)
                assert r.headers["retry-after"] and r.json()["code"] == "database_unavailable"
                assert "database is unavailable" in r.json()["detail"]
            assert time.monotonic() - t0 < 30
        finally:
            c.app.state.sessions = good
            down.dispose()
        assert c.get("/api/datasets", headers=h).status_code == 200


def _outage(times: int):
    """A callable that raises a lost-connection error `times` times, then runs the real one."""
    left = [times]

    def wrap(real):
        def f(*a, **kw):
            if left[0] > 0:
                left[0] -= 1
                raise sa.exc.OperationalError("UPDATE jobs ...", {}, ConnectionError("server closed the connection"))
            return real(*a, **kw)

        return f

    return wrap


def test_job_outcome_and_heartbeat_survive_a_database_outage(tmp_path, monkeypatch):
    """The runner (in-process here): progress, heartbeat and the final write meet a
    database that is briefly gone; the job still succeeds and its heartbeat keeps going."""
    from backend.db import dispose_engines, migrate

    url = f"sqlite:///{tmp_path / 'x.db'}"
    migrate.upgrade(url)
    eng = create_engine(url)
    with session_scope(eng) as db:
        jid = service.create_job(db, "selftest", {"seconds": 2.0}).id
    beats = []
    real_beat = service.heartbeat

    def counting_beat(*a, **kw):
        beats.append(time.monotonic())
        return real_beat(*a, **kw)

    monkeypatch.setattr(runner, "HEARTBEAT_S", 0.05)
    monkeypatch.setattr(service, "heartbeat", _outage(2)(counting_beat))
    monkeypatch.setattr(service, "set_progress", _outage(3)(service.set_progress))
    monkeypatch.setattr(service, "finish", _outage(2)(service.finish))
    monkeypatch.setattr(runner, "FINISH_RETRY_S", 20.0)
    try:
        assert runner.run_job(jid, url, str(tmp_path)) == "succeeded"
        with session_scope(eng) as db:
            j = db.get(Job, jid)
            assert (j.status, j.attempts, j.progress) == ("succeeded", 1, 1.0)
        assert beats  # the heartbeat thread lived through its two failed beats
    finally:
        eng.dispose()
        dispose_engines()


# --- more requests than database connections -----------------------------------------------------

def test_more_requests_than_connections_do_not_deadlock_the_pool(client, server_settings, tokens):
    """Found by the load run: with more concurrent requests than pooled connections, worker
    threads blocked in the pool while the requests holding connections waited for a thread:
    every request stalled for the pool's timeout, then 503. Now requests wait for a
    connection on the event loop, so 60 at once through a pool of 3 all succeed, quickly."""
    import asyncio

    import httpx

    from backend.db import session_factory

    app = client.app
    small = create_engine(server_settings.effective_database_url, pool_size=2, max_overflow=1, pool_timeout=5)
    old = app.state.engine, app.state.sessions, getattr(app.state, "db_gate", None)
    app.state.engine, app.state.sessions, app.state.db_gate = small, session_factory(small), None
    h = bearer(tokens["supervisor"])

    async def burst():
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://t") as c:
            return await asyncio.gather(*(c.get("/api/datasets", headers=h) for _ in range(60)))

    try:
        t0 = time.monotonic()
        codes = [r.status_code for r in asyncio.run(burst())]
        took = time.monotonic() - t0
    finally:
        app.state.engine, app.state.sessions, app.state.db_gate = old
        small.dispose()
    assert codes == [200] * 60, {c: codes.count(c) for c in set(codes)}
    assert took < 5  # the pool's timeout: nobody waited it out


def test_waiting_for_a_connection_ends_in_503_not_a_hang(client, server_settings, tokens):
    """Every connection taken (e.g. by long event streams): a request waits as long as the
    pool would, then gets 503 'no free database connection'."""
    import asyncio

    import httpx

    from backend.api.deps import _db_gate
    from backend.db import session_factory

    app = client.app
    small = create_engine(server_settings.effective_database_url, pool_size=1, max_overflow=0, pool_timeout=1)
    old = app.state.engine, app.state.sessions, getattr(app.state, "db_gate", None)
    app.state.engine, app.state.sessions, app.state.db_gate = small, session_factory(small), None

    async def blocked():
        gate = _db_gate(app)
        await gate.acquire()  # what a long-lived request holds
        try:
            async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://t") as c:
                return await c.get("/api/datasets", headers=bearer(tokens["supervisor"]))
        finally:
            gate.release()

    try:
        t0 = time.monotonic()
        r = asyncio.run(blocked())
        took = time.monotonic() - t0
    finally:
        app.state.engine, app.state.sessions, app.state.db_gate = old
        small.dispose()
    assert r.status_code == 503 and "no free database connection" in r.json()["detail"]
    assert 0.9 < took < 10


# --- a worker killed during a store write ------------------------------------------------------

def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_rerun_after_a_lost_worker_sweeps_its_half_written_folders(tmp_path):
    """A worker killed mid-write leaves a hidden temporary folder (readers never see it).
    The re-run of its job (attempt 2) removes the folders of writers of this host that are
    dead, and only those: other writers may be busy."""
    import socket

    from backend.db import dispose_engines, migrate

    settings = Settings(data_dir=tmp_path, database_url=f"sqlite:///{tmp_path / 'x.db'}")
    write_small_dataset(settings, "keep", n=20)
    store = Store(settings.datasets_dir)
    host, dead = socket.gethostname(), _dead_pid()
    art = Path(store.path("keep")) / "artifacts" / "mcl"
    left = {  # name -> removed?
        Path(store.root) / f".tmp-new-0123456789ab-w{dead}@{host}": True,
        art / f".tmp-r1-0123456789ab-w{dead}@{host}": True,
        art / f".old-r0-0123456789ab-w{dead}@{host}": True,
        Path(store.root) / f".tmp-busy-0123456789ab-w{os.getpid()}@{host}": False,  # a live writer
        Path(store.root) / f".tmp-far-0123456789ab-w{dead}@{host}x": False,  # another host's
        Path(store.root) / ".tmp-old-0123456789ab": False,  # no writer named
    }
    for p in left:
        p.mkdir(parents=True)
    # a write names its writer
    store.write_artifact("keep", "mcl", "r9", {"a": np.ones(3)})
    url = settings.effective_database_url
    migrate.upgrade(url)
    eng = create_engine(url)
    try:
        with session_scope(eng) as db:  # as the scheduler re-runs a task after losing its worker
            job = Job(kind="selftest", parameters={"seconds": 0.0, "fail": False}, status="running", attempts=1,
                      max_attempts=2, worker=f"tcp://127.0.0.1:1 pid {dead}")
            db.add(job)
            db.flush()
            jid = job.id
        assert runner.run_job(jid, url, str(tmp_path)) == "succeeded"
    finally:
        eng.dispose()
        dispose_engines()
    assert {p: not p.exists() for p in left} == left
    assert store.read_artifact("keep", "mcl", "r9")[0]["a"].shape == (3,)
    store.read_dataset("keep").validate()


def test_temporary_folders_name_their_writer(tmp_path, monkeypatch):
    import socket

    seen = []
    real = os.rename

    def spy(src, dst):
        seen.append(os.path.basename(src))
        return real(src, dst)

    monkeypatch.setattr(os, "rename", spy)
    write_small_dataset(Settings(data_dir=tmp_path, database_url="sqlite://"), "keep", n=5)
    assert any(re.fullmatch(rf"\.tmp-keep-[0-9a-f]{{12}}-w{os.getpid()}@{re.escape(socket.gethostname())}", n)
               for n in seen), seen

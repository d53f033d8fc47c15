"""Limits, enforced on SQLite and PostgreSQL: request body size (counted while the body
streams in: declared, chunked, mislabelled), the time limit of an answer (503 naming it;
streams that have started run on), the submission quota per user, dataset and 24 h
(also under concurrent uploads), the login rate limit per username and per client
address with Retry-After; all configurable in the settings."""

from __future__ import annotations

import socket
import threading
import time
from contextlib import contextmanager
from datetime import timedelta

import pytest
import sqlalchemy as sa
from server_fixtures import *
from server_fixtures import add_user, bearer, make_client, wait_for, write_small_dataset

from backend.db import create_engine
from backend.db.models import Submission

N = 30


def _tum(ds) -> bytes:
    t = ds.truth
    return "".join(f"{ts:.6f} {p[0]:.6f} {p[1]:.6f} {p[2]:.6f} 0 0 0 1\n"
                   for ts, p in zip(t.timestamps, t.poses, strict=True)).encode()


def _n_submissions(settings) -> int:
    eng = create_engine(settings.effective_database_url)
    try:
        with eng.connect() as c:
            return c.scalar(sa.select(sa.func.count()).select_from(Submission))
    finally:
        eng.dispose()


@pytest.fixture
def world(server_settings, fast_password_hashing):
    """A dataset in the store and a submitter's and an admin's token."""
    ds = write_small_dataset(server_settings, "loop", N)
    write_small_dataset(server_settings, "other", N, seed=3)
    toks = {r: add_user(server_settings, f"{r}1", r) for r in ("submitter", "admin")}
    return server_settings, ds, toks


def _submit(c, token, data, name="loop", method="m", headers=None):
    return c.post(f"/api/datasets/{name}/submissions", params={"method": method, "filename": "run.tum"},
                  headers={**bearer(token), "Content-Type": "application/octet-stream", **(headers or {})},
                  content=data)


# --- body size ---------------------------------------------------------------------------

def test_upload_limit_declared_chunked_and_mislabelled(world):
    settings, ds, toks = world
    data = _tum(ds)
    limit = len(data) + 100
    with make_client(settings, max_upload_bytes=limit) as c:
        assert _submit(c, toks["submitter"], data).status_code == 201  # under the limit: fine
        big = data * 3
        r = _submit(c, toks["submitter"], big)  # Content-Length says it: refused before reading
        assert r.status_code == 413
        body = r.json()
        assert body["code"] == "too_large" and body["limit"] == "max_upload_bytes" and body["value"] == limit
        assert str(limit) in body["detail"] and "REFPATH_MAX_UPLOAD_BYTES" in body["detail"]

        sent = []

        def chunks():  # no Content-Length: Transfer-Encoding chunked
            for i in range(0, len(big), 256):
                sent.append(i)
                yield big[i:i + 256]

        r = _submit(c, toks["submitter"], chunks())
        assert r.status_code == 413 and r.json()["limit"] == "max_upload_bytes"
        # a Content-Length that lies (smaller than the body): the bytes are counted, not the header
        r = _submit(c, toks["submitter"], big, headers={"Content-Length": "10"})
        assert r.status_code in (400, 413), r.text
    assert _n_submissions(settings) == 1  # nothing half-written by the refused uploads


def test_other_requests_have_the_small_body_limit(world):
    settings, _ds, toks = world
    with make_client(settings, max_request_bytes=4096) as c:
        huge = {"username": "x", "password": "p" * 8000}
        r = c.post("/api/auth/login", json=huge)
        assert r.status_code == 413 and r.json()["limit"] == "max_request_bytes"
        assert "4096" in r.json()["detail"]
        r = c.post("/api/auth/tokens", headers=bearer(toks["submitter"]), json={"name": "n" * 5000})
        assert r.status_code == 413
        assert c.post("/api/auth/tokens", headers=bearer(toks["submitter"]), json={"name": "ok"}).status_code == 201


@contextmanager
def served(app):
    """The app on a real socket (uvicorn in a thread): for raw HTTP and true concurrency."""
    import uvicorn

    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", lifespan="on"))
    t = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    t.start()
    try:
        wait_for(lambda: server.started, timeout=30, what="uvicorn to start")
        yield port
    finally:
        server.should_exit = True
        t.join(15)
        sock.close()


def _app(settings, **config):
    from backend.api.app import ApiConfig, create_app

    return create_app(settings, ApiConfig(start_executor=False, frontend_dist=None, **config))


def test_chunked_upload_refused_while_streaming_on_a_real_socket(world):
    """The 413 comes while the client is still sending: the body is never all read."""
    settings, _ds, toks = world
    with served(_app(settings, max_upload_bytes=2000)) as port:
        s = socket.create_connection(("127.0.0.1", port), timeout=10)
        s.sendall((f"POST /api/datasets/loop/submissions?method=m&filename=run.tum HTTP/1.1\r\n"
                   f"Host: x\r\nAuthorization: Bearer {toks['submitter']}\r\n"
                   f"Transfer-Encoding: chunked\r\n\r\n").encode())
        chunk = b"0.0 1 2 3 0 0 0 1\n" * 100  # 1800 bytes
        for _ in range(2):  # 3600 bytes: past the limit; the body has no end yet
            s.sendall(f"{len(chunk):x}\r\n".encode() + chunk + b"\r\n")
        reply = b""
        while b"max_upload_bytes" not in reply and (part := s.recv(65536)):  # the server closes after it
            reply += part
        reply = reply.decode(errors="replace")
        s.close()
    assert reply.startswith("HTTP/1.1 413"), reply[:200]
    assert "max_upload_bytes" in reply
    assert _n_submissions(settings) == 0


# --- time limit ----------------------------------------------------------------------------

def test_slow_handler_gets_503_naming_the_limit(world, monkeypatch):
    from backend.api.results import service as results

    settings, _ds, toks = world
    real = results.leaderboard

    def slow(*a, **kw):
        time.sleep(2.0)
        return real(*a, **kw)

    monkeypatch.setattr(results, "leaderboard", slow)
    with make_client(settings, request_timeout_s=0.4) as c:
        t0 = time.monotonic()
        r = c.get("/api/datasets/loop/leaderboard", headers=bearer(toks["submitter"]))
        took = time.monotonic() - t0
        assert r.status_code == 503 and took < 1.8, (r.status_code, took)
        body = r.json()
        assert body["code"] == "timeout" and body["limit"] == "request_timeout_s" and body["value"] == 0.4
        assert "0.4 s" in body["detail"] and "job" in body["detail"] and r.headers["retry-after"]
        # fast answers are untouched
        assert c.get("/api/datasets", headers=bearer(toks["submitter"])).status_code == 200


def test_started_event_stream_outlives_the_time_limit(world):
    """Server-sent events answer at once and then stream: the limit does not cut them."""
    from backend.db import session_scope
    from backend.jobs import service as jobs

    settings, _ds, toks = world
    eng = create_engine(settings.effective_database_url)
    with session_scope(eng) as s:
        from backend.db.models import User

        uid = s.scalar(sa.select(User.id).where(User.username == "admin1"))
        job_id = jobs.create_job(s, "selftest", {}, user_id=uid).id

    def finish():
        time.sleep(3.0)
        with session_scope(eng) as s:
            jobs.request_cancel(s, job_id)

    # The stream must start within the limit and then run for three times it. (A 0.5 s limit
    # was cut once in the full suite: the app's first connection and a garbage collection of
    # the test process's large heap came before the stream's first byte.)
    with make_client(settings, request_timeout_s=1.0) as c:
        assert c.get("/api/auth/me", headers=bearer(toks["admin"])).status_code == 200  # pool and auth warm
        th = threading.Thread(target=finish)
        th.start()
        t0 = time.monotonic()
        r = c.get(f"/api/jobs/{job_id}/events", headers=bearer(toks["admin"]))
        took = time.monotonic() - t0
        th.join()
    eng.dispose()
    assert r.status_code == 200 and took > 2.0
    assert "event: end" in r.text and '"status": "cancelled"' in r.text


# --- submission quota ------------------------------------------------------------------------

def test_quota_per_user_dataset_and_day(world):
    settings, ds, toks = world
    data = _tum(ds)
    with make_client(settings, submission_quota=2) as c:
        s = toks["submitter"]
        assert [_submit(c, s, data, method=f"m{i}").status_code for i in range(2)] == [201, 201]
        r = _submit(c, s, data, method="m3")
        assert r.status_code == 429
        body = r.json()
        assert body["code"] == "quota" and body["value"] == 2 and "2 per user and dataset in 24 h" in body["detail"]
        assert 86000 < int(r.headers["retry-after"]) <= 86402
        assert _submit(c, s, data, name="other").status_code == 201  # per dataset
        assert all(_submit(c, toks["admin"], data, method=f"a{i}").status_code == 201 for i in range(3))
        # the user's own quota wins over the server's
        c.patch("/api/admin/users/submitter1", headers=bearer(toks["admin"]), json={"submission_quota": 3})
        assert _submit(c, s, data, method="m3").status_code == 201
        assert _submit(c, s, data, method="m4").status_code == 429
        # submissions older than a day no longer count
        eng = create_engine(settings.effective_database_url)
        with eng.begin() as conn:
            from backend.db.base import utcnow

            conn.execute(sa.update(Submission).values(created_at=utcnow() - timedelta(hours=25)))
        eng.dispose()
        assert _submit(c, s, data, method="m5").status_code == 201


def test_quota_holds_under_concurrent_uploads(world):
    """Eight uploads at once with one slot left: exactly one gets it (row lock on
    PostgreSQL, the write lock on SQLite)."""
    import httpx

    settings, ds, toks = world
    data = _tum(ds)
    with served(_app(settings, submission_quota=1)) as port:
        url = f"http://127.0.0.1:{port}/api/datasets/loop/submissions"
        barrier = threading.Barrier(8)
        codes: list[int] = []

        def one(i):
            barrier.wait()
            r = httpx.post(url, params={"method": f"m{i}", "filename": "run.tum"}, content=data, timeout=60,
                           headers={**bearer(toks["submitter"]), "Content-Type": "application/octet-stream"})
            codes.append(r.status_code)

        threads = [threading.Thread(target=one, args=(i,)) for i in range(8)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    assert sorted(codes) == [201] + [429] * 7, codes
    assert _n_submissions(settings) == 1


# --- login rate limit --------------------------------------------------------------------------

def _login(c, user, pw):
    return c.post("/api/auth/login", json={"username": user, "password": pw})


def test_login_limit_per_username_and_per_address(world):
    from fastapi.testclient import TestClient

    settings, _ds, _toks = world
    add_user(settings, "eve", "viewer", "right password")
    add_user(settings, "fay", "viewer", "right password")
    app = _app(settings, login_max_failures=3, login_window_s=1.5)
    with TestClient(app, client=("10.0.0.1", 1000)) as a, TestClient(app, client=("10.0.0.2", 1000)) as b:
        for _ in range(3):
            assert _login(a, "eve", "wrong").status_code == 401
        r = _login(a, "eve", "right password")  # blocked even with the right password
        assert r.status_code == 429 and 1 <= int(r.headers["retry-after"]) <= 3
        assert r.json()["limit"] == "login_max_failures" and "at most 3 per 1.5 s" in r.json()["detail"]
        assert _login(b, "eve", "right password").status_code == 429  # the username, from anywhere
        assert _login(a, "fay", "right password").status_code == 429  # the address, for anyone
        assert _login(b, "fay", "right password").status_code == 200  # another address, another user: fine
        time.sleep(1.6)  # the window passes
        assert _login(a, "eve", "right password").status_code == 200


def test_login_limit_is_shared_by_every_server_process(world):
    """Two apps on one database stand for `refpath serve --workers 2`: failures counted by
    one block logins on the other (they were counted per process before)."""
    from fastapi.testclient import TestClient

    settings, _ds, _toks = world
    add_user(settings, "hal", "viewer", "right password")
    with TestClient(_app(settings, login_max_failures=4)) as one, TestClient(_app(settings, login_max_failures=4)) as two:
        assert [_login(c, "hal", "wrong").status_code for c in (one, two, one, two)] == [401] * 4
        assert _login(one, "hal", "right password").status_code == 429
        assert _login(two, "hal", "right password").status_code == 429


def test_login_limit_holds_for_attempts_sent_at_once(server_settings):
    """Twelve wrong passwords at the same moment, with the real (slow) argon2: only the
    allowed three are checked; before the fix all twelve passed the limit's check while
    the first were still hashing."""
    import httpx

    add_user(server_settings, "gus", "viewer", "right password")
    with served(_app(server_settings, login_max_failures=3, login_window_s=60)) as port:
        barrier = threading.Barrier(12)
        codes: list[int] = []

        def one():
            barrier.wait()
            codes.append(httpx.post(f"http://127.0.0.1:{port}/api/auth/login", timeout=60,
                                    json={"username": "gus", "password": "wrong password"}).status_code)

        threads = [threading.Thread(target=one) for _ in range(12)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    assert sorted(codes) == [401] * 3 + [429] * 9, codes


def test_limits_come_from_the_settings(server_settings, monkeypatch):
    from backend.api.app import ApiConfig, create_app
    from backend.settings import Settings

    for k, v in {"MAX_UPLOAD_BYTES": "1234", "MAX_REQUEST_BYTES": "999", "REQUEST_TIMEOUT_S": "7",
                 "UPLOAD_TIMEOUT_S": "70", "SUBMISSION_QUOTA_PER_DAY": "4", "LOGIN_MAX_FAILURES": "9",
                 "LOGIN_WINDOW_S": "30", "COOKIE_SECURE": "true"}.items():
        monkeypatch.setenv(f"REFPATH_{k}", v)
    s = Settings(data_dir=server_settings.data_dir, database_url=server_settings.database_url)
    cfg = create_app(s, ApiConfig(start_executor=False, frontend_dist=None)).state.config
    assert (cfg.max_upload_bytes, cfg.max_request_bytes, cfg.request_timeout_s, cfg.upload_timeout_s,
            cfg.submission_quota, cfg.login_max_failures, cfg.login_window_s, cfg.cookie_secure) == (
        1234, 999, 7.0, 70.0, 4, 9, 30.0, True)
    for k in ("MAX_UPLOAD_BYTES", "MAX_REQUEST_BYTES", "REQUEST_TIMEOUT_S", "UPLOAD_TIMEOUT_S",
              "SUBMISSION_QUOTA_PER_DAY", "LOGIN_MAX_FAILURES", "LOGIN_WINDOW_S", "COOKIE_SECURE"):
        monkeypatch.delenv(f"REFPATH_{k}")
    d = Settings(_env_file=None)
    assert (d.max_upload_bytes, d.max_request_bytes, d.request_timeout_s, d.submission_quota_per_day,
            d.login_max_failures, d.cookie_secure) == (200 * 1024 * 1024, 2 * 1024 * 1024, 30.0, 20, 5, False)

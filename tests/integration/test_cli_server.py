"""`refpath user add|list|token` on the settings' database, and `refpath serve` answering."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from server_fixtures import *
from typer.testing import CliRunner

from backend.cli import app

runner = CliRunner()


def _run(*args):
    r = runner.invoke(app, list(args))
    return r.exit_code, r.stdout, r.stderr


def test_user_add_list_token(store_dir, monkeypatch):
    from argon2 import PasswordHasher

    from backend.api.auth import service

    monkeypatch.setattr(service, "_hasher", PasswordHasher(time_cost=1, memory_cost=1024, parallelism=1))
    code, out, _ = _run("user", "add", "ann", "--role", "supervisor", "--password", "long password", "--json")
    assert code == 0 and json.loads(out)["role"] == "supervisor"
    code, _, err = _run("user", "add", "ann", "--password", "long password")
    assert code == 2 and "exists already" in err
    code, _, err = _run("user", "add", "eve", "--role", "god", "--no-password")
    assert code == 2 and "role 'god'" in err

    code, out, _ = _run("user", "token", "ann", "--name", "script", "--json")
    tok = json.loads(out)
    assert code == 0 and tok["token"].startswith("rp_")
    code, out, _ = _run("user", "list", "--json")
    users = json.loads(out)["users"]
    assert [(u["username"], u["role"], u["tokens"]) for u in users] == [("ann", "supervisor", 1)]

    # the token works against an app on the same database
    from server_fixtures import make_client

    from backend.settings import get_settings

    with make_client(get_settings()) as c:
        me = c.get("/api/auth/me", headers={"Authorization": f"Bearer {tok['token']}"})
        assert me.status_code == 200 and me.json()["user"]["username"] == "ann"
    code, _, err = _run("user", "token", "nobody")
    assert code == 2 and "no user 'nobody'" in err


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_serve_answers_health(store_dir):
    port = _free_port()
    env = {**os.environ, "REFPATH_DATA_DIR": str(store_dir)}
    proc = subprocess.Popen([str(Path(sys.executable).parent / "refpath"), "serve", "--port", str(port), "--no-jobs",
                             "--log-level", "warning"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                r = httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=2)
                break
            except httpx.TransportError:
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise AssertionError(f"serve did not come up: {proc.communicate()[1].decode()[-2000:]}")
                time.sleep(0.3)
        assert r.status_code == 200
        assert r.json()["database"]["up_to_date"] is True
        assert httpx.get(f"http://127.0.0.1:{port}/api/datasets").status_code == 401
        assert httpx.get(f"http://127.0.0.1:{port}/openapi.json").json()["info"]["title"] == "refpath"
    finally:
        proc.terminate()
        proc.wait(10)


def test_frontend_dist_served_at_root(server_settings, tmp_path):
    from server_fixtures import make_client

    dist = tmp_path / "dist"
    dist.mkdir()
    (dist / "index.html").write_text("<!doctype html><title>refpath ui</title>")
    with make_client(server_settings, frontend_dist=dist) as c:
        r = c.get("/")
        assert r.status_code == 200 and "refpath ui" in r.text
        assert c.get("/api/health").status_code == 200


def _wait_up(proc, base: str, timeout: float = 120):
    deadline = time.monotonic() + timeout
    while True:
        try:
            r = httpx.get(f"{base}/api/health", timeout=5)
            if r.json()["scheduler"]["ok"]:
                return r
        except (httpx.TransportError, KeyError, ValueError):
            pass
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.terminate()
            raise AssertionError(f"serve did not come up: {proc.communicate(timeout=30)[1].decode()[-3000:]}")
        time.sleep(0.3)


@pytest.mark.slow
def test_serve_with_several_workers_keeps_the_jobs_in_one_process(store_dir, monkeypatch):
    """`--workers 2`: two API processes on one port; the Dask cluster (its worker
    processes) belongs to the parent alone, a job posted to any API process runs there,
    and stopping the parent stops all."""
    import psutil
    from argon2 import PasswordHasher

    from backend.api.auth import service

    monkeypatch.setattr(service, "_hasher", PasswordHasher(time_cost=1, memory_cost=1024, parallelism=1))
    code, out, _ = _run("user", "add", "root", "--role", "admin", "--no-password", "--json")
    assert code == 0, out
    code, out, _ = _run("user", "token", "root", "--json")
    h = {"Authorization": f"Bearer {json.loads(out)['token']}"}

    port = _free_port()
    base = f"http://127.0.0.1:{port}"
    env = {**os.environ, "REFPATH_DATA_DIR": str(store_dir), "REFPATH_N_WORKERS": "1"}
    proc = subprocess.Popen([str(Path(sys.executable).parent / "refpath"), "serve", "--port", str(port),
                             "--workers", "2", "--log-level", "warning"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    parent = psutil.Process(proc.pid)
    try:
        _wait_up(proc, base)
        children = [p for p in parent.children() if "resource_tracker" not in " ".join(p.cmdline())]
        api = [p for p in children if _listens_on(p, port)]  # uvicorn's workers share the socket
        dask = [p for p in children if p not in api]
        assert len(api) == 2 and len(dask) == 1, [(p.pid, p.cmdline()) for p in children]
        # no cluster of their own: each has one child only, its scoring process (a cluster's
        # nanny would bring its worker process as well)
        for p in api:
            own = [k for k in p.children(recursive=True) if "resource_tracker" not in " ".join(k.cmdline())]
            assert len(own) == 1 and "spawn_main" in " ".join(own[0].cmdline()), [k.cmdline() for k in own]
        for _ in range(6):  # answered by either process: all see the parent's scheduler
            assert httpx.get(f"{base}/api/health", timeout=10).json()["scheduler"]["ok"]

        with httpx.Client(base_url=base, headers=h, timeout=30) as c:
            job = c.post("/api/jobs", json={"kind": "selftest", "parameters": {}}).json()
            deadline = time.monotonic() + 60
            while (j := c.get(f"/api/jobs/{job['id']}").json())["status"] not in ("succeeded", "failed"):
                assert time.monotonic() < deadline, j
                time.sleep(0.2)
            assert j["status"] == "succeeded" and j["result"]["pid"] == dask[0].pid, j
    finally:
        everything = [parent, *parent.children(recursive=True)]
        proc.terminate()
        proc.wait(60)
    _gone, alive = psutil.wait_procs(everything, timeout=30)
    assert not alive, [p.pid for p in alive]


def _listens_on(p, port: int) -> bool:
    return any(c.status == "LISTEN" and c.laddr.port == port for c in p.net_connections(kind="tcp"))

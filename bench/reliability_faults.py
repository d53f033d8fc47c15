"""Faults against a real `refpath serve` (its LocalCluster of worker processes, a throwaway
PostgreSQL database): each scenario prints a pass/fail verdict and its figures.

    worker   kill -9 the Dask worker process running a job (twice: the re-run, then the
             last attempt)  -> re-run and succeeded, then failed with a reason; never 'running'
    server   kill -9 the server mid-job, start it again  -> the job is re-queued and succeeds
             (or fails with a reason); the killed server's workers are gone
    postgres restart PostgreSQL while supervisors write annotations (and a job runs)
             -> outage writes answered 503 (no 500, no hang), the server recovers by itself,
             every acknowledged annotation write is in the event log and the final state
    disk     the store on a 20 MB tmpfs, a simulate job and an artifact write that exceed it
             -> failed with a reason naming the disk, no partial folder, the dataset still valid

PostgreSQL is shared with other developers: its restart is short (a few seconds), happens
once per run of the `postgres` scenario, and PostgreSQL is started again whatever happens.

    .venv/bin/python -m bench reliability_faults        (as root: mount, pg_ctlcluster)
    .venv/bin/python -m bench.reliability_faults [--only worker server postgres disk]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import random
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

from bench.bench_server import PG, free_port, setup

REFPATH = str(Path(sys.executable).parent / "refpath")
TMPFS = Path("/tmp/refpath-full")


# --- parts shared with the load script --------------------------------------------------------

@contextlib.contextmanager
def throwaway_database(prefix: str):
    """A fresh database `<prefix>_<pid>_<random>` on the local PostgreSQL, dropped at the end."""
    import sqlalchemy as sa
    from sqlalchemy.engine import make_url

    name = f"{prefix}_{os.getpid()}_{uuid.uuid4().hex[:6]}"
    admin = sa.create_engine(PG, isolation_level="AUTOCOMMIT", connect_args={"connect_timeout": 10})
    with admin.connect() as c:
        c.execute(sa.text(f'CREATE DATABASE "{name}"'))
    try:
        yield make_url(PG).set(database=name).render_as_string(hide_password=False)
    finally:
        from backend.db import dispose_engines

        dispose_engines()
        for _ in range(30):  # PostgreSQL may be coming back from a restart
            try:
                with admin.connect() as c:
                    c.execute(sa.text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
                break
            except sa.exc.OperationalError:
                time.sleep(1)
        admin.dispose()


class Server:
    """`refpath serve` as a child process (its own LocalCluster), killable and restartable."""

    def __init__(self, db_url: str, data_dir: Path, n_workers: int = 2, log_path: Path | None = None):
        self.port = free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self.env = {**os.environ, "REFPATH_DATABASE_URL": db_url, "REFPATH_DATA_DIR": str(data_dir),
                    "REFPATH_N_WORKERS": str(n_workers), "REFPATH_SECRET_KEY": "bench"}
        self.log_path = log_path or Path(data_dir).parent / f"serve-{self.port}.log"
        self.proc: subprocess.Popen | None = None

    def start(self, timeout: float = 180) -> float:
        """Start and wait until the health check sees the cluster's workers; returns seconds."""
        import httpx

        t0 = time.monotonic()
        log = open(self.log_path, "ab")  # noqa: SIM115 - the child keeps writing it
        self.proc = subprocess.Popen([REFPATH, "serve", "--port", str(self.port), "--log-level", "warning"],
                                     env=self.env, stdout=log, stderr=subprocess.STDOUT)
        log.close()
        while time.monotonic() - t0 < timeout:
            if self.proc.poll() is not None:
                raise RuntimeError(f"refpath serve exited with {self.proc.returncode}; see {self.log_path}")
            try:
                if httpx.get(f"{self.base}/api/health", timeout=2).json()["scheduler"]["ok"]:
                    return time.monotonic() - t0
            except (httpx.TransportError, KeyError, ValueError):
                pass
            time.sleep(0.2)
        raise RuntimeError(f"refpath serve not healthy after {timeout} s; see {self.log_path}")

    def kill(self) -> None:
        os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait(30)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)


def bearer(token: str) -> dict:
    return {"Authorization": f"Bearer {token}"}


def wait_job(c, h, jid: int, pred, timeout: float, what: str) -> dict:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        j = c.get(f"/api/jobs/{jid}", headers=h).json()
        if pred(j):
            return j
        time.sleep(0.1)
    raise AssertionError(f"job {jid}: timed out after {timeout} s waiting for {what}; last: {j}")


def final(j) -> bool:
    return j["status"] in ("succeeded", "failed", "cancelled")


def worker_pid(job: dict) -> int:
    return int(re.search(r"pid (\d+)", job["worker"]).group(1))


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie is dead too
    with contextlib.suppress(OSError):
        if Path(f"/proc/{pid}/stat").read_text().split(") ", 1)[1].startswith("Z"):
            return False
    return True


def pg_ctl(action: str) -> float:
    """pg_ctlcluster on the local cluster (we are root); returns seconds taken."""
    version = max(os.listdir("/etc/postgresql"))
    t0 = time.monotonic()
    subprocess.run(["pg_ctlcluster", "--skip-systemctl-redirect", version, "main", action], check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=120)
    return time.monotonic() - t0


def load_average() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


# --- scenarios ---------------------------------------------------------------------------------

def scenario_worker(tmp: Path) -> dict:
    import httpx

    with throwaway_database("refpath_faults") as url:
        tokens, _sub, _ref, _ds = setup(url, tmp, 1)
        srv = Server(url, tmp)
        try:
            srv.start()
            h = bearer(tokens[0])
            with httpx.Client(base_url=srv.base, timeout=30) as c:
                out = {}
                # 1: kill the worker of attempt 1 -> the job is run again and succeeds
                jid = c.post("/api/jobs", headers=h, json={"kind": "selftest", "parameters": {"seconds": 8}}).json()["id"]
                run = wait_job(c, h, jid, lambda j: j["status"] == "running" and j["progress"] > 0, 120, "running")
                pid = worker_pid(run)
                t0 = time.monotonic()
                os.kill(pid, signal.SIGKILL)
                end = wait_job(c, h, jid, final, 180, "the end")
                ok1 = (end["status"] == "succeeded" and end["attempts"] == 2 and str(pid) not in end["worker"]) or \
                      (end["status"] == "failed" and "worker" in (end["error"] or "").lower())
                out["rerun"] = {"ok": ok1, "status": end["status"], "attempts": end["attempts"],
                                "error": end["error"], "kill_to_end_s": round(time.monotonic() - t0, 1)}
                # 2: kill the worker of each attempt -> failed with a reason, not 'running'
                jid = c.post("/api/jobs", headers=h, json={"kind": "selftest", "parameters": {"seconds": 20}}).json()["id"]
                killed = []
                t0 = time.monotonic()
                for attempt in (1, 2):
                    run = wait_job(c, h, jid, lambda j, a=attempt: final(j) or (j["status"] == "running" and
                                   j["attempts"] == a and j["progress"] > 0), 180, f"attempt {attempt}")
                    if final(run):
                        break
                    killed.append(worker_pid(run))
                    os.kill(killed[-1], signal.SIGKILL)
                end = wait_job(c, h, jid, final, 180, "the end")
                ok2 = end["status"] == "failed" and bool(end["error"]) and "worker" in end["error"].lower()
                out["last_attempt"] = {"ok": ok2, "status": end["status"], "attempts": end["attempts"],
                                       "error": end["error"], "kills": len(killed),
                                       "first_kill_to_end_s": round(time.monotonic() - t0, 1)}
                # the nannies bring the workers back: the next job runs
                jid = c.post("/api/jobs", headers=h, json={"kind": "selftest", "parameters": {"seconds": 0.5}}).json()["id"]
                after = wait_job(c, h, jid, final, 180, "a job after the kills")
                out["job_after_kills"] = after["status"]
                out["ok"] = ok1 and ok2 and after["status"] == "succeeded"
                return out
        finally:
            srv.stop()


def scenario_server(tmp: Path) -> dict:
    import httpx
    import sqlalchemy as sa

    with throwaway_database("refpath_faults") as url:
        tokens, _sub, _ref, _ds = setup(url, tmp, 1)
        srv = Server(url, tmp)
        try:
            srv.start()
            h = bearer(tokens[0])
            with httpx.Client(base_url=srv.base, timeout=30) as c:
                jid = c.post("/api/jobs", headers=h, json={"kind": "selftest", "parameters": {"seconds": 10}}).json()["id"]
                run = wait_job(c, h, jid, lambda j: j["status"] == "running" and j["progress"] > 0.05, 120, "running")
            pid = worker_pid(run)
            srv.kill()
            t_kill = time.monotonic()
            while alive(pid) and time.monotonic() - t_kill < 30:
                time.sleep(0.1)
            worker_gone_s = time.monotonic() - t_kill
            eng = sa.create_engine(url)
            with eng.connect() as conn:
                left = conn.execute(sa.text("select status from jobs where id = :i"), {"i": jid}).scalar()
            eng.dispose()
            restart_s = srv.start()
            with httpx.Client(base_url=srv.base, timeout=30) as c:
                end = wait_job(c, h, jid, final, 180, "the recovered job")
            recovered_s = time.monotonic() - t_kill
            ok = (not alive(pid) and left == "running"
                  and ((end["status"] == "succeeded" and end["attempts"] == 2 and str(pid) not in end["worker"])
                       or (end["status"] == "failed" and "restarted" in (end["error"] or ""))))
            return {"ok": ok, "row_after_kill": left, "old_worker_exited_s": round(worker_gone_s, 1),
                    "status": end["status"], "attempts": end["attempts"], "error": end["error"],
                    "restart_to_healthy_s": round(restart_s, 1), "kill_to_job_end_s": round(recovered_s, 1)}
        finally:
            srv.stop()


class Writer(threading.Thread):
    """One supervisor's browser tab: read the version, write the ranges with it; on 409 re-read
    and write again; on 503 wait and re-read. Every attempt is recorded."""

    def __init__(self, base: str, token: str, aid: int, stop: threading.Event, log: list, lock: threading.Lock,
                 tag: str, pause: float = 0.05):
        super().__init__(daemon=True)
        self.base, self.h, self.aid, self.stop_ev = base, bearer(token), aid, stop
        self.log, self.lock, self.tag, self.pause = log, lock, tag, pause

    def record(self, **kw):
        with self.lock:
            self.log.append({"aid": self.aid, "tag": self.tag, **kw})

    def run(self):
        import httpx

        rnd = random.Random(f"{self.aid}-{self.tag}")
        k = 0
        with httpx.Client(base_url=self.base, timeout=30) as c:
            version = None
            while not self.stop_ev.is_set():
                t0 = time.monotonic()
                try:
                    if version is None:
                        r = c.get(f"/api/annotations/{self.aid}", headers=self.h)
                        self.record(op="read", status=r.status_code, t=t0, dt=time.monotonic() - t0)
                        if r.status_code == 200:
                            version = r.json()["version"]
                        else:
                            time.sleep(0.2)
                        continue
                    k += 1
                    first = rnd.randint(1, 800)
                    ranges = [{"first": first, "last": first + rnd.randint(0, 100), "label": "valid",
                               "comment": f"{self.tag}#{k}"}]
                    r = c.put(f"/api/annotations/{self.aid}", headers=self.h,
                              json={"version": version, "ranges": ranges})
                    dt = time.monotonic() - t0
                    body = r.json() if r.headers.get("content-type", "").startswith("application/json") else {}
                    self.record(op="write", status=r.status_code, t=t0, dt=dt, sent_version=version, ranges=ranges,
                                version=body.get("version") if r.status_code == 200 else None,
                                detail=body.get("detail") if r.status_code >= 500 else None)
                    if r.status_code == 200:
                        version = body["version"]
                    elif r.status_code == 409:
                        cur = body.get("current")
                        version = cur["version"] if cur else None
                    else:
                        version = None
                        time.sleep(0.2)
                except httpx.TransportError as e:
                    self.record(op="write", status=f"transport:{type(e).__name__}", t=t0, dt=time.monotonic() - t0,
                                sent_version=version, ranges=None, version=None)
                    version = None
                    time.sleep(0.2)
                time.sleep(self.pause * rnd.uniform(0.5, 1.5))


def check_annotations(url: str, log: list) -> dict:
    """Every acknowledged write is the event of its version with its ranges; the events form
    one unbroken chain per annotation; the final row equals replaying them."""
    import sqlalchemy as sa

    eng = sa.create_engine(url)
    with eng.connect() as c:
        rows = {r.id: (r.version, r.ranges) for r in c.execute(sa.text("select id, version, ranges from annotations"))}
        events: dict[int, list] = {}
        for e in c.execute(sa.text("select annotation_id, seq, type, payload from annotation_events "
                                   "order by annotation_id, seq")):
            events.setdefault(e.annotation_id, []).append((e.seq, e.type, e.payload))
    eng.dispose()
    acked = [x for x in log if x["op"] == "write" and x["status"] == 200]
    maybe = [x for x in log if x["op"] == "write" and x["status"] != 200 and x["status"] != 409]
    lost, chain_broken, replay_mismatch, unacked_committed = [], [], [], 0
    by_ann = {}
    for a in acked:
        by_ann.setdefault(a["aid"], {})[a["version"]] = a["ranges"]
    maybe_ranges = {json.dumps(m["ranges"], sort_keys=True) for m in maybe if m.get("ranges")}
    for aid, (version, ranges) in rows.items():
        evs = events.get(aid, [])
        seqs = [s for s, _t, _p in evs]
        if seqs != list(range(1, len(evs) + 1)) or version != len(evs):
            chain_broken.append(aid)
        state = []
        for i, (seq, typ, payload) in enumerate(evs):
            if i and payload.get("before") != state:
                chain_broken.append(aid)
            state = payload.get("after", state)
            if typ == "update" and seq not in by_ann.get(aid, {}):
                if json.dumps(payload["after"], sort_keys=True) in maybe_ranges:
                    unacked_committed += 1  # answered 503/transport error but committed: not lost
                else:
                    chain_broken.append(aid)  # an event nobody wrote
        if state != ranges:
            replay_mismatch.append(aid)
        ev_by_seq = {s: p for s, _t, p in evs}
        for v, rg in by_ann.get(aid, {}).items():
            if ev_by_seq.get(v, {}).get("after") != rg:
                lost.append((aid, v))
        if by_ann.get(aid):
            last_v = max(by_ann[aid])
            if version == last_v and ranges != by_ann[aid][last_v]:
                lost.append((aid, last_v))
    return {"acknowledged": len(acked), "lost": len(lost), "lost_examples": lost[:5],
            "chain_broken": sorted(set(chain_broken)), "replay_mismatch": replay_mismatch,
            "unacknowledged_but_committed": unacked_committed, "annotations": len(rows)}


def scenario_postgres(tmp: Path, writers: int = 10) -> dict:
    import httpx

    with throwaway_database("refpath_faults") as url:
        tokens, _sub, ref_id, _ds = setup(url, tmp, writers)
        srv = Server(url, tmp)
        try:
            srv.start()
            with httpx.Client(base_url=srv.base, timeout=30) as c:
                aids = [c.post("/api/datasets/bench/annotations", headers=bearer(t),
                               json={"trajectory_id": ref_id, "ranges": []}).json()["id"] for t in tokens]
                # a job that runs across the outage: its progress and outcome must survive it
                jid = c.post("/api/jobs", headers=bearer(tokens[0]),
                             json={"kind": "selftest", "parameters": {"seconds": 15}}).json()["id"]
            log, lock, stop = [], threading.Lock(), threading.Event()
            threads = [Writer(srv.base, t, a, stop, log, lock, f"u{i}") for i, (t, a) in enumerate(zip(tokens, aids))]
            for th in threads:
                th.start()
            time.sleep(4)
            t_down = time.monotonic()
            restart_s = pg_ctl("restart")
            t_up = time.monotonic()
            time.sleep(8)
            stop.set()
            for th in threads:
                th.join(60)
            with httpx.Client(base_url=srv.base, timeout=30) as c:
                job = wait_job(c, bearer(tokens[0]), jid, final, 180, "the job across the outage")
                health = c.get("/api/health").json()
        finally:
            srv.stop()
            with contextlib.suppress(Exception):
                pg_ctl("start")  # whatever happened: PostgreSQL runs again (no-op error if running)
        writes = [x for x in log if x["op"] == "write"]
        statuses: dict[str, int] = {}
        for x in log:
            statuses[str(x["status"])] = statuses.get(str(x["status"]), 0) + 1
        bad_5xx = [x for x in log if isinstance(x["status"], int) and x["status"] >= 500 and x["status"] != 503]
        transport = [x for x in log if not isinstance(x["status"], int)]
        slowest = max(x["dt"] for x in log)
        first_ok_after = min((x["t"] + x["dt"] for x in writes if x["status"] == 200 and x["t"] >= t_up),
                             default=None)
        outage_errors = [x for x in log if x["status"] != 200 and x["status"] != 409]
        outage_window = (min((x["t"] for x in outage_errors), default=None),
                         max((x["t"] + x["dt"] for x in outage_errors), default=None))
        check = check_annotations(url, log)
        recovered_s = None if first_ok_after is None else round(first_ok_after - t_up, 2)
        ok = (not bad_5xx and not transport and slowest < 10 and check["lost"] == 0 and not check["chain_broken"]
              and not check["replay_mismatch"] and recovered_s is not None and recovered_s < 10
              and job["status"] == "succeeded" and health["database"]["ok"])
        example_503 = next((x["detail"] for x in log if x["status"] == 503 and x.get("detail")), None)
        return {"ok": ok, "writers": writers, "pg_restart_s": round(restart_s, 2),
                "responses_by_status": statuses, "other_5xx": len(bad_5xx), "transport_errors": len(transport),
                "slowest_request_s": round(slowest, 2),
                "error_window_s": None if outage_window[0] is None else round(outage_window[1] - outage_window[0], 2),
                "first_ok_write_after_pg_up_s": recovered_s, "example_503": example_503,
                "job_across_outage": {"status": job["status"], "attempts": job["attempts"], "error": job["error"]},
                "pg_down_at_s": round(t_down - min(x["t"] for x in log), 2), **check}


def _leftovers(root: Path) -> list[str]:
    return [str(p.relative_to(root)) for p in root.rglob("*") if p.name.startswith((".tmp-", ".old-"))]


def scenario_disk(tmp: Path, size_mb: int = 20) -> dict:
    import httpx
    import numpy as np

    from backend.errors import DatasetError
    from backend.store import Store

    TMPFS.mkdir(parents=True, exist_ok=True)
    subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_mb}m", "tmpfs", str(TMPFS)], check=True)
    try:
        with throwaway_database("refpath_faults") as url:
            tokens, _sub, _ref, _ds = setup(url, TMPFS, 1)  # dataset 'bench' (small) on the tmpfs
            store = Store(TMPFS / "datasets")
            free0 = os.statvfs(TMPFS).f_bavail * os.statvfs(TMPFS).f_frsize
            srv = Server(url, TMPFS, log_path=tmp / "serve-disk.log")
            try:
                srv.start()
                h = bearer(tokens[0])
                with httpx.Client(base_url=srv.base, timeout=30) as c:
                    # campus-mini is ~23 MB: more than the disk has
                    t0 = time.monotonic()
                    jid = c.post("/api/jobs", headers=h, json={"kind": "simulate", "parameters": {
                        "world": "campus-mini", "name": "too-big"}}).json()["id"]
                    job = wait_job(c, h, jid, final, 600, "the simulate job")
                    job_s = time.monotonic() - t0
                    listed = [d["name"] for d in c.get("/api/datasets", headers=h).json()]
            finally:
                srv.stop()
            left_job = _leftovers(TMPFS)
            # a direct artifact write of 30 MB into what is left
            try:
                store.write_artifact("bench", "fill", "r1", {"a": np.ones(30_000_000 // 8)})
                artifact_error = None
            except DatasetError as e:
                artifact_error = str(e)
            left_artifact = _leftovers(TMPFS)
            ds = store.read_dataset("bench", mmap=False)
            ds.validate()
            free1 = os.statvfs(TMPFS).f_bavail * os.statvfs(TMPFS).f_frsize
        err = job["error"] or ""
        ok = (job["status"] == "failed" and "disk is full" in err and str(TMPFS) in err and not left_job
              and artifact_error is not None and "disk is full" in artifact_error and not left_artifact
              and not store.exists("too-big") and "bench" in listed and abs(free1 - free0) < 1_000_000)
        return {"ok": ok, "tmpfs_mb": size_mb, "job_status": job["status"], "job_error": err[:300],
                "job_s": round(job_s, 1), "leftovers_after_job": left_job, "artifact_error": artifact_error,
                "leftovers_after_artifact": left_artifact, "dataset_still_valid": ds.manifest.n_scans,
                "free_mb_before": round(free0 / 1e6, 1), "free_mb_after": round(free1 / 1e6, 1)}
    finally:
        if subprocess.run(["umount", str(TMPFS)], check=False, capture_output=True).returncode != 0:
            subprocess.run(["umount", "-l", str(TMPFS)], check=False)  # busy (memory maps): detach it


SCENARIOS = {"worker": scenario_worker, "server": scenario_server, "postgres": scenario_postgres,
             "disk": scenario_disk}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", choices=sorted(SCENARIOS), help="scenarios to run (default: all)")
    args = ap.parse_args()
    names = args.only or list(SCENARIOS)
    out = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "load_average_start": load_average()}
    rc = 0
    for name in names:
        with tempfile.TemporaryDirectory(prefix=f"refpath-fault-{name}-") as tmp:
            t0 = time.monotonic()
            try:
                res = SCENARIOS[name](Path(tmp))
            except Exception as e:  # noqa: BLE001 - a scenario that breaks is a failed scenario
                res = {"ok": False, "exception": f"{type(e).__name__}: {e}"}
            res["seconds"] = round(time.monotonic() - t0, 1)
            res["load_average"] = load_average()
        out[name] = res
        print(f"{name}: {'PASS' if res['ok'] else 'FAIL'} {json.dumps(res, default=str)}", flush=True)
        rc |= 0 if res["ok"] else 1
    out["verdict"] = "PASS" if rc == 0 else "FAIL"
    print(json.dumps(out, indent=2, default=str))
    return rc


if __name__ == "__main__":
    sys.exit(main())

"""Server load: annotation writes with 50 concurrent clients, and a submission scored end
to end, on PostgreSQL (issue targets: writes p95 <= 20 ms, submission <= 1 s).

Load model: 50 clients, each one supervisor with one annotation, each doing `--writes`
PUTs in a row with a think time of `--think` x U(0.5, 1.5) s between them (a person
marking ranges; the UI saves after each marking), the first after `--think` x U(0, 1.5) s
(people do not all click in the same millisecond), each client on its own kept-alive
connection opened before the clock starts -- a closed loop per client, `--think 0` is
saturation (all clients at once). The submissions (one submitter, one after the other) run *during* that
load, in a thread of the generator process.

Side by side, in the same run and the same database:
- *SQL floor, paced*: the same write without the API (conditional UPDATE on the version
  + event INSERT, one transaction) from 50 psycopg threads with the same think model --
  the API's overhead is its ratio to this;
- *SQL floor, closed loop*: the same, without think time (what the database does flat out);
- *score in process*: `paper_scores` on the same trajectory read from the same file.

The load generator is a separate process from the server (`refpath serve --workers N`,
its LocalCluster of 2 Dask workers) but shares the machine's 2 cores: the output gives
the CPU seconds the server's process tree and the generator used during the write phase,
the server's CPU per write, and the load average before and after. Its HTTP client is by
default a minimal one on asyncio streams (`--client raw`, tens of microseconds per
request); `--client httpx` is the CPU-heavy one of the earlier runs.

Where a write's time goes: the server runs with REFPATH_SERVER_TIMING=1, so each answer
carries the app's own time (`Server-Timing: app;dur=`, from the request reaching the app
to its response starting); the output gives it next to the client's latency, their
difference per request (uvicorn's event-loop queue, the network, the generator) and the
generator's own event-loop lag (how late a 5 ms sleep wakes in the generator process).

Runs against a throwaway PostgreSQL database `refpath_bench_<random>` that it drops
afterwards; checks at the end that no write was lost (each annotation's version and its
event count). Every loop is bounded in count.

    .venv/bin/python -m bench.bench_server [--clients 50] [--writes 20] [--submissions 10] [--think 0.5]
                                           [--workers 1] [--client raw|httpx]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PG = os.environ.get("REFPATH_TEST_POSTGRES", "postgresql+psycopg://postgres@127.0.0.1:5432/test")
N_SCANS = 924  # the paper's recording


RETRIES = [0]


def pct(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, round(q / 100 * (len(xs) - 1)))]


def summary(xs_s) -> dict:
    ms = [x * 1000 for x in xs_s]
    if not ms:
        return {"n": 0}
    return {"n": len(ms), "median_ms": round(statistics.median(ms), 2), "p95_ms": round(pct(ms, 95), 2),
            "p99_ms": round(pct(ms, 99), 2), "max_ms": round(max(ms), 2)}


def make_dataset(data_dir: Path):
    from backend.algorithms.trajectory import Trajectory
    from backend.dataset import Dataset, Manifest, ReferenceMap
    from backend.store import Store

    t = np.arange(N_SCANS) * 1.0
    a = np.linspace(0, 2 * np.pi, N_SCANS)
    poses = np.zeros((N_SCANS, 6))
    poses[:, 0], poses[:, 1], poses[:, 5] = 100 * np.cos(a), 100 * np.sin(a), a + np.pi / 2
    ds = Dataset(manifest=Manifest(name="bench", n_scans=N_SCANS, simulated=True, sensors=["odometry", "map", "truth"]),
                 scan_timestamps=t, odometry=Trajectory(t, poses),
                 map=ReferenceMap(np.array([[0.0, 0, 1, 1]]), np.array([0], np.int32)),
                 truth=Trajectory(t, poses, indices=np.arange(N_SCANS)))
    Store(data_dir / "datasets").write_dataset(ds)
    return ds


def setup(url: str, data_dir: Path, n_users: int):
    """Users with tokens, the dataset row, a reference run, a released mask."""
    from backend.api.auth import service as auth
    from backend.db import create_engine, migrate, session_scope
    from backend.db.models import MaskRelease
    from backend.jobs.results import dataset_row, register_dataset_parts, save_trajectory
    from backend.store import Store

    migrate.upgrade(url)
    ds = make_dataset(data_dir)
    store = Store(data_dir / "datasets")
    eng = create_engine(url)
    tokens = []
    with session_scope(eng) as s:
        row = dataset_row(s, store, "bench")
        register_dataset_parts(s, store, row)
        ref = save_trajectory(s, store, row, "reference", "mcl", "mcl-bench", ds.truth)
        s.add(MaskRelease(dataset_id=row.id, trajectory_id=ref.id, version=1, ranges=[[1, 197], [242, 924]],
                          n_scans=N_SCANS, quorum=1))
        for i in range(n_users):
            u = auth.create_user(s, f"sup{i}", "supervisor")
            tokens.append(auth.create_token(s, u, "bench")[1])
        sub = auth.create_user(s, "submitter", "submitter")
        sub.submission_quota = 10_000
        tokens.append(auth.create_token(s, sub, "bench")[1])
        ref_id = ref.id
    eng.dispose()
    return tokens[:-1], tokens[-1], ref_id, ds


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class RawHttp:
    """A minimal HTTP/1.1 keep-alive client on asyncio streams: a request costs the
    generator a few tens of microseconds of CPU instead of httpx's milliseconds, so the
    generator's own event loop does not queue the answers it times (on 2 shared cores
    it competes with the server). Enough for JSON requests to our own server: a
    Content-Length body, no chunked encoding; reconnects when the server closes."""

    def __init__(self, host: str, port: int):
        self.host, self.port = host, port
        self.reader = self.writer = None

    async def connect(self) -> None:
        self.reader, self.writer = await asyncio.open_connection(self.host, self.port)

    async def request(self, method: str, path: str, headers: dict, body: bytes = b"") -> tuple[int, dict, bytes]:
        head = f"{method} {path} HTTP/1.1\r\nHost: {self.host}\r\nContent-Length: {len(body)}\r\n"
        head += "".join(f"{k}: {v}\r\n" for k, v in headers.items()) + "\r\n"
        for attempt in range(2):  # a kept-alive connection the server closed: once more
            if self.writer is None:
                await self.connect()
            try:
                self.writer.write(head.encode() + body)
                raw = await self.reader.readuntil(b"\r\n\r\n")
                break
            except (ConnectionError, asyncio.IncompleteReadError):
                if attempt:
                    raise
                RETRIES[0] += 1
                self.writer.close()
                self.writer = None
        lines = raw.decode("latin-1").split("\r\n")
        status = int(lines[0].split(" ", 2)[1])
        hdrs = {}
        for line in lines[1:]:
            if line:
                k, _, v = line.partition(":")
                hdrs[k.strip().lower()] = v.strip()
        data = await self.reader.readexactly(int(hdrs.get("content-length", "0")))
        if hdrs.get("connection", "").lower() == "close":
            self.writer.close()
            self.writer = None
        return status, hdrs, data

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


def server_ms(headers) -> float | None:
    """The app's own time from `Server-Timing: app;dur=<ms>` (REFPATH_SERVER_TIMING=1)."""
    v = headers.get("server-timing", "")
    return float(v.split("dur=", 1)[1].split(";")[0].split(",")[0]) if "dur=" in v else None


async def loop_lag(stop: asyncio.Event, out: list[float]) -> None:
    """How late the generator's own event loop wakes from a 5 ms sleep: its own queueing,
    which inflates every latency it measures."""
    loop = asyncio.get_running_loop()
    for _ in range(1_000_000):
        if stop.is_set():
            return
        t = loop.time()
        await asyncio.sleep(0.005)
        out.append(loop.time() - t - 0.005)


async def annotation_load(base: str, tokens: list[str], ref_id: int, writes: int, think: float,
                          client_kind: str = "raw") -> dict:
    """Each write's client-side latency (`lat`), the app's own time for it (`app`, when the
    server sends Server-Timing) and the generator's event-loop lag (`lag`)."""
    import httpx

    lat: list[float] = []
    app: list[float] = []
    lag: list[float] = []
    host, port = base.split("://", 1)[1].split(":")
    # every client keeps its connection alive between writes, as a browser does (httpx's
    # default keeps only 20 idle ones: the others would reconnect inside the timing)
    limits = httpx.Limits(max_connections=len(tokens) + 5, max_keepalive_connections=len(tokens) + 5)
    async with httpx.AsyncClient(base_url=base, timeout=30, limits=limits) as c:
        async def create(tok: str) -> int:  # one annotation per supervisor, outside the timing
            r = await c.post("/api/datasets/bench/annotations", headers={"Authorization": f"Bearer {tok}"},
                             json={"trajectory_id": ref_id, "ranges": []})
            r.raise_for_status()
            return r.json()["id"]

        ids = []
        for k in range(0, len(tokens), 10):  # ten at a time
            ids += await asyncio.gather(*(create(t) for t in tokens[k:k + 10]))
        raws = [RawHttp(host, int(port)) for _ in tokens] if client_kind == "raw" else []
        for r in raws:  # the clients' connections are open before the clock
            await r.connect()

        async def put(i: int, tok: str, aid: int, payload: dict) -> tuple[int, dict, dict]:
            h = {"Authorization": f"Bearer {tok}", "Content-Type": "application/json"}
            if raws:
                status, hdrs, data = await raws[i].request("PUT", f"/api/annotations/{aid}", h,
                                                           json.dumps(payload).encode())
                return status, hdrs, json.loads(data)
            try:
                r = await c.put(f"/api/annotations/{aid}", headers=h, json=payload)
            except (httpx.ReadError, httpx.RemoteProtocolError):  # a connection the server closed: once more
                RETRIES[0] += 1
                r = await c.put(f"/api/annotations/{aid}", headers=h, json=payload)
            return r.status_code, r.headers, r.json()

        async def client(i: int, tok: str, aid: int):
            import random

            version = 1
            rnd = random.Random(aid)
            if think:  # people do not all click in the same millisecond: the first write is paced too
                await asyncio.sleep(think * rnd.uniform(0, 1.5))
            for k in range(writes):
                ranges = [{"first": 1, "last": 100 + k, "label": "valid", "comment": ""},
                          {"first": 200 + k, "last": 300, "label": "invalid", "comment": "bench"}]
                t0 = time.perf_counter()
                status, hdrs, out = await put(i, tok, aid, {"version": version, "ranges": ranges})
                lat.append(time.perf_counter() - t0)
                assert status == 200, (status, out)
                if (ms := server_ms(hdrs)) is not None:
                    app.append(ms / 1000)
                version = out["version"]
                if think:  # a person's pace: the UI saves after each marking
                    await asyncio.sleep(think * rnd.uniform(0.5, 1.5))

        stop = asyncio.Event()
        lagger = asyncio.ensure_future(loop_lag(stop, lag))
        await asyncio.gather(*(client(i, t, a) for i, (t, a) in enumerate(zip(tokens, ids))))
        stop.set()
        await lagger
        for r in raws:
            r.close()
    return {"lat": lat, "app": app, "lag": lag}


def sql_floor(url: str, n_clients: int, writes: int, think: float, table: str) -> list[float]:
    """The same write straight in SQL: conditional UPDATE + event INSERT, one transaction
    each, 50 threads, with the clients' think model (think=0: closed loop)."""
    import psycopg

    conninfo = url.replace("postgresql+psycopg://", "postgresql://")
    with psycopg.connect(conninfo, autocommit=True) as c:
        c.execute(f"CREATE TABLE {table}_ann (id serial primary key, version int not null, ranges json not null)")
        c.execute(f"CREATE TABLE {table}_ev (id serial primary key, ann int not null, seq int not null,"
                  " payload json, unique (ann, seq))")
        for _ in range(n_clients):
            c.execute(f"INSERT INTO {table}_ann (version, ranges) VALUES (1, '[]')")
    lat: list[float] = []
    lock = threading.Lock()

    def worker(aid: int):
        import random

        rnd = random.Random(aid)
        with psycopg.connect(conninfo) as c:
            v = 1
            if think:  # the same start as the API's clients
                time.sleep(think * rnd.uniform(0, 1.5))
            for k in range(writes):
                ranges = json.dumps([{"first": 1, "last": 100 + k, "label": "valid", "comment": ""}])
                t0 = time.perf_counter()
                with c.transaction():
                    cur = c.execute(f"UPDATE {table}_ann SET version = version + 1, ranges = %s WHERE id = %s AND "
                                    "version = %s", (ranges, aid, v))
                    assert cur.rowcount == 1
                    c.execute(f"INSERT INTO {table}_ev (ann, seq, payload) VALUES (%s, %s, %s)",
                              (aid, v + 1, ranges))
                dt = time.perf_counter() - t0
                v += 1
                with lock:
                    lat.append(dt)
                if think:
                    time.sleep(think * rnd.uniform(0.5, 1.5))

    threads = [threading.Thread(target=worker, args=(i + 1,)) for i in range(n_clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return lat


def submissions(base: str, token: str, ds, n: int, out: dict) -> None:
    """`n` uploads one after the other; each timed from the request until its score is
    there (in the upload's response, or by polling). Results into `out`."""
    import httpx

    from backend.formats.trajectories import write_trajectory

    rng = np.random.default_rng(0)
    h = {"Authorization": f"Bearer {token}", "Content-Type": "application/octet-stream"}
    e2e, polls, paths = [], 0, []
    with httpx.Client(base_url=base, timeout=60) as c:
        for i in range(n):
            poses = ds.truth.poses.copy()
            poses[:, :2] += np.cumsum(rng.normal(0, 0.05, (N_SCANS, 2)), axis=0)
            from backend.algorithms.trajectory import Trajectory

            path = write_trajectory(Trajectory(ds.truth.timestamps, poses), Path(out["tmp"]) / f"run{i}.tum",
                                    fmt="tum")
            paths.append(path)
            data = path.read_bytes()
            t0 = time.perf_counter()
            r = c.post("/api/datasets/bench/submissions", headers=h, content=data,
                       params={"method": f"m{i}", "filename": path.name})
            r.raise_for_status()
            s = r.json()
            for _ in range(6000):  # at most 60 s
                if s["status"] in ("scored", "failed"):
                    break
                time.sleep(0.01)
                polls += 1
                s = c.get(f"/api/submissions/{s['id']}", headers=h).json()
            e2e.append(time.perf_counter() - t0)
            assert s["status"] == "scored", s
    out.update(e2e=e2e, polls=polls, paths=paths)


def score_floor(ds, paths) -> list[float]:
    from backend.algorithms.metrics import paper_scores
    from backend.algorithms.ranges import mask_from_ranges
    from backend.formats.trajectories import read_trajectory

    mask = mask_from_ranges([(1, 197), (242, 924)], N_SCANS)
    floor = []
    for path in paths:
        t0 = time.perf_counter()
        paper_scores(ds.truth, read_trajectory(path, "tum"), valid_mask=mask, by="time")
        floor.append(time.perf_counter() - t0)
    return floor


def tree_cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process and its live children."""
    import psutil

    total = 0.0
    p = psutil.Process(pid)
    for q in [p, *p.children(recursive=True)]:
        try:
            t = q.cpu_times()
            total += t.user + t.system
        except psutil.NoSuchProcess:
            pass
    return total


PROBE_WRITES = 100


def check_no_lost_writes(url: str, n_clients: int, writes: int) -> dict:
    """Every annotation is at version 1 + its writes, with exactly that many events (the
    load's clients sup0.. made `writes` each, the sequential probe sup<n_clients> PROBE_WRITES)."""
    import psycopg

    with psycopg.connect(url.replace("postgresql+psycopg://", "postgresql://")) as c:
        rows = c.execute("SELECT u.username, a.version, count(e.id) FROM annotations a JOIN users u ON u.id = a.user_id"
                         " JOIN annotation_events e ON e.annotation_id = a.id GROUP BY u.username, a.version").fetchall()
    want = {f"sup{i}": 1 + writes for i in range(n_clients)} | {f"sup{n_clients}": 1 + PROBE_WRITES}
    bad = [r for r in rows if not (r[1] == r[2] == want.get(r[0]))]
    assert len(rows) == len(want) and not bad, f"lost or extra writes: {bad[:5]} of {len(rows)} annotations"
    return {"annotations": len(rows), "version_each": 1 + writes, "events_each": 1 + writes}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--writes", type=int, default=20, help="annotation writes per client")
    ap.add_argument("--submissions", type=int, default=10)
    ap.add_argument("--think", type=float, default=0.5,
                    help="seconds each client waits between its writes (0: closed loop, saturation)")
    ap.add_argument("--workers", type=int, default=1, help="API processes (refpath serve --workers)")
    ap.add_argument("--client", choices=["raw", "httpx"], default="raw",
                    help="the load generator's HTTP client: raw asyncio streams (light) or httpx (CPU-heavy)")
    args = ap.parse_args()

    import resource

    import sqlalchemy as sa
    from sqlalchemy.engine import make_url

    name = f"refpath_bench_{uuid.uuid4().hex[:10]}"
    admin = sa.create_engine(PG, isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.execute(sa.text(f'CREATE DATABASE "{name}"'))
    url = make_url(PG).set(database=name).render_as_string(hide_password=False)
    proc = None
    load_before = os.getloadavg()
    try:
        with tempfile.TemporaryDirectory(prefix="refpath-bench-") as tmp:
            data_dir = Path(tmp)
            tokens, sub_token, ref_id, ds = setup(url, data_dir, args.clients + 1)
            probe_token, tokens = tokens[-1], tokens[:-1]
            port = free_port()
            env = {**os.environ, "REFPATH_DATABASE_URL": url, "REFPATH_DATA_DIR": str(data_dir),
                   "REFPATH_SERVER_TIMING": "1"}
            workers = ["--workers", str(args.workers)] if args.workers != 1 else []  # 1: older servers too
            proc = subprocess.Popen([str(Path(sys.executable).parent / "refpath"), "serve", "--port", str(port),
                                     *workers, "--log-level", "warning"], env=env)
            base = f"http://127.0.0.1:{port}"
            import httpx

            for _ in range(600):  # at most 120 s for the server and its cluster
                try:
                    if httpx.get(f"{base}/api/health", timeout=2).json()["scheduler"]["ok"]:
                        break
                except (httpx.TransportError, KeyError, ValueError):
                    pass
                time.sleep(0.2)
            time.sleep(1.0)  # let the start-up settle before the clock starts
            idle0 = tree_cpu_s(proc.pid)
            time.sleep(3.0)  # the idle server's own CPU (Dask heartbeats, job watchdog), subtracted below
            idle_rate = (tree_cpu_s(proc.pid) - idle0) / 3.0
            # One client alone, before the load: the request's own latency (round trips, no queueing).
            seq_run = asyncio.run(annotation_load(base, [probe_token], ref_id, PROBE_WRITES, 0.0, args.client))
            seq, seq_app = summary(seq_run["lat"]), summary(seq_run["app"])
            sub_out: dict = {"tmp": tmp}
            sub_thread = threading.Thread(target=submissions, args=(base, sub_token, ds, args.submissions, sub_out))
            srv0, gen0, t0 = tree_cpu_s(proc.pid), resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
            sub_thread.start()  # during the annotation load
            run = asyncio.run(annotation_load(base, tokens, ref_id, args.writes, args.think, args.client))
            lat = run["lat"]
            sub_thread.join()
            wall = time.perf_counter() - t0
            srv1, gen1 = tree_cpu_s(proc.pid), resource.getrusage(resource.RUSAGE_SELF)
            api, api_app, gen_lag = summary(lat), summary(run["app"]), summary(run["lag"])
            # client latency minus the app's own time, per request: uvicorn's queue + network + generator
            outside = summary([a - b for a, b in zip(lat, run["app"])]) if len(run["app"]) == len(lat) else None
            gen_cpu = (gen1.ru_utime + gen1.ru_stime) - (gen0.ru_utime + gen0.ru_stime)
            n_req = len(lat) + sub_out.get("polls", 0) + args.submissions
            cpu = {"phase_wall_s": round(wall, 2), "server_tree_cpu_s": round(srv1 - srv0, 2),
                   "server_idle_cpu_s_per_s": round(idle_rate, 3), "generator_cpu_s": round(gen_cpu, 2),
                   "generator_share_of_2_cores": round(gen_cpu / (wall * (os.cpu_count() or 2)), 3),
                   "server_share_of_2_cores": round((srv1 - srv0) / (wall * (os.cpu_count() or 2)), 3),
                   "server_cpu_ms_per_request_net_of_idle": round(
                       1000 * (srv1 - srv0 - idle_rate * wall) / n_req, 2)}
            lost = check_no_lost_writes(url, args.clients, args.writes)
            paced = summary(sql_floor(url, args.clients, args.writes, args.think, "floor_paced"))
            closed = summary(sql_floor(url, args.clients, args.writes, 0.0, "floor_closed"))
            sub = summary(sub_out["e2e"])
            fl = summary(score_floor(ds, sub_out["paths"]))
    finally:
        if proc is not None:
            proc.terminate()
            proc.wait(60)
        with admin.connect() as c:
            c.execute(sa.text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()
    out = {
        "annotation_write_api": api, "annotation_write_app_time_server_timing": api_app,
        "annotation_write_outside_app": outside, "generator_loop_lag": gen_lag, "client": args.client,
        "annotation_write_sequential_one_client": seq, "annotation_write_sequential_app_time": seq_app,
        "annotation_write_sql_floor_paced": paced,
        "annotation_write_sql_floor_closed_loop": closed,
        "ratio_p95_api_to_paced_floor": round(api["p95_ms"] / paced["p95_ms"], 2),
        "ratio_median_api_to_paced_floor": round(api["median_ms"] / paced["median_ms"], 2),
        "submission_end_to_end_during_load": sub, "submission_polls": sub_out["polls"],
        "submission_each_ms": [round(1000 * t, 1) for t in sub_out.get("e2e", [])],
        "score_in_process_floor": fl,
        "ratio_median_submission_to_floor": round(sub["median_ms"] / fl["median_ms"], 2) if sub["n"] else None,
        "cpu": cpu, "no_lost_writes": lost,
        "annotation_write_retries": RETRIES[0], "clients": args.clients, "think_s": args.think,
        "writes_per_client": args.writes, "server_workers": args.workers, "n_scans": N_SCANS,
        "load_average_before": [round(x, 2) for x in load_before],
        "load_average_after": [round(x, 2) for x in os.getloadavg()],
    }
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

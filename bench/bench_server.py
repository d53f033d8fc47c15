"""Server load: annotation writes with 50 concurrent clients, and a submission scored end
to end, on PostgreSQL (issue targets: writes p95 <= 20 ms, submission <= 1 s).

Side by side: the same annotation write done directly in SQL (one UPDATE of the row
with its version check plus one event INSERT, per request, from 50 threads through
psycopg), which is the floor the API adds its overhead to; and the score computed
in-process (paper_scores on the same trajectories), the floor of the submission path.

Runs `refpath serve` (with its LocalCluster of 2 workers) on 127.0.0.1 against a
throwaway database `refpath_bench_<random>` that it drops afterwards. Every loop is
bounded in count.

    .venv/bin/python -m bench.bench_server [--clients 50] [--writes 20] [--submissions 10] [--think 0.5]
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


async def annotation_load(base: str, tokens: list[str], ref_id: int, writes: int, think: float) -> list[float]:
    import httpx

    lat: list[float] = []
    limits = httpx.Limits(max_connections=len(tokens) + 5)
    retries = RETRIES
    async with httpx.AsyncClient(base_url=base, timeout=30, limits=limits) as c:
        ids = []
        for tok in tokens:  # one annotation per supervisor (created outside the timing)
            r = await c.post("/api/datasets/bench/annotations", headers={"Authorization": f"Bearer {tok}"},
                             json={"trajectory_id": ref_id, "ranges": []})
            r.raise_for_status()
            ids.append(r.json()["id"])

        async def client(tok: str, aid: int):
            import random

            version = 1
            rnd = random.Random(aid)
            h = {"Authorization": f"Bearer {tok}"}
            for k in range(writes):
                ranges = [{"first": 1, "last": 100 + k, "label": "valid", "comment": ""},
                          {"first": 200 + k, "last": 300, "label": "invalid", "comment": "bench"}]
                t0 = time.perf_counter()
                try:
                    r = await c.put(f"/api/annotations/{aid}", headers=h, json={"version": version, "ranges": ranges})
                except (httpx.ReadError, httpx.RemoteProtocolError):  # a connection the server closed: once more
                    retries[0] += 1
                    r = await c.put(f"/api/annotations/{aid}", headers=h, json={"version": version, "ranges": ranges})
                lat.append(time.perf_counter() - t0)
                r.raise_for_status()
                version = r.json()["version"]
                if think:  # a person's pace: the UI saves after each marking
                    await asyncio.sleep(think * rnd.uniform(0.5, 1.5))

        await asyncio.gather(*(client(t, a) for t, a in zip(tokens, ids)))
    return lat


def sql_floor(url: str, n_clients: int, writes: int) -> list[float]:
    """The same write straight in SQL: conditional UPDATE + event INSERT, one transaction each."""
    import psycopg

    conninfo = url.replace("postgresql+psycopg://", "postgresql://")
    with psycopg.connect(conninfo, autocommit=True) as c:
        c.execute("CREATE TABLE bench_ann (id serial primary key, version int not null, ranges json not null)")
        c.execute("CREATE TABLE bench_ev (id serial primary key, ann int not null, seq int not null, payload json,"
                  " unique (ann, seq))")
        for _ in range(n_clients):
            c.execute("INSERT INTO bench_ann (version, ranges) VALUES (1, '[]')")
    lat: list[float] = []
    lock = threading.Lock()

    def worker(aid: int):
        with psycopg.connect(conninfo) as c:
            v = 1
            for k in range(writes):
                ranges = json.dumps([{"first": 1, "last": 100 + k, "label": "valid", "comment": ""}])
                t0 = time.perf_counter()
                with c.transaction():
                    cur = c.execute("UPDATE bench_ann SET version = version + 1, ranges = %s WHERE id = %s AND "
                                    "version = %s", (ranges, aid, v))
                    assert cur.rowcount == 1
                    c.execute("INSERT INTO bench_ev (ann, seq, payload) VALUES (%s, %s, %s)", (aid, v + 1, ranges))
                dt = time.perf_counter() - t0
                v += 1
                with lock:
                    lat.append(dt)

    threads = [threading.Thread(target=worker, args=(i + 1,)) for i in range(n_clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return lat


def submissions(base: str, token: str, ds, n: int) -> tuple[list[float], list[float]]:
    import httpx

    from backend.algorithms.metrics import paper_scores
    from backend.algorithms.ranges import mask_from_ranges
    from backend.algorithms.trajectory import Trajectory
    from backend.formats.trajectories import read_trajectory, write_trajectory

    rng = np.random.default_rng(0)
    h = {"Authorization": f"Bearer {token}", "Content-Type": "application/octet-stream"}
    e2e, floor = [], []
    mask = mask_from_ranges([(1, 197), (242, 924)], N_SCANS)
    with tempfile.TemporaryDirectory() as tmp, httpx.Client(base_url=base, timeout=60) as c:
        for i in range(n):
            poses = ds.truth.poses.copy()
            poses[:, :2] += np.cumsum(rng.normal(0, 0.05, (N_SCANS, 2)), axis=0)
            path = write_trajectory(Trajectory(ds.truth.timestamps, poses), Path(tmp) / f"run{i}.tum", fmt="tum")
            data = path.read_bytes()
            t0 = time.perf_counter()
            r = c.post("/api/datasets/bench/submissions", headers=h, content=data,
                       params={"method": f"m{i}", "filename": path.name})
            r.raise_for_status()
            sid = r.json()["id"]
            for _ in range(6000):  # at most 60 s
                s = c.get(f"/api/submissions/{sid}", headers=h).json()
                if s["status"] in ("scored", "failed"):
                    break
                time.sleep(0.01)
            e2e.append(time.perf_counter() - t0)
            assert s["status"] == "scored", s
            t0 = time.perf_counter()
            paper_scores(ds.truth, read_trajectory(path, "tum"), valid_mask=mask, by="time")
            floor.append(time.perf_counter() - t0)
    return e2e, floor


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--writes", type=int, default=20, help="annotation writes per client")
    ap.add_argument("--submissions", type=int, default=10)
    ap.add_argument("--think", type=float, default=0.5,
                    help="seconds each client waits between its writes (0: closed loop, saturation)")
    args = ap.parse_args()

    import sqlalchemy as sa
    from sqlalchemy.engine import make_url

    name = f"refpath_bench_{uuid.uuid4().hex[:10]}"
    admin = sa.create_engine(PG, isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.execute(sa.text(f'CREATE DATABASE "{name}"'))
    url = make_url(PG).set(database=name).render_as_string(hide_password=False)
    proc = None
    try:
        with tempfile.TemporaryDirectory(prefix="refpath-bench-") as tmp:
            data_dir = Path(tmp)
            tokens, sub_token, ref_id, ds = setup(url, data_dir, args.clients)
            port = free_port()
            env = {**os.environ, "REFPATH_DATABASE_URL": url, "REFPATH_DATA_DIR": str(data_dir)}
            proc = subprocess.Popen([str(Path(sys.executable).parent / "refpath"), "serve", "--port", str(port),
                                     "--log-level", "warning"], env=env)
            base = f"http://127.0.0.1:{port}"
            import httpx

            for _ in range(600):  # at most 120 s for the server and its cluster
                try:
                    if httpx.get(f"{base}/api/health", timeout=2).json()["scheduler"]["ok"]:
                        break
                except (httpx.TransportError, KeyError, ValueError):
                    pass
                time.sleep(0.2)
            api = summary(asyncio.run(annotation_load(base, tokens, ref_id, args.writes, args.think)))
            sql = summary(sql_floor(url, args.clients, args.writes))
            e2e, floor = submissions(base, sub_token, ds, args.submissions)
            sub = summary(e2e)
            fl = summary(floor)
    finally:
        if proc is not None:
            proc.terminate()
            proc.wait(30)
        with admin.connect() as c:
            c.execute(sa.text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()
    out = {
        "annotation_write_api": api, "annotation_write_sql_floor": sql,
        "ratio_p95_api_to_sql": round(api["p95_ms"] / sql["p95_ms"], 2),
        "submission_end_to_end": sub, "score_in_process_floor": fl,
        "ratio_median_submission_to_floor": round(sub["median_ms"] / fl["median_ms"], 2),
        "annotation_write_retries": RETRIES[0], "clients": args.clients, "think_s": args.think, "writes_per_client": args.writes, "n_scans": N_SCANS,
    }
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

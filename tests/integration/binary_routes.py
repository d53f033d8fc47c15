"""Every binary (`.bin`) URL the API offers for a dataset, found the way a client finds
them (manifest, trajectory and artifact listings, the leaderboard), a demo-like dataset
to find them on, a running `refpath serve`, and a load of concurrent GETs over them."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path


def binary_route_templates(openapi: dict) -> set[str]:
    """Path templates of every GET route that answers raw array bytes."""
    out = set()
    for path, ops in openapi["paths"].items():
        get = ops.get("get")
        if get and (path.endswith(".bin") or "application/octet-stream" in
                    get.get("responses", {}).get("200", {}).get("content", {})):
            out.add(path)
    return out


def binary_urls(get, dataset: str) -> list[tuple[str, str]]:
    """(route template, URL) of every binary array of `dataset` the caller can see.
    `get(url)` returns a response (httpx or the TestClient)."""

    def ok(url):
        r = get(url)
        assert r.status_code == 200, (url, r.status_code, r.text[:300])
        return r.json()

    out = []
    ds = ok(f"/api/datasets/{dataset}")
    sensors = set(ds["manifest"].get("sensors", []))
    if "map" in sensors:
        out.append(("/api/datasets/{name}/map.bin", f"/api/datasets/{dataset}/map.bin"))
    for stream in ("odometry", "odometry_gyro", "truth"):
        if stream in sensors:
            out.append(("/api/datasets/{name}/{stream}.bin", f"/api/datasets/{dataset}/{stream}.bin"))
    if "scans" in sensors:
        out += [("/api/datasets/{name}/scans/{number}.bin", f"/api/datasets/{dataset}/scans/{n}.bin")
                for n in range(1, ds["n_scans"] + 1)]
    for t in ok(f"/api/datasets/{dataset}/trajectories"):
        out.append(("/api/trajectories/{traj_id}/poses.bin", f"/api/trajectories/{t['id']}/poses.bin"))
        for a in ok(f"/api/trajectories/{t['id']}/arrays")["arrays"]:
            base = f"/api/trajectories/{t['id']}/arrays/{a}.bin"
            out += [("/api/trajectories/{traj_id}/arrays/{array}.bin", base),
                    ("/api/trajectories/{traj_id}/arrays/{array}.bin", base + "?dtype=float32")]
    for art in ok(f"/api/datasets/{dataset}/artifacts"):
        names = set(art["arrays"])
        for a in art["arrays"]:
            url = f"/api/datasets/{dataset}/artifacts/{art['kind']}/{art['run_id']}/{a}.bin"
            out.append(("/api/datasets/{name}/artifacts/{kind}/{run_id}/{array}.bin", url))
            if {f"{a}_offsets", f"{a.rstrip('s')}_offsets", f"{a.removesuffix('s')}_offsets"} & names:
                out.append(("/api/datasets/{name}/artifacts/{kind}/{run_id}/{array}.bin", url + "?scan=1"))
    board = ok(f"/api/datasets/{dataset}/leaderboard?include_runs=true")
    out += [("/api/scores/{score_id}/errors.bin", f"/api/scores/{r['score_id']}/errors.bin") for r in board["rows"]]
    return out


# --- a demo-like dataset: the rows and artifacts `refpath demo` makes, on a small loop ------

def write_demo_like(settings, name: str = "campus-demo", n: int = 24) -> dict:
    """A dataset like the demo's after its pipelines: the dataset's own truth listed as a
    trajectory, an MCL reference with its particles, virtual scans and signals, a baseline,
    a SLAM run with its history, a map-ICP run and a score with its per-scan errors.
    Returns {"dataset", "n", "trajectory_ids", "score_id"}."""
    import numpy as np
    from server_fixtures import write_small_dataset

    from backend.algorithms.trajectory import Trajectory
    from backend.db import create_engine, session_scope
    from backend.db.models import Score
    from backend.jobs.kinds import METRIC_VERSION
    from backend.jobs.results import dataset_row, register_dataset_parts, save_trajectory
    from backend.store import Store

    ds = write_small_dataset(settings, name, n)
    store = Store(settings.datasets_dir)
    rng = np.random.default_rng(3)
    t, truth = ds.truth.timestamps, ds.truth.poses
    idx = np.arange(n)

    def noisy(scale):
        return Trajectory(t, truth + rng.normal(0, scale, truth.shape) * [1, 1, 0, 0, 0, 0.01], indices=idx)

    k = rng.integers(5, 15, n)  # particles per scan
    v = rng.integers(10, 40, n)  # virtual scan points per scan
    mcl_arrays = {
        "particles": rng.normal(size=(int(k.sum()), 3)), "weights": rng.random(int(k.sum())),
        "particle_offsets": np.concatenate([[0], np.cumsum(k)]).astype(np.int64),
        "virtual_scans": rng.normal(size=(int(v.sum()), 2)).astype(np.float32),
        "virtual_scan_offsets": np.concatenate([[0], np.cumsum(v)]).astype(np.int64),
        "ess": rng.random(n), "covariances": np.tile(np.eye(3), (n, 1, 1)) * 0.01,
        "n_particles": k.astype(np.int64), "bad_any": rng.random(n) < 0.2,
        "signal_ess_ratio": rng.random(n), "signal_n_modes": rng.integers(1, 3, n).astype(np.int64)}
    slam_arrays = {"edges": np.stack([idx[:-1], idx[1:]], 1).astype(np.int64), "icp_converged": np.ones(n - 1, bool),
                   "icp_rmse": rng.random(n - 1), "history_poses": np.tile(truth[:3], (2, 1)),
                   "history_scan": np.arange(6, dtype=np.int64), "timing_total": np.array(1.5)}
    eng = create_engine(settings.effective_database_url)
    try:
        with session_scope(eng) as db:
            row = dataset_row(db, store, name)
            ids = register_dataset_parts(db, store, row)  # the truth, as `sync` lists it
            ids.append(save_trajectory(db, store, row, "reference", "mcl", "mcl-demo", noisy(0.05), mcl_arrays,
                                       {"method": "mcl"}).id)
            ids.append(save_trajectory(db, store, row, "baseline", "odometry", "odometry-demo",
                                       Trajectory(t, ds.odometry.poses, indices=idx)).id)
            slam = save_trajectory(db, store, row, "slam", "pairwise-icp", "pairwise-icp-demo", noisy(0.2),
                                   slam_arrays, {"strategy": "pairwise-icp"})
            ids.append(slam.id)
            store.write_artifact(name, "map-icp", "map-icp-demo", {
                "map_poses": noisy(0.02).poses, "map_rmse": rng.random(n), "map_covered": rng.random(n) < 0.9,
                "scan_index": idx.astype(np.int64)}, {"variants": ["map"]})
            score = Score(trajectory_id=slam.id, metric_version=METRIC_VERSION, scores={"rms_pos": 0.2, "n": n})
            db.add(score)
            db.flush()
            e = rng.random(n)
            store.write_artifact(name, "scores", f"score-{score.id}", {
                "e_pos": e, "e_yaw": e / 10, "ref_index": idx.astype(np.int64), "est_index": idx.astype(np.int64),
                "valid": np.ones(n, bool), "alignment_matrix": np.eye(3)}, {"score_id": score.id})
            score.artifact_path = f"scores/score-{score.id}"
            return {"dataset": name, "n": n, "trajectory_ids": ids, "score_id": score.id}
    finally:
        eng.dispose()


# --- a real server ---------------------------------------------------------------------------

def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(settings, workers: int = 1, extra_env: dict | None = None) -> tuple[subprocess.Popen, str]:
    """`refpath serve --no-jobs` on the settings' data dir and database; (process, base URL)."""
    import httpx

    port = free_port()
    env = {**os.environ, "REFPATH_DATA_DIR": str(settings.data_dir),
           "REFPATH_DATABASE_URL": settings.effective_database_url, **(extra_env or {})}
    refpath = Path(sys.executable).parent / "refpath"
    proc = subprocess.Popen([str(refpath), "serve", "--port", str(port), "--no-jobs", "--workers", str(workers),
                             "--log-level", "warning"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    base = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 240  # a loaded test machine starts it slowly
    while True:
        try:
            if httpx.get(f"{base}/api/health", timeout=2).status_code == 200:
                return proc, base
        except httpx.TransportError:
            pass
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.terminate()
            raise AssertionError(f"serve did not come up: {proc.communicate(timeout=30)[1].decode()[-3000:]}")
        time.sleep(0.3)


def stop_server(proc: subprocess.Popen) -> str:
    """Stop it; returns the tail of its stderr (its log)."""
    proc.terminate()
    try:
        _, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate(timeout=30)
    return err.decode(errors="replace")[-20000:]


# --- the load --------------------------------------------------------------------------------

def hammer(base: str, token: str, urls: list[str], threads: int, rounds: int) -> dict:
    """GET every URL `rounds` times from `threads` threads (each with its own connection
    pool), in a different order per thread. {"status": Counter, "failures": [(url, status, body)]}."""
    import random

    import httpx

    statuses: Counter = Counter()
    failures: list = []
    lock = threading.Lock()

    def work(seed: int) -> None:
        order = [u for _ in range(rounds) for u in urls]
        random.Random(seed).shuffle(order)
        with httpx.Client(base_url=base, headers={"Authorization": f"Bearer {token}"}, timeout=60) as c:
            for u in order:
                try:
                    r = c.get(u)
                    code, body = r.status_code, r.content[:300] if r.status_code >= 400 else b""
                except httpx.TransportError as e:  # a dropped connection is a failure as well
                    code, body = 0, repr(e).encode()
                with lock:
                    statuses[code] += 1
                    if code >= 500 or code == 0:
                        failures.append((u, code, body.decode(errors="replace")))

    pool = [threading.Thread(target=work, args=(os.getpid() * 1000 + i,)) for i in range(threads)]
    for th in pool:
        th.start()
    for th in pool:
        th.join()
    return {"status": statuses, "failures": failures}

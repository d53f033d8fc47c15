"""The dataset store side by side with plain numpy `np.savez` (one .npz file, the obvious
peer) and pickle: write, open with full validation, and read 10 random scans.

    .venv/bin/python -m bench.bench_store [--scans 300] [--points 40000] [--repeat 3]

Prints medians and ratios; docs/benchmarks-store.md records a run.
"""

from __future__ import annotations

import argparse
import os
import pickle
import shutil
import statistics
import tempfile
import time

import numpy as np

from backend.algorithms.trajectory import Trajectory
from backend.dataset import Dataset, Manifest, Scans
from backend.store import Store


def make(n_scans: int, n_points: int) -> Dataset:
    rng = np.random.default_rng(0)
    pts = rng.normal(scale=30, size=(n_scans * n_points, 3)).astype(np.float32)
    offsets = np.arange(n_scans + 1, dtype=np.int64) * n_points
    classes = rng.integers(0, 4, len(pts)).astype(np.uint8)
    t = np.arange(n_scans, dtype=np.float64)
    return Dataset(Manifest("bench", n_scans), t, Scans(pts, offsets, classes),
                   odometry=Trajectory(t, rng.normal(size=(n_scans, 6))),
                   truth=Trajectory(t, rng.normal(size=(n_scans, 6))))


def timed(fn, repeat: int) -> float:
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scans", type=int, default=300)
    ap.add_argument("--points", type=int, default=40000)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    ds = make(a.scans, a.points)
    mb = ds.scans.points.nbytes / 1e6
    tmp = tempfile.mkdtemp(prefix="bench-store-")
    store = Store(os.path.join(tmp, "store"))
    npz = os.path.join(tmp, "peer.npz")
    pkl = os.path.join(tmp, "peer.pkl")
    pick = np.random.default_rng(1).integers(0, a.scans, 10)

    def store_write():
        store.write_dataset(ds, overwrite=True)

    def npz_write():
        np.savez(npz, points=ds.scans.points, offsets=ds.scans.offsets, classes=ds.scans.classes,
                 t=ds.scan_timestamps, odo=ds.odometry.poses, truth=ds.truth.poses)

    def pkl_write():
        with open(pkl, "wb") as f:
            pickle.dump(ds, f, protocol=pickle.HIGHEST_PROTOCOL)

    def store_read():  # full validation: shapes, dtypes, finiteness of every array
        d = store.read_dataset("bench")
        return [np.asarray(d.scans[i]).sum() for i in pick]

    def store_read_parts():  # what MCL/scoring need first: truth + odometry, no points opened
        d = store.read_dataset("bench", parts=["truth", "odometry"])
        return d.truth.poses.sum()

    def npz_read():  # npz: every access to 'points' decompresses/reads the whole member
        z = np.load(npz)
        pts, off = z["points"], z["offsets"]
        ok = np.isfinite(pts).all()
        return ok, [pts[off[i]:off[i + 1]].sum() for i in pick]

    def pkl_read():
        with open(pkl, "rb") as f:
            d = pickle.load(f)
        return [d.scans[i].sum() for i in pick]

    rows = []
    for label, w, r in (("store", store_write, store_read), ("np.savez", npz_write, npz_read),
                        ("pickle", pkl_write, pkl_read)):
        tw = timed(w, a.repeat)
        tr = timed(r, a.repeat)
        rows.append((label, tw, tr))
    tparts = timed(store_read_parts, a.repeat)
    shutil.rmtree(tmp, ignore_errors=True)
    print(f"{a.scans} scans x {a.points} points = {mb:.0f} MB of float32 points, median of {a.repeat}")
    print(f"{'':10s} {'write s':>9s} {'open+validate+10 scans s':>26s}")
    base_w, base_r = rows[1][1], rows[1][2]
    for label, tw, tr in rows:
        print(f"{label:10s} {tw:9.3f} {tr:26.3f}   (write x{tw / base_w:.2f}, read x{tr / base_r:.2f} of np.savez)")
    print(f"store read_dataset(parts=['truth','odometry']): {tparts * 1e3:.1f} ms")


if __name__ == "__main__":
    main()

"""SLAM strategies on the real 2D laser logs (Radish Intel, ACES) scored with the relation
metric of Kümmerle et al. 2009 against their published table.

    .venv/bin/python -m bench.bench_slam_radish [--logs intel aces] [--strategies ...] [--scans N]

Each FLASER record is one scan (points z = 0, the record's timestamp), started from the
log's odometry. Prints a markdown table (mean translational / rotational relation error).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from backend.algorithms import metrics, slam
from backend.algorithms.trajectory import Trajectory
from backend.formats.carmen import carmen_to_dataset, read_carmen, read_relations

DATA = Path(os.environ.get("REFPATH_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
# Kümmerle et al. 2009, Table I (mean translational error, m): scan matching, RBPF, graph mapping.
PUBLISHED = {"intel": {"scan matching": 0.220, "RBPF": 0.070, "graph mapping": 0.031},
             "aces": {"scan matching": 0.173, "RBPF": 0.060, "graph mapping": 0.044}}


def load(log: str):
    clf = read_carmen(DATA / "radish" / f"{log}.clf.bz2")
    ds = carmen_to_dataset(clf, log, kinds=("FLASER",))
    rel = read_relations(DATA / "radish" / f"{log}.relations")
    return ds, rel


def odometry_at_scans(ds) -> np.ndarray:
    return ds.odometry.at_times(ds.scan_timestamps)


def run(log: str, strategies, n_scans=None, **overrides):
    ds, rel = load(log)
    n = ds.manifest.n_scans if n_scans is None else min(n_scans, ds.manifest.n_scans)
    scans = [np.asarray(ds.scans[i], dtype=np.float64) for i in range(n)]
    init = odometry_at_scans(ds)[:n]
    rows = []
    odo = Trajectory(ds.scan_timestamps[:n], init, name="odometry")
    rows.append(("odometry", metrics.relation_errors(odo, rel), 0.0, None))
    for s in strategies:
        cfg = slam.SlamConfig.for_scan_kind("2d", **overrides)
        t0 = time.perf_counter()
        res = slam.run_strategy(scans, init, s, cfg)
        dt = time.perf_counter() - t0
        tr = Trajectory(ds.scan_timestamps[:n], res.poses, name=s)
        rows.append((s, metrics.relation_errors(tr, rel), dt, res))
    return ds, rows


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--logs", nargs="+", default=["intel", "aces"])
    ap.add_argument("--strategies", nargs="+", default=["pairwise-icp", "metascan-icp", "pairwise-lum"])
    ap.add_argument("--scans", type=int, default=None)
    ap.add_argument("--set", nargs="*", default=[], help="config overrides key=value (python literal)")
    ap.add_argument("--json", default=None, help="also write the figures to this JSON file")
    a = ap.parse_args(argv)
    overrides = {k: eval(v) for k, v in (kv.split("=", 1) for kv in a.set)}  # noqa: S307 - bench-only CLI
    out = {}
    print("| log | method | n relations | trans. mean [m] | trans. std | rot. mean [deg] | seconds | published |")
    print("|---|---|---|---|---|---|---|---|")
    for log in a.logs:
        ds, rows = run(log, a.strategies, a.scans, **overrides)
        pub = ", ".join(f"{k} {v:.3f}" for k, v in PUBLISHED[log].items())
        for name, e, dt, res in rows:
            extra = ""
            if res is not None and res.relaxations:
                extra = f" ({len(res.relaxations)} relaxations, {len(res.edges)} edges)"
            print(f"| {log} | {name}{extra} | {e['n']} | {e['trans_mean']:.4f} | {e['trans_std']:.4f} | "
                  f"{e['rot_mean_deg']:.3f} | {dt:.1f} | {pub} |", flush=True)
            out.setdefault(log, {})[name] = {"n": e["n"], "trans_mean": e["trans_mean"], "trans_std": e["trans_std"],
                                             "rot_mean_deg": e["rot_mean_deg"], "seconds": dt}
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

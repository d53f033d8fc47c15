"""SLAM strategies on the real 2D laser logs (Radish Intel, ACES) scored with the relation
metric of Kümmerle et al. 2009 against their published table.

    .venv/bin/python -m bench.bench_slam_radish [--logs intel aces] [--strategies ...] [--scans N]

Each FLASER record is one scan (points z = 0, the record's timestamp), started from the
log's odometry. Prints a markdown table (mean translational / rotational relation error, wall
and CPU seconds per strategy, the data's duration over the wall time = times real time) and the
process's peak memory (resident set).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np

from backend.algorithms import metrics, slam
from backend.algorithms.trajectory import Trajectory
from backend.formats.carmen import read_relations
from backend.importers import import_carmen

DATA = Path(os.environ.get("REFPATH_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
# Kümmerle et al. 2009, Table I (mean translational error, m): scan matching, RBPF, graph mapping.
PUBLISHED = {"intel": {"scan matching": 0.220, "RBPF": 0.070, "graph mapping": 0.031},
             "aces": {"scan matching": 0.173, "RBPF": 0.060, "graph mapping": 0.044}}


def load(log: str):
    ds, rel, _ = load_log(log)
    return ds, rel


def load_log(log: str):
    """The dataset as `refpath import carmen` makes it (scans in timestamp order, the log's
    no-echo readings dropped), the relations, and per dataset scan its position in the log
    file and the odometry embedded in its FLASER record (6D).

    Intel has 631 FLASER records stamped earlier than the record before them (ACES none); their
    content (and their embedded odometry, and the reference relations) belong to the file
    position, i.e. the timestamp order interleaves scans taken at other headings."""
    ds = import_carmen(DATA / "radish" / f"{log}.clf.bz2", log)
    rel = read_relations(DATA / "radish" / f"{log}.relations")
    rec = ds.scan_odometry  # recording order; indices name the dataset scans
    order = np.argsort(rec.indices, kind="stable")  # dataset scan d = recorded scan order[d]
    return ds, rel, {"file_pos": order, "embedded_odometry": rec.poses[order]}


def odometry_at_scans(ds) -> np.ndarray:
    from backend.algorithms.baselines import stream_at_scans

    return stream_at_scans(ds.odometry, ds.scan_timestamps, "odometry").poses


def select_scans(odo: np.ndarray, min_move: float, min_turn: float) -> np.ndarray:
    """Indices of the scans after which the odometry moved min_move (m) or turned min_turn (rad):
    a robot standing or creeping adds nothing but time. The relation metric interpolates
    the poses at the skipped scans' timestamps."""
    keep = [0]
    for i in range(1, len(odo)):
        a, b = odo[keep[-1]], odo[i]
        if np.hypot(*(b[:2] - a[:2])) >= min_move or abs(np.angle(np.exp(1j * (b[5] - a[5])))) >= min_turn:
            keep.append(i)
    return np.array(keep)


def attach_skipped(poses_sel: np.ndarray, sel: np.ndarray, odo: np.ndarray) -> np.ndarray:
    """Poses of all scans: a skipped scan is its last selected scan moved by the odometry since."""
    from backend.algorithms import geometry as g

    O = g.pose_to_matrix(odo)
    P = g.pose_to_matrix(poses_sel)
    last = np.searchsorted(sel, np.arange(len(odo)), side="right") - 1
    out = P[last] @ np.linalg.solve(O[sel[last]], O)
    return g.matrix_to_pose(out)


SEL_TURN = np.radians(5.0)


def run(log: str, strategies, n_scans=None, sel_move=0.0, sel_turn=SEL_TURN, order="file",
        odometry="embedded", **overrides):
    """order: process the scans in timestamp ("time") or log-file ("file") order; odometry: the
    ODOM stream interpolated at the scan stamps ("stream") or the FLASER records' own ("embedded").
    Poses are scored at the scans' timestamps either way."""
    ds, rel, extra = load_log(log)
    n = ds.manifest.n_scans if n_scans is None else min(n_scans, ds.manifest.n_scans)
    seq = np.argsort(extra["file_pos"], kind="stable") if order == "file" else np.arange(ds.manifest.n_scans)
    seq = seq[:n]  # dataset scans in processing order
    odo_ds = odometry_at_scans(ds) if odometry == "stream" else extra["embedded_odometry"]
    init_all = odo_ds[seq]
    back = np.argsort(seq, kind="stable")  # processing positions in time order
    t_all = ds.scan_timestamps[seq][back]
    sel = select_scans(init_all, sel_move, sel_turn) if sel_move > 0 else np.arange(n)
    print(f"{log}: {len(sel)} of {n} scans (odometry moved >= {sel_move} m or turned >= "
          f"{np.degrees(sel_turn):.0f} deg)", file=sys.stderr, flush=True)
    scans = [np.asarray(ds.scans[i], dtype=np.float64) for i in seq[sel]]
    init = init_all[sel]
    rows = []
    odo = Trajectory(t_all, init_all[back], name="odometry")
    rows.append(("odometry", metrics.relation_errors(odo, rel), 0.0, None))
    for s in strategies:
        cfg = slam.SlamConfig.for_scan_kind("2d", **overrides)
        t0, c0 = time.perf_counter(), time.process_time()
        res = slam.run_strategy(scans, init, s, cfg, timestamps=ds.scan_timestamps[seq][sel])
        dt = time.perf_counter() - t0
        res.cpu_seconds = time.process_time() - c0  # all threads of the process
        for note in res.notes:
            print(f"{log}, {s}: {note}", file=sys.stderr, flush=True)
        tr = Trajectory(t_all, attach_skipped(res.poses, sel, init_all)[back], name=s)
        rows.append((s, metrics.relation_errors(tr, rel), dt, res))
    return ds, rows


def data_seconds(ds, n_scans=None) -> float:
    """The time the log's first n scans span (s): what "real time" means for the speed."""
    t = np.sort(ds.scan_timestamps)[: n_scans or None]
    return float(t[-1] - t[0]) if len(t) > 1 else 0.0


def peak_mb() -> float:
    """This process's peak resident memory so far (MB; Linux reports kB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--logs", nargs="+", default=["intel", "aces"])
    ap.add_argument("--strategies", nargs="+", default=["pairwise-icp", "metascan-icp", "pairwise-lum"])
    ap.add_argument("--scans", type=int, default=None)
    ap.add_argument("--min-move", type=float, default=0.0, help="scan selection by odometry motion, m (0 = all scans, as `refpath run slam`)")
    ap.add_argument("--min-turn-deg", type=float, default=5.0)
    # File order with the records' own odometry is the physical order (Intel: 631 records are
    # stamped before their predecessor; in stamp order pairwise ICP is 4x worse, benchmarks-slam.md).
    ap.add_argument("--order", choices=("time", "file"), default="file",
                    help="process scans in log-file (default) or timestamp order (Intel: 631 records out of order)")
    ap.add_argument("--odometry", choices=("stream", "embedded"), default="embedded",
                    help="the FLASER records' own odometry (default), or the ODOM stream at the scan stamps")
    ap.add_argument("--set", nargs="*", default=[], help="config overrides key=value (python literal)")
    ap.add_argument("--json", default=None, help="also write the figures to this JSON file")
    a = ap.parse_args(argv)
    overrides = {k: eval(v) for k, v in (kv.split("=", 1) for kv in a.set)}
    out = {}
    print("| log | method | n relations | trans. mean [m] | trans. std | rot. mean [deg] | seconds | CPU s | "
          "× real time | published |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for log in a.logs:
        ds, rows = run(log, a.strategies, a.scans, a.min_move, np.radians(a.min_turn_deg), a.order, a.odometry,
                       **overrides)
        span = data_seconds(ds, a.scans)
        pub = ", ".join(f"{k} {v:.3f}" for k, v in PUBLISHED[log].items())
        for name, e, dt, res in rows:
            extra, cpu, speed = "", "", ""
            if res is not None:
                cpu, speed = f"{res.cpu_seconds:.1f}", f"{span / dt:.1f}" if dt > 0 else ""
                if res.relaxations:
                    local = sum(r.get("free_nodes", r["nodes"]) < r["nodes"] for r in res.relaxations)
                    extra = f" ({len(res.relaxations)} relaxations, {local} local, {len(res.edges)} edges)"
            print(f"| {log} | {name}{extra} | {e['n']} | {e['trans_mean']:.4f} | {e['trans_std']:.4f} | "
                  f"{e['rot_mean_deg']:.3f} | {dt:.1f} | {cpu} | {speed} | {pub} |", flush=True)
            out.setdefault(log, {})[name] = {"n": e["n"], "trans_mean": e["trans_mean"], "trans_std": e["trans_std"],
                                             "rot_mean_deg": e["rot_mean_deg"], "seconds": dt, "data_seconds": span,
                                             "cpu_seconds": getattr(res, "cpu_seconds", 0.0)}
    print(f"peak memory (resident): {peak_mb():.0f} MB", flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

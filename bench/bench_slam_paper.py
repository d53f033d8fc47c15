"""The paper's campus table with the paper's point-to-point ICP beside refpath's 3D defaults,
and whether the last loop is found under the 3D and the 2D loop criterion (issue #5).

    .venv/bin/python -m bench.bench_slam_paper [--dataset /work/sim-data/campus] [--scans N]
        [--variants default paper ...] [--strategies ...] [--save DIR | --load DIR]

Variants (SlamConfig overrides on `SlamConfig.for_scan_kind`): `default` (point-to-plane),
`paper` (point-to-point ICP and point-pair LUM edges, the rest the 3D defaults) and
`paper-v025` (the same with the 0.25 m data voxel of SlamConfig's base defaults).
`--save DIR` keeps every run as DIR/<variant>/<strategy>.npz (+ summary.json), `--load DIR`
prints the table from such a folder without running anything.

The last loop is taken from the truth: the latest run of scans that come within the loop
distance (2D) of a scan at least `loop_min_gap` before them, and the scans they meet. It is
"found" when the pose graph has an edge between those two groups (a margin of `--margin`
scans around the older group). For every strategy the table also gives the estimate's
elevation error between the two passes (estimated minus true z difference of the truth's
nearest pairs) and the smallest estimated 3D / 2D distance between them, at the time the
newer scan was registered when the run's history is saved (else in the final poses).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from backend.algorithms import slam
from backend.store import resolve_dataset

from . import bench_slam_campus as campus

DEFAULT = campus.DEFAULT
VARIANTS = {
    "default": {},
    "paper": {"method": "point"},
    "paper-v025": {"method": "point", "voxel": 0.25},
}
STRATEGIES = ["metascan-icp", "pairwise-icp", "pairwise-lum", "pairwise-lum-2d", "metascan-lum", "metascan-lum-2d"]


# ---------------------------------------------------------------- the last loop in the truth

def truth_loops(xyz: np.ndarray, dist: float, min_gap: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """The truth's loops in scan order: (newer scans, nearest older scan of each) per loop.

    A scan closes a loop when a scan at least min_gap before it is closer than dist in the
    plane; a loop is a run of such scans (runs split where min_gap scans in a row close nothing).
    """
    xy = np.asarray(xyz)[:, :2]
    newer, older = [], []
    for i in range(min_gap, len(xy)):
        d = np.linalg.norm(xy[: i - min_gap + 1] - xy[i], axis=1)
        j = int(np.argmin(d))
        if d[j] < dist:
            newer.append(i)
            older.append(j)
    if not newer:
        return []
    newer, older = np.array(newer), np.array(older)
    cuts = np.flatnonzero(np.diff(newer) >= min_gap) + 1
    return list(zip(np.split(newer, cuts), np.split(older, cuts)))


def last_loop(xyz: np.ndarray, dist: float, min_gap: int) -> tuple[np.ndarray, np.ndarray] | None:
    """(newer scans, nearest older scan of each) of the truth's last loop, or None."""
    loops = truth_loops(xyz, dist, min_gap)
    return loops[-1] if loops else None


def loop_found(edges: np.ndarray, newer: np.ndarray, older: np.ndarray, margin: int,
               truth_xy: np.ndarray | None = None, near: float = np.inf) -> int:
    """Number of graph edges between the newer scans and the older ones (+- margin scans),
    counting only edges whose scans are closer than `near` in the truth when truth_xy is given."""
    if edges is None or len(edges) == 0:
        return 0
    e = np.sort(np.asarray(edges).reshape(-1, 2), axis=1)
    lo, hi = older.min() - margin, older.max() + margin
    ok = np.isin(e[:, 1], newer) & (e[:, 0] >= lo) & (e[:, 0] <= hi)
    if truth_xy is not None:
        ok &= np.linalg.norm(truth_xy[e[:, 1]] - truth_xy[e[:, 0]], axis=1) < near
    return int(ok.sum())


def false_loop_edges(edges: np.ndarray, truth_xy: np.ndarray, min_gap: int, far: float) -> tuple[int, int]:
    """(loop edges, of them between scans at least `far` apart in the truth): loops the drift made up."""
    if edges is None or len(edges) == 0:
        return 0, 0
    e = np.sort(np.asarray(edges).reshape(-1, 2), axis=1)
    e = e[e[:, 1] - e[:, 0] >= min_gap]
    return len(e), int(np.sum(np.linalg.norm(truth_xy[e[:, 1]] - truth_xy[e[:, 0]], axis=1) >= far))


def poses_at_registration(final: np.ndarray, history: dict | None, newer: np.ndarray, older: np.ndarray):
    """Poses of (newer[k], older[k]) when newer[k] was registered: what the loop detector saw.

    history: history_scan / history_step / history_poses of a SlamResult; None = final poses.
    """
    if history is None:
        return final[newer], final[older]
    hs, hst, hp = history["history_scan"], history["history_step"], history["history_poses"]
    a, b = np.empty((len(newer), 6)), np.empty((len(newer), 6))
    for k, (i, j) in enumerate(zip(newer, older)):
        a[k] = hp[np.flatnonzero((hs == i) & (hst <= i))[0]]  # its ICP pose, before any relaxation
        b[k] = hp[np.flatnonzero((hs == j) & (hst < i))[-1]]  # the older scan's latest pose before i
    return a, b


def pass_geometry(truth: np.ndarray, est_new: np.ndarray, est_old: np.ndarray, new: np.ndarray,
                  old: np.ndarray) -> dict:
    """Elevation error between the passes and the estimate's closest 3D / 2D approach."""
    dz_err = (est_new[:, 2] - est_old[:, 2]) - (truth[new, 2] - truth[old, 2])
    d3 = np.linalg.norm(est_new[:, :3] - est_old[:, :3], axis=1)
    d2 = np.linalg.norm(est_new[:, :2] - est_old[:, :2], axis=1)
    t2 = np.linalg.norm(truth[new, :2] - truth[old, :2], axis=1)
    return {"dz_err_min": float(dz_err.min()), "dz_err_max": float(dz_err.max()),
            "dz_err_last": float(dz_err[-1]), "min_d3": float(d3.min()), "min_d2": float(d2.min()),
            "true_min_d2": float(t2.min())}


# ---------------------------------------------------------------- runs

def run_variant(ds, n, variant: str, strategies, save: Path | None) -> dict:
    """Every strategy of one variant through bench_slam_campus (it prints its own table)."""
    over = [f"{k}={v!r}" for k, v in VARIANTS[variant].items()]
    argv = ["--dataset", str(ds), "--strategies", *strategies, "--history"]
    if n is not None:
        argv += ["--scans", str(n)]
    if over:
        argv += ["--set", *over]
    if save is not None:
        argv += ["--save", str(save / variant)]
    print(f"## variant {variant}: {VARIANTS[variant] or 'the 3D defaults'}", flush=True)
    return campus.main(argv, return_runs=True)


def load_variant(folder: Path) -> dict:
    summary = json.loads((folder / "summary.json").read_text())
    runs = {}
    for s, sc in summary.items():
        f = folder / f"{s}.npz"
        if not f.exists():
            continue
        z = np.load(f)
        hist = ({k: z[k] for k in ("history_scan", "history_step", "history_poses")}
                if "history_poses" in z.files else None)
        runs[s] = {"scores": sc, "poses": z["poses"], "edges": z["edges"] if "edges" in z.files else None,
                   "history": hist}
    return runs


def _is_lum(s: str) -> bool:
    return s.endswith(("lum", "lum-2d"))


def row(variant: str, s: str, r: dict, truth: np.ndarray, loops: list, margin: int, cfg) -> str:
    """sigma, e_max, sigma_theta, e_theta_max, relaxations, truth loops closed, the last loop's geometry.

    A truth loop counts as closed by an edge between its passes whose scans are within twice
    the loop distance in the truth (the drifted estimate also makes edges to the wrong part of
    a pass); loop edges between scans farther apart than that are counted as false.
    """
    sc = r["scores"]
    cells = [variant, s, f"{sc['rms_pos']:.2f}", f"{sc['max_pos']:.2f}", f"{sc['rms_yaw_deg']:.2f}",
             f"{sc['max_yaw_deg']:.2f}"]
    rel = sc.get("relaxed_at", [])
    cells.append(", ".join(map(str, rel[:16])) + (" ..." if len(rel) > 16 else "") if _is_lum(s) else "")
    if not loops:
        return "| " + " | ".join(cells + ["", "", "no loop in truth", "", ""]) + " |"
    xy, near = truth[:, :2], 2 * cfg.loop_dist
    if _is_lum(s):
        found = [loop_found(r["edges"], new, old, margin, xy, near) for new, old in loops]
        cells.append(" ".join(str(k + 1) for k, f in enumerate(found) if f) or "none")
        n_loop, n_false = false_loop_edges(r["edges"], xy, cfg.loop_min_gap, near)
        cells.append(f"{n_false} of {n_loop}")
        k_all = loop_found(r["edges"], *loops[-1], margin)
        cells.append(f"yes ({found[-1]} of {k_all} edges)" if found[-1] else f"no ({k_all} edges)")
    else:
        cells += ["-", "-", "-"]
    new, old = loops[-1]
    g = pass_geometry(truth, *poses_at_registration(r["poses"], r["history"], new, old), new, old)
    cells.append(f"{g['dz_err_min']:+.2f} .. {g['dz_err_max']:+.2f}")
    cells.append(f"{g['min_d3']:.2f} / {g['min_d2']:.2f}")
    return "| " + " | ".join(cells) + " |"


def loop_row(variant: str, s: str, r: dict, truth: np.ndarray, loops: list) -> str:
    """Per truth loop: the estimate's closest 3D / 2D approach and elevation error between its passes."""
    cells = [variant, s]
    for new, old in loops:
        g = pass_geometry(truth, *poses_at_registration(r["poses"], r["history"], new, old), new, old)
        cells.append(f"{g['min_d3']:.1f} / {g['min_d2']:.1f} ({g['dz_err_min']:+.1f}..{g['dz_err_max']:+.1f})")
    return "| " + " | ".join(cells) + " |"


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", default=DEFAULT)
    ap.add_argument("--scans", type=int, default=None)
    ap.add_argument("--variants", nargs="+", default=["default", "paper"], choices=sorted(VARIANTS))
    ap.add_argument("--strategies", nargs="+", default=STRATEGIES)
    ap.add_argument("--margin", type=int, default=10, help="scans around a loop's older pass")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--save", default=None, help="folder: DIR/<variant>/<strategy>.npz")
    g.add_argument("--load", default=None, help="print the table from a --save folder, run nothing")
    a = ap.parse_args(argv)
    store, name = resolve_dataset(a.dataset)
    ds = store.read_dataset(name)
    n = ds.manifest.n_scans if a.scans is None else min(a.scans, ds.manifest.n_scans)
    truth = ds.truth.poses[:n]
    cfg = slam.SlamConfig.for_scan_kind(ds.manifest.scan_kind)
    loops = truth_loops(truth[:, :3], cfg.loop_dist, cfg.loop_min_gap)
    results = {}
    for v in a.variants:
        if a.load:
            results[v] = load_variant(Path(a.load) / v)
        else:
            results[v] = run_variant(a.dataset, a.scans, v, a.strategies, Path(a.save) if a.save else None)
    print(f"\nloops in the truth ({cfg.loop_dist} m in the plane, >= {cfg.loop_min_gap} scans back):")
    for k, (new, old) in enumerate(loops):
        dz = truth[new, 2] - truth[old, 2]
        print(f"  {k + 1}: scans {new.min()}-{new.max()} meet {old.min()}-{old.max()}, closest "
              f"{np.linalg.norm(truth[new, :2] - truth[old, :2], axis=1).min():.2f} m, true dz {dz.min():+.2f}..{dz.max():+.2f} m")
    print("\n| variant | strategy | sigma [m] | e_max [m] | sigma_theta [deg] | e_theta_max [deg] | relaxed at scan "
          "| truth loops closed | false loop edges | last loop found (edges true) | last loop: dz error [m] "
          "| last loop: closest est. 3D / 2D [m] |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for v, runs in results.items():
        for s in a.strategies:
            if s in runs:
                print(row(v, s, runs[s], truth, loops, a.margin, cfg), flush=True)
    print("\nPer truth loop, when its newer scans were registered: closest estimated 3D / 2D distance "
          "between the passes [m] (elevation error between them, m); the loop criterion is < "
          f"{cfg.loop_dist} m\n")
    print("| variant | strategy | " + " | ".join(f"loop {k + 1}" for k in range(len(loops))) + " |")
    print("|---|---|" + "---|" * len(loops))
    for v, runs in results.items():
        for s in a.strategies:
            if s in runs:
                print(loop_row(v, s, runs[s], truth, loops))
    return 0


if __name__ == "__main__":
    sys.exit(main())

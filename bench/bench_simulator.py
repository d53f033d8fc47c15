"""Simulator benchmark: calibration against the paper's baselines, and simulation speed.

    .venv/bin/python -m bench.bench_simulator --calibration [--seeds 0 1 2 3 4]
    .venv/bin/python -m bench.bench_simulator --speed [--repeat 3]
    .venv/bin/python -m bench.bench_simulator            # both, and writes docs/benchmarks-simulator.md

Calibration: the campus run's Odometry, OdometryGyro and GPS baselines scored against the
exact truth with the paper's metric (backend.algorithms.metrics.paper_scores: 2D position
error after moving the path into the map frame by the start pose, RMS and maximum; yaw
error RMS and maximum; all 924 scans; GPS is already in the map frame, so not aligned),
side by side with the paper's Table (real data). Scans are not simulated for this (the
sensor streams do not depend on them), so it takes seconds per seed.

Speed: wall-clock time of `simulate('campus-mini')` (median of --repeat runs) and of
`simulate('campus')` (one run), with the process CPU time beside it because this
machine is shared; the ray throughput of Open3D's RaycastingScene on the campus world
is measured with all threads and with one thread (its own peer: the same scene
single-threaded).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "benchmarks-simulator.md"

PAPER = {  # Wulf et al. 2008, Table I (real data): sigma [m], e_max [m], sigma_theta [deg], e_theta_max [deg]
    "odometry": (55.1, 261.2, 77.2, 256.6),
    "odometry-gyro": (64.7, 250.1, 15.1, 56.7),
    "gps": (5.8, 95.1, 27.3, 171.0),
}


def calibration(seeds=(0,)) -> dict:
    from backend.algorithms import baselines, metrics
    from backend.hardware.simulate import simulate

    out = {}
    for seed in seeds:
        ds = simulate("campus", seed=seed, with_scans=False)
        rows = {}
        for name in ("odometry", "odometry-gyro", "gps"):
            est = baselines.baseline(ds, name)
            sc = metrics.paper_scores(ds.truth, est, align_method="none" if name == "gps" else "start")
            rows[name] = (sc["rms_pos"], sc["max_pos"], sc["rms_yaw_deg"], sc["max_yaw_deg"])
        g = ds.gps
        rows["_gps_fix_rate"] = float(np.mean(g.quality > 0))
        # GPS error by the distance to the nearest mapped wall: worst near buildings.
        sc = metrics.paper_scores(ds.truth, baselines.baseline(ds, "gps"), align_method="none")
        d_wall = _wall_distance(ds.map.segments, ds.truth.poses[:, :2])
        for label, sel in (("near", d_wall < 12.0), ("far", d_wall > 20.0)):
            e = sc["e_pos"][sel]
            rows[f"_gps_{label}"] = (float(np.sqrt(np.mean(e ** 2))) if e.size else float("nan"),
                                     float(e.max()) if e.size else float("nan"), int(sel.sum()))
        rows["_length"] = ds.manifest.extra["path_length_m"]
        out[seed] = rows
    return out


def _wall_distance(seg, xy):
    a, b = seg[:, :2], seg[:, 2:]
    ab = b - a
    t = np.clip(np.einsum("pij,ij->pi", xy[:, None] - a[None], ab) / np.maximum((ab ** 2).sum(1), 1e-12), 0, 1)
    closest = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(xy[:, None] - closest, axis=2).min(axis=1)


def format_calibration(res: dict) -> str:
    seeds = sorted(res)
    lines = [f"Campus (924 scans, {res[seeds[0]]['_length']:.0f} m), paper's metric against the exact truth; "
             f"seed {seeds[0]}" + (f", and the median over seeds {seeds}" if len(seeds) > 1 else "") + ":", "",
             "| baseline | sigma [m] | e_max [m] | sigma_theta [deg] | e_theta_max [deg] | paper (real data) |",
             "|---|---|---|---|---|---|"]
    for name in ("odometry", "odometry-gyro", "gps"):
        v = res[seeds[0]][name]
        row = f"| {name} (seed {seeds[0]}) | {v[0]:.1f} | {v[1]:.1f} | {v[2]:.1f} | {v[3]:.1f} | " + \
              " / ".join(f"{p:g}" for p in PAPER[name]) + " |"
        lines.append(row)
        if len(seeds) > 1:
            med = [statistics.median(res[s][name][k] for s in seeds) for k in range(4)]
            lines.append(f"| {name} (median of {len(seeds)}) | {med[0]:.1f} | {med[1]:.1f} | {med[2]:.1f} | {med[3]:.1f} | |")
    fr = statistics.median(res[s]["_gps_fix_rate"] for s in seeds)
    near, far = res[seeds[0]]["_gps_near"], res[seeds[0]]["_gps_far"]
    lines += ["", (f"GPS by the distance to the nearest mapped wall (seed {seeds[0]}): within 12 m RMS {near[0]:.1f} m, "
                   f"max {near[1]:.1f} m ({near[2]} scans); beyond 20 m RMS {far[0]:.1f} m, max {far[1]:.1f} m ({far[2]} scans).")]
    lines += ["", (f"GPS fixes available: {100 * fr:.1f} % of the 1 Hz epochs (outages near buildings). "
                   "Yaw errors are wrapped to [-180, 180) deg (the paper's maxima above 180 deg are unwrapped)."),
              "GPS yaw is the direction of travel between fixes (backend.algorithms.baselines.gps)."]
    return "\n".join(lines)


def speed(repeat: int = 3, with_campus: bool = True) -> dict:
    import open3d as o3d  # imported before any timing (a fresh process pays it once)

    from backend.hardware import campus
    from backend.hardware.scandrive import ScanDriveConfig, line_rays
    from backend.hardware.simulate import SimulationConfig, simulate

    res = {}
    # The world of each profile alone: layout, meshes and Embree's BVH (built by the first cast).
    for prof, surfaces in (("realistic", SimulationConfig().realism.surfaces), ("ideal", None)):
        campus.campus_world.cache_clear()
        c0, t0 = time.process_time(), time.perf_counter()
        w, _ = campus.campus_world(surfaces=surfaces)
        w.cast(np.array([[0.0, 0.0, 50.0, 0.0, 0.0, -1.0]]))
        res[f"world_build_{prof}"] = (time.perf_counter() - t0, time.process_time() - c0,
                                      sum(len(getattr(w, m).arrays()[1]) for m in ("ground", "walls", "other")))
    campus.campus_world.cache_clear()
    world, _ = campus.campus_world()
    world.scene()
    # Ray throughput: one campus scan's worth of rays, many times, all threads vs one thread.
    cfg = ScanDriveConfig()
    poses = campus.campus_path().poses_at(np.arange(cfg.n_lines) * 0.0067 + 30.0, world.terrain)
    rays = o3d.core.Tensor(line_rays(cfg, poses).reshape(-1, 6).astype(np.float32))
    for label, nthreads in (("all_threads", 0), ("one_thread", 1)):
        ts = []
        for _ in range(5):
            t = time.perf_counter()
            for _ in range(10):
                world.scene().cast_rays(rays, nthreads=nthreads)
            ts.append((time.perf_counter() - t) / 10)
        res[f"rays_per_s_{label}"] = len(rays) / statistics.median(ts)
    # Both profiles in the same run, one after the other: the realistic one against the ideal.
    runs = [(name, prof, n_runs) for name, n_runs in (("campus-mini", repeat), ("campus", 1 if with_campus else 0))
            for prof in ("realistic", "ideal")]
    for name, prof, n_runs in runs:
        cfg = SimulationConfig() if prof == "realistic" else SimulationConfig.ideal()
        walls, cpus = [], []
        for _ in range(n_runs):
            campus.campus_world.cache_clear()  # every run builds its world, as a fresh process does
            c0, t = time.process_time(), time.perf_counter()
            ds = simulate(name, seed=0, config=cfg)
            walls.append(time.perf_counter() - t)
            cpus.append(time.process_time() - c0)
        if walls:
            res[f"{name} ({prof})"] = {"wall_s_median": statistics.median(walls), "wall_s": walls,
                                       "cpu_s_median": statistics.median(cpus), "n_scans": ds.manifest.n_scans,
                                       "rays": ds.manifest.n_scans * cfg.scanner.n_beams_per_scan,
                                       "points": int(ds.scans.offsets[-1])}
    return res


def format_speed(res: dict) -> str:
    lines = ["| run | scans | rays | points kept | wall time (median) | CPU time (process) | target |", "|---|---|---|---|---|---|---|"]
    for name, target in (("campus-mini (realistic)", "<= 8 s"), ("campus-mini (ideal)", ""),
                         ("campus (realistic)", "<= 60 s"), ("campus (ideal)", "")):
        if name in res:
            r = res[name]
            lines.append(f"| simulate {name} | {r['n_scans']} | {r['rays'] / 1e6:.2f} M | {r['points'] / 1e6:.2f} M | "
                         f"{r['wall_s_median']:.1f} s (runs: {', '.join(f'{w:.1f}' for w in r['wall_s'])}) | "
                         f"{r['cpu_s_median']:.1f} s | {target} |")
    a, o = res["rays_per_s_all_threads"], res["rays_per_s_one_thread"]
    builds = []
    for prof in ("realistic", "ideal"):
        w, c, n = res[f"world_build_{prof}"]
        builds.append(f"{prof} {w:.1f} s wall / {c:.1f} s CPU for {n / 1e6:.2f} M triangles")
    builds = "; ".join(builds)
    lines += ["", f"Each run includes building the world (procedural layout, meshes, Embree BVH); that alone took {builds}.",
              (f"Open3D RaycastingScene on the campus world, one scan's 32,580 rays: {a / 1e6:.2f} M rays/s with all threads, "
               f"{o / 1e6:.2f} M rays/s with one thread (ratio {a / o:.2f}).")]
    lines += ["", ("Wall-clock times depend on the load of this shared machine (see the load average above); the process "
                   "CPU time (all threads) does not, and on an otherwise idle machine the wall time is at most the CPU "
                   "time (the simulation is one Python thread plus Embree's ray-casting threads).")]
    return "\n".join(lines)


def landmarks(folder: str, radius: float = 30.0) -> str:
    """Per scan, the true wall points within `radius` in a simulated dataset: where MCL has landmarks."""
    from backend.dataset import CLASS_WALL
    from backend.store import resolve_dataset

    store, name = resolve_dataset(folder)
    ds = store.read_dataset(name, parts=["scans"])
    n = len(ds.scans)
    count = np.zeros(n, int)
    for i in range(n):
        p, c = ds.scans[i], ds.scans.classes_of(i)
        count[i] = int(((c == CLASS_WALL) & (np.hypot(p[:, 0], p[:, 1]) < radius)).sum())
    poor = np.flatnonzero(count < 20) + 1
    runs = np.split(poor, np.flatnonzero(np.diff(poor) > 1) + 1) if len(poor) else []
    runs = [(int(r[0]), int(r[-1])) for r in runs if len(r) >= 5]
    lines = [f"Dataset `{name}` ({n} scans): true wall points (CLASS_WALL) within {radius:.0f} m per scan: "
             f"median {int(np.median(count))}, and fewer than 20 in the 1-based scan ranges "
             + (", ".join(f"{a}-{b}" for a, b in runs) or "none") + " (runs of at least 5 scans)."]
    if n > 250:
        sel = lambda a, b: count[a - 1: b]  # 1-based inclusive
        lines.append(f"Scans 186-195: {sel(186, 195).tolist()}; 196-236 max {sel(196, 236).max()}; "
                     f"237-245: {sel(237, 245).tolist()}.")
    return "\n".join(lines)


def machine() -> str:
    try:
        cpu = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
        model = next((ln.split(":", 1)[1].strip() for ln in cpu.splitlines() if ln.startswith("Model name")), "?")
    except OSError:
        model = "?"
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return f"{os.cpu_count()} CPUs ({model}), Python {platform.python_version()}, load average {load:.1f} at the start"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--calibration", action="store_true")
    ap.add_argument("--speed", action="store_true")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-campus", action="store_true", help="speed: skip the full campus run")
    ap.add_argument("--landmarks", metavar="DIR", help="landmark counts per scan of a simulated dataset folder")
    ap.add_argument("--write", action="store_true", help="write docs/benchmarks-simulator.md (default when running both)")
    a = ap.parse_args(argv)
    both = not a.calibration and not a.speed and not a.landmarks
    mach = machine()
    parts = {}
    if a.landmarks:
        parts["landmarks"] = landmarks(a.landmarks)
        print(parts["landmarks"], "\n")
    if a.calibration or both:
        parts["calibration"] = format_calibration(calibration(tuple(a.seeds)))
        print(parts["calibration"], "\n")
    if a.speed or both:
        parts["speed"] = format_speed(speed(a.repeat, not a.no_campus))
        print(parts["speed"])
    if a.write or both:
        write_doc(parts, mach, " ".join(sys.argv[1:]))


def write_doc(parts: dict, mach: str, args: str) -> None:
    old = DOC.read_text() if DOC.exists() else ""
    sections = {}
    for key, title in (("calibration", "## Calibration"), ("speed", "## Speed"), ("landmarks", "## Landmarks")):
        if key in parts:
            arg = f"--{key}" + (" /work/sim-data/campus" if key == "landmarks" else "")
            sections[key] = f"{title}\n\nCommand: `.venv/bin/python -m bench.bench_simulator {arg}`; machine: {mach}.\n\n{parts[key]}\n"
        elif title in old:
            start = old.index(title)
            nxt = old.find("\n## ", start + 3)
            sections[key] = old[start: nxt + 1 if nxt >= 0 else len(old)]
    head = ("# Simulator benchmarks\n\nThe simulated robot (backend/hardware/): its sensor errors calibrated to the "
            "paper's regime, its speed, and where the campus has landmarks. Reproduce with the commands below "
            "(`python -m bench.bench_simulator` runs calibration and speed).\n\n"
            "What is simulated: the ScanDriveDuo (180 lines x 181 beams, 1.2 s, 2 deg between lines, 1 cm range "
            "noise, 80 m range; points motion-compensated with OdometryGyro to the scan's first line), wheel "
            "odometry at 10 Hz (wheel radius errors +0.20 / +0.17 %, track width +3 %, slip), a 100 Hz 3-axis gyro "
            "(bias 0.02-0.028 deg/s plus a random walk, noise), OdometryGyro (wheel distance along the gyro "
            "attitude, roll/pitch levelled by an accelerometer), 1 Hz GPS (Gauss-Markov bias, multipath, excursions "
            "and outages growing with the sky blocked by walls; written as NMEA and read back). The campus: 28 "
            "buildings / 408 wall segments (map with <= 4 cm survey noise), balconies, porches, trees, hedges, cars, "
            "poles, fences, gentle slopes and a 4 m hill on the last loop's return leg; a 1.25 km path with 5 loops, "
            "924 scans (the park corridor at scans 198-241 is the landmark-poor stretch). Datasets: "
            "`refpath simulate campus --out /work/sim-data/campus` and `campus-mini` (120 scans).\n\n")
    DOC.parent.mkdir(exist_ok=True)
    DOC.write_text(head + "\n".join(sections[k].rstrip() + "\n" for k in ("calibration", "speed", "landmarks") if k in sections))


if __name__ == "__main__":
    main()

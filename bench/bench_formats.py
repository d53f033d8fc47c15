"""Speed of refpath's point cloud and trajectory readers/writers, side by side with peers.

    .venv/bin/python -m bench.bench_formats [--quick] [--out docs/benchmarks-formats.md]

1. Reading the real uos scan (81,360 points, 2 MB of text): refpath's read_uos (numpy's C
   loadtxt + checks + axis/unit conversion) vs Open3D's own text reader on the same file
   (`format="xyz"`, parsing only, no conversion) vs a plain Python line loop.
2. Writing that scan: refpath's uos/xyz writers vs numpy.savetxt vs Open3D's xyz writer.
3. Reading the largest real TUM file (20,957 poses): refpath's read_tum vs evo's
   file_interface.read_tum_trajectory_file.
4. PLY/PCD/LAS round trips of the scan (refpath goes through Open3D/laspy, plus checks).
Medians of repeated runs, in one process; the machine is shared, so expect noise.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from backend.formats import pointclouds, trajectories

DATA = Path(os.environ.get("REFPATH_SHARED_DATA", ROOT.parent / "shared" / "data"))
UOS = DATA / "uos" / "scan000.3d"
TUM = DATA / "trajectories" / "fr2_desk_groundtruth.txt"


def timeit(fn, repeat: int, warmup: int = 1) -> float:
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def python_loop(path):
    rows = []
    with open(path) as f:
        for line in f:
            rows.append([float(v) for v in line.split()])
    return np.array(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats")
    ap.add_argument("--out", type=Path, help="write the markdown table here")
    args = ap.parse_args(argv)
    rep = 3 if args.quick else 9
    if not UOS.is_file() or not TUM.is_file():
        print(f"real data missing ({UOS} or {TUM})", file=sys.stderr)
        return 2

    import open3d as o3d
    from evo.tools import file_interface

    rows: list[tuple[str, str, float, str]] = []  # (task, implementation, seconds, note)

    def add(task, impl, sec, note=""):
        rows.append((task, impl, sec, note))
        print(f"{task:32s} {impl:44s} {sec * 1000:9.1f} ms {note}", flush=True)

    n = len(pointclouds.read_uos(UOS))
    task = f"read uos scan ({n:,} pts)"
    add(task, "refpath read_uos", timeit(lambda: pointclouds.read_uos(UOS), rep))
    add(task, "Open3D read_point_cloud(format='xyz')",
        timeit(lambda: o3d.io.read_point_cloud(str(UOS), format="xyz"), rep))
    add(task, "Python line loop + float()", timeit(lambda: python_loop(UOS), max(3, rep // 3)))

    cloud = pointclouds.read_uos(UOS)
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        task = f"write scan ({n:,} pts)"
        add(task, "refpath write_pointcloud .3d (+ .pose)",
            timeit(lambda: pointclouds.write_pointcloud(d / "scan000.3d", cloud), rep))
        add(task, "refpath write_pointcloud .xyz",
            timeit(lambda: pointclouds.write_pointcloud(d / "a.xyz", cloud), rep))
        add(task, "numpy.savetxt('%.6f')",
            timeit(lambda: np.savetxt(d / "b.xyz", cloud.points, fmt="%.6f"), rep))
        legacy = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud.points.astype(np.float64)))
        add(task, "Open3D write_point_cloud .xyz",
            timeit(lambda: o3d.io.write_point_cloud(str(d / "c.xyz"), legacy), rep))
        for ext in ("ply", "pcd", "las"):
            p = d / f"s.{ext}"
            pointclouds.write_pointcloud(p, cloud)
            add(f"binary {ext.upper()} ({n:,} pts)", "refpath write_pointcloud",
                timeit(lambda p=p: pointclouds.write_pointcloud(p, cloud), rep))
            add(f"binary {ext.upper()} ({n:,} pts)", "refpath read_pointcloud",
                timeit(lambda p=p: pointclouds.read_pointcloud(p), rep))
            if ext in ("ply", "pcd"):
                add(f"binary {ext.upper()} ({n:,} pts)", "Open3D t.io.read_point_cloud (no checks)",
                    timeit(lambda p=p: o3d.t.io.read_point_cloud(str(p)), rep))

    k = len(trajectories.read_tum(TUM))
    task = f"read TUM ({k:,} poses)"
    add(task, "refpath read_tum", timeit(lambda: trajectories.read_tum(TUM), rep))
    add(task, "evo read_tum_trajectory_file", timeit(lambda: file_interface.read_tum_trajectory_file(str(TUM)), rep))
    traj = trajectories.read_tum(TUM)
    with tempfile.TemporaryDirectory() as d:
        add(f"write TUM ({k:,} poses)", "refpath write_trajectory",
            timeit(lambda: trajectories.write_trajectory(traj, Path(d) / "t.txt"), rep))
        evo_traj = file_interface.read_tum_trajectory_file(str(TUM))
        add(f"write TUM ({k:,} poses)", "evo write_tum_trajectory_file",
            timeit(lambda: file_interface.write_tum_trajectory_file(str(Path(d) / "e.txt"), evo_traj), rep))

    if args.out:
        args.out.write_text(report(rows, rep, " ".join(["python -m bench.bench_formats", *(argv or sys.argv[1:])])))
        print(f"wrote {args.out}")
    return 0


def report(rows, rep, command) -> str:
    lscpu = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout.splitlines()
    model = next((ln.split(":", 1)[1].strip() for ln in lscpu if ln.startswith("Model name")), platform.processor())
    out = ["# Benchmarks: file formats (point clouds, trajectories)", "",
           f"Command: `.venv/bin/{command}` (medians of {rep} runs after one warm-up, one process).",
           (f"Machine: {os.cpu_count()} cores, {model}; shared with other developers while measured, "
            "so figures are noisy."), "",
           "| task | implementation | median [ms] | ratio to refpath |", "|---|---|---:|---:|"]
    base: dict[str, float] = {}
    for task, impl, sec, _ in rows:
        if impl.startswith("refpath") and task not in base:
            base[task] = sec
    for task, impl, sec, _ in rows:
        ratio = sec / base[task] if task in base and base[task] > 0 else float("nan")
        out.append(f"| {task} | {impl} | {sec * 1000:.1f} | {ratio:.2f} |")
    out += ["", "Notes:",
            ("- refpath's text readers parse with numpy's C `loadtxt`, then check finiteness and convert "
             "units/axes; only a file with a problem gets the slow line-by-line pass that names the bad line."),
            ("- refpath's PLY/PCD readers check the header against the body (line by line for ASCII, byte "
             "size for binary) before Open3D reads, because Open3D returns partial clouds on broken files."),
            "- Ratio = time / the first refpath row of the same task (> 1: slower than refpath).", ""]
    return "\n".join(out)


if __name__ == "__main__":
    raise SystemExit(main())

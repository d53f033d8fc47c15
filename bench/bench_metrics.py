"""Speed of refpath's metrics, side by side with evo in the same run.

    .venv/bin/python -m bench.bench_metrics [--quick] [--out docs/benchmarks-metrics.md]

1. The paper's scores of a 924-pose trajectory (target <= 5 ms); peer: evo's APE with
   origin alignment (the closest evo has to the paper's start-pose alignment).
2. APE (time association + SE(3) Umeyama + translation and rotation errors) on 1 M poses
   (target <= 1 s); peer: evo's associate + align + APE on the same arrays.
3. `refpath ape` vs `evo_ape` (the CLIs, wall time of a fresh process) on the real TUM
   files, and the in-process API times (reading included) of both.
Medians of repeated runs; the machine is shared, so expect noise.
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
sys.path.insert(0, str(ROOT))

from backend.algorithms import geometry, metrics
from backend.algorithms.trajectory import Trajectory

DATA = Path(os.environ.get("REFPATH_SHARED_DATA", ROOT.parent / "shared" / "data")) / "trajectories"
VENV_BIN = ROOT / ".venv" / "bin"


CPU = {}  # id(fn) -> median CPU time of the last timeit(fn)


def timeit(fn, repeat: int, warmup: int = 1) -> float:
    """Median wall time; the median CPU time of this process goes to CPU[fn]."""
    for _ in range(warmup):
        fn()
    ts, cs = [], []
    for _ in range(repeat):
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
        cs.append(time.process_time() - c0)
    CPU[fn] = statistics.median(cs)
    return statistics.median(ts)


def random_walk(n: int, seed: int, planar: bool = False) -> np.ndarray:
    rng = np.random.default_rng(seed)
    p = np.zeros((n, 6))
    p[:, :2] = np.cumsum(rng.normal(0, 1.0, (n, 2)), axis=0)
    p[:, 5] = geometry.wrap_angle(np.cumsum(rng.normal(0, 0.05, n)))
    if not planar:
        p[:, 2] = np.cumsum(rng.normal(0, 0.05, n))
        p[:, 3:5] = rng.normal(0, 0.02, (n, 2))
    return p


def to_evo(t: Trajectory):
    from evo.core.trajectory import PoseTrajectory3D

    q = geometry.quat_from_rot(geometry.rot_from_euler(t.poses[:, 3], t.poses[:, 4], t.poses[:, 5]))
    return PoseTrajectory3D(t.xyz.copy(), q[:, [3, 0, 1, 2]].copy(), t.timestamps.copy())


def evo_ape(ref, est, origin: bool = False, sim3: bool = False):
    from evo.core import metrics as em
    from evo.core import sync

    r, e = sync.associate_trajectories(ref, est, max_diff=0.01)
    if origin:
        e.align_origin(r)
    else:
        e.align(r, correct_scale=sim3)
    out = []
    for rel in (em.PoseRelation.translation_part, em.PoseRelation.rotation_angle_deg):
        m = em.APE(rel)
        m.process_data((r, e))
        out.append(m.get_all_statistics())
    return out


def bench_paper(repeat: int) -> dict:
    n = 924
    ref = Trajectory(np.arange(n) * 1.2, random_walk(n, 1, planar=True), indices=np.arange(n))
    est = Trajectory(np.arange(n) * 1.2, random_walk(n, 2), indices=np.arange(n))
    valid = np.ones(n, bool)
    valid[197:241] = False  # the paper's invalid scans 198-241
    f = lambda: metrics.paper_scores(ref, est, valid)
    ours = timeit(f, repeat)
    eref, eest = to_evo(ref), to_evo(est)
    import copy

    theirs = timeit(lambda: evo_ape(copy.deepcopy(eref), copy.deepcopy(eest), origin=True), max(3, repeat // 10))
    return {"n": n, "ours": ours, "ours_cpu": CPU[f], "evo": theirs}


def bench_ape_1m(n: int, repeat: int, evo_n: int) -> dict:
    rng = np.random.default_rng(5)
    t_ref = np.arange(n) * 0.01
    t_est = t_ref + rng.uniform(-0.003, 0.003, n)
    ref = Trajectory(t_ref, random_walk(n, 3))
    G = geometry.pose_to_matrix([5, -3, 1, 0.1, -0.05, 0.7])
    est = metrics.apply_sim3(Trajectory(t_est, random_walk(n, 3) + rng.normal(0, 0.01, (n, 6))), G[:3, :3], G[:3, 3])
    f = lambda: metrics.ape(ref, est, "se3")
    ours = timeit(f, repeat)
    ours_cpu = CPU[f]
    g = lambda: metrics.ape(ref, est, "se3", rotation=False)
    ours_t = timeit(g, repeat)
    ours_t_cpu = CPU[g]
    # evo on the same kind of data, on evo_n poses (its per-pose Python loops make 1 M take minutes)
    import copy

    er, ee = to_evo(ref.subset(slice(0, evo_n))), to_evo(est.subset(slice(0, evo_n)))
    t0 = time.perf_counter()
    evo_ape(copy.deepcopy(er), copy.deepcopy(ee))
    evo_t = time.perf_counter() - t0
    ours_small = timeit(lambda: metrics.ape(ref.subset(slice(0, evo_n)), est.subset(slice(0, evo_n)), "se3"), 3)
    return {"n": n, "ours": ours, "ours_cpu": ours_cpu, "ours_t": ours_t, "ours_t_cpu": ours_t_cpu, "evo_n": evo_n, "evo": evo_t,
                "ours_small": ours_small}


def bench_cli(repeat: int) -> list[dict]:
    cases = [("freiburg1_xyz-groundtruth.txt", "freiburg1_xyz-rgbdslam.txt", "se3"),
             ("fr2_desk_groundtruth.txt", "fr2_desk_ORB.txt", "sim3")]
    out = []
    for g, e, al in cases:
        ref_p, est_p = DATA / g, DATA / e
        ours_cmd = [str(VENV_BIN / "refpath"), "ape", str(ref_p), str(est_p), "--align", al, "--json"]
        evo_cmd = [str(VENV_BIN / "evo_ape"), "tum", str(ref_p), str(est_p), "-a"] + (["-s"] if al == "sim3" else [])

        def run(cmd):
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

        ours_cli = timeit(lambda cmd=ours_cmd: run(cmd), repeat)
        evo_cli = timeit(lambda cmd=evo_cmd: run(cmd), repeat)

        from evo.tools import file_interface

        from backend.formats.trajectories import read_trajectory

        def ours_api(ref_p=ref_p, est_p=est_p, al=al):
            return metrics.ape(read_trajectory(ref_p, "tum"), read_trajectory(est_p, "tum"), al)

        def evo_api(ref_p=ref_p, est_p=est_p, al=al):
            r = file_interface.read_tum_trajectory_file(str(ref_p))
            s = file_interface.read_tum_trajectory_file(str(est_p))
            return evo_ape(r, s, sim3=al == "sim3")

        a, b = ours_api(), evo_api()
        assert abs(a["translation"]["rmse"] - b[0]["rmse"]) <= 1e-6 * b[0]["rmse"]
        out.append({"case": f"{g.split('-')[0].split('_g')[0]} ({al})", "ours_cli": ours_cli, "evo_cli": evo_cli,
                        "ours_api": timeit(ours_api, repeat * 2), "evo_api": timeit(evo_api, repeat * 2),
                        "rmse": a["translation"]["rmse"]})
    return out


def machine() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            model = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        model = platform.processor()
    return f"{os.cpu_count()} cores, {model}, Python {platform.python_version()}, numpy {np.__version__}"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer repetitions, 200 k instead of 1 M poses")
    ap.add_argument("--out", default=None, help="write the figures as Markdown to this file")
    a = ap.parse_args()
    rep = 5 if a.quick else 15
    n = 200_000 if a.quick else 1_000_000
    import evo

    p = bench_paper(rep * 10)
    m = bench_ape_1m(n, 3 if a.quick else 5, 5_000 if a.quick else 20_000)
    c = bench_cli(3 if a.quick else 7)
    def ms(s):
        return f"{s * 1e3:.2f} ms"

    lines = [
        "# Benchmarks: metrics", "",
        (f"Command: `.venv/bin/python -m bench.bench_metrics{' --quick' if a.quick else ''}` "
        f"(run {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())})."),
        (f"Machine: {machine()}; evo {evo.__version__}. Shared by other developers during the run: "
        "medians of repeated runs, expect noise."), "",
        "| what | refpath | evo | ratio (evo / refpath) | target |", "|---|---:|---:|---:|---|",
        (f"| paper scores, {p['n']} poses (evo: APE with origin alignment) | {ms(p['ours'])} | {ms(p['evo'])} | "
        f"{p['evo'] / p['ours']:.1f}x | <= 5 ms: {'met' if p['ours'] <= 5e-3 else 'NOT met'} "
        f"(CPU {ms(p['ours_cpu'])}) |"),
        (f"| APE SE(3), time association, translation + rotation, {m['n']:,} poses | {ms(m['ours'])} | - | - | "
        f"<= 1 s: {'met' if m['ours'] <= 1.0 else 'NOT met'} (CPU {ms(m['ours_cpu'])}) |"),
        (f"| APE SE(3), time association, translation only (evo's default), {m['n']:,} poses | {ms(m['ours_t'])} | "
        f"- | - | <= 1 s: {'met' if m['ours_t'] <= 1.0 else 'NOT met'} (CPU {ms(m['ours_t_cpu'])}) |"),
        (f"| APE SE(3) incl. time association, {m['evo_n']:,} poses (one evo run) | {ms(m['ours_small'])} | "
        f"{ms(m['evo'])} | {m['evo'] / m['ours_small']:.0f}x | - |"),
    ]
    for r in c:
        lines.append(f"| CLI `refpath ape` vs `evo_ape`, {r['case']} (process wall time) | {ms(r['ours_cli'])} | "
                     f"{ms(r['evo_cli'])} | {r['evo_cli'] / r['ours_cli']:.1f}x | faster: "
                     f"{'yes' if r['ours_cli'] < r['evo_cli'] else 'NO'} |")
        lines.append(f"| API read + associate + align + APE, {r['case']} | {ms(r['ours_api'])} | {ms(r['evo_api'])} | "
                     f"{r['evo_api'] / r['ours_api']:.1f}x | faster: {'yes' if r['ours_api'] < r['evo_api'] else 'NO'} |")
    lines += ["", "Both compute the same numbers (the benchmark asserts RMSE agreement to 1e-6 relative).",
              ("evo on 1 M poses is not run: its per-pose Python loops (association, SE(3) matrices) "
              "take minutes; the smaller row shows the ratio."),
              ("Wall times include waiting for the CPU on the shared machine; the CPU column is this "
              "process's own CPU time (all threads).")]
    text = "\n".join(lines) + "\n"
    print(text)
    if a.out:
        Path(a.out).write_text(text)


if __name__ == "__main__":
    main()

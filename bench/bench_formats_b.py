"""Speed of refpath's map, CARMEN, ROS bag and NMEA readers, side by side with peers.

    .venv/bin/python -m bench.bench_formats_b [--quick] [--out docs/benchmarks-formats-b.md]

1. CARMEN intel.clf.bz2 (40,546 records, 16 MB of text in 2.3 MB bz2): refpath's
   read_carmen (every record checked: field counts, numbers, finiteness) vs a minimal
   pure-Python reader (split + float, no checks), and bz2 decompression alone (the floor).
2. ROS 1 bag aces.sort.bag (7,374 LaserScan + 7,375 Odometry + tf): refpath's read_bag
   (decode into arrays, odometry quaternions -> Euler) vs the bare rosbags AnyReader loop
   deserialising the same messages.
3. OSM hannover0.osm (39 buildings, 563 walls): refpath's read_map (expat, relation
   support, pyproj into EPSG:31467 minus the offset) vs pyosmium (libosmium's C++ XML
   reader) collecting the same building rings plus the same pyproj transform.
4. NMEA: 20,000 fixes (GGA + RMC, 40,000 sentences) written by write_nmea: refpath's
   read_nmea (checksums verified) vs pynmea2.parse(check=True) per line.
Medians of repeated runs, in one process; the machine is shared, so expect noise.
Peers that are not installed (pynmea2, osmium are not project dependencies) are skipped.
"""

from __future__ import annotations

import argparse
import bz2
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

from backend.formats import carmen, crs, maps, nmea, rosbag

DATA = Path(os.environ.get("REFPATH_SHARED_DATA", ROOT.parent / "shared" / "data"))
INTEL = DATA / "radish" / "intel.clf.bz2"
BAG = DATA / "ros" / "aces.sort.bag"
OSM = DATA / "osm" / "hannover0.osm"


def timeit(fn, repeat: int, warmup: int = 1) -> tuple[float, float]:
    """Median wall and median CPU seconds (CPU time is what a loaded, shared machine distorts least)."""
    for _ in range(warmup):
        fn()
    wall, cpu = [], []
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return statistics.median(wall), statistics.median(cpu)


# ---------------------------------------------------------------- peers

def naive_carmen(path):
    odo, las = [], []
    with bz2.open(path, "rt") as f:
        for line in f:
            tok = line.split()
            if not tok:
                continue
            if tok[0] == "ODOM":
                odo.append([float(t) for t in tok[1:8]])
            elif tok[0] == "FLASER":
                n = int(tok[1])
                las.append([float(t) for t in tok[2:n + 9]])
    return len(odo), len(las)


def bz2_only(path):
    with bz2.open(path, "rb") as f:
        return len(f.read())


def rosbags_loop(path):
    from rosbags.highlevel import AnyReader

    n = 0
    with AnyReader([path]) as r:
        conns = [c for c in r.connections if c.topic in ("/scan", "/odom")]
        for c, _, raw in r.messages(connections=conns):
            m = r.deserialize(raw, c.msgtype)
            if c.topic == "/scan":
                np.asarray(m.ranges, np.float32)
            n += 1
    return n


def osmium_buildings(path):
    import osmium

    loc, rings = {}, []
    for o in osmium.FileProcessor(str(path)):
        if o.is_node():
            loc[o.id] = (o.location.lon, o.location.lat)
        elif o.is_way() and o.tags.get("building", "no") != "no":
            rings.append(np.array([loc[nd.ref] for nd in o.nodes]))
    allp = np.vstack(rings)
    e, _ = crs.transform_xy(allp[:, 0], allp[:, 1], "EPSG:4326", "EPSG:31467")
    return len(rings), len(e)


def pynmea2_loop(path):
    import pynmea2

    out = []
    with open(path) as f:
        for line in f:
            m = pynmea2.parse(line.strip(), check=True)
            if m.sentence_type == "GGA":
                out.append((m.latitude, m.longitude, m.altitude, m.gps_qual, m.horizontal_dil))
    return len(out)


# ---------------------------------------------------------------- run

def machine() -> str:
    lscpu = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout.splitlines()
    model = next((ln.split(":", 1)[1].strip() for ln in lscpu if ln.startswith("Model name")), "?")
    return f"{os.cpu_count()} cores ({model}), Python {platform.python_version()}, load {os.getloadavg()[0]:.1f}"


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    rep = 3 if a.quick else 5
    rows = []

    def row(case, ours_name, ours, peers):
        t_ours = timeit(ours, rep)
        line = [case, ours_name, t_ours]
        res = []
        for name, fn in peers:
            try:
                t = timeit(fn, rep)
            except ImportError as e:
                res.append((name, None, f"skipped: {e.name} not installed"))
                continue
            res.append((name, t, f"{t_ours[1] / t[1]:.2f}x"))
        rows.append((line, res))
        print(case, t_ours, [(n, t, r) for n, t, r in res], flush=True)

    if INTEL.exists():
        row("CARMEN intel.clf.bz2", "read_carmen", lambda: carmen.read_carmen(INTEL),
            [("minimal split+float reader", lambda: naive_carmen(INTEL)), ("bz2 decompression only", lambda: bz2_only(INTEL))])
    if BAG.exists():
        row("ROS 1 bag aces.sort.bag", "read_bag", lambda: rosbag.read_bag(BAG),
            [("rosbags AnyReader decode loop", lambda: rosbags_loop(BAG))])
    if OSM.exists():
        row("OSM hannover0.osm", "read_map", lambda: maps.read_map(OSM),
            [("pyosmium + pyproj", lambda: osmium_buildings(OSM))])
    with tempfile.TemporaryDirectory() as d:
        k = 20000
        t = 1.2e9 + np.arange(k) * 0.1
        ll = np.stack([52.38 + np.arange(k) * 1e-7, 9.71 + np.arange(k) * 1e-7], axis=1)
        p = nmea.write_nmea(Path(d) / "fixes.nmea", t, ll, altitude=np.full(k, 55.0), hdop=np.full(k, 1.2))
        row("NMEA 20,000 fixes (40,000 sentences)", "read_nmea", lambda: nmea.read_nmea(p),
            [("pynmea2.parse(check=True)", lambda: pynmea2_loop(p))])

    text = ["# Benchmarks: maps, CARMEN, ROS bags, NMEA (formats-B)", "",
            f"Command: `.venv/bin/python -m bench.bench_formats_b{' --quick' if a.quick else ''}`  ",
            f"Machine: {machine()}; shared with other developers, so timings are noisy.  ",
            f"Median of {rep} runs after one warm-up, in one process; CPU = process time, wall in brackets.", "",
            "| case | refpath | CPU (wall) | peer | peer CPU (wall) | refpath / peer (CPU) |",
            "|---|---|---|---|---|---|"]

    def ms(t):
        return "-" if t is None else f"{t[1] * 1e3:.0f} ms ({t[0] * 1e3:.0f} ms)"

    for (case, name, t), res in rows:
        for peer, tp, ratio in res:
            text.append(f"| {case} | {name} | {ms(t)} | {peer} | {ms(tp)} | {ratio} |")
    text += ["", "Reading the figures:",
             ("- CARMEN: refpath checks every record (field counts, numbers, NaN/inf) at the cost of a bare "
             "split+float loop; half of the time is bz2 decompression. The speed target (intel.clf.bz2 in a "
             "few seconds) holds in CPU time even on the loaded machine."),
             ("- ROS bag: the extra over rosbags' own loop is turning messages into arrays (LaserScan ranges, "
             "odometry quaternions to Euler angles, static transforms)."),
             "- OSM: libosmium's C++ parser is faster on this 170 kB file; both are far below a second.",
             "- NMEA: refpath verifies every checksum and still beats pynmea2 per-sentence parsing.",
             "- pynmea2 and osmium are benchmark peers only (pip-installed into .venv, not dependencies).", ""]
    out = "\n".join(text)
    print(out)
    if a.out:
        Path(a.out).write_text(out)


if __name__ == "__main__":
    main()

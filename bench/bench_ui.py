"""UI speed in the browser (Debian's Chromium, headless, software WebGL): a supervisor's pass
through the supervision workspace of a dataset (default: the 924-scan simulated campus),
measured inside the page (performance.now(), a WebGL hook) and read back through Playwright.

- the pass: the workspace's own player (the ▶ play button at 10 scans/s) from scan 1 to the
  last scan, twice in the same run:
  * follow mode on (the default: the view centred on the current pose, ~40 m across), and
  * follow mode off with the whole campus in view (the workspace as it was before follow
    mode: the baseline).
  Per step, `render` = the player's tick to the end of the WebGL frame that shows the tick's
  scan (deck.gl may first redraw the previous picture: the page's own render figure, beside
  it, times that frame); CPU per step of Chromium's renderer and GPU (SwiftShader) processes;
  the player's achieved rate (ticks wait behind a busy main thread); a step is *dropped*
  when its scan was never drawn before the next tick.
- the deep link: `?page=workspace&ds=NAME&scan=600` opened in a fresh browser context (cold
  HTTP cache, already logged in), navigation start to the first full frame of scan 600.

`--dist LABEL=DIR` measures another build of frontend/ (`npx vite build --outDir DIR`, e.g. a
patched one) on the same server, served through Playwright routes, beside the server's own
(or instead of it, with --only-dist); `--json` keeps the raw records and `--from-json`
prints the tables of a kept run again.

The reference is a real MCL run of the dataset (virtual 2D scans, particles, signals: what
the workspace streams), computed once into `--store` with `refpath run mcl` (about 30 s for
the campus on a quiet machine) and reused by later runs.

Usage: .venv/bin/python -m bench.bench_ui [--dataset DIR] [--store DIR] [--reps 5] [--deep-scan 600]
       [--start 1] [--steps N] [--dist LABEL=DIR ...] [--only-dist] [--out FILE] [--json FILE]
The dataset folder is made with `refpath simulate campus --out DIR [--profile ideal]` (about 40 s
on a quiet machine). The full pass takes 2-6 minutes per build and mode on a loaded 2-core
machine. The run's Markdown section goes to --out (default /tmp/bench-ui.md) and stdout; it is
pasted into docs/benchmarks-ui.md by hand (that page keeps the earlier runs).
"""

from __future__ import annotations

import argparse
import json
import math
import mimetypes
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from tests.e2e.harness import PASSWORD, REFPATH, launch_browser, start_server

MCL_RUN = "ui-bench-mcl"
VIEW = {"width": 1400, "height": 850}  # as the earlier runs of this page (the 6 ms baseline)
PLAY_RATE = 10  # scans per second: the issue's supervisor's pass
TARGET_RENDER_MS = 16  # one frame at 60 Hz (issue 26)
TARGET_FIRST_FRAME_MS = 2000  # issue 26: a deep link's first frame
READY_MS = 180_000
N_MCL_ARRAYS = 9  # at least the whole run's arrays the workspace loads after the first frame (load.ts MCL_ARRAYS)

# Installed in the page once the whole run is loaded: every change of the current scan (a
# player tick); every step's full frame as the page reports it (perf.steps, with the render
# time pushed just before it by the same draw); the WebGL frames themselves (a clear starts
# one, its last draw call ends it) with the count of buffer writes before each; and the main
# thread's long tasks. A frame shows the tick's scan only if buffers were written between the
# tick and the frame's clear (deck.gl writes the new layers' attributes before drawing them):
# a frame drawn at once after setProps, before deck.gl took the new layers, is the previous
# scan's picture again.
INSTRUMENT = """() => {
  const p = window.__refpath;
  const rec = { changes: [], frames: [], gl: [], longtasks: [] };
  let scan = p.scan, writes = 0;
  Object.defineProperty(p, "scan", { configurable: true, enumerable: true, get: () => scan,
    set: (v) => { scan = v; rec.changes.push({ scan: v, t: performance.now(), w: writes }); } });
  p.steps.push = function (v) {
    rec.frames.push({ scan, t: performance.now(), step: v, render: p.renders[p.renders.length - 1] });
    return Array.prototype.push.call(this, v);
  };
  const G = WebGL2RenderingContext.prototype;
  const wrap = (name, f) => { const o = G[name]; G[name] = function (...a) { f(); return o.apply(this, a); }; };
  for (const c of ["clear", "clearBufferfv", "clearBufferfi"])
    wrap(c, () => { const l = rec.gl[rec.gl.length - 1]; const t = performance.now();
      if (!l || l.draws > 0) rec.gl.push({ start: t, end: t, draws: 0, w: writes }); });
  for (const d of ["drawArrays", "drawElements", "drawArraysInstanced", "drawElementsInstanced"])
    wrap(d, () => { const l = rec.gl[rec.gl.length - 1]; if (l) { l.end = performance.now(); l.draws++; } });
  for (const b of ["bufferData", "bufferSubData"]) wrap(b, () => { writes++; });
  try {
    new PerformanceObserver((l) => { for (const e of l.getEntries()) rec.longtasks.push(e.duration); })
      .observe({ type: "longtask" });
  } catch (e) { /* no long-task API */ }
  window.__bench = rec;
}"""


def mcl_store(src: Path, store: Path) -> Path:
    """`store`/datasets/<name>: the dataset's files linked, plus an MCL artifact (made here
    once: `refpath run mcl`, niced)."""
    target = store / "datasets" / src.name
    target.mkdir(parents=True, exist_ok=True)
    for p in src.iterdir():
        if p.name != "artifacts" and not (target / p.name).exists():
            (target / p.name).symlink_to(p.resolve())
    if not (target / "artifacts" / "mcl" / MCL_RUN / "meta.json").is_file():
        print(f"computing the MCL reference of {src.name} into {store} (once) ...", flush=True)
        env = {**os.environ, "REFPATH_DATA_DIR": str(store)}
        subprocess.run(["nice", "-n", "19", str(REFPATH), "run", "mcl", src.name, "--run-id", MCL_RUN, "--quiet"],
                       env=env, check=True)
    return target


def map_bounds(dataset: Path) -> tuple[float, float, float, float]:
    """x0, y0, x1, y1 of the map's walls (the campus the baseline pass keeps in view)."""
    from backend.store import Store

    ds = Store(dataset.parent).read_dataset(dataset.name, parts=["map"])
    seg = np.asarray(ds.map.segments, float).reshape(-1, 2)
    return float(seg[:, 0].min()), float(seg[:, 1].min()), float(seg[:, 0].max()), float(seg[:, 1].max())


def med(xs):
    return statistics.median(xs) if xs else float("nan")


def pct(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, round(q * (len(xs) - 1)))] if xs else float("nan")


def machine() -> str:
    cpu = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout.splitlines()
    model = next((line.split(":", 1)[1].strip() for line in cpu if line.startswith("Model name")), "?")
    chromium = subprocess.run(["/usr/bin/chromium", "--version"], capture_output=True, text=True, check=False).stdout.strip()
    nproc = subprocess.run(["nproc"], capture_output=True, text=True, check=False).stdout.strip()
    return f"{nproc} cores, {model}; {chromium}; Python {platform.python_version()}"


def load_average() -> str:
    return " / ".join(Path("/proc/loadavg").read_text().split()[:3])


def serve_build(ctx, dist: Path) -> None:
    """The page, its scripts and styles from another build of frontend/ (`npm run build
    -- --outDir DIR`) instead of the server's: two builds side by side on the same server."""

    def handle(route):
        path = "/" + route.request.url.split("://", 1)[1].split("/", 1)[-1].split("?", 1)[0].split("#", 1)[0]
        if path.startswith(("/api", "/viewer3d")):
            return route.continue_()
        f = dist / path.lstrip("/")
        if path == "/" or not f.is_file():
            f = dist / "index.html"
        route.fulfill(body=f.read_bytes(), content_type=mimetypes.guess_type(str(f))[0] or "text/html")

    ctx.route("**/*", handle)


def chromium_cpu() -> dict[str, float]:
    """CPU seconds (user + system) used so far by this run's Chromium processes, by process
    type (renderer, gpu-process, browser, utility): the work per step, which on a shared
    machine varies much less than the wall-clock figures."""
    import psutil

    out: dict[str, float] = {}
    for pr in psutil.Process().children(recursive=True):
        try:
            cmd = pr.cmdline()
            if not cmd or "chrom" not in Path(cmd[0]).name:
                continue
            kind = next((c.split("=", 1)[1] for c in cmd if c.startswith("--type=")), "browser")
            t = pr.cpu_times()
            out[kind] = out.get(kind, 0.0) + t.user + t.system
        except psutil.Error:
            continue
    return out


def logged_in_page(browser, url: str, dist: Path | None = None):
    ctx = browser.new_context(viewport=VIEW)
    if dist is not None:
        serve_build(ctx, dist)
    page = ctx.new_page()
    page.goto(url + "/")
    page.fill("input[name=username]", "ann")
    page.fill("input[name=password]", PASSWORD)
    t_click = time.time()
    page.click("button[type=submit]")
    page.wait_for_selector("[data-testid=whoami]")
    return ctx, page, t_click, time.time()


def deep_link(browser, url: str, ds: str, scan: int, dist: Path | None = None) -> dict:
    """A link into `scan` opened cold: navigation start to the first full frame of that scan."""
    ctx, page, t_click, t_logged = logged_in_page(browser, url, dist)
    page.goto(f"{url}/?page=workspace&ds={ds}&scan={scan}")
    page.wait_for_function("window.__refpath && window.__refpath.ready", timeout=READY_MS)
    ms = page.evaluate("window.__refpath.firstFrameMs")
    # The frame's wall-clock time from the page itself: Playwright's polling of `ready`
    # lags behind it by seconds while software WebGL keeps the main thread busy.
    t_frame = (page.evaluate("performance.timeOrigin") + ms) / 1000
    v = page.evaluate("window.__refpath.view()")
    shown = page.evaluate("window.__refpath.scan")
    res = page.evaluate("""performance.getEntriesByType('resource').map(e => ({name: e.name.replace(location.origin, ''),
        start: e.startTime, dur: e.duration, size: e.transferSize}))""")
    ctx.close()
    return {"in_page_ms": ms, "scan": shown, "centred": v["pose"] is not None and math.dist(v["target"][:2], v["pose"][:2]) < 1e-3,
            "resources": sorted(res, key=lambda r: -r["dur"])[:6], "login_to_frame_ms": 1000 * (t_frame - t_click),
            "logged_in_ms": 1000 * (t_logged - t_click)}


def campus_in_view(page, bounds) -> None:
    """Follow off, the whole campus in view (the workspace before follow mode): the scale set
    to the campus while following, then a drag from the pose to the campus centre (a pan,
    which is what turns follow mode off)."""
    x0, y0, x1, y1 = bounds
    box = page.locator("[data-testid=map]").bounding_box()
    across = max(x1 - x0, (y1 - y0) * box["width"] / box["height"]) * 1.05
    metres = across * min(box["width"], box["height"]) / box["width"]  # follow scales the shorter side
    page.fill("[data-testid=follow-metres]", str(round(metres)))
    page.press("[data-testid=follow-metres]", "Enter")
    page.wait_for_function(f"Math.abs(window.__refpath.view().metres - {round(metres)}) < 1")
    page.wait_for_timeout(300)
    v = page.evaluate("window.__refpath.view()")
    scale = 2 ** v["zoom"]
    dx = (v["target"][0] - (x0 + x1) / 2) * scale  # drag right moves the view's centre west
    dy = ((y0 + y1) / 2 - v["target"][1]) * scale  # drag down moves it north (y up)
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(cx, cy)
    page.mouse.down()
    page.mouse.move(cx + dx, cy + dy, steps=12)
    page.mouse.up()
    page.wait_for_function("!window.__refpath.view().follow")


def supervisor_pass(browser, url: str, ds: str, n: int, follow: bool, bounds, start: int, steps: int,
                    dist: Path | None = None) -> dict:
    """Play from `start` for `steps` scans at PLAY_RATE with the workspace's own player."""
    ctx, page, _, _ = logged_in_page(browser, url, dist)
    arrays: dict[str, float] = {}
    page.on("response", lambda r: "/arrays/" in r.url and r.ok and arrays.setdefault(r.url, time.monotonic()))
    page.goto(f"{url}/?page=workspace&ds={ds}&scan={start}")
    page.wait_for_function("window.__refpath && window.__refpath.ready", timeout=READY_MS)
    # The whole run's arrays: at least the MCL run's own, then none new for 3 s (the list grows
    # with the workspace's features).
    deadline = time.monotonic() + READY_MS / 1000
    while time.monotonic() < deadline and (len(arrays) < N_MCL_ARRAYS or time.monotonic() - max(arrays.values()) < 3):
        page.wait_for_timeout(250)
    page.wait_for_timeout(1500)  # their redraw and the other paths
    if not follow:
        campus_in_view(page, bounds)
    page.wait_for_timeout(500)
    view0 = page.evaluate("window.__refpath.view()")
    page.evaluate(INSTRUMENT)
    page.select_option("[data-testid=speed]", str(PLAY_RATE))
    last = min(n, start + steps)
    t0 = time.monotonic()
    cpu0 = chromium_cpu()
    page.click("[data-testid=play]")
    # Until the last scan, or a cap: a pass slower than a third of the rate is measured as far
    # as it got (the player is then paused), not thrown away.
    cap = t0 + 3 * steps / PLAY_RATE + 60
    scan = start
    while scan < last and time.monotonic() < cap:
        page.wait_for_timeout(2000)
        scan = page.evaluate("window.__refpath.scan")
    if scan < n:
        page.click("[data-testid=play]")
    last = min(last, page.evaluate("window.__refpath.scan"))
    wall = time.monotonic() - t0
    cpu1 = chromium_cpu()
    page.wait_for_timeout(1000)
    rec = page.evaluate("window.__bench")
    view1 = page.evaluate("window.__refpath.view()")
    ctx.close()
    return {"follow": follow, "rec": rec, "view0": view0, "view1": view1, "wall_s": wall, "first": start, "last": last, "planned": steps,
            "cpu_s": {k: cpu1.get(k, 0.0) - cpu0.get(k, 0.0) for k in cpu1}}


def analyse(p: dict) -> dict:
    """Per step (player tick) of the pass: the WebGL frame that shows its scan (the first after
    the tick with buffer writes before it), or a drop when none came before the next tick (the
    scan was never on screen); the other frames in between (the same picture drawn again, or
    the previous scan's); the page's own full frame; the player's rate."""
    ch = [c for c in p["rec"]["changes"] if p["first"] < c["scan"] <= p["last"]]
    frames, gl = p["rec"]["frames"], p["rec"]["gl"]
    renders, stepms, content, nframes, dropped, fi, gi = [], [], [], [], [], 0, 0
    for k, c in enumerate(ch):
        t_next = ch[k + 1]["t"] if k + 1 < len(ch) else c["t"] + 1000 / PLAY_RATE
        while fi < len(frames) and frames[fi]["t"] < c["t"]:
            fi += 1
        if fi < len(frames) and frames[fi]["t"] < t_next:
            renders.append(frames[fi]["render"])
            stepms.append(frames[fi]["step"])
        while gi < len(gl) and gl[gi]["start"] < c["t"]:
            gi += 1
        mine = []
        while gi < len(gl) and gl[gi]["start"] < t_next:
            mine.append(gl[gi])
            gi += 1
        nframes.append(len(mine))
        shows = next((f for f in mine if f["w"] > c["w"]), None)
        if shows is None:
            dropped.append(c["scan"])
        else:
            content.append(shows["end"] - c["t"])
    gaps = np.diff([c["t"] for c in ch]) if len(ch) > 1 else np.zeros(0)
    lt = p["rec"]["longtasks"]
    v = p["view1"]
    return {
        "steps": len(ch), "planned": p["planned"], "wall_s": p["wall_s"], "renders": renders, "stepms": stepms, "dropped": dropped,
        "content": content, "frames_per_step": float(np.mean(nframes)) if nframes else float("nan"),
        "no_frame": sum(1 for x in nframes if x == 0),
        "rate": (len(ch) - 1) / ((ch[-1]["t"] - ch[0]["t"]) / 1000) if len(ch) > 1 else float("nan"),
        "gap_p95": pct(list(gaps), 0.95), "gap_max": float(gaps.max()) if gaps.size else float("nan"),
        "late_ticks": int((gaps > 1.5 * 1000 / PLAY_RATE).sum()),
        "longtasks": len(lt), "longtask_ms": sum(lt),
        "cpu_ms": {k: 1000 * x / max(1, len(ch)) for k, x in p["cpu_s"].items()},
        "metres": v["metres"], "centred_at_end": v["pose"] is not None and math.dist(v["target"][:2], v["pose"][:2]) < 1e-3,
    }


def pass_table(fol: dict, base: dict, label: str) -> list[str]:
    """Follow on against the baseline, side by side."""

    def row(name, f, b_, target="", fmt="{:.1f}"):
        ratio = f / b_ if b_ else float("nan")
        return f"| {name} | {fmt.format(f)} | {fmt.format(b_)} | {ratio:.2f}× | {target} |"

    mx = lambda xs: max(xs, default=math.nan)
    return [
        (f"| {label}: per step at {PLAY_RATE} scans/s | follow on ({fol['metres']:.0f} m across) | "
        f"follow off, whole campus ({base['metres']:.0f} m; baseline) | ratio | target |"),
        "|---|---:|---:|---:|---:|",
        row("render: tick to the end of the WebGL frame showing its scan, median (ms)", med(fol["content"]), med(base["content"]),
            f"≤ {TARGET_RENDER_MS}"),
        row("render: same, p95 (ms)", pct(fol["content"], 0.95), pct(base["content"], 0.95), f"≤ {TARGET_RENDER_MS}"),
        row("render: same, max (ms)", mx(fol["content"]), mx(base["content"])),
        row("WebGL frames per step (beside the one showing the scan: the previous picture again)", fol["frames_per_step"],
            base["frames_per_step"], "1", "{:.2f}"),
        row("CPU per step, renderer process (ms)", fol["cpu_ms"].get("renderer", 0), base["cpu_ms"].get("renderer", 0)),
        row("CPU per step, GPU process: SwiftShader (ms)", fol["cpu_ms"].get("gpu-process", 0),
            base["cpu_ms"].get("gpu-process", 0)),
        row("CPU per step, all Chromium processes (ms)", sum(fol["cpu_ms"].values()), sum(base["cpu_ms"].values()),
            f"< {1000 // PLAY_RATE}"),
        row("the page's own render figure (draw() to onAfterRender), median (ms)", med(fol["renders"]),
            med(base["renders"])),
        row("the page's own render figure, p95 (ms)", pct(fol["renders"], 0.95), pct(base["renders"], 0.95)),
        (f"| steps played of planned / dropped (its scan not drawn before the next tick) | {fol['steps']} of {fol['planned']} / "
         f"{len(fol['dropped'])} | {base['steps']} of {base['planned']} / {len(base['dropped'])} | | 0 dropped |"),
        row("the pass's wall-clock time (s)", fol["wall_s"], base["wall_s"], f"{fol['planned'] / PLAY_RATE:.0f}", "{:.0f}"),
        row("player's achieved rate (scans/s)", fol["rate"], base["rate"], str(PLAY_RATE), "{:.2f}"),
        row("gap between ticks, p95 (ms)", fol["gap_p95"], base["gap_p95"], str(1000 // PLAY_RATE), "{:.0f}"),
        row("gap between ticks, max (ms)", fol["gap_max"], base["gap_max"], "", "{:.0f}"),
        f"| ticks later than {1.5 * 1000 / PLAY_RATE:.0f} ms after the previous | {fol['late_ticks']} | {base['late_ticks']} | | 0 |",
        (f"| main-thread long tasks (> 50 ms): count / total ms | {fol['longtasks']} / {fol['longtask_ms']:.0f} | "
        f"{base['longtasks']} / {base['longtask_ms']:.0f} | | |"),
    ]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", default="/work/sim-data/campus-ui")
    ap.add_argument("--store", default="/tmp/ui-bench/store", help="where the dataset's MCL run is kept")
    ap.add_argument("--reps", type=int, default=5, help="cold deep-link loads (0: none)")
    ap.add_argument("--deep-scan", type=int, default=600)
    ap.add_argument("--start", type=int, default=1, help="the pass's first scan")
    ap.add_argument("--steps", type=int, default=0, help="steps of the pass (default: to the last scan)")
    ap.add_argument("--dist", action="append", default=[], metavar="LABEL=DIR",
                    help="also measure this build of frontend/ (served through Playwright), e.g. a patched one")
    ap.add_argument("--only-dist", action="store_true", help="measure the --dist builds only, not the server's")
    ap.add_argument("--out", default="/tmp/bench-ui.md")
    ap.add_argument("--json", default="", help="also write the raw per-step records here")
    ap.add_argument("--from-json", default="", help="no measuring: the tables of a run saved with --json")
    a = ap.parse_args()
    if a.from_json:
        saved = json.loads(Path(a.from_json).read_text())
        return report(saved["meta"], saved["deep_links"], saved["passes"], a.out)
    src = Path(a.dataset)
    if not (src / "manifest.json").is_file():
        raise SystemExit(f"{src}: no dataset; make it with `refpath simulate campus --out {src}`")
    from playwright.sync_api import sync_playwright

    builds: list[tuple[str, Path | None]] = [] if a.only_dist else [("this build", None)]
    builds += [(d.split("=", 1)[0], Path(d.split("=", 1)[1])) for d in a.dist]
    manifest = json.loads((src / "manifest.json").read_text())
    n = manifest["n_scans"]
    profile = (manifest.get("extra") or {}).get("realism", {}).get("profile", "ideal")
    steps = a.steps or n - a.start
    linked = mcl_store(src, Path(a.store))
    bounds = map_bounds(linked)
    meta = {"machine": machine(), "started": f"{datetime.now(UTC):%Y-%m-%d %H:%M}", "load0": load_average(),
            "n": n, "start": a.start, "steps": steps, "dataset": str(src), "deep_scan": a.deep_scan,
            "profile": profile}
    data = Path(tempfile.mkdtemp(prefix="refpath-bench-ui-"))
    srv = start_server(data, linked, {"ann": "supervisor"}, link=True, log=data / "serve.log", reference_run=MCL_RUN)
    deep: dict[str, list] = {}
    passes: dict[str, list] = {}
    try:
        with sync_playwright() as p:
            b = launch_browser(p)
            for label, dist in builds:
                deep[label] = [deep_link(b, srv.url, src.name, a.deep_scan, dist) for _ in range(a.reps)]
                passes[label] = [supervisor_pass(b, srv.url, src.name, n, f, bounds, a.start, steps, dist)
                                 for f in (True, False)]
            b.close()
    finally:
        srv.stop()
    meta["load1"] = load_average()
    meta["cmd"] = (f".venv/bin/python -m bench.bench_ui --dataset {src} --store {a.store} --reps {a.reps}"
                   + (f" --start {a.start}" if a.start != 1 else "") + (f" --steps {a.steps}" if a.steps else "")
                   + "".join(f" --dist '{d}'" for d in a.dist) + (" --only-dist" if a.only_dist else ""))
    if a.json:
        Path(a.json).write_text(json.dumps({"meta": meta, "deep_links": deep, "passes": passes}, indent=1))
    for label, ps in passes.items():
        for x in ps:
            print(f"{label}, follow {'on' if x['follow'] else 'off'}: scans {x['first']}-{x['last']} in {x['wall_s']:.0f} s",
                  file=sys.stderr)
    return report(meta, deep, passes, a.out)


def report(meta: dict, deep: dict, passes: dict, out: str) -> None:
    """The run's Markdown section: per build, the passes side by side and the deep links."""
    n, start, steps, src = meta["n"], meta["start"], meta["steps"], Path(meta["dataset"])
    deep_scan, started = meta["deep_scan"], meta["started"]
    lines = [
        f"## A supervisor's pass through {n} scans, follow mode on and off (issue 26; {started} UTC)",
        "",
        f"Dataset `{src.name}` ({src}, `refpath simulate campus --profile {meta.get('profile', 'ideal')}`), a real MCL run",
        f"(`refpath run mcl`, artifact mcl/{MCL_RUN}: virtual 2D scans, particles, signals). The workspace's own player",
        f"at {PLAY_RATE} scans/s from scan {start} to {start + steps} in a {VIEW['width']}×{VIEW['height']} window,",
        "after the whole run's arrays have loaded; the same server and browser for every pass.",
        f"Command: `{meta['cmd']}`",
        f"Machine: {meta['machine']}. Load average {meta['load0']} at the start, {meta['load1']} at the end (shared with other",
        "sessions). Headless Chromium renders WebGL in software (SwiftShader, in its GPU process).",
        "",
    ]
    for label, ps in passes.items():
        fol, base = (analyse(x) for x in ps)
        lines += pass_table(fol, base, label)
        lines += [
            "",
            (f"Follow mode held through the pass (the view centred on the last pose at the end): "
            f"{'yes' if fol['centred_at_end'] else 'NO'}; the baseline's view stayed put: "
            f"{'yes' if ps[1]['view0']['target'] == ps[1]['view1']['target'] else 'NO'}."),
            (f"Dropped steps (scan numbers): follow on {fol['dropped'][:20]}, off {base['dropped'][:20]}."
             if fol["dropped"] or base["dropped"] else
             "No step dropped: every tick's scan of both passes was drawn before the next tick."),
            "",
        ]
        ff = deep[label]
        if ff:
            first = [f["in_page_ms"] for f in ff]
            l2f = [f["login_to_frame_ms"] for f in ff]
            ok_scan = all(f["scan"] == deep_scan and f["centred"] for f in ff)
            lines += [
                f"| {label}: deep link `?page=workspace&ds={src.name}&scan={deep_scan}`, {len(ff)} cold loads | median | p90 | target |",
                "|---|---:|---:|---:|",
                (f"| navigation start to the first full frame of scan {deep_scan} (ms) | {med(first):.0f} | "
                f"{pct(first, 0.9):.0f} | ≤ {TARGET_FIRST_FRAME_MS} |"),
                f"| login click to that frame, incl. the datasets page (ms) | {med(l2f):.0f} | {pct(l2f, 0.9):.0f} | |",
                "",
                (f"First-frame samples (ms): {', '.join(f'{x:.0f}' for x in first)}; every load showed scan {deep_scan} "
                f"centred on its pose: {'yes' if ok_scan else 'NO'}. Slowest requests of the last load (ms from navigation start):"),
                "",
                *[f"- `{r['name'][:90]}`: {r['dur']:.0f} ms from {r['start']:.0f} ms, {r['size'] or 0} B"
                  for r in ff[-1]["resources"]],
                "",
            ]
    lines += [
        "`render` is the UI's own cost per step, from the player's tick to the end of the WebGL frame that shows the",
        "tick's scan (its last draw call; a clear starts a frame; buffers written before it): the scan's layers (virtual",
        "scan coloured by wall distance, walls it sees, particles, 2σ ellipses, pose) and, in follow mode, the view's",
        "move. The page's own render figure ends at the first frame after the tick, which in a build that redraws at once",
        "after setProps still shows the previous scan. The GPU process's work (SwiftShader executing the frames) is in",
        "neither: it shows in the CPU per step, the player's achieved rate and the main thread's long tasks.",
        "",
    ]
    text = "\n".join(lines)
    Path(out).write_text(text)
    print(text)


if __name__ == "__main__":
    main()

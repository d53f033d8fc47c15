"""UI speed in the browser (Debian's Chromium, headless, software WebGL): the supervision
workspace of a dataset (default: the 924-scan simulated `campus`), measured with
performance.now() inside the page and read back through Playwright.

- first full frame: from the workspace URL's navigation start (already logged in) to the
  first frame that shows the map, the reference path and the current scan's points;
  a fresh browser context per repetition (cold HTTP cache), plus the login-to-frame span;
- stepping: ArrowRight presses; per step, `render` = building the scan's layers plus
  deck.gl's draw (to onAfterRender), `step` = key handler to the full frame (includes the
  scan's download when prefetching has not got it yet). Two paces: 10 scans/s (play at
  10x) and as fast as keys arrive.

The reference is a real MCL run of the dataset (virtual 2D scans, particles, signals:
what the workspace streams), computed once into `--store` with `refpath run mcl` (about
a minute per 1000 scans) and reused by later runs.

Usage: .venv/bin/python -m bench.bench_ui [--dataset DIR] [--store DIR] [--reps 5] [--steps 100] [--out docs/benchmarks-ui.md]
The dataset folder is made with `refpath simulate campus --out DIR` (a few minutes).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

from tests.e2e.harness import PASSWORD, REFPATH, launch_browser, start_server

MCL_RUN = "ui-bench-mcl"
VIEW = {"width": 1400, "height": 850}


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


def med(xs):
    return statistics.median(xs) if xs else float("nan")


def pct(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, round(q * (len(xs) - 1)))] if xs else float("nan")


def machine() -> str:
    cpu = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout.splitlines()
    model = next((line.split(":", 1)[1].strip() for line in cpu if line.startswith("Model name")), "?")
    load = Path("/proc/loadavg").read_text().split()[:3]
    chromium = subprocess.run(["/usr/bin/chromium", "--version"], capture_output=True, text=True, check=False).stdout.strip()
    return f"{subprocess.run(['nproc'], capture_output=True, text=True, check=False).stdout.strip()} cores, {model}; " \
           f"load average {' '.join(load)} at the start; {chromium}; Python {platform.python_version()}"


def first_frame(browser, url: str, ds: str) -> dict:
    ctx = browser.new_context(viewport=VIEW)
    page = ctx.new_page()
    page.goto(url + "/")
    page.fill("input[name=username]", "ann")
    page.fill("input[name=password]", PASSWORD)
    t_click = time.time()
    page.click("button[type=submit]")
    page.wait_for_selector("[data-testid=whoami]")
    t_logged = time.time()
    page.goto(f"{url}/?page=workspace&ds={ds}#scan=400")
    page.wait_for_function("window.__refpath && window.__refpath.ready", timeout=120_000)
    ms = page.evaluate("window.__refpath.firstFrameMs")
    # The frame's wall-clock time from the page itself: Playwright's polling of `ready`
    # lags behind it by seconds while software WebGL keeps the main thread busy.
    t_frame = (page.evaluate("performance.timeOrigin") + ms) / 1000
    res = page.evaluate("""performance.getEntriesByType('resource').map(e => ({name: e.name.replace(location.origin, ''),
        start: e.startTime, dur: e.duration, size: e.transferSize}))""")
    ctx.close()
    return {"in_page_ms": ms, "resources": sorted(res, key=lambda r: -r["dur"])[:6], "login_to_frame_ms": 1000 * (t_frame - t_click), "logged_in_ms": 1000 * (t_logged - t_click)}


def stepping(browser, url: str, ds: str, steps: int, pace_ms: float | None) -> dict:
    ctx = browser.new_context(viewport=VIEW)
    page = ctx.new_page()
    page.goto(url + "/")
    page.fill("input[name=username]", "ann")
    page.fill("input[name=password]", PASSWORD)
    page.click("button[type=submit]")
    page.wait_for_selector("[data-testid=whoami]")
    page.goto(f"{url}/?page=workspace&ds={ds}#scan=100")
    page.wait_for_function("window.__refpath && window.__refpath.ready", timeout=120_000)
    page.wait_for_timeout(1500)  # let the first prefetches land
    page.evaluate("window.__refpath.steps.length = 0; window.__refpath.renders.length = 0")
    for _ in range(steps):
        page.keyboard.press("ArrowRight")
        if pace_ms:
            page.wait_for_timeout(pace_ms)
    page.wait_for_function(f"window.__refpath.scan === {100 + steps}", timeout=30_000)
    page.wait_for_timeout(1500)
    r = page.evaluate("({steps: window.__refpath.steps, renders: window.__refpath.renders})")
    ctx.close()
    return r


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", default="/work/sim-data/campus")
    ap.add_argument("--store", default="/tmp/ui-bench/store", help="where the dataset's MCL run is kept")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--out", default="docs/benchmarks-ui.md")
    a = ap.parse_args()
    src = Path(a.dataset)
    if not (src / "manifest.json").is_file():
        raise SystemExit(f"{src}: no dataset; make it with `refpath simulate campus --out {src}`")
    from playwright.sync_api import sync_playwright

    linked = mcl_store(src, Path(a.store))
    mach = machine()
    data = Path(tempfile.mkdtemp(prefix="refpath-bench-ui-"))
    srv = start_server(data, linked, {"ann": "supervisor"}, link=True, log=data / "serve.log", reference_run=MCL_RUN)
    try:
        with sync_playwright() as p:
            b = launch_browser(p)
            ff = [first_frame(b, srv.url, src.name) for _ in range(a.reps)]
            paced = stepping(b, srv.url, src.name, a.steps, 100)
            fast = stepping(b, srv.url, src.name, a.steps, None)
            b.close()
    finally:
        srv.stop()
    first = [f["in_page_ms"] for f in ff]
    l2f = [f["login_to_frame_ms"] for f in ff]
    logged = [f["logged_in_ms"] for f in ff]
    rows = [
        ("first full frame, from the workspace URL (ms)", med(first), pct(first, 0.9), 2000),
        ("login click to the datasets page (argon2 check, me, datasets) (ms)", med(logged), pct(logged, 0.9), None),
        ("login click to first full frame, incl. the datasets page (ms)", med(l2f), pct(l2f, 0.9), None),
        ("step render at 10 scans/s (ms)", med(paced["renders"]), pct(paced["renders"], 0.95), 16),
        ("step to full frame at 10 scans/s (ms)", med(paced["steps"]), pct(paced["steps"], 0.95), None),
        ("step render, keys as fast as they come (ms)", med(fast["renders"]), pct(fast["renders"], 0.95), 16),
        ("step to full frame, keys as fast as they come (ms)", med(fast["steps"]), pct(fast["steps"], 0.95), None),
    ]
    lines = [
        "# UI speed (supervision workspace, in the browser)",
        "",
        f"Dataset `{src.name}` ({src}) with a real MCL reference run (`refpath run mcl`, artifact mcl/{MCL_RUN}:",
        f"virtual 2D scans, particles, signals), {a.reps} cold-cache page loads, {a.steps} steps per pace.",
        f"Command: `.venv/bin/python -m bench.bench_ui --dataset {src} --store {a.store} --reps {a.reps} --steps {a.steps}`",
        f"Machine: {mach}. Headless Chromium renders WebGL in software (SwiftShader); the machine",
        "is shared with other developers' jobs, so figures are noisy.",
        "",
        "| measure | median | p90 / p95 | target |",
        "|---|---:|---:|---:|",
        *[f"| {n} | {m:.1f} | {q:.1f} | {f'≤ {t}' if t else ''} |" for n, m, q, t in rows],
        "",
        f"First-frame samples (ms): {', '.join(f'{x:.0f}' for x in first)}.",
        "Slowest requests of the last page load (ms, from navigation start):",
        "",
        *[f"- `{r['name'][:90]}`: {r['dur']:.0f} ms from {r['start']:.0f} ms, {r['size'] or 0} B" for r in ff[-1]["resources"]],
        "",
        (f"Steps recorded: {len(paced['renders'])} paced, {len(fast['renders'])} fast "
         "(a step superseded by the next key before its scan arrived records no full frame)."),
        "",
        "`render` is the UI's own cost per scan (layers for the scan's points coloured by wall distance,",
        "pose, selection; deck.gl draw); `step to full frame` adds waiting for the scan's points when the",
        "prefetch has not fetched them yet.",
        "No peer UI exists to run side by side; the targets are the issue's (2 s, 16 ms).",
        "",
    ]
    Path(a.out).write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()

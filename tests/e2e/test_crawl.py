"""A crawl of the demo as each of its accounts: `refpath demo` (a short campus-mini, every
pipeline as a job, then the UI it serves), and a real browser that logs in as the admin, a
supervisor, the submitter and the viewer, follows every link of every page, steps the
workspace through every scan with every reference run and every layer, and fails on any 5xx,
any 4xx not listed in EXPECTED_4XX, any console error and any uncaught page error."""

from __future__ import annotations

import os
import re
import subprocess
import time
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

import pytest

from .conftest import ARTIFACTS
from .harness import CHROMIUM, REFPATH, ROOT, free_port, launch_browser, write_submission

# The demo's pipelines (about a minute on an idle machine) and four browser sessions; on two
# shared cores under load both take several times longer than the suite's 600 s default.
pytestmark = [pytest.mark.slow, pytest.mark.timeout(1500)]

SCANS = 10  # `refpath demo --scans 10`: every pipeline of the demo, on the first 10 scans
DS = f"campus-mini-{SCANS}"
VIEW = {"width": 1200, "height": 760}

# The 4xx a crawl meets on purpose, by role: (status, method, path regex). Anything else fails.
ANON = [(401, "GET", r"/api/auth/me")]  # the login page asks who is logged in first
EXPECTED_4XX: dict[str, list[tuple[int, str, str]]] = {
    "admin": ANON,
    "supervisor": ANON + [(403, "GET", r"/api/admin/users")],
    "submitter": ANON + [(403, "GET", r"/api/admin/users")],
    "viewer": ANON + [(403, "GET", r"/api/admin/users"), (403, "POST", rf"/api/datasets/{DS}/submissions")],
}
# Refusals probed on purpose (the UI does not offer them): role -> [(method, path, status)].
PROBES: dict[str, list[tuple[str, str, int]]] = {
    "admin": [("GET", "/api/admin/users", 200)],
    "supervisor": [("GET", "/api/admin/users", 403)],
    "submitter": [("GET", "/api/admin/users", 403)],
    "viewer": [("GET", "/api/admin/users", 403), ("POST", f"/api/datasets/{DS}/submissions?method=x&filename=x.tum", 403)],
}
LONG_LIVED = re.compile(r"/stream\b|/events\b")  # server-sent events: open until the page goes


def _accounts() -> dict[str, tuple[str, str]]:
    """The first demo account of each role: role -> (username, password)."""
    from backend.cli.demo import DEMO_ACCOUNTS

    out: dict[str, tuple[str, str]] = {}
    for user, role, password in DEMO_ACCOUNTS:
        out.setdefault(role, (user, password))
    return out


@dataclass
class Demo:
    url: str
    data_dir: Path
    proc: subprocess.Popen
    log: Path


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    if not Path(CHROMIUM).exists():
        pytest.skip(f"{CHROMIUM} is not installed (make setup installs Debian's chromium)")
    if not (ROOT / "frontend" / "dist" / "index.html").is_file():
        pytest.skip("frontend/dist is not built (make frontend)")
    pytest.importorskip("playwright.sync_api", reason="the playwright Python package is not installed")
    data = tmp_path_factory.mktemp("refpath-demo")
    env = {**os.environ, "REFPATH_DATA_DIR": str(data), "REFPATH_SCHEDULER": ""}
    env.pop("REFPATH_DATABASE_URL", None)
    port = free_port()
    log = data / "demo.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen([str(REFPATH), "demo", "--scans", str(SCANS), "--host", "127.0.0.1",
                                 "--port", str(port)], env=env, stdout=out, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 540  # the pipelines run first: about a minute on an idle machine
    while True:
        try:
            urllib.request.urlopen(url + "/api/health", timeout=2).read()
            break
        except OSError:
            if proc.poll() is not None or time.monotonic() > deadline:
                proc.kill()
                proc.wait()
                pytest.fail(f"refpath demo did not come up (exit {proc.poll()}):\n{log.read_text()[-3000:]}")
            time.sleep(0.5)
    yield Demo(url, data, proc, log)
    proc.terminate()
    try:
        proc.wait(30)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


@pytest.fixture(scope="module")
def browser(demo):
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = launch_browser(p)
        yield b
        b.close()


@dataclass
class Crawl:
    """Everything one browser context met: failed answers, console errors, page errors."""

    base: str
    http: list[tuple[int, str, str]] = field(default_factory=list)  # (status, method, path?query) of >= 400
    failed: list[str] = field(default_factory=list)  # requests without an answer
    console: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)  # page errors and error banners
    pending: dict[object, str] = field(default_factory=dict)
    leaving: bool = False  # a navigation we started: it may abort what the old page had open
    visited: list[str] = field(default_factory=list)
    t0: float = field(default_factory=time.monotonic)
    echo: bool = False  # print each step (for a manual run)

    def step(self, what: str) -> None:
        line = f"{time.monotonic() - self.t0:6.1f} s {what}"
        self.visited.append(line)
        if self.echo:
            print(line, flush=True)

    def attach(self, page) -> None:
        def path(u: str) -> str:
            s = urlsplit(u)
            return s.path + (f"?{s.query}" if s.query else "")

        def on_request(r):
            if r.url.startswith(self.base) and not LONG_LIVED.search(r.url):
                self.pending[r] = path(r.url)

        def on_done(r):
            self.pending.pop(r, None)

        def on_failed(r):
            self.pending.pop(r, None)
            why = r.failure or ""
            if not (self.leaving or LONG_LIVED.search(r.url)) or "ERR_ABORTED" not in why:
                self.failed.append(f"{r.method} {path(r.url)}: {why}")

        def on_response(r):
            if r.status >= 400 and r.url.startswith(self.base):
                self.http.append((r.status, r.request.method, path(r.url)))

        def on_console(m):
            if m.type == "error":
                loc = m.location or {}
                self.console.append(f"{m.text} [{path(loc.get('url', ''))}]")

        page.on("request", on_request)
        page.on("requestfinished", on_done)
        page.on("requestfailed", on_failed)
        page.on("response", on_response)
        page.on("console", on_console)
        page.on("pageerror", lambda e: self.errors.append(f"page error: {e}"))

    def settle(self, page, quiet_s: float = 0.4, timeout_s: float = 60.0) -> None:
        """Until no request of the page is open (but its event streams) for `quiet_s`."""
        end = time.monotonic() + timeout_s
        quiet_since = None
        while time.monotonic() < end:
            if self.pending:
                quiet_since = None
            elif quiet_since is None:
                quiet_since = time.monotonic()
            elif time.monotonic() - quiet_since >= quiet_s:
                break
            page.wait_for_timeout(100)
        else:
            self.errors.append(f"{page.url}: requests open for {timeout_s:.0f} s: {sorted(self.pending.values())}")
        banners = page.eval_on_selector_all("[data-testid=load-error]", "els => els.map(e => e.textContent)")
        self.errors += [f"{page.url}: error banner: {b}" for b in banners]

    def goto(self, page, url: str) -> None:
        self.leaving = True
        page.goto(url)
        self.leaving = False
        self.step(f"loaded {url}")
        self.settle(page)
        self.step("settled")

    def unexpected(self, role: str) -> list[str]:
        allowed = EXPECTED_4XX[role]
        bad = [f"{st} {m} {p}" for st, m, p in self.http
               if st >= 500 or not any(st == a and m == am and re.fullmatch(ap, p.split("?")[0])
                                       for a, am, ap in allowed)]
        # Chromium logs each failed answer as a console error; the expected ones are not errors.
        expected_paths = {p.split("?")[0] for st, m, p in self.http if f"{st} {m} {p}" not in bad}
        console = [c for c in self.console
                   if not (c.startswith("Failed to load resource: the server responded with a status of 4")
                           and c.rsplit("[", 1)[-1].rstrip("]").split("?")[0] in expected_paths)]
        return ([f"HTTP {b}" for b in bad] + [f"no answer: {f}" for f in self.failed]
                + [f"console: {c}" for c in console] + self.errors)


def _login(page, crawl: Crawl, username: str, password: str) -> None:
    crawl.goto(page, crawl.base + "/")
    page.fill("input[name=username]", username)
    page.fill("input[name=password]", password)
    page.click("button[type=submit]")
    page.wait_for_selector("[data-testid=whoami]")
    crawl.settle(page)


def _page_of(url: str, every_reference: bool) -> str:
    """The page a link opens: page, dataset and reference run; the workspace's scan and
    selection in the URL are a place on that page, not another page."""
    s = urlsplit(url)
    q = {k: v[0] for k, v in parse_qs(s.query).items()}
    keep = ("page", "ds", "traj") if every_reference else ("page", "ds")
    query = "&".join(f"{k}={q[k]}" for k in keep if k in q)
    return f"{s.scheme}://{s.netloc}{s.path}" + (f"?{query}" if query else "")


def _links(page, base: str, every_reference: bool) -> list[str]:
    hrefs = page.eval_on_selector_all("a[href]", "els => els.map(e => e.href)")
    return [_page_of(h, every_reference) for h in hrefs if h.startswith(base + "/") and "/viewer3d/" not in h]


def _scan(page) -> int:
    return int(page.get_attribute("[data-testid=scan-status]", "data-scan"))


def _workspace(page, crawl: Crawl, n: int, layers: bool) -> list[str]:
    """Every scan forward, then (`layers`) every layer on and off; returns the runs offered
    as the reference."""
    page.wait_for_function("window.__refpath && window.__refpath.ready", timeout=30_000)
    crawl.settle(page)
    page.keyboard.press("Home")
    page.wait_for_function("document.querySelector('[data-testid=scan-status]').dataset.scan === '1'")
    for s in range(2, n + 1):
        page.keyboard.press("ArrowRight")
        page.wait_for_function(f"document.querySelector('[data-testid=scan-status]').dataset.scan === '{s}'")
    crawl.settle(page)
    page.keyboard.press("Home")
    boxes = page.locator(".side input[type=checkbox]")
    for i in range(boxes.count() if layers else 0):
        for _ in range(2):
            boxes.nth(i).click()
            crawl.settle(page, quiet_s=0.2)
    assert _scan(page) == 1
    return page.eval_on_selector_all("[data-testid=traj] option", "els => els.map(e => e.value)")


def _probe(page, method: str, path: str) -> int:
    return page.evaluate("""async ([method, path]) => {
        const csrf = (await (await fetch('/api/auth/me')).json()).csrf_token;
        const r = await fetch(path, {method, headers: csrf ? {'X-CSRF-Token': csrf} : {},
                                     body: method === 'GET' ? undefined : 'not a trajectory'});
        return r.status;
    }""", [method, path])


def _visit(page, crawl: Crawl, url: str, role: str, facts: dict, state: dict) -> list[str]:
    """Open one page and do what it offers; returns the pages it links to (beyond `url`)."""
    crawl.goto(page, url)
    q = {k: v[0] for k, v in parse_qs(urlsplit(url).query).items()}
    kind = q.get("page", "datasets")
    more: list[str] = []
    if kind == "workspace":
        n = int(page.evaluate(f"fetch('/api/datasets/{q['ds']}').then(r => r.json())")["n_scans"])
        trajs = _workspace(page, crawl, n, layers="traj" not in q)  # the same layers with any reference
        facts["scans"] = n
        if "traj" not in q:
            facts["trajectories"] = len(trajs)
            if state["every_reference"]:  # what the run picker navigates to
                more += [f"{url}&traj={t}" for t in trajs]
    elif kind == "results":
        page.wait_for_selector("[data-testid=results-table]")
        crawl.settle(page)
        for b in page.locator("[data-testid=results-table] button, [data-plot] button").all():
            with page.expect_download() as dl:
                b.click()
            assert dl.value.suggested_filename
            facts["downloads"] += 1
    elif kind == "submissions" and state.get("upload") is not None:
        page.set_input_files("[data-testid=upload-file]", str(state.pop("upload")))
        page.fill("[data-testid=upload-method]", f"crawl-{role}")
        page.click("[data-testid=upload]")
        page.wait_for_selector("[role=alert]:has-text('submission #')")
        # Scored, or waiting for the dataset's first released mask (the demo releases none).
        status = page.wait_for_function(
            "(() => { const td = document.querySelector('[data-submission] td.status');"
            " const s = td ? td.textContent : ''; return /^(scored|waiting|failed)/.test(s) && s; })()",
            timeout=90_000).json_value()
        crawl.settle(page)
        assert not status.startswith("failed"), f"the crawl's submission: {status}"
        facts["uploaded"] = status
    elif kind == "admin":
        if role == "admin":
            for card in ("admin-users", "admin-tokens", "admin-jobs", "admin-masks"):
                page.wait_for_selector(f"[data-testid={card}] h2")
        else:
            page.wait_for_selector(f"text=Administration is for admins; you are {role}")
    return more + _links(page, crawl.base, state["every_reference"])


def _crawl_role(browser, demo: Demo, role: str, upload: Path | None, every_reference: bool) -> tuple[Crawl, dict]:
    """`every_reference`: open the workspace with each run as its reference (a page load
    each, the slow part of the crawl: one role does it, the others open the default)."""
    user, password = _accounts()[role]
    ctx = browser.new_context(viewport=VIEW, accept_downloads=True)
    page = ctx.new_page()
    crawl = Crawl(demo.url, echo=bool(os.environ.get("REFPATH_CRAWL_ECHO")))
    crawl.attach(page)
    facts: dict = {"trajectories": 0, "scans": 0, "downloads": 0, "pages": 0}
    state = {"every_reference": every_reference, "upload": upload}
    def failed(at: str, e: Exception) -> None:
        shot = ARTIFACTS / f"crawl-{role}-{len(crawl.visited)}.png"
        shot.parent.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(shot))
        crawl.errors.append(f"{at}: {type(e).__name__}: {str(e).splitlines()[0]} (screenshot {shot})")

    try:
        try:
            _login(page, crawl, user, password)
            assert page.text_content("[data-testid=whoami]").startswith(f"{user} ({role})")
        except Exception as e:  # noqa: BLE001 - reported with the rest
            failed(f"login as {user}", e)
            return crawl, facts
        todo = [f"{demo.url}/?page=datasets", f"{demo.url}/?page=admin"]  # admin: every role, to see the refusal
        seen: set[str] = set()
        while todo:
            url = todo.pop(0)
            if url in seen:
                continue
            seen.add(url)
            try:
                todo += [u for u in _visit(page, crawl, url, role, facts, state) if u not in seen]
            except Exception as e:  # noqa: BLE001 - reported with the rest; the crawl goes on
                failed(url, e)
        facts["pages"] = len(seen)
        facts["probes"] = {f"{m} {p}": _probe(page, m, p) for m, p, _ in PROBES[role]}
        crawl.settle(page)
    finally:
        crawl.leaving = True  # closing aborts the page's open streams
        ctx.close()
    return crawl, facts


def test_demo_crawl_as_each_role(demo, browser, tmp_path):
    """Submitter first: its upload gives the others a submission to see."""
    upload = write_submission(demo.data_dir, DS, tmp_path / "crawl.tum")
    problems: dict[str, list[str]] = {}
    facts: dict[str, dict] = {}
    for role in ("submitter", "admin", "supervisor", "viewer"):
        crawl, facts[role] = _crawl_role(browser, demo, role, upload if role == "submitter" else None,
                                         every_reference=role == "supervisor")
        problems[role] = crawl.unexpected(role)
        for method, path, want in PROBES[role]:
            got = facts[role].get("probes", {}).get(f"{method} {path}")
            if got != want:
                problems[role].append(f"probe {method} {path}: {got}, expected {want}")
    report = "\n".join(f"{role}: {p}" for role, ps in problems.items() for p in ps)
    assert not report, f"the crawl met:\n{report}\n(demo log: {demo.log})"
    for role, f in facts.items():
        # Not a crawl of nothing: every role reached the workspace with every run and scan.
        assert f["scans"] == SCANS and f["trajectories"] >= 8 and f["pages"] >= 5, (role, f)
    assert facts["admin"]["downloads"] >= 4 and facts["submitter"].get("uploaded"), facts

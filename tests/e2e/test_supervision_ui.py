"""The supervision workspace in a real browser against a real `refpath serve`: keyboard
marking, submit, two supervisors reaching a consensus, a 409 resolved by merging; a failed
request shown as an error with a retry (not as "no data"); follow mode, deep links, the
layout at 1366x768; the results page's combined error charts."""

from __future__ import annotations

import json
import math
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

import pytest

from .harness import login

pytestmark = pytest.mark.slow  # a real server and browser: about 2 minutes on this machine

DS = "campus-mini"
VIEW = {"width": 1200, "height": 760}
READY_MS = 90_000  # the first frame; generous, as the machine is shared with other test runs


def _open(browser, server, user, hash_="&scan=40", viewport=VIEW, setup=None):
    ctx = browser.new_context(viewport=viewport)
    if setup:
        setup(ctx)
    page = ctx.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    login(page, server, user, DS, hash_)
    page.wait_for_function("window.__refpath && window.__refpath.ready", timeout=READY_MS)
    return ctx, page, errors


def _scan(page) -> int:
    return int(page.get_attribute("[data-testid=scan-status]", "data-scan"))


def _wait_saved(page):
    page.wait_for_function(
        "document.querySelector('[data-testid=my-state]')?.textContent.includes('saved')"
        " && !document.querySelector('[data-testid=my-state]').textContent.includes('saving')", timeout=10_000)


def _my_annotation(page, traj: int) -> dict:
    anns = page.evaluate(f"""async () => {{
        const me = await (await fetch('/api/auth/me')).json();
        const all = await (await fetch('/api/datasets/{DS}/annotations?trajectory_id={traj}')).json();
        return all.filter(a => a.user_id === me.user.id);
    }}""")
    assert len(anns) == 1, anns
    return anns[0]


def _invalid(a: dict) -> list[list[int]]:
    return [[r["first"], r["last"]] for r in a["ranges"] if r["label"] == "invalid"]


def _mark(page, first: int, last: int):
    """Go to `first` and `last` with the keyboard (Shift+arrows for tens) and label invalid."""
    def go(target: int):
        while _scan(page) != target:
            d = target - _scan(page)
            page.keyboard.press(("Shift+" if abs(d) >= 10 else "") + ("ArrowRight" if d > 0 else "ArrowLeft"))
    go(first)
    page.keyboard.press("[")
    go(last)
    page.keyboard.press("]")
    page.wait_for_selector(f"[data-testid=selection]:has-text('selection {first}–{last}')")
    page.keyboard.press("i")
    _wait_saved(page)


def test_supervisors_mark_submit_and_agree(server, browser, artifacts):
    ctx_a, ann, errors_a = _open(browser, server, "ann")
    assert _scan(ann) == 40  # the deep link
    ann.keyboard.press("ArrowRight")
    assert _scan(ann) == 41
    ann.keyboard.press("Shift+ArrowLeft")
    assert _scan(ann) == 31
    assert "scan=31" in ann.url and "#" not in ann.url  # the URL follows the supervisor (replaceState)
    _mark(ann, 50, 60)
    a = _my_annotation(ann, server.trajectory_id)
    assert _invalid(a) == [[50, 60]]
    assert a["ranges"][0] == {"first": 1, "last": 49, "label": "valid", "comment": ""}
    ann.fill("[data-testid=comment]", "MCL off the walls by a metre")
    ann.click("[data-testid=save-comment]")
    _wait_saved(ann)
    ann.screenshot(path=str(artifacts / "workspace-marked.png"))
    ann.click("[data-testid=submit]")
    ann.wait_for_selector("[data-testid=my-state]:has-text('submitted')")
    a = _my_annotation(ann, server.trajectory_id)
    assert a["state"] == "submitted"
    assert [r["comment"] for r in a["ranges"] if r["label"] == "invalid"] == ["MCL off the walls by a metre"]

    # A second supervisor in a second browser context: marks, undoes, marks again, submits.
    ctx_b, bob, errors_b = _open(browser, server, "bob", "#scan=20")  # the older hash form still opens there
    assert _scan(bob) == 20
    _mark(bob, 30, 33)
    bob.keyboard.press("Control+z")
    _wait_saved(bob)
    assert _invalid(_my_annotation(bob, server.trajectory_id)) == []
    bob.keyboard.press("Control+Shift+z")
    _wait_saved(bob)
    assert _invalid(_my_annotation(bob, server.trajectory_id)) == [[30, 33]]
    bob.keyboard.press("Control+z")
    _wait_saved(bob)
    _mark(bob, 48, 60)
    bob.click("[data-testid=submit]")
    bob.wait_for_selector("[data-testid=my-state]:has-text('submitted')")

    # Both see the consensus (48-49 are contested 1:1, so not valid): 120 - 13 valid, pushed
    # to them by server-sent events.
    for page in (ann, bob):
        assert page.evaluate("window.__refpath.live") == "sse"
        page.wait_for_selector("[data-testid=consensus]:has-text('107 of 120 scans valid, from 2 annotation')",
                               timeout=10_000)
    # Where the event stream is refused (an old server, a proxy), the workspace polls instead.
    ctx_c = browser.new_context(viewport=VIEW)
    ctx_c.route("**/annotations/stream*", lambda route: route.fulfill(status=404, body="{}"))
    carl = ctx_c.new_page()
    login(carl, server, "ann", DS, "#scan=40")
    carl.wait_for_function("window.__refpath && window.__refpath.live === 'polling'", timeout=30_000)
    carl.wait_for_selector("[data-testid=consensus]:has-text('107 of 120 scans valid')", timeout=10_000)
    ctx_c.close()
    ann.wait_for_selector("[data-testid=consensus]:has-text('contested: 48–49')")
    ann.keyboard.press("?")
    ann.wait_for_selector("[data-testid=help]:has-text('undo / redo')")
    ann.screenshot(path=str(artifacts / "workspace-help.png"))
    ann.keyboard.press("Escape")
    ann.click("[data-testid=help]")
    ann.screenshot(path=str(artifacts / "workspace-consensus.png"))
    assert errors_a == [] and errors_b == []
    ctx_a.close()
    ctx_b.close()


def test_conflicting_edit_shows_409_and_merges(server, browser, artifacts):
    ctx_1, tab1, _ = _open(browser, server, "ann", "#scan=90")
    if tab1.locator("button:has-text('Reopen')").count():
        tab1.click("button:has-text('Reopen')")
        tab1.wait_for_selector("[data-testid=my-state]:has-text('draft')")
    # Meanwhile the same supervisor marks 100-105 from another window (here: a direct API call).
    status = tab1.evaluate(f"""async () => {{
        const me = await (await fetch('/api/auth/me')).json();
        const a = (await (await fetch('/api/datasets/{DS}/annotations?trajectory_id={server.trajectory_id}')).json())
            .find(x => x.user_id === me.user.id);
        const ranges = a.ranges.flatMap(r => r.first <= 100 && 105 <= r.last && r.label === 'valid'
            ? [{{...r, last: 99}}, {{first: 100, last: 105, label: 'invalid', comment: ''}}, {{...r, first: 106}}] : [r]);
        const r = await fetch('/api/annotations/' + a.id, {{method: 'PUT', body: JSON.stringify({{version: a.version, ranges}}),
            headers: {{'Content-Type': 'application/json', 'X-CSRF-Token': me.csrf_token}}}});
        return r.status;
    }}""")
    assert status == 200
    # Back in the first window (still at the old version): the edit gets a 409.
    tab1.keyboard.press("ArrowRight")
    tab1.keyboard.press("i")
    try:
        tab1.wait_for_selector("[data-testid=conflict]", timeout=10_000)
    except Exception:
        tab1.screenshot(path=str(artifacts / "conflict-fail.png"))
        raise
    text = tab1.inner_text("[data-testid=conflict]")
    assert "changed meanwhile" in text and "Merge" in text
    tab1.screenshot(path=str(artifacts / "workspace-conflict.png"))
    tab1.click("[data-testid=merge]")
    tab1.wait_for_selector("[data-testid=conflict]", state="detached")
    _wait_saved(tab1)
    a = _my_annotation(tab1, server.trajectory_id)
    assert _invalid(a) == [[50, 60], [91, 91], [100, 105]], json.dumps(a["ranges"])
    ctx_1.close()


def test_release_then_submission_is_scored(server, browser, artifacts, tmp_path):
    from .harness import write_submission

    ctx, ann, errors = _open(browser, server, "ann")
    ann.click("[data-testid=approve-bob]")
    ann.wait_for_selector("[data-annotation=bob]:has-text('approved')")
    ann.click("[data-testid=release]")
    ann.wait_for_selector(".toast:has-text('released mask version 1')")
    ctx.close()

    sam_ctx = browser.new_context(viewport=VIEW)
    sam = sam_ctx.new_page()
    login(sam, server, "sam")
    sam.goto(f"{server.url}/?page=submissions&ds={DS}")
    sam.set_input_files("[data-testid=upload-file]", str(write_submission(server.data_dir, DS, tmp_path / "run.tum")))
    sam.fill("[data-testid=upload-method]", "my-slam")
    sam.click("[data-testid=upload]")
    sam.wait_for_selector("[data-testid=submissions] tr[data-submission] td.status:has-text('scored')", timeout=150_000)
    rms = float(sam.inner_text("[data-testid=submissions] tr[data-submission] td.rms_pos"))
    assert 0.05 < rms < 0.5  # 0.1 m noise per axis against a reference 0.03 m off the truth
    sam.screenshot(path=str(artifacts / "submissions.png"))
    # a second method, so that the combined charts have something to compare
    sam.set_input_files("[data-testid=upload-file]", str(write_submission(server.data_dir, DS, tmp_path / "other.tum",
                                                                          noise=0.3, seed=2)))
    sam.fill("[data-testid=upload-method]", "other-slam")
    sam.click("[data-testid=upload]")
    sam.wait_for_function("[...document.querySelectorAll('[data-testid=submissions] tr[data-submission] td.status')]"
                          ".filter(td => td.textContent.startsWith('scored')).length >= 2", timeout=150_000)
    sam.goto(f"{server.url}/?page=results&ds={DS}")
    sam.wait_for_selector("[data-testid=results-table] td:has-text('my-slam')")
    # Tables I (position, m) and II (yaw, deg) apart, as in the paper, and both error plots
    t1 = sam.inner_text("[data-testid=table-I]")
    t2 = sam.inner_text("[data-testid=table-II]")
    assert "σ [m]" in t1 and "deg" not in t1 and "σθ [deg]" in t2 and "[m]" not in t2
    assert abs(float(sam.inner_text("[data-testid=table-I] tr:has-text('my-slam') td:nth-child(4)")) - rms) < 1e-3
    sam.click("[data-testid=per-method] summary")  # the per-method charts: a drill-down now
    sam.wait_for_selector("[data-plot^=position-] canvas")
    sam.wait_for_selector("[data-plot^=yaw-] canvas")
    sam.wait_for_selector("[data-testid=results-map]")
    # The paper's Figures 3 and 4: every method on one position and one yaw chart
    n_methods = sam.locator("[data-testid=table-I] tr").count() - 1
    assert n_methods >= 2
    for what in ("position", "yaw"):
        chart = f"[data-testid=chart-{what}]"
        sam.wait_for_selector(f"{chart} canvas")
        assert int(sam.get_attribute(chart, "data-series")) == n_methods
        assert sam.locator(f"{chart} .u-legend .u-series").count() == n_methods + 1  # + the scan axis
    # a legend click hides a method; the SVG is exactly what is shown, with the mask's invalid scans
    chart = "[data-testid=chart-position]"
    sam.locator(f"{chart} .u-legend .u-series").nth(1).click()
    sam.wait_for_function(f"document.querySelector('{chart}').dataset.shown === '{n_methods - 1}'")
    with sam.expect_download() as dl:
        sam.click(f"{chart} button:has-text('SVG')")
    svg = Path(dl.value.path()).read_text()
    assert svg.count('<g class="series"') == n_methods - 1
    assert 'class="invalid"' in svg  # bob's approved 48-60, released as the mask
    with sam.expect_download() as dl:
        sam.click(f"{chart} button:has-text('PNG')")
    assert Path(dl.value.path()).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    sam.wait_for_timeout(500)
    sam.screenshot(path=str(artifacts / "results.png"), full_page=True)
    assert errors == []
    sam_ctx.close()


def test_open_3d_view_through_the_app(server, browser, artifacts):
    """The workspace button starts a viser viewer for the selection and opens it under
    /viewer3d/{id}/; its websocket runs through the app; a browser without the session
    gets 401."""
    ctx, ann, errors = _open(browser, server, "ann", "#scan=20")
    ann.keyboard.press("[")
    for _ in range(4):
        ann.keyboard.press("ArrowRight")
    ann.keyboard.press("]")
    sockets: list = []
    with ctx.expect_page(timeout=30_000) as new:
        ann.click("[data-testid=open-viewer3d]")
    viewer = new.value
    viewer.on("websocket", sockets.append)
    viewer.wait_for_url("**/viewer3d/*/", timeout=90_000)
    viewer.wait_for_function("document.title === 'Viser'", timeout=30_000)
    ann.wait_for_selector("[data-testid=viewer3d-link]", timeout=30_000)
    assert "20–24" in ann.inner_text("[data-testid=viewer3d]")
    viewer.wait_for_timeout(500)
    deadline = 60
    while not sockets and deadline:
        viewer.wait_for_timeout(500)
        deadline -= 1
    page_path = viewer.url.split("?", 1)[0]  # viser appends ?websocket=... to its page URL
    assert sockets and sockets[0].url == page_path.replace("http://", "ws://").rstrip("/"), [s.url for s in sockets]
    viewer.wait_for_timeout(1500)
    assert not sockets[0].is_closed()
    viewer.screenshot(path=str(artifacts / "viewer3d.png"))
    url = page_path

    anon = browser.new_context()
    r = anon.request.get(url)
    assert r.status == 401
    anon.close()
    assert not errors, errors
    ctx.close()


def test_admin_adds_and_disables_a_user(server, browser, artifacts):
    ctx = browser.new_context(viewport=VIEW)
    page = ctx.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    login(page, server, "root")
    page.click("[data-testid=admin-link]")
    page.wait_for_selector("[data-testid=admin-users] tr[data-user=ann]")
    page.wait_for_selector(f"[data-testid=admin-masks] [data-testid=release-{DS}]")
    page.wait_for_selector("[data-testid=admin-jobs] h2:has-text('Jobs (')")
    # the client-side check names the problem before any request
    page.fill("input[name=new-username]", "new bie")
    page.click("button:has-text('Add user')")
    page.wait_for_selector("[data-testid=new-user-error]:has-text('username')")
    page.fill("input[name=new-username]", "newbie")
    page.select_option("select[name=new-role]", "viewer")
    page.fill("input[name=new-password]", "a long enough secret")
    page.click("button:has-text('Add user')")
    row = "[data-testid=admin-users] tr[data-user=newbie]"
    page.wait_for_selector(row)
    page.select_option(f"{row} select", "supervisor")
    page.uncheck(f"{row} input[type=checkbox]")
    page.click(f"{row} button:has-text('Save')")
    page.wait_for_selector(f"{row}:has-text('disabled')")
    users = page.evaluate("async () => (await (await fetch('/api/admin/users')).json())")
    newbie = next(u for u in users if u["username"] == "newbie")
    assert newbie["role"] == "supervisor" and newbie["active"] is False
    # an admin cannot lock themselves out from here
    me = "[data-testid=admin-users] tr[data-user=root]"
    page.uncheck(f"{me} input[type=checkbox]")
    page.click(f"{me} button:has-text('Save')")
    page.wait_for_selector(".toast:has-text('own account')")
    page.click("[data-testid=admin-tokens] button:has-text('New token')")
    page.wait_for_selector("[data-testid=new-token] code:has-text('rp_')")
    page.screenshot(path=str(artifacts / "admin.png"), full_page=True)
    assert not errors, errors
    ctx.close()


@pytest.fixture(scope="module")
def mcl_traj(server) -> int:
    """A real MCL run (40 of the 120 scans: quicker) registered as a second reference."""
    from .harness import register_trajectory, run_mcl

    run_mcl(server.env, server.data_dir, DS, "e2e-mcl", scans=40)
    return register_trajectory(server.db_url, DS, run_id="e2e-mcl")


def test_workspace_streams_a_real_mcl_run(server, browser, mcl_traj):
    """With a real MCL reference (virtual 2D scans, particles), the first frame fetches only
    the current scan's arrays (no raw 3D scan), and the whole run follows for stepping."""
    traj = mcl_traj
    ctx, page, errors = _open(browser, server, "ann", f"&traj={traj}#scan=30")
    page.wait_for_selector(".legend:has-text('virtual 2D scan of the MCL run')")
    page.wait_for_selector(".legend:has-text('particles, 2σ ellipse')")
    urls = page.evaluate("performance.getEntriesByType('resource').map(e => e.name)")
    assert any("/artifacts/mcl/e2e-mcl/virtual_scans.bin?scan=30" in u for u in urls), urls
    assert not any("/scans/30.bin" in u for u in urls), "fetched the raw 3D scan although the MCL run has virtual scans"
    # the whole run arrives after the frame: the timeline gets MCL's signals, stepping draws full frames
    page.wait_for_function("performance.getEntriesByType('resource').some(e => e.name.includes('virtual_points.bin'))",
                           timeout=30_000)
    page.wait_for_timeout(500)
    before = page.evaluate("window.__refpath.renders.length")
    for _ in range(3):
        page.keyboard.press("ArrowRight")
    page.wait_for_function(f"window.__refpath.scan === 33 && window.__refpath.renders.length >= {before + 3}",
                           timeout=10_000)
    assert errors == [], errors
    ctx.close()


def _fail_once(ctx, pattern: str, how: str = "500") -> list[str]:
    """Answer the first request matching `pattern` with a 500 (or drop it), pass the rest."""
    hits: list[str] = []

    def handle(route):
        if hits:
            return route.continue_()
        hits.append(route.request.url)
        if how == "abort":
            return route.abort("connectionreset")
        return route.fulfill(status=500, content_type="application/json",
                             body=json.dumps({"detail": "SystemError: AST constructor recursion depth mismatch"}))

    ctx.route(pattern, handle)
    return hits


def test_failed_requests_show_an_error_with_retry_not_no_data(server, browser, mcl_traj):
    """A 500 on the MCL run's arrays is an error with a retry (today: "No MCL run arrays on the
    server"); a dropped connection likewise; a 500 on the map fails the page with a retry."""
    hits: dict[str, list[str]] = {}

    def setup(ctx):
        hits["mcl"] = _fail_once(ctx, "**/trajectories/*/arrays/landmarks.bin")
        hits["odo"] = _fail_once(ctx, "**/odometry.bin", how="abort")

    ctx, page, errors = _open(browser, server, "ann", f"&traj={mcl_traj}&scan=30", setup=setup)
    page.wait_for_selector("[data-testid=load-error][data-what^=\"the MCL run's arrays\"]", timeout=30_000)
    text = page.inner_text("[data-testid=load-error][data-what^=\"the MCL run's arrays\"]")
    assert "500" in text and "AST constructor" in text, text
    page.wait_for_selector("[data-testid=load-error][data-what='the odometry']:has-text('network failure')")
    assert page.locator("[data-testid=no-mcl]").count() == 0
    assert "No MCL run arrays" not in page.inner_text("body")
    assert hits["mcl"] and hits["odo"]
    page.click("[data-testid=load-error][data-what^=\"the MCL run's arrays\"] [data-testid=retry]")
    page.wait_for_selector("[data-testid=timeline] .track-row[data-track=landmarks]")
    page.click("[data-testid=load-error][data-what='the odometry'] [data-testid=retry]")
    page.wait_for_selector("[data-testid=load-error]", state="detached")
    page.wait_for_selector(".side [data-layer=odometry]")
    assert errors == [], errors
    ctx.close()

    # The whole page: the map fails once, the page says so, Retry opens the workspace.
    ctx, page, _ = _open_unready(browser, server, "ann", "&scan=12", lambda c: _fail_once(c, "**/map.bin"))
    page.wait_for_selector("[data-testid=load-error]:has-text('building map')", timeout=30_000)
    page.click("[data-testid=retry]")
    page.wait_for_function("window.__refpath && window.__refpath.ready", timeout=READY_MS)
    assert _scan(page) == 12
    ctx.close()


def _open_unready(browser, server, user, query, setup):
    ctx = browser.new_context(viewport=VIEW)
    setup(ctx)
    page = ctx.new_page()
    login(page, server, user, DS, query)
    return ctx, page, None


def _view(page) -> dict:
    return page.evaluate("window.__refpath.view()")


def _centred(v: dict) -> bool:
    return math.dist(v["target"][:2], v["pose"][:2]) < 1e-3


def test_follow_mode_moves_with_steps_and_stops_on_pan(server, browser):
    ctx, page, errors = _open(browser, server, "bob", "&scan=30")
    v = _view(page)
    assert v["follow"] and _centred(v) and v["metres"] == 40
    box = page.locator("[data-testid=map]").bounding_box()
    assert abs(2 ** v["zoom"] - min(box["width"], box["height"]) / 40) < 0.5  # ~40 m across the map
    for _ in range(5):
        page.keyboard.press("ArrowRight")
    page.wait_for_function("window.__refpath.scan === 35")
    v35 = _view(page)
    assert _centred(v35) and math.dist(v35["target"][:2], v["target"][:2]) > 1.0  # it moved with the robot
    # panning the map leaves follow mode: the next step does not move the view
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(cx, cy)
    page.mouse.down()
    page.mouse.move(cx + 120, cy + 60, steps=8)
    page.mouse.up()
    page.wait_for_function("!window.__refpath.view().follow")
    panned = _view(page)["target"]
    page.keyboard.press("ArrowRight")
    page.wait_for_function("window.__refpath.scan === 36")
    assert _view(page)["target"] == panned
    # F (or the button) follows again
    page.keyboard.press("f")
    page.wait_for_function("window.__refpath.view().follow")
    assert _centred(_view(page))
    page.click("[data-testid=follow]")
    assert not _view(page)["follow"]
    page.click("[data-testid=follow]")
    assert _view(page)["follow"]
    # the scale is adjustable and remembered for this user
    page.fill("[data-testid=follow-metres]", "25")
    page.press("[data-testid=follow-metres]", "Enter")
    page.wait_for_function("window.__refpath.view().metres === 25")
    page.reload()
    page.wait_for_function("window.__refpath && window.__refpath.ready", timeout=READY_MS)
    assert _view(page)["metres"] == 25 and _scan(page) == 36  # the reload kept the scan too (URL)
    page.fill("[data-testid=follow-metres]", "40")
    page.press("[data-testid=follow-metres]", "Enter")
    assert errors == [], errors
    ctx.close()


def test_deep_link_opens_scan_and_selection(server, browser):
    ctx, page, errors = _open(browser, server, "ann", "&scan=35&sel=30-40")
    assert _scan(page) == 35
    page.wait_for_selector("[data-testid=selection]:has-text('selection 30–40')")
    assert page.evaluate("getComputedStyle(document.querySelector('.timeline .selection')).display") == "block"
    n_history = page.evaluate("history.length")
    for _ in range(3):
        page.keyboard.press("ArrowRight")
    page.wait_for_function("window.__refpath.scan === 38")
    assert "scan=38" in page.url and "sel=30-40" in page.url and f"traj={server.trajectory_id}" in page.url
    assert page.evaluate("history.length") == n_history  # replaceState: no history entry per step
    link = page.get_attribute("[data-testid=copy-link]", "data-href")
    assert link.startswith(server.url) and "scan=38" in link and "sel=30-40" in link
    # the link opens the same place in another browser session
    ctx2 = browser.new_context(viewport=VIEW)
    other = ctx2.new_page()
    login(other, server, "bob")
    other.goto(link)
    other.wait_for_function("window.__refpath && window.__refpath.ready", timeout=READY_MS)
    assert _scan(other) == 38
    other.wait_for_selector("[data-testid=selection]:has-text('selection 30–40')")
    ctx2.close()

    # A review comment cites a scan range as a link: bob rejects ann's ranges citing 52-55.
    if page.locator("button:has-text('Reopen')").count():
        page.click("button:has-text('Reopen')")
        page.wait_for_selector("[data-testid=my-state]:has-text('draft')")
    page.keyboard.press("i")  # the selection 30-40 invalid: ann has an annotation to submit
    _wait_saved(page)
    page.click("[data-testid=submit]")
    page.wait_for_selector("[data-testid=my-state]:has-text('submitted')")
    ctx3, bob, _ = _open(browser, server, "bob", "&scan=52&sel=52-55")
    bob.on("dialog", lambda d: d.accept(d.default_value + "MCL off the walls here"))
    bob.wait_for_selector("[data-testid=reject-ann]")
    bob.click("[data-testid=reject-ann]")
    bob.wait_for_selector("[data-annotation=ann]:has-text('rejected')")
    ctx3.close()
    # ann sees it live in the supervisors' list, the citation a link to that place
    cite = "[data-annotation=ann] a[data-cite='52-55']"
    page.wait_for_selector(cite, timeout=15_000)
    q = parse_qs(urlsplit(page.get_attribute(cite, "href")).query)
    assert q["scan"] == ["52"] and q["sel"] == ["52-55"] and q["ds"] == [DS], q
    page.click(cite)
    page.wait_for_function("window.__refpath.scan === 52")
    page.wait_for_selector("[data-testid=selection]:has-text('selection 52–55')")
    assert "sel=52-55" in page.url
    page.reload()
    page.wait_for_selector("[data-testid=review-comment]:has-text('MCL off the walls here') a[data-cite='52-55']",
                           timeout=30_000)
    assert errors == [], errors
    ctx.close()


def test_layout_fits_1366x768(server, browser, mcl_traj):
    view = {"width": 1366, "height": 768}
    ctx, page, errors = _open(browser, server, "ann", f"&traj={mcl_traj}&scan=20", viewport=view)
    page.wait_for_selector("[data-testid=timeline] .track-row[data-track=landmarks]", timeout=30_000)
    page.wait_for_selector("[data-testid=timeline] .track-row[data-track=consensus]")
    page.wait_for_timeout(300)

    def inside(sel: str) -> list:
        boxes = page.eval_on_selector_all(sel, "els => els.map(e => { const r = e.getBoundingClientRect();"
                                               " return [e.dataset.track || e.className, r.left, r.top, r.right, r.bottom]; })")
        assert boxes, sel
        return [b for b in boxes if b[1] < 0 or b[2] < 0 or b[3] > view["width"] + 0.5 or b[4] > view["height"] + 0.5]

    assert inside("[data-testid=timeline] .track-row") == []
    assert page.locator("[data-testid=timeline] .track-row[data-kind=signal]").count() >= 3
    assert inside("[data-testid=map], [data-testid=side], .ws .bottom .toolbar") == []
    assert page.locator("[data-testid=map]").bounding_box()["height"] >= 250
    assert page.evaluate("document.documentElement.scrollHeight") <= view["height"]  # the page does not scroll
    # the side panel scrolls on its own
    assert page.evaluate("getComputedStyle(document.querySelector('[data-testid=side]')).overflowY") == "auto"
    # a track folds to a strip and stays folded
    row = "[data-testid=timeline] .track-row[data-track=landmarks]"
    before = page.locator(row).bounding_box()["height"]
    page.click(f"{row} .track-label")
    page.wait_for_selector(f"{row}.collapsed")
    assert page.locator(row).bounding_box()["height"] < before / 2
    page.reload()
    page.wait_for_selector(f"{row}.collapsed", timeout=30_000)
    page.click(f"{row} .track-label")
    page.wait_for_selector(f"{row}:not(.collapsed)")
    page.screenshot(path=str(Path(__file__).resolve().parents[2] / "test-artifacts" / "e2e" / "workspace-1366.png"))
    assert errors == [], errors
    ctx.close()

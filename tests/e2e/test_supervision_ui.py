"""The supervision workspace in a real browser against a real `refpath serve`: keyboard
marking, submit, two supervisors reaching a consensus, a 409 resolved by merging."""

from __future__ import annotations

import json

import pytest

from .harness import login

pytestmark = pytest.mark.slow  # a real server and browser: about 2 minutes on this machine

DS = "campus-mini"
VIEW = {"width": 1200, "height": 760}


def _open(browser, server, user, hash_="#scan=40"):
    ctx = browser.new_context(viewport=VIEW)
    page = ctx.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    login(page, server, user, DS, hash_)
    page.wait_for_function("window.__refpath && window.__refpath.ready", timeout=30_000)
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
    assert "#scan=31" in ann.url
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
    ctx_b, bob, errors_b = _open(browser, server, "bob", "#scan=20")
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
    rms = float(sam.inner_text("[data-testid=submissions] td.rms_pos"))
    assert 0.05 < rms < 0.5  # 0.1 m noise per axis against a reference 0.03 m off the truth
    sam.screenshot(path=str(artifacts / "submissions.png"))
    sam.goto(f"{server.url}/?page=results&ds={DS}")
    sam.wait_for_selector("[data-testid=results-table] td:has-text('my-slam')")
    # Tables I (position, m) and II (yaw, deg) apart, as in the paper, and both error plots
    t1 = sam.inner_text("[data-testid=table-I]")
    t2 = sam.inner_text("[data-testid=table-II]")
    assert "σ [m]" in t1 and "deg" not in t1 and "σθ [deg]" in t2 and "[m]" not in t2
    assert abs(float(sam.inner_text("[data-testid=table-I] tr:has-text('my-slam') td:nth-child(4)")) - rms) < 1e-3
    sam.wait_for_selector("[data-plot^=position-] canvas")
    sam.wait_for_selector("[data-plot^=yaw-] canvas")
    sam.wait_for_selector("[data-testid=results-map]")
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


def test_workspace_streams_a_real_mcl_run(server, browser):
    """With a real MCL reference (virtual 2D scans, particles), the first frame fetches only
    the current scan's arrays (no raw 3D scan), and the whole run follows for stepping."""
    from .harness import register_trajectory, run_mcl

    run_mcl(server.env, server.data_dir, DS, "e2e-mcl", scans=40)  # 40 of the 120 scans: quicker
    traj = register_trajectory(f"sqlite:///{(server.data_dir / 'refpath.db').resolve()}", DS, run_id="e2e-mcl")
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

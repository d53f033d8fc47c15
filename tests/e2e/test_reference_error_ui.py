"""The reference's predicted error in a real browser against a real `refpath serve` with a real
MCL run (docs/reference-error.md): the workspace's timeline tracks of the predicted σ (one value
per scan), its 2σ ellipse drawn at the current pose (readable in follow mode), the suggestion's
causes; the results page's σ band behind the error curves and the leaderboard's ties."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest

from .harness import login

pytestmark = pytest.mark.slow  # a real server, an MCL run, two scored submissions: a few minutes here

DS = "campus-mini"
VIEW = {"width": 1200, "height": 760}
READY_MS = 90_000
RUN = "e2e-err"


@pytest.fixture(scope="module")
def mcl_ref(server) -> dict:
    """A real MCL run over all scans, registered as a reference, and a mask released for it: the
    valid scans outside its suggestion (written as the release would write it; the supervision
    loop that makes releases has its own tests)."""
    import sqlalchemy as sa

    from backend.algorithms.ranges import ranges_from_mask
    from backend.db import create_engine, session_scope
    from backend.db.models import MaskRelease, TrajectoryRow
    from backend.store import Store

    from .harness import register_trajectory, run_mcl

    run_mcl(server.env, server.data_dir, DS, RUN)
    tid = register_trajectory(server.db_url, DS, run_id=RUN)
    arrays, _ = Store(server.data_dir / "datasets").read_artifact(DS, "mcl", RUN)
    valid = ~np.asarray(arrays["suggested_invalid"], bool)
    eng = create_engine(server.db_url)
    try:
        with session_scope(eng) as s:
            ds_id = s.scalar(sa.select(TrajectoryRow.dataset_id).where(TrajectoryRow.id == tid))
            s.add(MaskRelease(dataset_id=ds_id, trajectory_id=tid, version=1, n_scans=len(valid), quorum=1,
                              ranges=[list(r) for r in ranges_from_mask(valid)], note="e2e: outside the suggestion"))
    finally:
        eng.dispose()
    return {"id": tid, "n": len(valid), "cov": np.asarray(arrays["predicted_covariances"]),
            "causes": np.asarray(arrays["scan_causes"])}


def _open(browser, server, user, query):
    ctx = browser.new_context(viewport=VIEW)
    page = ctx.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    login(page, server, user, DS, query)
    page.wait_for_function("window.__refpath && window.__refpath.ready", timeout=READY_MS)
    return ctx, page, errors


def _orange_pixels_around(png: bytes, centre: tuple[float, float], r_lo: float, r_hi: float) -> int:
    """Pixels of the predicted ellipse's colour (230, 90, 20) in the annulus r_lo..r_hi around centre."""
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    yy, xx = np.mgrid[:img.shape[0], :img.shape[1]]
    d = np.hypot(xx - centre[0], yy - centre[1])
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    # tight: the scan points' distance colours run through (255, 115, 40), the pose ring is (220, 30, 30)
    colour = (np.abs(r - 230) <= 14) & (np.abs(g - 90) <= 22) & (b <= 50)
    return int(np.count_nonzero(colour & (d >= r_lo) & (d <= r_hi)))


def test_workspace_shows_the_predicted_error(server, browser, mcl_ref):
    n = mcl_ref["n"]
    ctx, page, errors = _open(browser, server, "ann", f"&traj={mcl_ref['id']}&scan=30")
    # the timeline: position and yaw σ, one value per scan, on the same axis as the other tracks
    for track in ("predicted_sigma", "predicted_sigma_yaw"):
        row = f"[data-testid=timeline] .track-row[data-track={track}]"
        page.wait_for_selector(row, timeout=30_000)
        assert page.get_attribute(row, "data-values") == str(n)
        assert page.get_attribute(row, "data-kind") == "signal"
    boxes = page.eval_on_selector_all("[data-testid=timeline] .track-row[data-kind=signal] canvas",
                                      "els => els.map(e => { const r = e.getBoundingClientRect(); return [r.left, r.width]; })")
    assert len({(round(x), round(w)) for x, w in boxes}) == 1, boxes  # every signal spans the same scan axis
    # collapsible like the others
    row = "[data-testid=timeline] .track-row[data-track=predicted_sigma]"
    page.click(f"{row} .track-label")
    page.wait_for_selector(f"{row}.collapsed")
    page.click(f"{row} .track-label")
    page.wait_for_selector(f"{row}:not(.collapsed)")

    # the 2σ ellipse at the current pose, from the stored covariance, readable in follow mode
    def shown(scan: int) -> dict:
        page.wait_for_function(f"window.__refpath.predicted() && window.__refpath.predicted().scan === {scan}",
                               timeout=10_000)
        return page.evaluate("window.__refpath.predicted()")

    for scan in (30, 31):
        if scan == 31:
            page.keyboard.press("ArrowRight")
        p = shown(scan)
        v = page.evaluate("window.__refpath.view()")
        assert v["follow"] and math.dist(p["centre"], v["pose"][:2]) < 1e-6
        c = mcl_ref["cov"][scan - 1]
        lam = np.linalg.eigvalsh(c[:2, :2])
        assert p["semiAxes"] == pytest.approx([2 * math.sqrt(lam[1]), 2 * math.sqrt(lam[0])], rel=1e-5)
        assert p["sigma"][2] == pytest.approx(math.sqrt(c[2, 2]), rel=1e-5)
        px = p["semiAxes"][0] * p["magnification"] * 2 ** v["zoom"]
        assert px >= 18, (p, v["zoom"])  # at 40 m across the map, magnified by a round factor
        assert p["magnification"] in (1, 2, 5, 10, 20, 50, 100, 200, 500, 1000)
        assert "predicted-ellipse" in page.evaluate("window.__refpath.layers()")
    legend = page.inner_text("[data-testid=legend-predicted]")
    assert "predicted 2σ" in legend and (p["magnification"] == 1 or f"×{p['magnification']}" in legend)
    # and drawn there: its colour on the map around the pose, at its size
    page.wait_for_timeout(300)
    box = page.locator("[data-testid=map]").bounding_box()
    png = page.locator("[data-testid=map]").screenshot()
    minor_px = p["semiAxes"][1] * p["magnification"] * 2 ** v["zoom"]
    near = _orange_pixels_around(png, (box["width"] / 2, box["height"] / 2), 0.6 * minor_px, 1.3 * px + 3)
    assert near >= 20, near
    # the side panel: this scan's predicted σ; the suggestion with its causes
    assert "reference σ (predicted)" in page.inner_text("[data-testid=predicted-sigma]")
    suggestions = page.locator("[data-testid=suggestion]")
    assert suggestions.count() >= 1  # campus-mini's landmark-poor stretch
    first = suggestions.nth(0)
    assert first.get_attribute("data-causes")
    assert any(word in first.inner_text() for word in ("few landmarks", "particle spread", "several modes",
                                                        "map geometry"))
    page.screenshot(path=str(_artifacts() / "workspace-predicted-error.png"))
    assert errors == [], errors
    ctx.close()


def _artifacts():
    from .conftest import ARTIFACTS

    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    return ARTIFACTS


def test_results_band_and_ties(server, browser, mcl_ref, tmp_path):
    """Two submissions whose errors differ by less than the reference's predicted σ are tied;
    the error charts draw that σ as a band behind the curves."""
    from .harness import write_submission

    ctx = browser.new_context(viewport=VIEW)
    sam = ctx.new_page()
    errors: list[str] = []
    sam.on("pageerror", lambda e: errors.append(str(e)))
    login(sam, server, "sam")
    sam.goto(f"{server.url}/?page=submissions&ds={DS}")
    for k, (method, seed) in enumerate((("slam-a", 1), ("slam-b", 2))):
        sam.set_input_files("[data-testid=upload-file]",
                            str(write_submission(server.data_dir, DS, tmp_path / f"{method}.tum", noise=0.1, seed=seed)))
        sam.fill("[data-testid=upload-method]", method)
        sam.click("[data-testid=upload]")
        sam.wait_for_function("[...document.querySelectorAll('[data-testid=submissions] tr[data-submission] td.status')]"
                              f".filter(td => td.textContent.startsWith('scored')).length >= {k + 1}", timeout=150_000)
    board = sam.evaluate(f"async () => (await (await fetch('/api/datasets/{DS}/leaderboard')).json())")
    rows = {r["method"]: r for r in board["rows"]}
    a, b = rows["slam-a"], rows["slam-b"]
    ref_sigma = a["scores"]["reference_sigma_m"]
    assert ref_sigma and abs(a["scores"]["rms_pos"] - b["scores"]["rms_pos"]) < ref_sigma  # what makes them tied
    assert a["tied"] and b["tied"] and a["rank"] == b["rank"] == 1
    # the submitter's own list says what the reference can tell, beside each score
    sam.wait_for_function("[...document.querySelectorAll('[data-testid=submissions] td.verdict')]"
                          ".filter(td => td.textContent.includes('resolvable')).length >= 2", timeout=30_000)
    shown = sam.locator("[data-testid=submissions] td.verdict").all_inner_texts()
    assert shown == ["not resolvable / " + ("resolvable" if r["scores"]["resolvable_yaw"] else "not resolvable")
                     for r in (b, a)], shown
    assert sam.locator("[data-testid=submissions] td.reference_sigma_m").all_inner_texts() == [f"{ref_sigma:.3f}"] * 2

    sam.goto(f"{server.url}/?page=results&ds={DS}")
    sam.wait_for_selector("[data-testid=table-coverage] td:has-text('slam-b')")
    ranks = sam.locator("[data-testid=table-coverage] [data-testid=rank]").all_inner_texts()
    assert ranks == ["1 (tied)", "1 (tied)"], ranks
    verdicts = sam.locator("[data-testid=table-coverage] [data-testid=verdict]").all_inner_texts()
    assert verdicts == ["not resolvable", "not resolvable"]  # 0.14 m against a reference of about 0.07 m
    # the band: the reference's predicted σ per scan behind both charts, in the SVG export too
    for what in ("position", "yaw"):
        chart = f"[data-testid=chart-{what}]"
        sam.wait_for_selector(f"{chart} canvas")
        assert sam.get_attribute(chart, "data-band") == str(mcl_ref["n"])
    assert "predicted σ" in sam.inner_text("[data-testid=band-note]")
    with sam.expect_download() as dl:
        sam.click("[data-testid=chart-position] button:has-text('SVG')")
    from pathlib import Path

    svg = Path(dl.value.path()).read_text()
    assert svg.count('class="reference-band"') >= 2 and svg.index("reference-band") < svg.index('class="series"')
    sam.screenshot(path=str(_artifacts() / "results-band-ties.png"), full_page=True)
    assert errors == [], errors
    ctx.close()

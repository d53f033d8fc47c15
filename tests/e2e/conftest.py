"""Fixtures of the browser tests: one real server per module and database, Debian's Chromium.

The server runs on SQLite and on PostgreSQL. The tests that write supervision (annotations,
releases, submissions, users, the event stream) run on both; the purely visual ones (layout,
follow mode, deep links, failure display, the 3D view) only on SQLite, where their result does
not depend on the database, to keep the run short.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.conftest import require

from .harness import CHROMIUM, ROOT, launch_browser, start_server

ARTIFACTS = ROOT / "test-artifacts" / "e2e"
DATABASES = ("sqlite", "postgresql")
# test_supervision_ui.py's tests that also run against PostgreSQL
ON_POSTGRES = {"test_supervisors_mark_submit_and_agree", "test_conflicting_edit_shows_409_and_merges",
               "test_release_then_submission_is_scored", "test_admin_adds_and_disables_a_user",
               "test_workspace_streams_a_real_mcl_run"}


def pytest_collection_modifyitems(config, items):
    """Deselect (not skip) the PostgreSQL variants of the visual tests."""
    here = Path(__file__).parent
    keep, drop = [], []
    for item in items:
        cs = getattr(item, "callspec", None)
        on_pg = cs is not None and cs.params.get("server") == "postgresql" and item.path.parent == here
        (drop if on_pg and item.originalname not in ON_POSTGRES else keep).append(item)
    if drop:
        config.hook.pytest_deselected(items=drop)
        items[:] = keep


def require_browser() -> None:
    """Chromium, the built frontend and Playwright, or skip (fail under strict CI)."""
    if not Path(CHROMIUM).exists():
        require(f"{CHROMIUM} is not installed (make setup installs Debian's chromium)")
    if not (ROOT / "frontend" / "dist" / "index.html").is_file():
        require("frontend/dist is not built (make frontend)")
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError as e:
        require(f"the playwright Python package is not installed: {e}")


def _dataset_source(tmp_path_factory) -> Path:
    """A fresh simulated campus-mini (120 scans, about 10 s): tests make their own data."""
    import subprocess

    from .harness import REFPATH

    out = tmp_path_factory.mktemp("sim") / "campus-mini"
    subprocess.run([str(REFPATH), "simulate", "campus-mini", "--out", str(out), "--scans", "120", "--quiet"],
                   check=True, capture_output=True)
    return out


@pytest.fixture(scope="session")
def e2e_dataset(tmp_path_factory) -> Path:
    """One simulated dataset for every server of the session (each copies it)."""
    return _dataset_source(tmp_path_factory)


@pytest.fixture(scope="module", params=DATABASES)
def server(request, tmp_path_factory, e2e_dataset):
    require_browser()
    db_url = None
    if request.param == "postgresql":
        from tests.integration.server_fixtures import drop_pg_database, make_pg_database

        base = request.getfixturevalue("postgres_url")
        db_url = make_pg_database(base)
    data = tmp_path_factory.mktemp(f"refpath-e2e-{request.param}")
    try:
        srv = start_server(data, e2e_dataset,
                           {"ann": "supervisor", "bob": "supervisor", "sam": "submitter", "root": "admin"},
                           jump=(50, 60), log=data / "serve.log", jobs=True, database_url=db_url)
    except BaseException:
        if db_url:
            drop_pg_database(base, db_url)
        raise
    yield srv
    srv.stop()
    if db_url:
        drop_pg_database(base, db_url)


@pytest.fixture(scope="module")
def browser(server):
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = launch_browser(p)
        yield b
        b.close()


@pytest.fixture
def artifacts() -> Path:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    return ARTIFACTS

"""Fixtures of the browser tests: one real server per module, Debian's Chromium."""

from __future__ import annotations

from pathlib import Path

import pytest

from .harness import CHROMIUM, ROOT, launch_browser, start_server

ARTIFACTS = ROOT / "test-artifacts" / "e2e"


def _dataset_source(tmp_path_factory) -> Path:
    """A fresh simulated campus-mini (120 scans, about 10 s): tests make their own data."""
    import subprocess

    from .harness import REFPATH

    out = tmp_path_factory.mktemp("sim") / "campus-mini"
    subprocess.run([str(REFPATH), "simulate", "campus-mini", "--out", str(out), "--scans", "120", "--quiet"],
                   check=True, capture_output=True)
    return out


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    if not Path(CHROMIUM).exists():
        pytest.skip(f"{CHROMIUM} is not installed (make setup installs Debian's chromium)")
    if not (ROOT / "frontend" / "dist" / "index.html").is_file():
        pytest.skip("frontend/dist is not built (make frontend)")
    pytest.importorskip("playwright.sync_api", reason="the playwright Python package is not installed")
    data = tmp_path_factory.mktemp("refpath-e2e")
    srv = start_server(data, _dataset_source(tmp_path_factory),
                       {"ann": "supervisor", "bob": "supervisor", "sam": "submitter", "root": "admin"}, jump=(50, 60),
                       log=data / "serve.log", jobs=True)
    yield srv
    srv.stop()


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

"""Shared fixtures: the real data in ../shared/data, a throwaway store, PostgreSQL."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("REFPATH_SHARED_DATA", ROOT.parent / "shared" / "data"))
POSTGRES_URL = os.environ.get("REFPATH_TEST_POSTGRES", "postgresql+psycopg://postgres@127.0.0.1:5432/test")


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The folder of real recordings; tests that need it skip when it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real data folder {SHARED_DATA} is absent")
    return SHARED_DATA


def real_file(rel: str) -> Path:
    """A file of ../shared/data, or skip naming the missing file."""
    p = SHARED_DATA / rel
    if not p.exists():
        pytest.skip(f"real data file {p} is absent")
    return p


@pytest.fixture
def data_file():
    return real_file


def postgres_reachable(url: str = POSTGRES_URL) -> str | None:
    """None when PostgreSQL answers, else the reason it does not."""
    try:
        import sqlalchemy as sa

        eng = sa.create_engine(url, connect_args={"connect_timeout": 3})
        with eng.connect() as c:
            c.execute(sa.text("select 1"))
        eng.dispose()
        return None
    except Exception as e:  # noqa: BLE001 - any failure means: not reachable
        return f"PostgreSQL at {url} not reachable: {type(e).__name__}: {str(e).splitlines()[0][:200]}"


@pytest.fixture(scope="session")
def postgres_url() -> str:
    reason = postgres_reachable()
    if reason:
        pytest.skip(reason)
    return POSTGRES_URL


@pytest.fixture
def store_dir(tmp_path, monkeypatch) -> Path:
    """An empty refpath data dir, made the default for the code under test."""
    d = tmp_path / "refpath-data"
    d.mkdir()
    monkeypatch.setenv("REFPATH_DATA_DIR", str(d))
    from backend.settings import get_settings

    get_settings.cache_clear()
    yield d
    get_settings.cache_clear()

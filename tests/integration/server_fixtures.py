"""Fixtures of the server's tests (database, app), imported by its test modules.

PostgreSQL tests each get a throwaway database `refpath_test_<random>` on the test
server, dropped afterwards, so parallel runs and other developers never collide.
"""

from __future__ import annotations

import uuid
from collections.abc import Iterator

import pytest
import sqlalchemy as sa
from sqlalchemy.engine import make_url


def _admin_engine(url: str) -> sa.Engine:
    return sa.create_engine(url, isolation_level="AUTOCOMMIT", connect_args={"connect_timeout": 5})


def make_pg_database(base_url: str) -> str:
    name = f"refpath_test_{uuid.uuid4().hex[:12]}"
    eng = _admin_engine(base_url)
    with eng.connect() as c:
        c.execute(sa.text(f'CREATE DATABASE "{name}"'))
    eng.dispose()
    return make_url(base_url).set(database=name).render_as_string(hide_password=False)


def drop_pg_database(base_url: str, url: str) -> None:
    from backend.db import dispose_engines

    dispose_engines()
    name = make_url(url).database
    eng = _admin_engine(base_url)
    with eng.connect() as c:
        c.execute(sa.text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
    eng.dispose()


@pytest.fixture
def pg_database(postgres_url) -> Iterator[str]:
    """URL of an empty, throwaway PostgreSQL database."""
    url = make_pg_database(postgres_url)
    try:
        yield url
    finally:
        drop_pg_database(postgres_url, url)


@pytest.fixture(params=["sqlite", "postgresql"])
def db_url(request, tmp_path) -> Iterator[str]:
    """An empty database of each backend: a temp SQLite file, a throwaway PostgreSQL database."""
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'refpath.db'}"
        from backend.db import dispose_engines

        dispose_engines()
    else:
        yield request.getfixturevalue("pg_database")

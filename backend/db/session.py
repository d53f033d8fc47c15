"""Engines and sessions. SQLite gets WAL mode, foreign keys and a busy timeout on every
connection (several processes write: the server and the Dask workers); PostgreSQL is
used through postgresql+psycopg URLs."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import sqlalchemy as sa
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

SQLITE_BUSY_TIMEOUT_MS = 10_000

_engines: dict[str, sa.Engine] = {}
_lock = threading.Lock()


def normalise_url(url: str) -> str:
    """Plain postgresql:// and postgres:// URLs use psycopg 3 (the driver installed)."""
    if url.startswith("postgres://"):
        url = "postgresql://" + url[len("postgres://"):]
    if url.startswith("postgresql://"):
        url = "postgresql+psycopg://" + url[len("postgresql://"):]
    return url


def _sqlite_pragmas(dbapi_conn, _record) -> None:
    cur = dbapi_conn.cursor()
    cur.execute("PRAGMA journal_mode=WAL")
    cur.execute("PRAGMA foreign_keys=ON")
    cur.execute(f"PRAGMA busy_timeout={SQLITE_BUSY_TIMEOUT_MS}")
    cur.execute("PRAGMA synchronous=NORMAL")  # safe with WAL, much faster commits
    cur.close()


def create_engine(url: str, **kw) -> sa.Engine:
    """A new engine for `url` (prefer `get_engine`, which shares one per URL)."""
    url = normalise_url(url)
    u = make_url(url)
    if u.get_backend_name() == "sqlite":
        if u.database and u.database != ":memory:":
            Path(u.database).parent.mkdir(parents=True, exist_ok=True)
        kw.setdefault("connect_args", {})
        kw["connect_args"].setdefault("check_same_thread", False)
        kw["connect_args"].setdefault("timeout", SQLITE_BUSY_TIMEOUT_MS / 1000)
        engine = sa.create_engine(url, **kw)
        sa.event.listen(engine, "connect", _sqlite_pragmas)
        return engine
    # No pre-ping: it costs a round trip per request; connections are recycled instead,
    # and one that died with a database restart is dropped by the pool on its first error.
    kw.setdefault("pool_recycle", 1800)
    # A database that is down or restarting answers at once; one that is unreachable must
    # not hang a request for the OS's TCP timeout.
    kw.setdefault("connect_args", {}).setdefault("connect_timeout", 10)
    # Kept open, not churned: a connection beyond pool_size is closed when it is returned,
    # and opening one costs PostgreSQL a backend process (profiled: 7% of a loaded
    # server's request time went to connecting). 20 per process covers the API's
    # concurrent requests (anyio runs up to 40 sync endpoints, most waiting on the
    # network, not on the database); the overflow absorbs bursts. With
    # `refpath serve --workers N` each process has its own pool: N * 30 must stay below
    # PostgreSQL's max_connections (default 100).
    kw.setdefault("pool_size", 20)
    kw.setdefault("max_overflow", 10)
    return sa.create_engine(url, **kw)


def get_engine(url: str | None = None) -> sa.Engine:
    """The process-wide engine of `url` (default: the settings' database)."""
    if url is None:
        from ..settings import get_settings

        url = get_settings().effective_database_url
    url = normalise_url(url)
    with _lock:
        eng = _engines.get(url)
        if eng is None:
            eng = _engines[url] = create_engine(url)
        return eng


def dispose_engines() -> None:
    with _lock:
        for eng in _engines.values():
            eng.dispose()
        _engines.clear()


def session_factory(engine: sa.Engine) -> sessionmaker[Session]:
    # expire_on_commit=False: rows stay readable after commit (API responses, job code).
    return sessionmaker(engine, expire_on_commit=False)


@contextmanager
def session_scope(engine: sa.Engine | None = None) -> Iterator[Session]:
    """One transaction: commit on success, roll back on any error."""
    with session_factory(engine or get_engine())() as s:
        try:
            yield s
            s.commit()
        except BaseException:
            s.rollback()
            raise

"""Request dependencies: a database session, what the app holds (the store, the job
executor, config, settings, engine, session factory, principal cache), the caller's
identity and role checks.

Callers authenticate with `Authorization: Bearer <api token>` (scripts) or with the
session cookie (the browser). Cookie-authenticated state-changing requests must also
send the session's CSRF token in `X-CSRF-Token`; a bearer token cannot be sent by a
foreign page, so it needs none.
"""

from __future__ import annotations

import asyncio
import secrets
from collections.abc import AsyncIterator, Iterator
from typing import Annotated

import sqlalchemy as sa
from fastapi import Depends, Request
from fastapi.requests import HTTPConnection
from sqlalchemy.orm import Session, sessionmaker
from starlette.concurrency import run_in_threadpool

from ..db.base import utcnow
from ..db.models import User
from ..settings import Settings
from ..store import Store
from .config import ApiConfig
from .errors import ApiError, forbidden
from .principals import PrincipalCache

SESSION_COOKIE = "refpath_session"
CSRF_HEADER = "X-CSRF-Token"
SAFE_METHODS = {"GET", "HEAD", "OPTIONS"}


DB_GATE_RESERVE = 4  # connections left for the few users outside get_db (event streams, websockets)


def _db_gate(app) -> asyncio.Semaphore | None:
    gate = getattr(app.state, "db_gate", None)
    if gate is None:
        pool = app.state.engine.pool
        size, overflow = getattr(pool, "size", lambda: 0)(), getattr(pool, "_max_overflow", -1)
        if size <= 0 or overflow < 0:
            return None  # a pool without a limit: nothing to wait for
        gate = app.state.db_gate = asyncio.Semaphore(max(1, size + overflow - DB_GATE_RESERVE))
    return gate


async def _acquire(gate: asyncio.Semaphore, app) -> None:
    # As long as the pool itself would wait: then 503 (long event streams hold their slot).
    if not gate.locked():
        await gate.acquire()  # free: taken at once (no timer, no task on the hot path)
        return
    timeout = getattr(app.state.engine.pool, "_timeout", 30.0)
    try:
        await asyncio.wait_for(gate.acquire(), timeout)
    except TimeoutError:
        raise sa.exc.TimeoutError(f"no free database connection within {timeout} s") from None


async def _db_slot(request: Request) -> AsyncIterator[None]:
    """Admit a request to the database only when a pooled connection is free for it, and
    wait on the event loop, not in a worker thread. A request holds its connection across
    several thread-pool steps (dependencies, endpoint, closing the session); were threads
    to wait in the pool, with more requests than connections every thread would end up
    waiting and no connection would come back: a deadlock until the pool's timeout."""
    gate = _db_gate(request.app)
    if gate is None:
        yield
        return
    await _acquire(gate, request.app)
    try:
        yield
    finally:
        gate.release()


async def in_db_thread(app, fn, *args):
    """`fn(*args)` in one thread-pool hop, holding a database slot (as `_db_slot`) only
    for that hop: the hot path's way to the database."""
    gate = _db_gate(app)
    if gate is not None:
        await _acquire(gate, app)
    try:
        return await run_in_threadpool(fn, *args)
    finally:
        if gate is not None:
            gate.release()


def get_db(request: Request, _slot: Annotated[None, Depends(_db_slot)]) -> Iterator[Session]:
    with request.app.state.sessions() as s:
        yield s


Db = Annotated[Session, Depends(get_db)]


# --- what the app holds (app.state, set up by app.py), one dependency each ------------------
# Async and without I/O: they run on the event loop, no thread-pool hop. An HTTPConnection,
# so that websocket routes can use them too.

async def get_store(conn: HTTPConnection) -> Store:
    return conn.app.state.store


StoreDep = Annotated[Store, Depends(get_store)]


async def get_executor(conn: HTTPConnection):
    """The Dask job executor (backend.jobs.executor.JobExecutor), or None: a server without jobs."""
    return conn.app.state.executor


Executor = Annotated[object | None, Depends(get_executor)]


async def get_config(conn: HTTPConnection) -> ApiConfig:
    return conn.app.state.config


Config = Annotated[ApiConfig, Depends(get_config)]


async def get_app_settings(conn: HTTPConnection) -> Settings:
    return conn.app.state.settings


SettingsDep = Annotated[Settings, Depends(get_app_settings)]


async def get_principals(conn: HTTPConnection) -> PrincipalCache:
    """The hot path's cache of callers: cleared by every route that revokes or changes one."""
    return conn.app.state.principals


Principals = Annotated[PrincipalCache, Depends(get_principals)]


async def get_app_engine(conn: HTTPConnection) -> sa.Engine:
    return conn.app.state.engine


Engine = Annotated[sa.Engine, Depends(get_app_engine)]


async def get_sessions(conn: HTTPConnection) -> sessionmaker:
    """The session factory, for work that opens short sessions of its own (event streams,
    websockets) instead of holding the request's `Db` for its whole life."""
    return conn.app.state.sessions


Sessions = Annotated[sessionmaker, Depends(get_sessions)]


def _credential(request: Request) -> tuple[str, str] | None:
    """("token", secret) for a bearer token (it wins), ("session", cookie), or None."""
    auth = request.headers.get("authorization", "")
    if auth.lower().startswith("bearer "):
        return "token", auth[7:].strip()
    cookie = request.cookies.get(SESSION_COOKIE)
    return ("session", cookie) if cookie else None


def _unknown_token() -> ApiError:
    return ApiError(401, "invalid or revoked API token", "unauthenticated", headers={"WWW-Authenticate": "Bearer"})


def _check_csrf(request: Request, csrf_token: str) -> None:
    """A cookie-authenticated state-changing request must echo the session's CSRF token."""
    if request.method not in SAFE_METHODS and not secrets.compare_digest(
            request.headers.get(CSRF_HEADER, "").encode(), csrf_token.encode()):
        raise ApiError(403, f"missing or wrong {CSRF_HEADER} header for a cookie-authenticated request", "csrf")


def optional_user(request: Request, db: Db) -> User | None:
    from .principals import session_for_cookie, user_for_token

    cred = _credential(request)
    if cred is None:
        return None
    kind, secret = cred
    if kind == "token":
        user = user_for_token(db, secret)
        if user is None:
            raise _unknown_token()
        request.state.auth = "token"
        return user
    found = session_for_cookie(db, secret)
    if found is None:
        return None
    sess, user = found
    _check_csrf(request, sess.csrf_token)
    request.state.auth = "session"
    request.state.session = sess
    return user


def authorize(user: User | None, *roles: str) -> User:
    """The caller, if logged in with one of `roles` (admin always passes); else 401/403."""
    if user is None:
        raise ApiError(401, "log in or send an API token", "unauthenticated", headers={"WWW-Authenticate": "Bearer"})
    allowed = set(roles) | {"admin"}
    if roles and user.role not in allowed:
        raise forbidden(f"needs role {' or '.join(sorted(allowed))}; you are {user.role}")
    return user


# The two checks below do no I/O: async, so they run on the event loop instead of
# costing a thread-pool hop each.
async def current_user(user: Annotated[User | None, Depends(optional_user)]) -> User:
    return authorize(user)


CurrentUser = Annotated[User, Depends(current_user)]


def require(*roles: str):
    """A dependency that admits only users with one of `roles` (admin always passes)."""

    async def dep(user: CurrentUser) -> User:
        return authorize(user, *roles)

    return dep


# --- the hot path's caller: cached, no ORM, no thread-pool hop on a hit --------------------

def _lookup(sessions, find, secret: str):
    with sessions() as db:
        return find(db, secret)


async def _cached_principal(request: Request, find, secret: str):
    from .principals import MISS, sha256

    cache = request.app.state.principals
    key = f"{find.__name__}:{sha256(secret)}"
    generation = cache.generation  # before the lookup: a revoke meanwhile wins
    found = cache.get(key)
    if found is MISS:
        found = await in_db_thread(request.app, _lookup, request.app.state.sessions, find, secret)
        if found is not None:
            cache.put(key, found, generation)
    return found


async def cached_caller(request: Request):
    """`optional_user` for the hot path: the same rules (a bearer token first, else the
    session cookie with its CSRF header on state-changing requests), the same errors, but
    the caller is a `Principal` from the principal cache (see principals.py for how
    long a revocation elsewhere takes)."""
    from .principals import session_principal, token_principal

    cred = _credential(request)
    if cred is None:
        return None
    kind, secret = cred
    if kind == "token":
        found = await _cached_principal(request, token_principal, secret)
        if found is None:
            raise _unknown_token()
        request.state.auth = "token"
        return found
    found = await _cached_principal(request, session_principal, secret)
    if found is None or found.expires_at < utcnow():
        return None
    _check_csrf(request, found.csrf_token)
    request.state.auth = "session"
    return found


def require_cached(*roles: str):
    """`require` on the cached caller, in one dependency (each level of FastAPI's
    dependency tree costs CPU on every request)."""

    async def dep(request: Request):
        return authorize(await cached_caller(request), *roles)

    return dep


FastSupervisor = Annotated[object, Depends(require_cached("supervisor"))]


Admin = Annotated[User, Depends(require("admin"))]
Supervisor = Annotated[User, Depends(require("supervisor"))]
Submitter = Annotated[User, Depends(require("submitter"))]


def sees_hidden(user: User) -> bool:
    """Who may see a hidden dataset's reference path and truth."""
    return user.role in ("admin", "supervisor")

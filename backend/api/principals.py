"""Who is calling, cheaply: the caller of an API token or a browser session as a small
frozen `Principal` (no ORM object), looked up with one Core query and kept in a short
in-process cache, so a hot request (an annotation save) needs no database round trip and
no thread-pool hop to know its caller.

Revocation: in this process the cache is cleared on every revoke, logout, password, role
or activity change (`PrincipalCache.clear`, called by those routes after their commit),
so they take effect at once here. Another API process (`refpath serve --workers N`) or a
CLI change notices within the cache's TTL (`REFPATH_AUTH_CACHE_S`, default 5 s; 0 turns
the cache off). Session expiry is checked on every use from the cached expiry time.

Beside `deps`, not inside `auth/`: the dependencies every router uses resolve the caller
here, and `auth/` (whose router uses those dependencies) imports from here, one way.
"""

from __future__ import annotations

import hashlib
import threading
import time
from dataclasses import dataclass
from datetime import datetime, timedelta

import sqlalchemy as sa
from sqlalchemy.orm import Session

from ..db.base import utcnow
from ..db.models import ApiToken, User
from ..db.models import Session as SessionRow


def sha256(secret: str) -> str:
    """How tokens and session secrets are kept: only their hash is stored."""
    return hashlib.sha256(secret.encode()).hexdigest()


# The ORM lookups of the caller (optional_user); the cached Core ones are below.
def user_for_token(db: Session, secret: str) -> User | None:
    found = db.execute(sa.select(ApiToken, User).join(User, User.id == ApiToken.user_id)
                       .where(ApiToken.token_hash == sha256(secret), ApiToken.revoked_at.is_(None))).first()
    if found is None or not found[1].active:
        return None
    row = found[0]
    now = utcnow()
    # Write last-use at most once a minute: every API call must not become a DB write.
    if row.last_used_at is None or now - row.last_used_at > timedelta(minutes=1):
        row.last_used_at = now
        db.commit()
    return row.user


def session_for_cookie(db: Session, secret: str) -> tuple[SessionRow, User] | None:
    found = db.execute(sa.select(SessionRow, User).join(User, User.id == SessionRow.user_id)
                       .where(SessionRow.token_hash == sha256(secret), SessionRow.revoked_at.is_(None))).first()
    if found is None or found[0].expires_at < utcnow() or not found[1].active:
        return None
    return found[0], found[1]


LAST_USE_EVERY = timedelta(minutes=1)  # as user_for_token: every call must not become a write


@dataclass(frozen=True, slots=True)
class Principal:
    """The caller as the hot path needs it (duck-types the `User` fields it reads)."""

    id: int
    username: str
    role: str
    auth: str  # "token" or "session"
    csrf_token: str | None = None  # sessions only
    expires_at: datetime | None = None  # sessions only


_MISS = object()


class PrincipalCache:
    """sha256(secret) -> Principal for `ttl_s` seconds. Only found callers are cached (a
    flood of wrong secrets cannot fill it); at most `max_entries`, then it starts over.
    `clear` bumps a generation: a lookup that began before it does not store its answer."""

    def __init__(self, ttl_s: float = 5.0, max_entries: int = 10_000):
        self.ttl_s, self.max_entries = ttl_s, max_entries
        self._entries: dict[str, tuple[float, Principal]] = {}
        self._generation = 0
        self._lock = threading.Lock()

    @property
    def generation(self) -> int:
        return self._generation

    def get(self, key: str):
        """The cached principal, or `MISS`."""
        found = self._entries.get(key)
        if found is None or time.monotonic() - found[0] > self.ttl_s:
            return _MISS
        return found[1]

    def put(self, key: str, principal: Principal, generation: int) -> None:
        if self.ttl_s <= 0:
            return
        with self._lock:
            if generation != self._generation:
                return  # revoked (or changed) while we looked it up
            if len(self._entries) >= self.max_entries:
                self._entries.clear()
            self._entries[key] = (time.monotonic(), principal)

    def clear(self) -> None:
        with self._lock:
            self._generation += 1
            self._entries.clear()


MISS = _MISS


def token_principal(db: Session, secret: str) -> Principal | None:
    """The active user of a live API token (one query; last use written once a minute)."""
    t, u = ApiToken.__table__.c, User.__table__.c
    row = db.execute(sa.select(t.id, t.last_used_at, u.id.label("user_id"), u.username, u.role, u.active)
                     .join_from(ApiToken.__table__, User.__table__, u.id == t.user_id)
                     .where(t.token_hash == sha256(secret), t.revoked_at.is_(None))).first()
    if row is None or not row.active:
        return None
    now = utcnow()
    if row.last_used_at is None or now - row.last_used_at > LAST_USE_EVERY:
        db.execute(sa.update(ApiToken.__table__).where(t.id == row.id).values(last_used_at=now))
        db.commit()
    return Principal(row.user_id, row.username, row.role, "token")


def session_principal(db: Session, secret: str) -> Principal | None:
    """The active user of a live browser session, with its CSRF token and expiry."""
    s, u = SessionRow.__table__.c, User.__table__.c
    row = db.execute(sa.select(s.csrf_token, s.expires_at, u.id, u.username, u.role, u.active)
                     .join_from(SessionRow.__table__, User.__table__, u.id == s.user_id)
                     .where(s.token_hash == sha256(secret), s.revoked_at.is_(None))).first()
    if row is None or not row.active or row.expires_at < utcnow():
        return None
    return Principal(row.id, row.username, row.role, "session", row.csrf_token, row.expires_at)

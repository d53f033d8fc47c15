"""Accounts: argon2 password hashes, API tokens (shown once, kept as SHA-256),
server-side browser sessions with a CSRF token, and a login rate limit."""

from __future__ import annotations

import re
import secrets
from datetime import timedelta

import sqlalchemy as sa
from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError
from sqlalchemy.orm import Session

from ...db.base import utcnow
from ...db.models import ROLES, ApiToken, LoginFailure, User
from ...db.models import Session as SessionRow

# The caller's lookups live with the principal cache (deps uses them; see principals.py).
from ..principals import session_for_cookie, sha256, user_for_token  # noqa: F401

TOKEN_PREFIX = "rp_"
SESSION_LIFETIME = timedelta(days=7)
USERNAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._@-]{0,63}$")
MIN_PASSWORD = 8

_hasher = PasswordHasher()
# Verifying against this when the user does not exist keeps the answer time the same,
# so response times do not tell which usernames exist.
_DUMMY_HASH = _hasher.hash("not a real password")


def hash_password(password: str) -> str:
    if len(password) < MIN_PASSWORD:
        raise ValueError(f"password: at least {MIN_PASSWORD} characters")
    return _hasher.hash(password)


def verify_password(stored: str | None, password: str) -> bool:
    try:
        return _hasher.verify(stored or _DUMMY_HASH, password) and stored is not None
    except (VerificationError, InvalidHashError):
        return False


def check_username(username: str) -> str:
    if not USERNAME_RE.match(username):
        raise ValueError(f"username {username!r}: 1-64 letters, digits or ._@- , starting with a letter or digit")
    return username


def check_role(role: str) -> str:
    if role not in ROLES:
        raise ValueError(f"role {role!r}: one of {', '.join(ROLES)}")
    return role


def create_user(db: Session, username: str, role: str, password: str | None = None) -> User:
    check_username(username)
    check_role(role)
    if db.scalar(sa.select(User.id).where(User.username == username)) is not None:
        raise ValueError(f"user {username!r} exists already")
    user = User(username=username, role=role, password_hash=hash_password(password) if password else None)
    db.add(user)
    db.flush()
    return user


def get_user(db: Session, username: str) -> User | None:
    return db.scalar(sa.select(User).where(User.username == username))


def authenticate(db: Session, username: str, password: str) -> User | None:
    user = get_user(db, username)
    ok = verify_password(user.password_hash if user else None, password)
    if not (ok and user is not None and user.active):
        return None
    if _hasher.check_needs_rehash(user.password_hash):
        user.password_hash = _hasher.hash(password)
    return user


def log_in(db: Session, username: str, password: str, previous: str | None
           ) -> tuple[User, SessionRow, str] | None:
    """(user, new session, its secret), or None for wrong credentials (committed either
    way: a rehashed password, the ended session). Against session fixation a session the
    browser brought along (`previous`, its cookie) ends here; a login always issues a new secret."""
    user = authenticate(db, username, password)
    if user is None:
        db.commit()
        return None
    if previous:
        end_session_by_cookie(db, previous)
    sess, secret = create_session(db, user)
    db.commit()
    return user, sess, secret


# --- API tokens -----------------------------------------------------------------------

def create_token(db: Session, user: User, name: str = "token") -> tuple[ApiToken, str]:
    """A new token; the secret is returned only here and never stored."""
    secret = TOKEN_PREFIX + secrets.token_urlsafe(32)
    row = ApiToken(user_id=user.id, name=name[:100] or "token", token_hash=sha256(secret), prefix=secret[:10])
    db.add(row)
    db.flush()
    return row, secret


def tokens_of(db: Session, user: User) -> list[ApiToken]:
    return db.scalars(sa.select(ApiToken).where(ApiToken.user_id == user.id).order_by(ApiToken.id)).all()


def issue_token(db: Session, user: User, name: str) -> tuple[ApiToken, str]:
    """`create_token`, committed."""
    row, secret = create_token(db, user, name)
    db.commit()
    return row, secret


def revoke_and_commit(db: Session, user: User, token_id: int) -> bool:
    """`revoke_token`, committed when the token was the caller's to revoke."""
    if not revoke_token(db, user, token_id):
        return False
    db.commit()
    return True


def revoke_token(db: Session, user: User, token_id: int) -> bool:
    row = db.get(ApiToken, token_id)
    if row is None or (row.user_id != user.id and user.role != "admin"):
        return False
    if row.revoked_at is None:
        row.revoked_at = utcnow()
    return True


# --- browser sessions -------------------------------------------------------------------

def create_session(db: Session, user: User) -> tuple[SessionRow, str]:
    secret = secrets.token_urlsafe(32)
    row = SessionRow(user_id=user.id, token_hash=sha256(secret), csrf_token=secrets.token_urlsafe(24),
                     expires_at=utcnow() + SESSION_LIFETIME)
    db.add(row)
    db.flush()
    return row, secret


def end_session(db: Session, row: SessionRow) -> None:
    row.revoked_at = utcnow()


def log_out(db: Session, row: SessionRow) -> None:
    end_session(db, row)
    db.commit()


def end_sessions_of(db: Session, user: User) -> None:
    """Log the user out everywhere (a new password must shut out whoever had the old one).
    API tokens stay: they are credentials of their own, listed and revoked one by one."""
    db.execute(sa.update(SessionRow).where(SessionRow.user_id == user.id, SessionRow.revoked_at.is_(None))
               .values(revoked_at=utcnow()))


def cookie_user(sessions, secret: str) -> tuple[int, str] | None:
    """(id, role) of a live browser session's user, in a short session of its own (a
    websocket handshake holds no request session)."""
    with sessions() as db:
        found = session_for_cookie(db, secret)
        return None if found is None else (found[1].id, found[1].role)


def end_session_by_cookie(db: Session, secret: str) -> None:
    db.execute(sa.update(SessionRow).where(SessionRow.token_hash == sha256(secret), SessionRow.revoked_at.is_(None))
               .values(revoked_at=utcnow()))


# --- login rate limit --------------------------------------------------------------------

class LoginLimiter:
    """At most `max_failures` failed logins per `window` seconds per client address and
    per username (either one exceeding blocks), counted in the database so that every
    API process (`refpath serve --workers N`) shares them.

    An attempt counts as a failure from the moment it begins (`begin`, before the slow
    password check) until it succeeds: otherwise many attempts sent at once would all
    pass the check before the first failure is recorded. Check and record run under a
    lock per key (PostgreSQL advisory locks; SQLite's database write lock)."""

    def __init__(self, sessions, max_failures: int = 5, window: float = 60.0):
        self.sessions, self.max_failures, self.window = sessions, max_failures, window

    @staticmethod
    def _keys(client: str, username: str) -> list[str]:
        return sorted({f"ip:{client}", f"user:{username}"})  # one order: no deadlock between two logins

    @staticmethod
    def _lock(db: Session, keys: list[str]) -> None:
        if db.get_bind().dialect.name == "postgresql":
            for k in keys:
                db.execute(sa.text("SELECT pg_advisory_xact_lock(hashtext(:k))"), {"k": f"refpath-login:{k}"})
        # SQLite: the DELETE below is the transaction's first write and takes the write lock

    def begin(self, client: str, username: str) -> tuple[float, int | None]:
        """(seconds to wait, 0 if allowed; the attempt's stamp for `succeeded`). An allowed
        attempt is recorded as a failure at once."""
        now = utcnow()
        since = now - timedelta(seconds=self.window)
        keys = self._keys(client, username)
        with self.sessions() as db:
            self._lock(db, keys)
            db.execute(sa.delete(LoginFailure).where(LoginFailure.at < since))
            wait = 0.0
            for k in keys:
                times = db.scalars(sa.select(LoginFailure.at).where(LoginFailure.key == k, LoginFailure.at >= since)
                                   .order_by(LoginFailure.at.desc()).limit(self.max_failures)).all()
                if len(times) >= self.max_failures:
                    wait = max(wait, self.window - (now - times[-1]).total_seconds(), 0.001)
            if wait > 0:
                db.commit()
                return wait, None
            rows = [LoginFailure(key=k, at=now) for k in keys]
            db.add_all(rows)
            db.flush()
            stamp = next(r.id for r in rows if r.key.startswith("ip:"))
            db.commit()
        return 0.0, stamp

    def succeeded(self, username: str, client: str | None = None, stamp: int | None = None) -> None:
        """The username's failures are forgotten; the attempt's own mark on the address too."""
        with self.sessions() as db:
            db.execute(sa.delete(LoginFailure).where(LoginFailure.key == f"user:{username}"))
            if stamp is not None:
                db.execute(sa.delete(LoginFailure).where(LoginFailure.id == stamp))
            db.commit()

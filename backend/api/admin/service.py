"""The server's own state for /api/health; user administration."""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

import sqlalchemy as sa
from sqlalchemy.orm import Session

from ...db.models import User
from ..auth import service as auth
from ..errors import bad_request, not_found


def package_version() -> str:
    try:
        return version("refpath")
    except PackageNotFoundError:
        return "unknown"


def health(engine: sa.Engine, store, executor) -> dict:
    """Database, store and scheduler state; `status` degraded when one of them is not ok."""
    db = database_state(engine)
    st = store_state(store)
    sched = scheduler_state(executor)
    ok = db["ok"] and st["ok"] and sched["ok"]
    return {"status": "ok" if ok else "degraded", "version": package_version(), "database": db, "store": st,
            "scheduler": sched}


def database_state(engine: sa.Engine) -> dict:
    from ...db import migrate

    out = {"backend": engine.dialect.name}
    try:
        with engine.connect() as c:
            c.execute(sa.text("select 1"))
            from alembic.runtime.migration import MigrationContext

            rev = MigrationContext.configure(c).get_current_revision()
        head = migrate.head_revision()
        out.update(ok=rev == head, revision=rev, head=head, up_to_date=rev == head)
    except Exception as e:  # noqa: BLE001 - health reports any failure
        out.update(ok=False, error=f"{type(e).__name__}: {str(e).splitlines()[0][:200]}")
    return out


def store_state(store) -> dict:
    try:
        names = store.names()
        return {"ok": True, "root": store.url, "n_datasets": len(names)}
    except Exception as e:  # noqa: BLE001
        return {"ok": False, "root": getattr(store, "url", "?"), "error": f"{type(e).__name__}: {e}"}


def scheduler_state(executor) -> dict:
    if executor is None:
        return {"ok": False, "state": "not started", "n_workers": 0}
    return executor.state()


# --- users --------------------------------------------------------------------------------

def list_users(db: Session) -> list[User]:
    return db.scalars(sa.select(User).order_by(User.id)).all()


def add_user(db: Session, username: str, role: str, password: str | None) -> User:
    # each check on its own, so that the 422 names the field at fault
    for field, check, value in (("username", auth.check_username, username), ("role", auth.check_role, role)):
        try:
            check(value)
        except ValueError as e:
            raise bad_request(str(e), field) from None  # the message starts with the field
    if auth.get_user(db, username) is not None:
        raise bad_request(f"username: user {username!r} exists already", "username")
    try:
        user = auth.create_user(db, username, role, password)
    except ValueError as e:
        raise bad_request(str(e)) from None
    db.commit()
    return user


def change_user(db: Session, username: str, role: str | None, password: str | None, active: bool | None,
                submission_quota: int | None) -> User:
    """Change what is given (None: unchanged); a new password logs the user out everywhere."""
    user = auth.get_user(db, username)
    if user is None:
        raise not_found(f"user {username!r}")
    try:
        if role is not None:
            user.role = auth.check_role(role)
        if password is not None:
            user.password_hash = auth.hash_password(password)
            auth.end_sessions_of(db, user)
    except ValueError as e:
        raise bad_request(str(e)) from None
    if active is not None:
        user.active = active
    if submission_quota is not None:
        user.submission_quota = submission_quota
    db.commit()
    return user

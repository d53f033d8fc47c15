"""Health (public) and user administration (admin only)."""

from __future__ import annotations

import sqlalchemy as sa
from fastapi import APIRouter, Request

from ...db.models import User
from ..auth import service as auth
from ..deps import Admin, Db
from ..errors import bad_request, not_found
from . import service
from .schemas import HealthOut, UserAdminOut, UserIn, UserPatch

router = APIRouter(prefix="/api", tags=["admin"])


@router.get("/health", response_model=HealthOut)
def health(request: Request):
    """Database (reachable, migrated), store (readable) and scheduler (workers) state."""
    st = request.app.state
    db = service.database_state(st.engine)
    store = service.store_state(st.store)
    sched = service.scheduler_state(st.executor)
    ok = db["ok"] and store["ok"] and sched["ok"]
    return HealthOut(status="ok" if ok else "degraded", version=service.package_version(),
                     database=db, store=store, scheduler=sched)


@router.get("/admin/users", response_model=list[UserAdminOut])
def list_users(_: Admin, db: Db):
    return db.scalars(sa.select(User).order_by(User.id)).all()


@router.post("/admin/users", response_model=UserAdminOut, status_code=201)
def add_user(body: UserIn, _: Admin, db: Db):
    # each check on its own, so that the 422 names the field at fault
    for field, check in (("username", auth.check_username), ("role", auth.check_role)):
        try:
            check(getattr(body, field))
        except ValueError as e:
            raise bad_request(str(e), field) from None  # the message starts with the field
    if auth.get_user(db, body.username) is not None:
        raise bad_request(f"username: user {body.username!r} exists already", "username")
    try:
        user = auth.create_user(db, body.username, body.role, body.password)
    except ValueError as e:
        raise bad_request(str(e)) from None
    db.commit()
    return user


@router.patch("/admin/users/{username}", response_model=UserAdminOut)
def change_user(username: str, body: UserPatch, request: Request, _: Admin, db: Db):
    user = auth.get_user(db, username)
    if user is None:
        raise not_found(f"user {username!r}")
    try:
        if body.role is not None:
            user.role = auth.check_role(body.role)
        if body.password is not None:
            user.password_hash = auth.hash_password(body.password)
            auth.end_sessions_of(db, user)
    except ValueError as e:
        raise bad_request(str(e)) from None
    if body.active is not None:
        user.active = body.active
    if body.submission_quota is not None:
        user.submission_quota = body.submission_quota
    db.commit()
    request.app.state.principals.clear()  # a new role, password or deactivation counts at once here
    return user

"""Health (public) and user administration (admin only)."""

from __future__ import annotations

from fastapi import APIRouter

from ..deps import Admin, Db, Engine, Executor, Principals, StoreDep
from . import service
from .schemas import HealthOut, UserAdminOut, UserIn, UserPatch

router = APIRouter(prefix="/api", tags=["admin"])


@router.get("/health", response_model=HealthOut)
def health(engine: Engine, store: StoreDep, executor: Executor):
    """Database (reachable, migrated), store (readable) and scheduler (workers) state."""
    return HealthOut(**service.health(engine, store, executor))


@router.get("/admin/users", response_model=list[UserAdminOut])
def list_users(_: Admin, db: Db):
    return service.list_users(db)


@router.post("/admin/users", response_model=UserAdminOut, status_code=201)
def add_user(body: UserIn, _: Admin, db: Db):
    return service.add_user(db, body.username, body.role, body.password)


@router.patch("/admin/users/{username}", response_model=UserAdminOut)
def change_user(username: str, body: UserPatch, _: Admin, db: Db, principals: Principals):
    user = service.change_user(db, username, body.role, body.password, body.active, body.submission_quota)
    principals.clear()  # a new role, password or deactivation counts at once here
    return user

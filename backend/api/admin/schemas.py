from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field


class HealthOut(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{
        "status": "ok", "version": "0.1.0",
        "database": {"ok": True, "backend": "postgresql", "revision": "0001", "up_to_date": True},
        "store": {"ok": True, "root": "/srv/refpath-data/datasets", "n_datasets": 2},
        "scheduler": {"ok": True, "address": "tcp://127.0.0.1:8786", "n_workers": 2, "local": True}}]})
    status: str = Field(description="ok, or degraded when a part is not")
    version: str
    database: dict[str, Any]
    store: dict[str, Any]
    scheduler: dict[str, Any]


class UserIn(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{"username": "bob", "role": "submitter",
                                                               "password": "a long secret"}]})
    username: str = Field(max_length=64)
    role: str = "viewer"
    password: str | None = Field(None, description="none: the account logs in only with API tokens")


class UserPatch(BaseModel):
    role: str | None = None
    active: bool | None = None
    password: str | None = None
    submission_quota: int | None = Field(None, ge=0)


class UserAdminOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)
    id: int
    username: str
    role: str
    active: bool
    submission_quota: int | None

from __future__ import annotations

from datetime import datetime

from pydantic import BaseModel, ConfigDict, Field


class LoginIn(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{"username": "ann", "password": "correct horse"}]})
    username: str = Field(max_length=64)
    password: str = Field(max_length=1024)


class UserOut(BaseModel):
    model_config = ConfigDict(from_attributes=True, json_schema_extra={
        "examples": [{"id": 1, "username": "ann", "role": "supervisor", "active": True,
                      "created_at": "2026-12-14T01:00:00Z"}]})
    id: int
    username: str
    role: str
    active: bool
    created_at: datetime


class LoginOut(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{
        "user": {"id": 1, "username": "ann", "role": "supervisor", "active": True,
                 "created_at": "2026-12-14T01:00:00Z"},
        "csrf_token": "Zk3v...", "auth": "session"}]})
    user: UserOut
    csrf_token: str | None = Field(None, description="send as X-CSRF-Token on state-changing cookie requests")
    auth: str = Field(description="session (cookie) or token (bearer)")


class TokenIn(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{"name": "laptop script"}]})
    name: str = Field("token", max_length=100)


class TokenOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)
    id: int
    name: str
    prefix: str
    created_at: datetime
    last_used_at: datetime | None
    revoked_at: datetime | None


class NewTokenOut(TokenOut):
    model_config = ConfigDict(json_schema_extra={"examples": [{
        "id": 3, "name": "laptop script", "prefix": "rp_AbCdEfG", "created_at": "2026-12-14T01:00:00Z",
        "last_used_at": None, "revoked_at": None, "token": "rp_AbCdEfG..."}]})
    token: str = Field(description="the secret: shown only in this response")

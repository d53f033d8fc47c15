from __future__ import annotations

from datetime import datetime
from typing import Any

from pydantic import BaseModel, ConfigDict, Field


class JobIn(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [
        {"kind": "slam", "parameters": {"dataset": "campus-mini", "strategy": "metascan-lum"}},
        {"kind": "simulate", "parameters": {"world": "campus-mini", "seed": 1}}]})
    kind: str
    parameters: dict[str, Any] = Field(default_factory=dict)


class JobOut(BaseModel):
    model_config = ConfigDict(from_attributes=True, json_schema_extra={"examples": [{
        "id": 7, "kind": "slam", "parameters": {"dataset": "campus-mini", "strategy": "metascan-lum"},
        "status": "running", "progress": 0.42, "message": "metascan-lum 50/120", "dataset_id": 1, "user_id": 2,
        "created_at": "2026-12-14T01:00:00Z", "started_at": "2026-12-14T01:00:01Z", "finished_at": None,
        "heartbeat_at": "2026-12-14T01:00:30Z", "error": None, "worker": "tcp://127.0.0.1:40123 pid 4242",
        "result": {}, "attempts": 1, "max_attempts": 2, "cancel_requested": False}]})
    id: int
    kind: str
    parameters: dict[str, Any]
    status: str
    progress: float
    message: str
    dataset_id: int | None
    user_id: int | None
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    heartbeat_at: datetime | None
    error: str | None
    worker: str | None
    result: dict[str, Any]
    attempts: int
    max_attempts: int
    cancel_requested: bool


class KindOut(BaseModel):
    name: str
    description: str
    needs_dataset: bool
    parameters: dict[str, Any] = Field(description="JSON schema of the parameters")

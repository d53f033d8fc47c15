from __future__ import annotations

from datetime import datetime
from typing import Any

from pydantic import BaseModel, ConfigDict


class DatasetOut(BaseModel):
    model_config = ConfigDict(from_attributes=True, json_schema_extra={"examples": [{
        "id": 1, "name": "campus-mini", "n_scans": 120, "hidden": False, "created_at": "2026-12-14T01:00:00Z",
        "manifest": {"name": "campus-mini", "n_scans": 120, "crs": "EPSG:31467",
                     "offset": [3548500.0, 5806400.0], "sensors": ["scans", "odometry", "map", "truth"]}}]})
    id: int
    name: str
    n_scans: int
    hidden: bool
    manifest: dict[str, Any]
    created_at: datetime


class DatasetPatch(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{"hidden": True}]})
    hidden: bool | None = None


class TrajectoryOut(BaseModel):
    model_config = ConfigDict(from_attributes=True, json_schema_extra={"examples": [{
        "id": 4, "dataset_id": 1, "kind": "reference", "method": "mcl", "run_id": "mcl-4", "job_id": 7,
        "n_poses": 120, "meta": {}, "created_at": "2026-12-14T01:00:00Z"}]})
    id: int
    dataset_id: int
    kind: str
    method: str
    run_id: str
    job_id: int | None
    n_poses: int
    meta: dict[str, Any]
    created_at: datetime


class TrajectoryArraysOut(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{
        "trajectory_id": 1, "arrays": ["indices", "poses", "timestamps"]}]})
    trajectory_id: int
    arrays: list[str]


class SyncOut(BaseModel):
    added: list[str]
    updated: list[str]
    missing: list[str]

from __future__ import annotations

from datetime import datetime
from typing import Any

from pydantic import BaseModel, ConfigDict


class ScoreOut(BaseModel):
    model_config = ConfigDict(from_attributes=True, json_schema_extra={"examples": [{
        "id": 3, "submission_id": 5, "trajectory_id": None, "mask_release_id": 1, "metric_version": "paper2008-v2",
        "scores": {"rms_pos": 0.41, "max_pos": 1.2, "rms_yaw_deg": 0.8, "max_yaw_deg": 2.9, "n": 880,
                   "n_valid": 880, "coverage": 1.0, "mask_version": 1, "against": "reference"},
        "created_at": "2026-12-14T01:00:00Z", "errors_url": "/api/scores/3/errors.bin"}]})
    id: int
    submission_id: int | None
    trajectory_id: int | None
    mask_release_id: int | None
    metric_version: str
    scores: dict[str, Any]
    created_at: datetime
    errors_url: str | None = None


class SubmissionOut(BaseModel):
    model_config = ConfigDict(from_attributes=True, json_schema_extra={"examples": [{
        "id": 5, "dataset": "campus-mini", "user": "sam", "method": "my-slam", "file_name": "run.tum",
        "file_format": "tum", "status": "scored", "error": None, "job_id": 12, "trajectory_id": 9,
        "n_poses": 120, "created_at": "2026-12-14T01:00:00Z", "score": None}]})
    id: int
    dataset: str
    user: str
    method: str
    file_name: str
    file_format: str
    status: str
    error: str | None
    job_id: int | None
    trajectory_id: int | None
    n_poses: int
    created_at: datetime
    score: ScoreOut | None = None

from __future__ import annotations

from datetime import datetime
from typing import Any

from pydantic import BaseModel, ConfigDict, Field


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


class OtherSubmission(BaseModel):
    submission_id: int | None
    trajectory_id: int | None
    score_id: int
    created_at: datetime
    scores: dict[str, Any]


class LeaderboardRow(BaseModel):
    rank: int
    submission_id: int | None
    trajectory_id: int | None
    method: str
    user: str
    created_at: datetime
    score_id: int
    scores: dict[str, Any]
    interval: list[float] | None = Field(None, description="rank_by +- the reference's predicted sigma over the "
                                         "same scans: what the reference can tell apart")
    tied: bool = Field(False, description="its interval overlaps the best of its rank: not ranked apart")
    errors_url: str | None = Field(None, description="its per-scan errors, where the caller may read them")
    others: list[OtherSubmission] = Field(default_factory=list,
                                          description="the same user's other scored runs of the method, best first")


class LeaderboardOut(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{
        "dataset": "campus-mini", "mask_version": 2, "metric_version": "paper2008-v2", "rank_by": "rms_pos",
        "rows": [{"rank": 1, "submission_id": 5, "trajectory_id": 9, "method": "my-slam", "user": "sam",
                  "created_at": "2026-12-14T01:00:00Z", "score_id": 3,
                  "scores": {"rms_pos": 0.41, "max_pos": 1.2, "rms_yaw_deg": 0.8, "coverage": 1.0}}]}]})
    dataset: str
    mask_version: int | None
    metric_version: str
    rank_by: str
    rows: list[LeaderboardRow]


class RescoreOut(BaseModel):
    job_ids: list[int]


class StartPoseIn(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{"x": 12.5, "y": -3.0, "yaw_deg": 90.0}]})
    x: float = Field(allow_inf_nan=False, description="map frame, metres")
    y: float = Field(allow_inf_nan=False, description="map frame, metres")
    yaw_deg: float = Field(allow_inf_nan=False, description="heading, degrees")


class StartPoseOut(BaseModel):
    dataset: str
    start_pose: list[float] | None = Field(description="x, y, yaw (rad), or x, y, z, roll, pitch, yaw")
    source: str | None
    rescore_job_ids: list[int] = Field(default_factory=list)

from __future__ import annotations

from datetime import datetime

from pydantic import BaseModel, ConfigDict

from ..results.schemas import ScoreOut  # a submission's score is a results schema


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

"""Scores, per-scan errors and leaderboards."""

from __future__ import annotations

import numpy as np
from fastapi import APIRouter, Request

from ..binary import BINARY_RESPONSE, array_response
from ..datasets.service import get_dataset
from ..deps import Admin, CurrentUser, Db, Executor, StoreDep, Supervisor
from . import service
from .schemas import LeaderboardOut, RescoreOut, ScoreOut, StartPoseIn, StartPoseOut

router = APIRouter(prefix="/api", tags=["results"])


@router.get("/scores/{score_id}", response_model=ScoreOut)
def get_score(score_id: int, user: CurrentUser, db: Db):
    return service.score_out(service.visible_score(db, user, score_id)[0])


@router.get("/scores/{score_id}/errors.bin", responses=BINARY_RESPONSE)
def score_errors(score_id: int, request: Request, user: CurrentUser, db: Db, store: StoreDep):
    """Per-scan errors (K, 4): scan number (1-based), e_pos (m), e_yaw (rad), valid (0/1), float64.
    Not for hidden datasets unless you may see their reference."""
    return array_response(request, service.score_errors(db, store, user, score_id), "float64")


@router.get("/datasets/{name}/leaderboard", response_model=LeaderboardOut)
def leaderboard(name: str, user: CurrentUser, db: Db, include_runs: bool = False):
    """Submissions ranked by the paper's sigma of the position error (current mask and metric);
    `errors_url` where the caller may read the row's per-scan errors."""
    return service.leaderboard_for(db, user, name, include_runs)


@router.post("/datasets/{name}/rescore", response_model=RescoreOut)
def rescore(name: str, user: Supervisor, db: Db, executor: Executor):
    """Queue score jobs for every result scored with an older mask or metric version."""
    return {"job_ids": service.rescore_stale(db, get_dataset(db, name), executor, user.id)}


@router.put("/datasets/{name}/start-pose", response_model=StartPoseOut)
def set_start_pose(name: str, body: StartPoseIn, user: Admin, db: Db, store: StoreDep, executor: Executor):
    """Record the recording's known start pose (admins): the paper's scores align SLAM paths by
    it, so everything scored on the dataset is scored again."""
    pose = (body.x, body.y, float(np.deg2rad(body.yaw_deg)))
    return service.set_dataset_start_pose(db, store, user, name, pose, executor)

"""Scores, per-scan errors and leaderboards."""

from __future__ import annotations

import numpy as np
from fastapi import APIRouter, Request

from ...db.models import DatasetRow, Score, Submission, TrajectoryRow
from ...errors import DatasetError
from ..binary import BINARY_RESPONSE, array_response
from ..datasets.service import get_dataset, may_see_trajectory
from ..deps import Admin, CurrentUser, Db, Supervisor, sees_hidden
from ..errors import forbidden, not_found
from . import service
from .schemas import LeaderboardOut, RescoreOut, ScoreOut, StartPoseIn, StartPoseOut

router = APIRouter(prefix="/api", tags=["results"])


def _score(db, user, score_id: int) -> tuple[Score, DatasetRow]:
    s = db.get(Score, score_id)
    if s is None:
        raise not_found(f"score {score_id}")
    if s.submission_id is not None:
        sub = db.get(Submission, s.submission_id)
        if user.role not in ("admin", "supervisor") and sub.user_id != user.id:
            raise not_found(f"score {score_id}")
        ds = db.get(DatasetRow, sub.dataset_id)
    else:
        t = db.get(TrajectoryRow, s.trajectory_id)
        ds = db.get(DatasetRow, t.dataset_id)
        if not may_see_trajectory(user, ds, t):
            raise not_found(f"score {score_id}")
    return s, ds


@router.get("/scores/{score_id}", response_model=ScoreOut)
def get_score(score_id: int, user: CurrentUser, db: Db):
    return service.score_out(_score(db, user, score_id)[0])


@router.get("/scores/{score_id}/errors.bin", responses=BINARY_RESPONSE)
def score_errors(score_id: int, request: Request, user: CurrentUser, db: Db):
    """Per-scan errors (K, 4): scan number (1-based), e_pos (m), e_yaw (rad), valid (0/1), float64.
    Not for hidden datasets unless you may see their reference."""
    s, ds = _score(db, user, score_id)
    if ds.hidden and not sees_hidden(user):
        raise forbidden(f"dataset {ds.name!r} is hidden: only summary scores are shown")
    kind, _, run_id = s.artifact_path.partition("/")
    try:
        arrays, _ = request.app.state.store.read_artifact(ds.name, kind, run_id)
    except DatasetError as e:
        raise not_found(f"per-scan errors of score {score_id} ({e})") from None
    table = np.column_stack([np.asarray(arrays["ref_index"]) + 1, arrays["e_pos"], arrays["e_yaw"],
                             np.asarray(arrays["valid"], dtype=float)])
    return array_response(request, table, "float64")


@router.get("/datasets/{name}/leaderboard", response_model=LeaderboardOut)
def leaderboard(name: str, user: CurrentUser, db: Db, include_runs: bool = False):
    """Submissions ranked by the paper's sigma of the position error (current mask and metric);
    `errors_url` where the caller may read the row's per-scan errors."""
    ds = get_dataset(db, name)
    board = service.leaderboard(db, ds, include_runs)
    for r in board["rows"]:
        r["errors_url"] = f"/api/scores/{r['score_id']}/errors.bin" if _sees_errors(user, ds, r) else None
    return board


def _sees_errors(user, ds: DatasetRow, row: dict) -> bool:
    """As score_errors decides: a submission's per-scan errors are its author's (and the
    supervisors'); a hidden dataset's are nobody's but those who see its reference."""
    if ds.hidden and not sees_hidden(user):
        return False
    return row["submission_id"] is None or user.role in ("admin", "supervisor") or row["user"] == user.username


@router.post("/datasets/{name}/rescore", response_model=RescoreOut)
def rescore(name: str, request: Request, user: Supervisor, db: Db):
    """Queue score jobs for every result scored with an older mask or metric version."""
    return {"job_ids": service.rescore_stale(db, get_dataset(db, name), request.app.state.executor, user.id)}


@router.put("/datasets/{name}/start-pose", response_model=StartPoseOut)
def set_start_pose(name: str, body: StartPoseIn, request: Request, user: Admin, db: Db):
    """Record the recording's known start pose (admins): the paper's scores align SLAM paths by
    it, so everything scored on the dataset is scored again."""
    ds = get_dataset(db, name)
    pose = (body.x, body.y, float(np.deg2rad(body.yaw_deg)))
    try:
        sp, ids = service.set_start_pose(db, request.app.state.store, ds, pose, f"set by {user.username}",
                                         request.app.state.executor, user.id)
    except DatasetError as e:
        raise not_found(f"dataset {name!r} in the store ({e})") from None
    return {"dataset": name, "start_pose": list(sp.pose), "source": sp.source, "rescore_job_ids": ids}

"""Upload a trajectory for a dataset; it is scored against the current released mask."""

from __future__ import annotations

import sqlalchemy as sa
from fastapi import APIRouter, Query, Request

from ...db.models import Submission
from ..datasets.service import get_dataset
from ..deps import CurrentUser, Db, Submitter
from ..errors import ApiError, not_found
from . import service
from .schemas import SubmissionOut

router = APIRouter(prefix="/api", tags=["submissions"])

UPLOAD_BODY = {"requestBody": {"required": True, "description": "the trajectory file's bytes: TUM, KITTI, CSV, "
                               "or a zip of 3DTK scanNNN.pose / scanNNN.frames files",
                               "content": {"application/octet-stream": {"schema": {"type": "string",
                                                                                   "format": "binary"}}}}}


@router.post("/datasets/{name}/submissions", response_model=SubmissionOut, status_code=201,
             openapi_extra=UPLOAD_BODY,
             responses={422: {"description": "unreadable file (the message names the line)"},
                        429: {"description": "submission quota used up"}})
async def submit(name: str, request: Request, user: Submitter, db: Db,
                 method: str = Query(..., max_length=200, description="your method's name on the leaderboard"),
                 filename: str = Query("trajectory.txt", max_length=500,
                                       description="the file's name; its extension tells the format"),
                 format: str | None = Query(None, description="tum | kitti | csv | frames | pose")):
    """Small files (up to 20 000 poses) are scored within the request: the response has
    `status` scored (or failed) and the scores. Larger ones come back `received`; poll
    `GET /api/submissions/{id}` until it is scored. Send the file as the raw request body, e.g.
    `curl -H "Authorization: Bearer $TOKEN" --data-binary @run.tum
    "$SERVER/api/datasets/campus-mini/submissions?method=my-slam&filename=run.tum"`."""
    limit = request.app.state.config.max_upload_bytes
    data = bytearray()
    async for chunk in request.stream():
        data.extend(chunk)
        if len(data) > limit:
            raise ApiError(413, f"upload larger than {limit} bytes", "too_large")
    from starlette.concurrency import run_in_threadpool

    settings = request.app.state.settings
    scorer = request.app.state.scoring_process
    if scorer is not None:
        return await scorer.submit(request.app.state.executor, user.id, name, method, filename, bytes(data), format,
                                   request.app.state.config.submission_quota,
                                   db_url=settings.effective_database_url, data_dir=_data_dir(settings))

    return await run_in_threadpool(service.submit_out, db, request.app.state.store, request.app.state.executor, user,
                                   name, method, filename, bytes(data), format,
                                   request.app.state.config.submission_quota,
                                   db_url=settings.effective_database_url, data_dir=_data_dir(settings))


def _data_dir(settings) -> str:
    d = settings.data_dir
    return str(d.resolve()) if hasattr(d, "resolve") else str(d)


@router.get("/submissions", response_model=list[SubmissionOut])
def list_submissions(user: CurrentUser, db: Db, dataset: str | None = None):
    """Your submissions (admins and supervisors: everyone's)."""
    q = sa.select(Submission).order_by(Submission.id.desc())
    if user.role not in ("admin", "supervisor"):
        q = q.where(Submission.user_id == user.id)
    if dataset:
        q = q.where(Submission.dataset_id == get_dataset(db, dataset).id)
    return [service.to_out(db, s) for s in db.scalars(q)]


@router.get("/submissions/{submission_id}", response_model=SubmissionOut)
def get_submission(submission_id: int, user: CurrentUser, db: Db):
    sub = db.get(Submission, submission_id)
    if sub is None or (user.role not in ("admin", "supervisor") and sub.user_id != user.id):
        raise not_found(f"submission {submission_id}")
    return service.to_out(db, sub)

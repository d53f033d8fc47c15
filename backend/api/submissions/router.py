"""Upload a trajectory for a dataset; it is scored against the current released mask."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Query, Request
from fastapi.requests import HTTPConnection
from starlette.concurrency import run_in_threadpool

from ..deps import Config, CurrentUser, Db, Executor, SettingsDep, StoreDep, Submitter
from ..errors import ApiError
from . import service
from .schemas import SubmissionOut
from .scoring_process import ScoringProcess

router = APIRouter(prefix="/api", tags=["submissions"])


async def scoring_process(conn: HTTPConnection) -> ScoringProcess | None:
    """The process beside this one that scores small submissions (None: they are scored here)."""
    return conn.app.state.scoring_process


Scorer = Annotated[ScoringProcess | None, Depends(scoring_process)]

UPLOAD_BODY = {"requestBody": {"required": True, "description": "the trajectory file's bytes: TUM, KITTI, CSV, "
                               "or a zip of 3DTK scanNNN.pose / scanNNN.frames files",
                               "content": {"application/octet-stream": {"schema": {"type": "string",
                                                                                   "format": "binary"}}}}}


@router.post("/datasets/{name}/submissions", response_model=SubmissionOut, status_code=201,
             openapi_extra=UPLOAD_BODY,
             responses={422: {"description": "unreadable file (the message names the line)"},
                        429: {"description": "submission quota used up"}})
async def submit(name: str, request: Request, user: Submitter, db: Db, config: Config, settings: SettingsDep,
                 store: StoreDep, executor: Executor, scorer: Scorer,
                 method: str = Query(..., max_length=200, description="your method's name on the leaderboard"),
                 filename: str = Query("trajectory.txt", max_length=500,
                                       description="the file's name; its extension tells the format"),
                 format: str | None = Query(None, description="tum | kitti | csv | frames | pose")):
    """Small files (up to 20 000 poses) are scored within the request: the response has
    `status` scored (or failed) and the scores. Larger ones come back `received`; poll
    `GET /api/submissions/{id}` until it is scored. Send the file as the raw request body, e.g.
    `curl -H "Authorization: Bearer $TOKEN" --data-binary @run.tum
    "$SERVER/api/datasets/campus-mini/submissions?method=my-slam&filename=run.tum"`."""
    limit = config.max_upload_bytes
    data = bytearray()
    async for chunk in request.stream():
        data.extend(chunk)
        if len(data) > limit:
            raise ApiError(413, f"upload larger than {limit} bytes", "too_large")
    if scorer is not None:
        return await scorer.submit(executor, user.id, name, method, filename, bytes(data), format,
                                   config.submission_quota,
                                   db_url=settings.effective_database_url, data_dir=_data_dir(settings))

    return await run_in_threadpool(service.submit_out, db, store, executor, user,
                                   name, method, filename, bytes(data), format,
                                   config.submission_quota,
                                   db_url=settings.effective_database_url, data_dir=_data_dir(settings))


def _data_dir(settings) -> str:
    d = settings.data_dir
    return str(d.resolve()) if hasattr(d, "resolve") else str(d)


@router.get("/submissions", response_model=list[SubmissionOut])
def list_submissions(user: CurrentUser, db: Db, dataset: str | None = None):
    """Your submissions (admins and supervisors: everyone's)."""
    return service.list_out(db, user, dataset)


@router.get("/submissions/{submission_id}", response_model=SubmissionOut)
def get_submission(submission_id: int, user: CurrentUser, db: Db):
    return service.to_out(db, service.visible_submission(db, user, submission_id))

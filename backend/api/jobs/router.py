"""Jobs: start pipeline runs, follow their progress (also as server-sent events),
cancel and retry them."""

from __future__ import annotations

import asyncio
import json

import sqlalchemy as sa
from fastapi import APIRouter, Query, Request
from fastapi.encoders import jsonable_encoder
from fastapi.responses import StreamingResponse
from starlette.concurrency import run_in_threadpool

from ...db.models import JOB_FINAL_STATES, DatasetRow, Job, User
from ...jobs import service
from ...jobs.registry import all_kinds, get_kind
from ..deps import CurrentUser, Db, Supervisor
from ..errors import ApiError, bad_request, conflict, forbidden, not_found
from .schemas import JobIn, JobOut, KindOut

router = APIRouter(prefix="/api/jobs", tags=["jobs"])
SSE_POLL_S = 0.5


def _may_see(user: User, job: Job) -> bool:
    return user.role in ("admin", "supervisor") or job.user_id == user.id


def _get(db, user: User, job_id: int) -> Job:
    job = db.get(Job, job_id)
    if job is None or not _may_see(user, job):
        raise not_found(f"job {job_id}")
    return job


def _executor(request: Request):
    ex = request.app.state.executor
    if ex is None:
        raise ApiError(503, "this server runs no job executor (started with --no-jobs?)", "no_executor")
    return ex


@router.get("/kinds", response_model=list[KindOut])
def kinds(user: CurrentUser):
    return [KindOut(name=k.name, description=k.description, needs_dataset=k.needs_dataset,
                    parameters=k.params.model_json_schema()) for k in all_kinds().values()]


@router.get("", response_model=list[JobOut])
def list_jobs(user: CurrentUser, db: Db, status: str | None = None, kind: str | None = None,
              limit: int = Query(100, ge=1, le=1000), offset: int = Query(0, ge=0, le=2**63 - 1)):
    """Newest first. Submitters and viewers see their own jobs only."""
    q = sa.select(Job).order_by(Job.id.desc()).limit(limit).offset(offset)
    if user.role not in ("admin", "supervisor"):
        q = q.where(Job.user_id == user.id)
    if status:
        q = q.where(Job.status == status)
    if kind:
        q = q.where(Job.kind == kind)
    return db.scalars(q).all()


@router.post("", response_model=JobOut, status_code=201)
def create_job(body: JobIn, request: Request, user: Supervisor, db: Db):
    """Queue a job (parameters are checked against the kind's schema, see /api/jobs/kinds)."""
    try:
        get_kind(body.kind)
    except ValueError as e:
        raise bad_request(str(e), "kind") from None
    try:
        job = service.create_job(db, body.kind, body.parameters, user_id=user.id)
    except ValueError as e:
        raise bad_request(f"parameters: {e}", "parameters") from None
    if request.app.state.executor is not None:
        request.app.state.executor.submit(job.id)
    return job


@router.get("/{job_id}", response_model=JobOut)
def get_job(job_id: int, user: CurrentUser, db: Db):
    return _get(db, user, job_id)


@router.post("/{job_id}/cancel", response_model=JobOut)
def cancel(job_id: int, request: Request, user: CurrentUser, db: Db):
    """Queued: cancelled at once. Running: stops at its next progress report."""
    job = _get(db, user, job_id)
    if user.role not in ("admin", "supervisor") and job.user_id != user.id:
        raise forbidden()
    if job.status in JOB_FINAL_STATES:
        raise conflict(f"job {job_id} is {job.status} already", current=JobOut.model_validate(job).model_dump())
    ex = request.app.state.executor
    if ex is not None:
        ex.cancel(job_id)
    else:
        service.request_cancel(db, job_id)
    db.expire_all()
    return _get(db, user, job_id)


@router.post("/{job_id}/retry", response_model=JobOut)
def retry(job_id: int, request: Request, user: Supervisor, db: Db):
    """Run a failed or cancelled job again."""
    _get(db, user, job_id)
    job = service.retry(db, job_id)
    if job is None:
        raise conflict(f"job {job_id} is neither failed nor cancelled")
    if request.app.state.executor is not None:
        request.app.state.executor.submit(job_id)
    return job


@router.get("/{job_id}/events", response_class=StreamingResponse,
            responses={200: {"description": "text/event-stream: `event: job` with the job as JSON at each "
                                            "change of status, progress or message; ends at a final state",
                             "content": {"text/event-stream": {}}}})
async def events(job_id: int, request: Request, user: CurrentUser, db: Db):
    """Live progress as server-sent events (EventSource)."""
    _get(db, user, job_id)
    sessions = request.app.state.sessions

    def snapshot():
        with sessions() as s:
            job = s.get(Job, job_id)
            return jsonable_encoder(JobOut.model_validate(job))

    async def stream():
        last = None
        while True:
            snap = await run_in_threadpool(snapshot)
            key = (snap["status"], snap["progress"], snap["message"], snap["attempts"])
            if key != last:
                last = key
                yield f"id: {job_id}-{snap['attempts']}-{snap['progress']:.4f}\nevent: job\ndata: {json.dumps(snap)}\n\n"
            if snap["status"] in JOB_FINAL_STATES:
                yield "event: end\ndata: {}\n\n"
                return
            if await request.is_disconnected():
                return
            await asyncio.sleep(SSE_POLL_S)

    return StreamingResponse(stream(), media_type="text/event-stream",
                             headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})


@router.get("/{job_id}/files/{file_name}", responses={200: {"description": "a file the job wrote (report tables, "
                                                                            "figures)"}})
def job_file(job_id: int, file_name: str, user: CurrentUser, db: Db):
    """A file listed in the result of a job that writes files (the report kind)."""
    from pathlib import Path

    from fastapi.responses import FileResponse

    job = _get(db, user, job_id)
    files = job.result.get("files") or []
    if job.status != "succeeded" or file_name not in files:
        raise not_found(f"file {file_name!r} of job {job_id}")
    ds = db.get(DatasetRow, job.dataset_id) if job.dataset_id else None
    if ds is not None and ds.hidden and user.role not in ("admin", "supervisor"):
        raise forbidden(f"dataset {ds.name!r} is hidden: its report shows the reference")
    return FileResponse(Path(job.result["folder"]) / file_name)

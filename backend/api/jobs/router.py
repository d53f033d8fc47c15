"""Jobs: start pipeline runs, follow their progress (also as server-sent events),
cancel and retry them."""

from __future__ import annotations

import asyncio
import json

from fastapi import APIRouter, Query, Request
from fastapi.responses import FileResponse, StreamingResponse
from starlette.concurrency import run_in_threadpool

from ...db.models import JOB_FINAL_STATES
from ...jobs.registry import all_kinds
from ..deps import CurrentUser, Db, Executor, Sessions, Supervisor
from . import service
from .schemas import JobIn, JobOut, KindOut

router = APIRouter(prefix="/api/jobs", tags=["jobs"])
SSE_POLL_S = 0.5


@router.get("/kinds", response_model=list[KindOut])
def kinds(user: CurrentUser):
    return [KindOut(name=k.name, description=k.description, needs_dataset=k.needs_dataset,
                    parameters=k.params.model_json_schema()) for k in all_kinds().values()]


@router.get("", response_model=list[JobOut])
def list_jobs(user: CurrentUser, db: Db, status: str | None = None, kind: str | None = None,
              limit: int = Query(100, ge=1, le=1000), offset: int = Query(0, ge=0, le=2**63 - 1)):
    """Newest first. Submitters and viewers see their own jobs only."""
    return service.list_jobs(db, user, status, kind, limit, offset)


@router.post("", response_model=JobOut, status_code=201)
def create_job(body: JobIn, user: Supervisor, db: Db, executor: Executor):
    """Queue a job (parameters are checked against the kind's schema, see /api/jobs/kinds)."""
    return service.start(db, executor, user, body.kind, body.parameters)


@router.get("/{job_id}", response_model=JobOut)
def get_job(job_id: int, user: CurrentUser, db: Db):
    return service.visible_job(db, user, job_id)


@router.post("/{job_id}/cancel", response_model=JobOut)
def cancel(job_id: int, user: CurrentUser, db: Db, executor: Executor):
    """Queued: cancelled at once. Running: stops at its next progress report."""
    return service.cancel(db, executor, user, job_id)


@router.post("/{job_id}/retry", response_model=JobOut)
def retry(job_id: int, user: Supervisor, db: Db, executor: Executor):
    """Run a failed or cancelled job again."""
    return service.retry(db, executor, user, job_id)


@router.get("/{job_id}/events", response_class=StreamingResponse,
            responses={200: {"description": "text/event-stream: `event: job` with the job as JSON at each "
                                            "change of status, progress or message; ends at a final state",
                             "content": {"text/event-stream": {}}}})
async def events(job_id: int, request: Request, user: CurrentUser, db: Db, sessions: Sessions):
    """Live progress as server-sent events (EventSource)."""
    service.visible_job(db, user, job_id)

    async def stream():
        last = None
        while True:
            snap = await run_in_threadpool(service.snapshot, sessions, job_id)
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
    return FileResponse(service.job_file(db, user, job_id, file_name))

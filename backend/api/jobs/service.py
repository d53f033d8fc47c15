"""Jobs as the API shows them: who may see which, the listing, queueing, cancelling and
retrying them with the executor, the snapshot an event stream sends, the files a job
wrote. The job rows' life cycle itself is backend.jobs.service."""

from __future__ import annotations

from pathlib import Path

import sqlalchemy as sa
from fastapi.encoders import jsonable_encoder
from sqlalchemy.orm import Session

from ...db.models import JOB_FINAL_STATES, DatasetRow, Job, User
from ...jobs import service as jobs
from ...jobs.registry import get_kind
from ..errors import bad_request, conflict, forbidden, not_found
from .schemas import JobOut


def may_see(user: User, job: Job) -> bool:
    return user.role in ("admin", "supervisor") or job.user_id == user.id


def visible_job(db: Session, user: User, job_id: int) -> Job:
    job = db.get(Job, job_id)
    if job is None or not may_see(user, job):
        raise not_found(f"job {job_id}")
    return job


def list_jobs(db: Session, user: User, status: str | None, kind: str | None, limit: int, offset: int) -> list[Job]:
    """Newest first; submitters and viewers see their own jobs only."""
    q = sa.select(Job).order_by(Job.id.desc()).limit(limit).offset(offset)
    if user.role not in ("admin", "supervisor"):
        q = q.where(Job.user_id == user.id)
    if status:
        q = q.where(Job.status == status)
    if kind:
        q = q.where(Job.kind == kind)
    return db.scalars(q).all()


def start(db: Session, executor, user: User, kind: str, parameters: dict) -> Job:
    """Queue a job of `kind` (parameters checked against its schema) and hand it to the executor."""
    try:
        get_kind(kind)
    except ValueError as e:
        raise bad_request(str(e), "kind") from None
    try:
        job = jobs.create_job(db, kind, parameters, user_id=user.id)
    except ValueError as e:
        raise bad_request(f"parameters: {e}", "parameters") from None
    if executor is not None:
        executor.submit(job.id)
    return job


def cancel(db: Session, executor, user: User, job_id: int) -> Job:
    """Queued: cancelled at once. Running: stops at its next progress report."""
    job = visible_job(db, user, job_id)
    if user.role not in ("admin", "supervisor") and job.user_id != user.id:
        raise forbidden()
    if job.status in JOB_FINAL_STATES:
        raise conflict(f"job {job_id} is {job.status} already", current=JobOut.model_validate(job).model_dump())
    if executor is not None:
        executor.cancel(job_id)
    else:
        jobs.request_cancel(db, job_id)
    db.expire_all()
    return visible_job(db, user, job_id)


def retry(db: Session, executor, user: User, job_id: int) -> Job:
    """Run a failed or cancelled job again."""
    visible_job(db, user, job_id)
    job = jobs.retry(db, job_id)
    if job is None:
        raise conflict(f"job {job_id} is neither failed nor cancelled")
    if executor is not None:
        executor.submit(job_id)
    return job


def snapshot(sessions, job_id: int) -> dict:
    """The job as JSON, read in a short session of its own (an event stream's tick)."""
    with sessions() as s:
        job = s.get(Job, job_id)
        return jsonable_encoder(JobOut.model_validate(job))


def job_file(db: Session, user: User, job_id: int, file_name: str) -> Path:
    """The path of a file listed in a succeeded job's result (the report kind writes them)."""
    job = visible_job(db, user, job_id)
    files = job.result.get("files") or []
    if job.status != "succeeded" or file_name not in files:
        raise not_found(f"file {file_name!r} of job {job_id}")
    ds = db.get(DatasetRow, job.dataset_id) if job.dataset_id else None
    if ds is not None and ds.hidden and user.role not in ("admin", "supervisor"):
        raise forbidden(f"dataset {ds.name!r} is hidden: its report shows the reference")
    return Path(job.result["folder"]) / file_name

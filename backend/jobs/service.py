"""Job rows: create, claim, progress, finish, cancel, retry, and recovery of jobs whose
worker or server died. Every state change is one conditional UPDATE, so the server,
its watchdog and the workers never overwrite each other's decisions."""

from __future__ import annotations

from datetime import timedelta

import sqlalchemy as sa
from sqlalchemy.orm import Session

from ..db.base import utcnow
from ..db.models import JOB_FINAL_STATES, DatasetRow, Job
from .registry import check_parameters, get_kind

DEFAULT_MAX_ATTEMPTS = 2


def create_job(db: Session, kind: str, parameters: dict, user_id: int | None = None,
               max_attempts: int = DEFAULT_MAX_ATTEMPTS) -> Job:
    params = check_parameters(kind, parameters or {})
    dataset_id = None
    if get_kind(kind).needs_dataset and params.get("dataset"):
        dataset_id = db.scalar(sa.select(DatasetRow.id).where(DatasetRow.name == params["dataset"]))
    job = Job(kind=kind, parameters=params, user_id=user_id, dataset_id=dataset_id, status="queued",
              message="queued", max_attempts=max_attempts)
    db.add(job)
    db.commit()
    return job


def _update(db: Session, job_id: int, where, **values) -> bool:
    res = db.execute(sa.update(Job).where(Job.id == job_id, *where).values(**values)
                     .execution_options(synchronize_session=False))
    db.commit()
    return res.rowcount == 1


def claim(db: Session, job_id: int, worker: str) -> int | None:
    """Mark the job running on `worker`; returns the attempt number, or None when the job
    is not to be run (cancelled, finished, or out of attempts: then it is failed here)."""
    job = db.get(Job, job_id)
    if job is None:
        return None
    db.refresh(job)
    now = utcnow()
    if job.status == "queued" and not job.cancel_requested:
        ok = _update(db, job_id, [Job.status == "queued", Job.attempts == job.attempts],
                     status="running", attempts=job.attempts + 1, started_at=now, heartbeat_at=now, worker=worker,
                     progress=0.0, message="started", error=None)
        return job.attempts + 1 if ok else None
    if job.status == "running":
        # The scheduler runs the task again after losing the worker that had it.
        if job.attempts < job.max_attempts and not job.cancel_requested:
            ok = _update(db, job_id, [Job.status == "running", Job.attempts == job.attempts],
                         status="running", attempts=job.attempts + 1, started_at=now, heartbeat_at=now,
                         worker=worker, progress=0.0, message=f"re-run after losing worker {job.worker}")
            return job.attempts + 1 if ok else None
        fail_lost(db, job, f"worker {job.worker} was lost during attempt {job.attempts} of {job.max_attempts}")
    return None


def fail_lost(db: Session, job: Job, reason: str) -> None:
    _update(db, job.id, [Job.status.in_(["running", "queued"]), Job.attempts == job.attempts],
            status="failed", error=reason, message="failed: worker lost", finished_at=utcnow())


def heartbeat(db: Session, job_id: int, attempt: int) -> bool:
    """Refresh the heartbeat; False when the job is no longer this attempt's to run."""
    return _update(db, job_id, [Job.status == "running", Job.attempts == attempt], heartbeat_at=utcnow())


def set_progress(db: Session, job_id: int, attempt: int, fraction: float, message: str) -> bool | None:
    """Write progress; returns True when cancellation was requested, None when the job is
    no longer this attempt's (another attempt took over or it was failed)."""
    fraction = min(max(float(fraction), 0.0), 1.0)
    ok = _update(db, job_id, [Job.status == "running", Job.attempts == attempt],
                 progress=fraction, message=message[:500], heartbeat_at=utcnow())
    if not ok:
        return None
    return bool(db.scalar(sa.select(Job.cancel_requested).where(Job.id == job_id)))


def cancel_requested(db: Session, job_id: int) -> bool:
    return bool(db.scalar(sa.select(Job.cancel_requested).where(Job.id == job_id)))


def finish(db: Session, job_id: int, attempt: int, status: str, result: dict | None = None,
           error: str | None = None, message: str = "") -> bool:
    values = {"status": status, "finished_at": utcnow(), "error": error, "message": message[:500] or status}
    if status == "succeeded":
        values.update(progress=1.0, result=result or {})
    return _update(db, job_id, [Job.status == "running", Job.attempts == attempt], **values)


def request_cancel(db: Session, job_id: int) -> Job:
    """Queued jobs are cancelled at once; running ones stop at their next progress update."""
    job = db.get(Job, job_id)
    if job is None or job.status in JOB_FINAL_STATES:
        return job
    if not _update(db, job_id, [Job.status == "queued"], status="cancelled", cancel_requested=True,
                   message="cancelled before it started", finished_at=utcnow()):
        _update(db, job_id, [Job.status == "running"], cancel_requested=True, message="cancelling")
    db.refresh(job)
    return job


def retry(db: Session, job_id: int) -> Job | None:
    """Queue a failed or cancelled job again, with a fresh budget of attempts."""
    job = db.get(Job, job_id)
    if job is None:
        return None
    ok = _update(db, job_id, [Job.status.in_(["failed", "cancelled"])], status="queued", progress=0.0,
                 message="queued again", error=None, started_at=None, finished_at=None, cancel_requested=False,
                 max_attempts=job.attempts + DEFAULT_MAX_ATTEMPTS, worker=None)
    db.refresh(job)
    return job if ok else None


def recover_interrupted(db: Session, reason: str, stale_after: timedelta | None = None) -> dict[str, list[int]]:
    """Jobs left 'running' by a dead server or worker: re-queued while attempts remain,
    else failed with `reason`. With `stale_after`, only those whose heartbeat is older."""
    q = sa.select(Job).where(Job.status == "running")
    if stale_after is not None:
        q = q.where(sa.or_(Job.heartbeat_at.is_(None), Job.heartbeat_at < utcnow() - stale_after))
    out: dict[str, list[int]] = {"requeued": [], "failed": []}
    for job in db.scalars(q).all():
        where = [Job.status == "running", Job.attempts == job.attempts]
        if job.cancel_requested:
            if _update(db, job.id, where, status="cancelled", finished_at=utcnow(),
                       message=f"cancelled ({reason} while cancelling)"):
                out["failed"].append(job.id)
        elif job.attempts < job.max_attempts:
            if _update(db, job.id, where, status="queued", progress=0.0, worker=None,
                       message=f"re-queued: {reason} during attempt {job.attempts}"):
                out["requeued"].append(job.id)
        elif _update(db, job.id, where, status="failed", finished_at=utcnow(),
                     error=f"{reason} during attempt {job.attempts} of {job.max_attempts}",
                     message="failed: interrupted"):
            out["failed"].append(job.id)
    return out


def queued_ids(db: Session) -> list[int]:
    return list(db.scalars(sa.select(Job.id).where(Job.status == "queued").order_by(Job.id)))

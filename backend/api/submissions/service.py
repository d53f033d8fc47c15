"""Submissions: a submitter's trajectory for a dataset, stored and scored by a job."""

from __future__ import annotations

import numpy as np
import sqlalchemy as sa
from sqlalchemy.orm import Session

from ...db.base import utcnow
from ...db.models import DatasetRow, Job, Score, Submission, TrajectoryRow, User
from ...jobs import service as jobs
from ...jobs.registry import check_parameters
from ...jobs.results import save_trajectory
from ..errors import bad_request, not_found
from . import quota
from .upload import read_upload

# Up to this many poses a submission is scored in the server process, inside the upload
# request (the campus recording's 924 poses score in ~5 ms; a Dask round trip costs
# 100 ms to seconds of scheduling, and the client then polls). Larger ones go to the
# cluster. Either way it is the same `score` job row, claimed and finished by run_job.
INLINE_SCORE_MAX_POSES = 20_000


def warm_up() -> None:
    """Import what scoring a submission in the request needs, at start-up: otherwise the
    first submitter's request pays 0.1-0.5 s of imports (metrics and the rotations it
    interpolates with, trajectory formats, the job context's settings)."""
    import scipy.spatial.transform  # noqa: F401

    from ... import settings, store  # noqa: F401
    from ...algorithms import metrics  # noqa: F401
    from ...formats import trajectories  # noqa: F401
    from ...jobs import kinds, runner, scoring  # noqa: F401


def quota_left(db: Session, user: User, ds: DatasetRow, default_quota: int) -> int:
    quota = user.submission_quota if user.submission_quota is not None else default_quota
    used = db.scalar(sa.select(sa.func.count()).select_from(Submission)
                     .where(Submission.user_id == user.id, Submission.dataset_id == ds.id,
                            Submission.status != "waiting"))
    return quota - used


def submit(db: Session, store, executor, user: User, ds: DatasetRow, method: str, file_name: str, data: bytes,
           fmt: str | None, default_quota: int, db_url: str | None = None, data_dir: str | None = None) -> Submission:
    """Store the upload and queue its score job. With an executor (jobs enabled) and
    `db_url`/`data_dir` given, a small submission's job is run right here, so the
    returned submission is already scored (or failed)."""
    quota.enforce(db, user, ds, default_quota)  # early, before the file is read (again below, locked)
    if not method.strip():
        raise bad_request("method: give the name of your method", "method")
    try:
        traj, fmt = read_upload(data, file_name, fmt)
    except ValueError as e:
        raise bad_request(str(e), "file") from None
    quota.enforce(db, user, ds, default_quota, lock=True)
    sub = Submission(dataset_id=ds.id, user_id=user.id, method=method.strip()[:200], file_name=file_name[:500],
                     file_format=fmt, status="received")
    db.add(sub)
    db.flush()
    run_id = f"sub-{sub.id}"
    # The store gives every trajectory scan indices (0, 1, ... when the file has none); the
    # score pairs by index only where the file numbered its poses, else by time.
    meta = {"user_id": user.id, "method": sub.method, "file_name": sub.file_name, "format": fmt,
            "has_indices": traj.indices is not None}
    t = save_trajectory(db, store, ds, "submission", sub.method, run_id, traj,
                        {"upload": np.frombuffer(data, dtype=np.uint8)}, meta)
    sub.trajectory_id = t.id
    sub.artifact_path = t.artifact_path
    db.commit()
    inline = executor is not None and db_url is not None and data_dir is not None \
        and len(traj) <= INLINE_SCORE_MAX_POSES
    if not inline:
        job = jobs.create_job(db, "score", {"submission_id": sub.id}, user_id=user.id)
        sub.job_id = job.id
        db.commit()
        if executor is not None:
            executor.submit(job.id)
        return sub
    from ...jobs.runner import run_claimed, worker_name

    # The job row is written already claimed by this process (attempt 1, running), in the
    # submission's transaction: no watchdog sees it queued and hands it to the cluster as
    # well. If the server dies meanwhile, recovery on restart re-queues it like any job.
    now = utcnow()
    params = check_parameters("score", {"submission_id": sub.id})
    job = Job(kind="score", parameters=params, user_id=user.id, status="running", attempts=1, started_at=now,
              heartbeat_at=now, worker=worker_name(), progress=0.0, message="started",
              max_attempts=jobs.DEFAULT_MAX_ATTEMPTS)
    db.add(job)
    db.flush()
    sub.job_id = job.id
    db.commit()
    run_claimed(job.id, 1, "score", params, db_url, data_dir)
    db.refresh(sub)
    return sub


def submit_out(db: Session, store, executor, user: User, dataset: str, method: str, file_name: str, data: bytes,
               fmt: str | None, default_quota: int, db_url: str | None = None, data_dir: str | None = None) -> dict:
    """`submit` to the dataset named `dataset`, answered as the API shows a submission."""
    from ..datasets.service import get_dataset

    sub = submit(db, store, executor, user, get_dataset(db, dataset), method, file_name, data, fmt, default_quota,
                 db_url=db_url, data_dir=data_dir)
    return to_out(db, sub)


def visible_submission(db: Session, user: User, submission_id: int) -> Submission:
    """The submission, if it is the caller's (admins and supervisors: anyone's); else 404."""
    sub = db.get(Submission, submission_id)
    if sub is None or (user.role not in ("admin", "supervisor") and sub.user_id != user.id):
        raise not_found(f"submission {submission_id}")
    return sub


def list_out(db: Session, user: User, dataset: str | None = None) -> list[dict]:
    """The caller's submissions, newest first (admins and supervisors: everyone's), maybe of one dataset."""
    from ..datasets.service import get_dataset

    q = sa.select(Submission).order_by(Submission.id.desc())
    if user.role not in ("admin", "supervisor"):
        q = q.where(Submission.user_id == user.id)
    if dataset:
        q = q.where(Submission.dataset_id == get_dataset(db, dataset).id)
    return [to_out(db, s) for s in db.scalars(q)]


def latest_score(db: Session, sub: Submission) -> Score | None:
    return db.scalar(sa.select(Score).where(Score.submission_id == sub.id).order_by(Score.id.desc()).limit(1))


def to_out(db: Session, sub: Submission) -> dict:
    from ..results.service import score_out

    ds = db.get(DatasetRow, sub.dataset_id)
    user = db.get(User, sub.user_id) if sub.user_id else None
    t = db.get(TrajectoryRow, sub.trajectory_id) if sub.trajectory_id else None
    s = latest_score(db, sub)
    return {"id": sub.id, "dataset": ds.name, "user": user.username if user else "", "method": sub.method,
            "file_name": sub.file_name, "file_format": sub.file_format, "status": sub.status, "error": sub.error,
            "job_id": sub.job_id, "trajectory_id": sub.trajectory_id, "n_poses": t.n_poses if t else 0,
            "created_at": sub.created_at, "score": score_out(s) if s else None}

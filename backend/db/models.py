"""The database tables: accounts, datasets, jobs, results and every human decision.

Big arrays live in the dataset store; rows here hold metadata, small results and
links (store-relative artifact paths). Enumerated columns are short strings with a
named CHECK constraint, which behaves the same on SQLite and PostgreSQL and keeps
migrations simple.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

import sqlalchemy as sa
from sqlalchemy.orm import Mapped, mapped_column, relationship

from .base import Base, utcnow

ROLES = ("admin", "supervisor", "submitter", "viewer")
JOB_STATES = ("queued", "running", "succeeded", "failed", "cancelled")
JOB_FINAL_STATES = ("succeeded", "failed", "cancelled")
ANNOTATION_STATES = ("draft", "submitted", "approved", "rejected")
SUBMISSION_STATES = ("received", "waiting", "scoring", "scored", "failed")


def _one_of(column: str, values: tuple[str, ...], name: str) -> sa.CheckConstraint:
    quoted = ", ".join(f"'{v}'" for v in values)
    return sa.CheckConstraint(f"{column} IN ({quoted})", name=name)


class User(Base):
    __tablename__ = "users"
    __table_args__ = (_one_of("role", ROLES, "role"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    username: Mapped[str] = mapped_column(sa.String(64), unique=True)
    password_hash: Mapped[str | None] = mapped_column(sa.String(255))  # None: token-only account
    role: Mapped[str] = mapped_column(sa.String(16), default="viewer")
    active: Mapped[bool] = mapped_column(default=True)
    submission_quota: Mapped[int | None] = mapped_column()  # None: the server default
    created_at: Mapped[datetime] = mapped_column(default=utcnow)

    tokens: Mapped[list[ApiToken]] = relationship(back_populates="user", cascade="all, delete-orphan",
                                                  passive_deletes=True)


class ApiToken(Base):
    """A script's credential. Only a SHA-256 of the secret is kept; `prefix` lets a
    person tell their tokens apart."""

    __tablename__ = "api_tokens"

    id: Mapped[int] = mapped_column(primary_key=True)
    user_id: Mapped[int] = mapped_column(sa.ForeignKey("users.id", ondelete="CASCADE"), index=True)
    name: Mapped[str] = mapped_column(sa.String(100))
    token_hash: Mapped[str] = mapped_column(sa.String(64), unique=True)
    prefix: Mapped[str] = mapped_column(sa.String(16))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    last_used_at: Mapped[datetime | None] = mapped_column()
    revoked_at: Mapped[datetime | None] = mapped_column()

    user: Mapped[User] = relationship(back_populates="tokens")


class Session(Base):
    """A browser login. The cookie carries a random secret, the row its SHA-256, so a
    leaked database does not leak live sessions; the CSRF token is per session."""

    __tablename__ = "sessions"

    id: Mapped[int] = mapped_column(primary_key=True)
    user_id: Mapped[int] = mapped_column(sa.ForeignKey("users.id", ondelete="CASCADE"), index=True)
    token_hash: Mapped[str] = mapped_column(sa.String(64), unique=True)
    csrf_token: Mapped[str] = mapped_column(sa.String(64))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    expires_at: Mapped[datetime] = mapped_column()
    last_seen_at: Mapped[datetime | None] = mapped_column()
    revoked_at: Mapped[datetime | None] = mapped_column()

    user: Mapped[User] = relationship()


class DatasetRow(Base):
    """A dataset known to the server; its arrays are in the store at `store_path`."""

    __tablename__ = "datasets"

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(sa.String(200), unique=True)
    store_path: Mapped[str] = mapped_column(sa.String(1000))
    n_scans: Mapped[int] = mapped_column(default=0)
    hidden: Mapped[bool] = mapped_column(default=False)  # submitters see scores only
    manifest: Mapped[dict[str, Any]] = mapped_column(default=dict)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class Job(Base):
    __tablename__ = "jobs"
    __table_args__ = (
        _one_of("status", JOB_STATES, "status"),
        sa.CheckConstraint("progress >= 0 AND progress <= 1", name="progress_range"),
        sa.Index("ix_jobs_status_created_at", "status", "created_at"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    kind: Mapped[str] = mapped_column(sa.String(32))
    parameters: Mapped[dict[str, Any]] = mapped_column(default=dict)
    status: Mapped[str] = mapped_column(sa.String(16), default="queued")
    progress: Mapped[float] = mapped_column(default=0.0)
    message: Mapped[str] = mapped_column(sa.String(500), default="")
    dataset_id: Mapped[int | None] = mapped_column(sa.ForeignKey("datasets.id", ondelete="SET NULL"), index=True)
    user_id: Mapped[int | None] = mapped_column(sa.ForeignKey("users.id", ondelete="SET NULL"))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column()
    finished_at: Mapped[datetime | None] = mapped_column()
    heartbeat_at: Mapped[datetime | None] = mapped_column()
    error: Mapped[str | None] = mapped_column(sa.Text)
    worker: Mapped[str | None] = mapped_column(sa.String(200))
    result: Mapped[dict[str, Any]] = mapped_column(default=dict)  # links and small figures
    attempts: Mapped[int] = mapped_column(default=0)
    max_attempts: Mapped[int] = mapped_column(default=2)
    cancel_requested: Mapped[bool] = mapped_column(default=False)


class TrajectoryRow(Base):
    """A trajectory of a dataset (reference run, SLAM result, baseline, submission),
    its poses an artifact in the store."""

    __tablename__ = "trajectories"

    id: Mapped[int] = mapped_column(primary_key=True)
    dataset_id: Mapped[int] = mapped_column(sa.ForeignKey("datasets.id", ondelete="CASCADE"), index=True)
    kind: Mapped[str] = mapped_column(sa.String(32))  # reference | slam | baseline | submission | truth | odometry
    method: Mapped[str] = mapped_column(sa.String(200), default="")
    run_id: Mapped[str] = mapped_column(sa.String(100), default="")
    job_id: Mapped[int | None] = mapped_column(sa.ForeignKey("jobs.id", ondelete="SET NULL"))
    artifact_path: Mapped[str] = mapped_column(sa.String(1000), default="")
    n_poses: Mapped[int] = mapped_column(default=0)
    meta: Mapped[dict[str, Any]] = mapped_column(default=dict)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class Annotation(Base):
    """One supervisor's marking of one reference run: inclusive 1-based scan ranges
    [{first, last, label: valid|invalid, comment}]. `version` is the optimistic lock."""

    __tablename__ = "annotations"
    __table_args__ = (
        _one_of("state", ANNOTATION_STATES, "state"),
        sa.UniqueConstraint("dataset_id", "trajectory_id", "user_id"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    dataset_id: Mapped[int] = mapped_column(sa.ForeignKey("datasets.id", ondelete="CASCADE"), index=True)
    trajectory_id: Mapped[int] = mapped_column(sa.ForeignKey("trajectories.id", ondelete="CASCADE"))
    user_id: Mapped[int] = mapped_column(sa.ForeignKey("users.id", ondelete="CASCADE"))
    state: Mapped[str] = mapped_column(sa.String(16), default="draft")
    version: Mapped[int] = mapped_column(default=1)
    ranges: Mapped[list[Any]] = mapped_column(default=list)
    reviewer_id: Mapped[int | None] = mapped_column(sa.ForeignKey("users.id", ondelete="SET NULL"))
    review_comment: Mapped[str] = mapped_column(sa.Text, default="")
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(default=utcnow, onupdate=utcnow)


class AnnotationEvent(Base):
    """Append-only history of an annotation; undo and history are read from here."""

    __tablename__ = "annotation_events"
    __table_args__ = (sa.UniqueConstraint("annotation_id", "seq"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    annotation_id: Mapped[int] = mapped_column(sa.ForeignKey("annotations.id", ondelete="CASCADE"))
    user_id: Mapped[int | None] = mapped_column(sa.ForeignKey("users.id", ondelete="SET NULL"))
    seq: Mapped[int] = mapped_column()
    type: Mapped[str] = mapped_column(sa.String(32))
    payload: Mapped[dict[str, Any]] = mapped_column(default=dict)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class MaskRelease(Base):
    """A frozen validity mask of a dataset, cited by every score computed with it."""

    __tablename__ = "mask_releases"
    __table_args__ = (sa.UniqueConstraint("dataset_id", "version"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    dataset_id: Mapped[int] = mapped_column(sa.ForeignKey("datasets.id", ondelete="CASCADE"))
    trajectory_id: Mapped[int | None] = mapped_column(sa.ForeignKey("trajectories.id", ondelete="SET NULL"))
    version: Mapped[int] = mapped_column()
    ranges: Mapped[list[Any]] = mapped_column(default=list)  # inclusive 1-based valid ranges
    n_scans: Mapped[int] = mapped_column(default=0)
    frozen: Mapped[bool] = mapped_column(default=True)
    quorum: Mapped[int] = mapped_column(default=1)
    source_annotations: Mapped[list[Any]] = mapped_column(default=list)  # [{id, version}]
    agreement: Mapped[dict[str, Any]] = mapped_column(default=dict)
    note: Mapped[str] = mapped_column(sa.Text, default="")
    created_by: Mapped[int | None] = mapped_column(sa.ForeignKey("users.id", ondelete="SET NULL"))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class Submission(Base):
    __tablename__ = "submissions"
    __table_args__ = (_one_of("status", SUBMISSION_STATES, "status"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    dataset_id: Mapped[int] = mapped_column(sa.ForeignKey("datasets.id", ondelete="CASCADE"), index=True)
    user_id: Mapped[int | None] = mapped_column(sa.ForeignKey("users.id", ondelete="SET NULL"), index=True)
    method: Mapped[str] = mapped_column(sa.String(200))
    file_name: Mapped[str] = mapped_column(sa.String(500))
    file_format: Mapped[str] = mapped_column(sa.String(16), default="")
    artifact_path: Mapped[str] = mapped_column(sa.String(1000), default="")
    status: Mapped[str] = mapped_column(sa.String(16), default="received")
    error: Mapped[str | None] = mapped_column(sa.Text)
    job_id: Mapped[int | None] = mapped_column(sa.ForeignKey("jobs.id", ondelete="SET NULL"))
    trajectory_id: Mapped[int | None] = mapped_column(sa.ForeignKey("trajectories.id", ondelete="SET NULL"))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class Score(Base):
    """Scores of a submission or of a server-made trajectory against one mask release
    with one metric version; per-scan errors are an artifact."""

    __tablename__ = "scores"
    __table_args__ = (
        sa.CheckConstraint("submission_id IS NOT NULL OR trajectory_id IS NOT NULL", name="has_subject"),
        sa.Index("ix_scores_submission_id", "submission_id"),
        sa.Index("ix_scores_trajectory_id", "trajectory_id"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    submission_id: Mapped[int | None] = mapped_column(sa.ForeignKey("submissions.id", ondelete="CASCADE"))
    trajectory_id: Mapped[int | None] = mapped_column(sa.ForeignKey("trajectories.id", ondelete="CASCADE"))
    mask_release_id: Mapped[int | None] = mapped_column(sa.ForeignKey("mask_releases.id", ondelete="SET NULL"))
    metric_version: Mapped[str] = mapped_column(sa.String(32))
    scores: Mapped[dict[str, Any]] = mapped_column(default=dict)
    artifact_path: Mapped[str] = mapped_column(sa.String(1000), default="")
    job_id: Mapped[int | None] = mapped_column(sa.ForeignKey("jobs.id", ondelete="SET NULL"))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class LoginFailure(Base):
    """A failed (or still running) login attempt, for the login rate limit that every API
    process shares. `key` is "user:<name>" or "ip:<address>"; rows older than the limit's
    window are deleted as new attempts arrive."""

    __tablename__ = "login_failures"

    id: Mapped[int] = mapped_column(primary_key=True)
    key: Mapped[str] = mapped_column(sa.String(200), index=True)
    at: Mapped[datetime] = mapped_column(default=utcnow, index=True)

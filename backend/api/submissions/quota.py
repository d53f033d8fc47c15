"""The submission quota: at most N submissions per user and dataset in any 24 hours
(N: the user's own `submission_quota`, else the server's `submission_quota_per_day`).

`enforce(..., lock=True)` runs just before the submission row is written, in the same
transaction: it first takes a write lock that serialises one user's submissions (a row
lock on PostgreSQL, the database's write lock on SQLite), so two uploads at the same
moment cannot both take the last slot.
"""

from __future__ import annotations

from datetime import timedelta

import sqlalchemy as sa
from sqlalchemy.orm import Session

from ...db.base import utcnow
from ...db.models import DatasetRow, Submission, User
from ..errors import ApiError

WINDOW = timedelta(days=1)


def _lock_user(db: Session, user: User) -> None:
    if db.get_bind().dialect.name == "postgresql":
        db.execute(sa.select(User.id).where(User.id == user.id).with_for_update())
    else:  # SQLite has no row locks: a no-op write takes the database's write lock until commit
        db.execute(sa.update(User).where(User.id == user.id).values(id=User.id))


def enforce(db: Session, user: User, ds: DatasetRow, per_day: int, lock: bool = False) -> None:
    """Raise 429 (with Retry-After) when `user` has used up the quota for `ds`; admins have none."""
    if user.role == "admin":
        return
    if lock:
        _lock_user(db, user)
    quota = user.submission_quota if user.submission_quota is not None else per_day
    since = utcnow() - WINDOW
    mine = (Submission.user_id == user.id, Submission.dataset_id == ds.id)
    # A submission waiting for the dataset's first mask is not counted until it is scored;
    # there may be at most `quota` such at a time, so that waiting is not a way round the quota.
    waiting = db.scalar(sa.select(sa.func.count()).select_from(Submission).where(*mine, Submission.status == "waiting"))
    if waiting >= quota:
        raise ApiError(429, f"{waiting} of your submissions to dataset {ds.name!r} are waiting for its first "
                            f"released mask, the most the quota ({quota}) allows at a time", "quota",
                       limit="submission_quota_per_day", value=quota)
    times = db.scalars(sa.select(Submission.created_at).where(
        *mine, Submission.created_at > since, Submission.status != "waiting")
        .order_by(Submission.created_at)).all()
    if len(times) < quota:
        return
    # A slot frees when the oldest submission that keeps the count at the quota leaves the window.
    frees = times[len(times) - quota] + WINDOW if quota > 0 else utcnow() + WINDOW
    wait = max(1, int((frees - utcnow()).total_seconds()) + 1)
    raise ApiError(429, f"submission quota for dataset {ds.name!r} used up: {quota} per user and dataset in 24 h "
                        f"(submission_quota_per_day, REFPATH_SUBMISSION_QUOTA_PER_DAY, or the user's own quota); "
                        f"next slot in {wait} s", "quota", headers={"Retry-After": str(wait)},
                   limit="submission_quota_per_day", value=quota)

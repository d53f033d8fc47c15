"""Scores and leaderboards; rescoring when a new mask is released or the metric changes."""

from __future__ import annotations

import numpy as np
import sqlalchemy as sa
from sqlalchemy.orm import Session

from ...db.models import DatasetRow, Job, MaskRelease, Score, Submission, TrajectoryRow, User
from ...jobs import service as jobs
from ...jobs.kinds import METRIC_VERSION
from ..artifacts import artifact_or_404, missing_as_404
from ..datasets.service import get_dataset, may_see_trajectory
from ..deps import sees_hidden
from ..errors import forbidden, not_found

RANK_KEY = "rms_pos"  # the paper's sigma of the position error


def score_out(s: Score) -> dict:
    return {"id": s.id, "submission_id": s.submission_id, "trajectory_id": s.trajectory_id,
            "mask_release_id": s.mask_release_id, "metric_version": s.metric_version, "scores": s.scores,
            "created_at": s.created_at, "errors_url": f"/api/scores/{s.id}/errors.bin" if s.artifact_path else None}


def visible_score(db: Session, user: User, score_id: int) -> tuple[Score, DatasetRow]:
    """The score and its dataset, if the caller may see it (404 otherwise: a score of
    someone else's submission or of a run they may not see is not confirmed to exist)."""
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


def score_errors(db: Session, store, user: User, score_id: int) -> np.ndarray:
    """Per-scan errors (K, 4): scan number (1-based), e_pos, e_yaw, valid (0/1); not for a
    hidden dataset unless the caller may see its reference."""
    s, ds = visible_score(db, user, score_id)
    if ds.hidden and not sees_hidden(user):
        raise forbidden(f"dataset {ds.name!r} is hidden: only summary scores are shown")
    kind, _, run_id = s.artifact_path.partition("/")
    arrays, _ = artifact_or_404(store, ds.name, kind, run_id, f"per-scan errors of score {score_id}")
    return np.column_stack([np.asarray(arrays["ref_index"]) + 1, arrays["e_pos"], arrays["e_yaw"],
                            np.asarray(arrays["valid"], dtype=float)])


def current_mask(db: Session, ds: DatasetRow) -> MaskRelease | None:
    return db.scalar(sa.select(MaskRelease).where(MaskRelease.dataset_id == ds.id)
                     .order_by(MaskRelease.version.desc()).limit(1))


def _is_current_score(s: Score, mask: MaskRelease | None) -> bool:
    return s.metric_version == METRIC_VERSION and s.mask_release_id == (mask.id if mask else None)


def leaderboard(db: Session, ds: DatasetRow, include_runs: bool = False) -> dict:
    """One row per user and method (their best submission; with include_runs, the server's
    runs too) scored against the reference with the current mask and metric version, best
    `rms_pos` first. Scores against the simulated truth are not ranked here."""
    mask = current_mask(db, ds)

    def _is_current(s: Score, m: MaskRelease | None) -> bool:
        return _is_current_score(s, m) and s.scores.get("against", "reference") == "reference"

    rows = []
    subs = db.scalars(sa.select(Submission).where(Submission.dataset_id == ds.id)).all()
    users = {u.id: u.username for u in db.scalars(sa.select(User))}
    for sub in subs:
        scores = db.scalars(sa.select(Score).where(Score.submission_id == sub.id).order_by(Score.id.desc())).all()
        cur = next((s for s in scores if _is_current(s, mask)), None)
        if cur is not None:
            rows.append({"submission_id": sub.id, "trajectory_id": sub.trajectory_id, "method": sub.method,
                         "user": users.get(sub.user_id, ""), "created_at": sub.created_at, "score_id": cur.id,
                         "scores": cur.scores})
    if include_runs:
        trajs = db.scalars(sa.select(TrajectoryRow).where(TrajectoryRow.dataset_id == ds.id,
                                                          TrajectoryRow.kind.in_(["slam", "baseline"]))).all()
        for t in trajs:
            scores = db.scalars(sa.select(Score).where(Score.trajectory_id == t.id).order_by(Score.id.desc())).all()
            cur = next((s for s in scores if _is_current(s, mask)), None)
            if cur is not None:
                rows.append({"submission_id": None, "trajectory_id": t.id, "method": t.method, "user": "(server)",
                             "created_at": t.created_at, "score_id": cur.id, "scores": cur.scores})

    def key(r):
        v = r["scores"].get(RANK_KEY)
        return (v is None, v if v is not None else 0.0, r["created_at"])

    rows.sort(key=key)
    rows = _rank_with_ties(_best_per_author_and_method(rows))
    return {"dataset": ds.name, "mask_version": mask.version if mask else None, "metric_version": METRIC_VERSION,
            "rank_by": RANK_KEY, "rows": rows}


def sees_errors(user: User, ds: DatasetRow, row: dict) -> bool:
    """As score_errors decides: a submission's per-scan errors are its author's (and the
    supervisors'); a hidden dataset's are nobody's but those who see its reference."""
    if ds.hidden and not sees_hidden(user):
        return False
    return row["submission_id"] is None or user.role in ("admin", "supervisor") or row["user"] == user.username


def leaderboard_for(db: Session, user: User, name: str, include_runs: bool = False) -> dict:
    """The dataset's leaderboard with `errors_url` where the caller may read the row's per-scan errors."""
    ds = get_dataset(db, name)
    board = leaderboard(db, ds, include_runs)
    for r in board["rows"]:
        r["errors_url"] = f"/api/scores/{r['score_id']}/errors.bin" if sees_errors(user, ds, r) else None
    return board


def set_dataset_start_pose(db: Session, store, user: User, name: str, pose, executor=None) -> dict:
    """`set_start_pose` on the dataset named `name`, by `user`, answered as the API shows it."""
    ds = get_dataset(db, name)
    with missing_as_404(f"dataset {name!r} in the store"):
        sp, ids = set_start_pose(db, store, ds, pose, f"set by {user.username}", executor, user.id)
    return {"dataset": name, "start_pose": list(sp.pose), "source": sp.source, "rescore_job_ids": ids}


def set_start_pose(db: Session, store, ds: DatasetRow, pose, source: str, executor=None, user_id=None):
    """Record the known start pose in the store and the row; re-score everything scored on the
    dataset (the alignment changed under the same metric version). Returns (StartPose, job ids)."""
    m = store.set_start_pose(ds.name, pose, source)
    ds.manifest = m.to_json()
    db.commit()
    return m.start_pose(), rescore_stale(db, ds, executor, user_id, everything=True)


def _rank_with_ties(rows: list[dict]) -> list[dict]:
    """Ranks, where each score carries the interval its reference's predicted error allows
    (sigma +- the reference's sigma over the same scans): a row whose interval reaches the
    interval of the group's best is tied with it and shares its rank."""
    rank, top_hi = 0, None
    for i, r in enumerate(rows, 1):
        v, u = r["scores"].get(RANK_KEY), r["scores"].get("reference_sigma_m")
        # An RMS error is never negative: the interval of a score below the reference's sigma starts at 0.
        r["interval"] = [max(v - u, 0.0), v + u] if v is not None and u is not None else None
        if top_hi is not None and r["interval"] is not None and r["interval"][0] <= top_hi:
            r["tied"] = rows[rank - 1]["tied"] = True
        else:
            rank, top_hi, r["tied"] = i, (r["interval"][1] if r["interval"] is not None else None), False
        r["rank"] = rank
    return rows


def _best_per_author_and_method(rows: list[dict]) -> list[dict]:
    """One row per (user, method): its best score ranks; the author's other submissions of the
    method ride along in `others` (best first), so that resubmitting does not fill the board."""
    best: dict[tuple[str, str], dict] = {}
    for r in rows:  # sorted best first
        k = (r["user"], r["method"])
        if k in best:
            best[k]["others"].append({f: r[f] for f in ("submission_id", "trajectory_id", "score_id", "created_at",
                                                         "scores")})
        else:
            best[k] = {**r, "others": []}
    return list(best.values())


def rescore_stale(db: Session, ds: DatasetRow, executor=None, user_id: int | None = None,
                  everything: bool = False) -> list[int]:
    """Queue score jobs for everything scored before with another mask or metric version
    (`everything`: all of them, e.g. after the dataset's start pose changed)."""
    mask = current_mask(db, ds)
    if mask is None:
        return []
    is_current = (lambda s, m: False) if everything else _is_current_score
    pending = {(j.parameters.get("submission_id"), j.parameters.get("trajectory_id"))
               for j in db.scalars(sa.select(Job).where(Job.kind == "score", Job.status.in_(["queued", "running"])))}
    todo: list[dict] = []
    for sub in db.scalars(sa.select(Submission).where(Submission.dataset_id == ds.id)):
        scores = db.scalars(sa.select(Score).where(Score.submission_id == sub.id)).all()
        if sub.trajectory_id and not any(is_current(s, mask) for s in scores) and (sub.id, None) not in pending:
            todo.append({"submission_id": sub.id})
    scored_trajs = db.scalars(sa.select(Score.trajectory_id).join(TrajectoryRow, TrajectoryRow.id == Score.trajectory_id)
                              .where(TrajectoryRow.dataset_id == ds.id).distinct()).all()
    for tid in scored_trajs:
        scores = db.scalars(sa.select(Score).where(Score.trajectory_id == tid)).all()
        against = scores[-1].scores.get("against", "reference") if scores else "reference"
        if not any(is_current(s, mask) for s in scores) and (None, tid) not in pending:
            todo.append({"trajectory_id": tid, "against": against})
    ids = []
    for params in todo:
        job = jobs.create_job(db, "score", params, user_id=user_id)
        ids.append(job.id)
        if executor is not None:
            executor.submit(job.id)
    return ids

"""The score job: the paper's metric of one trajectory against a reference, over the
valid scans of a released (frozen) mask. The row cites the mask release and metric
version; the per-scan errors are a store artifact."""

from __future__ import annotations

from typing import Literal

import numpy as np
import sqlalchemy as sa
from pydantic import BaseModel, Field

from ..algorithms.ranges import mask_from_ranges
from ..db.models import DatasetRow, MaskRelease, Score, Submission, TrajectoryRow
from ..errors import DatasetError
from ..json_values import jsonable
from .kinds import METRIC_VERSION
from .registry import job_kind
from .results import load_trajectory

SCORE_KEYS = ("rms_pos", "max_pos", "mean_pos", "median_pos", "rms_yaw_deg", "max_yaw_deg", "mean_yaw_deg",
              "median_yaw_deg", "n", "n_valid", "coverage", "n_matched", "n_ref", "n_est")


def _reference(db, ds: DatasetRow, mask: MaskRelease | None, against: str) -> TrajectoryRow:
    if against == "truth":
        ref = db.scalar(sa.select(TrajectoryRow).where(TrajectoryRow.dataset_id == ds.id, TrajectoryRow.kind == "truth")
                        .order_by(TrajectoryRow.id).limit(1))
        if ref is None:
            raise ValueError(f"dataset {ds.name!r} has no truth (only simulated datasets do)")
        return ref
    if mask is None:
        raise WaitingForMask(f"waiting for the first released mask of dataset {ds.name!r}: it is scored as "
                             "soon as the supervisors release one")
    if mask.trajectory_id is None:
        raise ValueError(f"mask release {mask.version} of {ds.name!r} names no reference run")
    return db.get(TrajectoryRow, mask.trajectory_id)


def compute(ref, est, valid_scans: np.ndarray | None, wrap_yaw: bool, start=None) -> dict:
    """paper_scores with the mask over scan numbers mapped onto the reference's poses.

    `start`: the dataset's known start pose (metrics.StartPose), which the paper's alignment
    moves the estimate onto; None: an SE(2) fit on the first valid poses (named in the score)."""
    from ..algorithms.metrics import AssociationError, paper_scores

    valid = None
    if valid_scans is not None:
        idx = ref.indices if ref.indices is not None else np.arange(len(ref))
        if idx.size and idx.max() >= valid_scans.size:
            raise ValueError(f"reference has scan index {idx.max()} beyond the mask's {valid_scans.size} scans")
        valid = valid_scans[idx]
    # a submission from a file without scan numbers (TUM) has invented indices 0, 1, ...
    own_indices = est.indices is not None and est.meta.get("has_indices", True)
    by = "index" if ref.indices is not None and own_indices else "time"
    try:
        return paper_scores(ref, est, valid_mask=valid, wrap_yaw=wrap_yaw, by=by, start=start)
    except AssociationError as e:  # the submitter's way out: stamps of the recording's clock
        raise AssociationError(f"{e} Give each pose the recording's timestamp (seconds, the clock of the "
                               "dataset's scans) or its scan number (a 3DTK .pose/.frames folder).",
                               e.n_matched, e.n_ref, e.n_est, e.by, e.min_matched) from None


def dataset_start_pose(store, ds: DatasetRow):
    """The dataset's known start pose (Dataset.start_pose), stamped with its first scan's time."""
    return store.read_dataset(ds.name, parts=["truth"]).start_pose()


def reference_covariances(store, dataset: str, ref_row: TrajectoryRow):
    """The reference run's per-scan predicted covariances (x, y, yaw), or None (an older run)."""
    kind, sep, run_id = (ref_row.artifact_path or "").partition("/")
    if not sep:
        return None
    try:
        arrays, _ = store.read_artifact(dataset, kind, run_id, keys=["predicted_covariances"])
    except DatasetError:  # made before the error model
        return None
    return np.asarray(arrays["predicted_covariances"])


def reference_error(s: dict, covariances) -> dict:
    """The reference's predicted sigma over the scans this score counted, the interval that it
    allows the score (|sigma against the reference - sigma against the truth| <= the reference's
    own RMS error), and whether the score is resolvable (>= FACTOR x the reference's)."""
    from ..algorithms.reference_error import rms_sigma
    from ..reports.reference_error import FACTOR, verdict

    if covariances is None:
        return {"reference_sigma_m": None, "reference_sigma_yaw_deg": None, "resolvable": None,
                "resolvable_yaw": None}
    counted = np.asarray(s["ref_index"])[np.asarray(s["valid"], bool)]
    s_m, s_yaw = rms_sigma(np.asarray(covariances)[counted])
    return {"reference_sigma_m": s_m, "reference_sigma_yaw_deg": s_yaw, "resolve_factor": FACTOR,
            **verdict(s["rms_pos"], s["rms_yaw_deg"], s_m, s_yaw, FACTOR)}


class WaitingForMask(ValueError):
    """Not a failure: the reference a score needs is not released yet."""


class ScoreParams(BaseModel):
    trajectory_id: int | None = Field(None, description="a trajectory row to score")
    submission_id: int | None = Field(None, description="or a submission (its trajectory)")
    mask_release_id: int | None = Field(None, description="default: the dataset's current release")
    against: Literal["reference", "truth"] = Field(
        "reference", description="the released mask's reference run, or the simulated truth")
    wrap_yaw: bool = True


@job_kind("score", ScoreParams, needs_dataset=False)
def score(ctx, p: ScoreParams) -> dict:
    """Score a trajectory with the paper's metric over the valid scans of a released mask."""
    return score_job(ctx, p)


def score_job(ctx, p) -> dict:
    try:
        return _score(ctx, p)
    except WaitingForMask as e:
        if p.submission_id is None:
            raise
        # The submission waits (it is re-scored when a mask is released: results.rescore_stale)
        # and does not count against its author's quota until then.
        with ctx.sessions() as db:
            db.execute(sa.update(Submission).where(Submission.id == p.submission_id)
                       .values(status="waiting", error=str(e)))
            db.commit()
        return {"submission_id": p.submission_id, "status": "waiting", "reason": str(e)}
    except Exception as e:
        if p.submission_id is not None:  # the submitter sees why, on the submission itself
            with ctx.sessions() as db:
                db.execute(sa.update(Submission).where(Submission.id == p.submission_id)
                           .values(status="failed", error=f"{type(e).__name__}: {e}"[:2000]))
                db.commit()
        raise


def _score(ctx, p) -> dict:
    with ctx.sessions() as db:
        sub = None
        if p.submission_id is not None:
            sub = db.get(Submission, p.submission_id)
            if sub is None or sub.trajectory_id is None:
                raise ValueError(f"submission {p.submission_id} not found or has no trajectory")
            traj_row = db.get(TrajectoryRow, sub.trajectory_id)
        elif p.trajectory_id is not None:
            traj_row = db.get(TrajectoryRow, p.trajectory_id)
        else:
            raise ValueError("score: give trajectory_id or submission_id")
        if traj_row is None:
            raise ValueError(f"trajectory {p.trajectory_id} not found")
        ds = db.get(DatasetRow, traj_row.dataset_id)
        if p.mask_release_id is not None:
            mask = db.get(MaskRelease, p.mask_release_id)
            if mask is None or mask.dataset_id != ds.id:
                raise ValueError(f"mask release {p.mask_release_id} not found for dataset {ds.name!r}")
        else:
            mask = db.scalar(sa.select(MaskRelease).where(MaskRelease.dataset_id == ds.id)
                             .order_by(MaskRelease.version.desc()).limit(1))
        ref_row = _reference(db, ds, mask, p.against)
        if sub is not None:
            sub.status = "scoring"
            db.commit()
        ds_name, mask_id, mask_version = ds.name, mask.id if mask else None, mask.version if mask else None
        valid_scans = mask_from_ranges([tuple(r) for r in mask.ranges], ds.n_scans) if mask else None
        ref_id, traj_id = ref_row.id, traj_row.id
        ref = load_trajectory(ctx.store, ds_name, ref_row)
        est = load_trajectory(ctx.store, ds_name, traj_row)
        start = dataset_start_pose(ctx.store, ds)
        ref_cov = reference_covariances(ctx.store, ds_name, ref_row) if p.against == "reference" else None
    ctx.progress(0.3, "scoring", force=True)
    s = compute(ref, est, valid_scans, p.wrap_yaw, start)
    scores = {k: s[k] for k in SCORE_KEYS}
    scores.update(reference_error(s, ref_cov))
    # Only the method: with the start alignment the matrix maps the submitter's first pose
    # onto the reference's, i.e. it gives a hidden reference's start pose away. The matrix
    # is in the score artifact (as protected as the per-scan errors).
    alignment = {k: v for k, v in s["alignment"].items() if k in ("method", "source")}
    scores.update(against=p.against, reference_trajectory_id=ref_id, alignment=alignment,
                  wrap_yaw=p.wrap_yaw, mask_version=mask_version)
    with ctx.sessions() as db:
        row = Score(submission_id=p.submission_id, trajectory_id=None if p.submission_id else traj_id,
                    mask_release_id=mask_id, metric_version=METRIC_VERSION, scores=_clean(scores), job_id=ctx.job_id)
        db.add(row)
        db.flush()
        run_id = f"score-{row.id}"
        ctx.store.write_artifact(ds_name, "scores", run_id, {
            "e_pos": s["e_pos"], "e_yaw": s["e_yaw"], "ref_index": s["ref_index"], "est_index": s["est_index"],
            "valid": s["valid"], "alignment_matrix": np.asarray(s["alignment"]["matrix"], dtype=np.float64)},
            {"score_id": row.id, "metric_version": METRIC_VERSION}, overwrite=True)
        row.artifact_path = f"scores/{run_id}"
        if p.submission_id is not None:
            db.execute(sa.update(Submission).where(Submission.id == p.submission_id)
                       .values(status="scored", error=None))
        db.commit()
        return {"score_id": row.id, "scores": row.scores, "metric_version": METRIC_VERSION,
                "mask_release_id": mask_id}


def _clean(d: dict) -> dict:
    return jsonable(d)

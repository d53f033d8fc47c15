"""What the annotation stream (stream.py) reads: the state of a run's annotations and
their consensus as one snapshot, and the cheap fingerprint that tells when it changed.
Each read opens a short session of its own: a stream must not hold a connection between
its ticks."""

from __future__ import annotations

import sqlalchemy as sa

from ...db.models import Annotation, DatasetRow
from ..datasets.service import get_dataset
from ..errors import ApiError
from . import service
from .schemas import AnnotationOut, ConsensusOut

STATES = {"approved", "submitted"}  # what the workspace's consensus shows


def fingerprint(db, dataset_id: int, trajectory_id: int) -> tuple:
    rows = db.execute(sa.select(Annotation.id, Annotation.version, Annotation.state, Annotation.updated_at)
                      .where(Annotation.dataset_id == dataset_id, Annotation.trajectory_id == trajectory_id)
                      .order_by(Annotation.id)).all()
    return tuple((r[0], r[1], r[2], str(r[3])) for r in rows)


def snapshot(db, ds: DatasetRow, trajectory_id: int, quorum: int) -> dict:
    """What GET .../annotations and GET .../consensus?include_submitted&per_scan return."""
    anns = db.scalars(sa.select(Annotation).where(Annotation.dataset_id == ds.id,
                                                  Annotation.trajectory_id == trajectory_id)
                      .order_by(Annotation.id)).all()
    out = [AnnotationOut.model_validate(service.to_out(db, a)).model_dump(mode="json") for a in anns]
    try:
        c = service.consensus_of(db, ds, trajectory_id, quorum, STATES)
        c.pop("_annotations")
        consensus = ConsensusOut.model_validate(c).model_dump(mode="json")
    except ApiError:
        consensus = None
    return {"annotations": out, "consensus": consensus}


def open_run(sessions, name: str, trajectory_id: int) -> int:
    """The id of dataset `name`, once its run `trajectory_id` is known to exist (else 404)."""
    with sessions() as db:
        ds = get_dataset(db, name)
        service.reference_run(db, ds, trajectory_id)
        return ds.id


def tick(sessions, dataset_id: int, trajectory_id: int, quorum: int, last: tuple | None
         ) -> tuple[tuple, dict | None]:
    """(the fingerprint now, the snapshot if it differs from `last`, else None)."""
    with sessions() as db:
        fp = fingerprint(db, dataset_id, trajectory_id)
        if fp == last:
            return fp, None
        return fp, snapshot(db, db.get(DatasetRow, dataset_id), trajectory_id, quorum)

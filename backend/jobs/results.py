"""Trajectories and scores that jobs produce: arrays in the store, rows in the database.

A trajectory row's `artifact_path` is `<kind>/<run_id>` of a store artifact holding
`poses` (N, 6), `timestamps` (N,) and `indices` (N,) (0-based scan indices), or
`dataset:<part>` for a stream of the dataset itself (truth, odometry, odometry_gyro).
"""

from __future__ import annotations

import numpy as np
import sqlalchemy as sa
from sqlalchemy.orm import Session

from ..algorithms.trajectory import Trajectory
from ..db.models import DatasetRow, TrajectoryRow

DATASET_PARTS = ("truth", "odometry", "odometry_gyro")


def dataset_row(db: Session, store, name: str) -> DatasetRow:
    """The row of dataset `name`, made from the store's manifest when missing."""
    row = db.scalar(sa.select(DatasetRow).where(DatasetRow.name == name))
    m = store.read_manifest(name)
    if row is None:
        row = DatasetRow(name=name, store_path=str(store.path(name)), n_scans=m.n_scans, manifest=m.to_json())
        db.add(row)
        db.flush()
    else:
        row.n_scans, row.manifest = m.n_scans, m.to_json()
    return row


def register_dataset_parts(db: Session, store, ds_row: DatasetRow) -> list[int]:
    """Trajectory rows for the dataset's own truth (simulated data) if not there yet."""
    m = store.read_manifest(ds_row.name)
    out = []
    for part in ("truth",):
        if part not in m.sensors:
            continue
        path = f"dataset:{part}"
        have = db.scalar(sa.select(TrajectoryRow.id).where(TrajectoryRow.dataset_id == ds_row.id,
                                                           TrajectoryRow.artifact_path == path))
        if have is None:
            t = TrajectoryRow(dataset_id=ds_row.id, kind=part, method=part, run_id=part, artifact_path=path,
                              n_poses=m.n_scans, meta={"source": "dataset"})
            db.add(t)
            db.flush()
            have = t.id
        out.append(have)
    return out


def save_trajectory(db: Session, store, ds_row: DatasetRow, kind: str, method: str, run_id: str,
                    traj: Trajectory, arrays: dict | None = None, meta: dict | None = None,
                    job_id: int | None = None) -> TrajectoryRow:
    """Write the poses (plus any extra `arrays`) as artifact `<kind>/<run_id>` and add its row."""
    from ..pipelines.reference import trajectory_arrays

    data = {**trajectory_arrays(traj), **(arrays or {})}
    store.write_artifact(ds_row.name, kind, run_id, data, meta or {}, overwrite=True)
    row = TrajectoryRow(dataset_id=ds_row.id, kind=kind, method=method, run_id=run_id, job_id=job_id,
                        artifact_path=f"{kind}/{run_id}", n_poses=len(traj), meta=meta or {})
    db.add(row)
    db.flush()
    return row


def load_trajectory(store, dataset: str, row: TrajectoryRow) -> Trajectory:
    if row.artifact_path.startswith("dataset:"):
        part = row.artifact_path.split(":", 1)[1]
        t = getattr(store.read_dataset(dataset, parts=[part]), part)
        if t is None:
            raise ValueError(f"dataset {dataset!r} has no {part}")
        return t
    kind, _, run_id = row.artifact_path.partition("/")
    arrays, meta = store.read_artifact(dataset, kind, run_id, keys=None)
    poses = np.asarray(arrays["poses"], dtype=np.float64)
    idx = np.asarray(arrays["indices"], dtype=np.int64) if "indices" in arrays else None
    ts = np.asarray(arrays["timestamps"], dtype=np.float64) if "timestamps" in arrays \
        else (idx.astype(float) if idx is not None else np.arange(len(poses), dtype=float))
    return Trajectory(ts, poses, indices=idx, name=row.method or row.kind, meta=dict(meta))

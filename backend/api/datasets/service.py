"""Datasets as the server knows them: rows mirroring the store's manifests, the
trajectories made for them, and who may see which (hidden datasets keep their
reference path and truth from submitters and viewers)."""

from __future__ import annotations

import sqlalchemy as sa
from sqlalchemy.orm import Session

from ...db.models import DatasetRow, TrajectoryRow, User
from ...jobs.results import register_dataset_parts
from ..deps import sees_hidden
from ..errors import forbidden, not_found

# Trajectory kinds that give the answer away on a hidden dataset.
SECRET_KINDS = {"reference", "truth"}


def sync_datasets(db: Session, store) -> dict[str, list[str]]:
    """Add or refresh a row for every dataset in the store; report rows whose folder is gone."""
    rows = {r.name: r for r in db.scalars(sa.select(DatasetRow))}
    added, updated = [], []
    for name, entry in store.list_entries():
        if not hasattr(entry, "to_json"):
            continue  # an unreadable manifest: the store reports it, we skip it
        manifest = entry.to_json()
        row = rows.get(name)
        if row is None:
            row = DatasetRow(name=name, store_path=str(store.path(name)), n_scans=entry.n_scans, manifest=manifest)
            db.add(row)
            db.flush()
            added.append(name)
        elif row.manifest != manifest or row.n_scans != entry.n_scans:
            row.manifest, row.n_scans, row.store_path = manifest, entry.n_scans, str(store.path(name))
            updated.append(name)
        else:
            continue
        register_dataset_parts(db, store, row)  # its truth, when simulated, as a trajectory row
    present = {n for n, _ in store.list_entries()}
    db.commit()
    return {"added": added, "updated": updated, "missing": sorted(set(rows) - present)}


def get_dataset(db: Session, name: str) -> DatasetRow:
    row = db.scalar(sa.select(DatasetRow).where(DatasetRow.name == name))
    if row is None:
        raise not_found(f"dataset {name!r}")
    return row


def may_see_trajectory(user: User, ds: DatasetRow, traj: TrajectoryRow) -> bool:
    if traj.kind in SECRET_KINDS and ds.hidden and not sees_hidden(user):
        return False
    if traj.kind == "submission" and user.role not in ("admin", "supervisor"):
        # A submission's poses are its author's; others see only its scores.
        return traj.meta.get("user_id") == user.id
    return True


# Manifest entries that are the truth itself (the simulator writes its start pose there).
SECRET_MANIFEST_KEYS = {"start_pose"}


def _without_secrets(value):
    if isinstance(value, dict):
        return {k: _without_secrets(v) for k, v in value.items() if k not in SECRET_MANIFEST_KEYS}
    if isinstance(value, list):
        return [_without_secrets(v) for v in value]
    return value


def dataset_out(user: User, ds: DatasetRow):
    """The row as the caller may see it: a hidden dataset's manifest without its truth poses."""
    if not ds.hidden or sees_hidden(user):
        return ds
    return {"id": ds.id, "name": ds.name, "n_scans": ds.n_scans, "hidden": ds.hidden, "created_at": ds.created_at,
            "manifest": _without_secrets(ds.manifest)}


def check_secret_part(user: User, ds: DatasetRow, part: str) -> None:
    if ds.hidden and part in SECRET_KINDS and not sees_hidden(user):
        raise forbidden(f"dataset {ds.name!r} is hidden: its {part} is not shown to role {user.role}")


def visible_trajectories(db: Session, user: User, ds: DatasetRow) -> list[TrajectoryRow]:
    rows = db.scalars(sa.select(TrajectoryRow).where(TrajectoryRow.dataset_id == ds.id)
                      .order_by(TrajectoryRow.id)).all()
    return [t for t in rows if may_see_trajectory(user, ds, t)]


def get_trajectory(db: Session, user: User, traj_id: int) -> tuple[TrajectoryRow, DatasetRow]:
    t = db.get(TrajectoryRow, traj_id)
    if t is None:
        raise not_found(f"trajectory {traj_id}")
    ds = db.get(DatasetRow, t.dataset_id)
    if not may_see_trajectory(user, ds, t):
        raise not_found(f"trajectory {traj_id}")  # 404, not 403: do not confirm it exists
    return t, ds

"""The Alembic chain goes up, down and up again on SQLite and PostgreSQL, and what it
creates is exactly what the models describe."""

from __future__ import annotations

import sqlalchemy as sa
from server_fixtures import *

from backend.db import create_engine, migrate, models
from backend.db.base import Base


def _tables(url: str) -> set[str]:
    eng = create_engine(url)
    try:
        return set(sa.inspect(eng).get_table_names())
    finally:
        eng.dispose()


def test_upgrade_downgrade_upgrade(db_url):
    model_tables = set(Base.metadata.tables)
    assert {"users", "api_tokens", "sessions", "datasets", "jobs", "trajectories", "annotations",
            "annotation_events", "mask_releases", "submissions", "scores"} <= model_tables

    migrate.upgrade(db_url)
    assert _tables(db_url) == model_tables | {"alembic_version"}
    assert migrate.is_up_to_date(db_url)

    migrate.downgrade(db_url, "base")
    assert _tables(db_url) == {"alembic_version"}
    assert migrate.current_revision(db_url) is None

    migrate.upgrade(db_url)
    assert migrate.current_revision(db_url) == migrate.head_revision()
    assert migrate.schema_diff(db_url) == []


def test_models_work_on_migrated_schema(db_url):
    """Constraints the migrations create are enforced: unique names, checks, cascades."""
    from backend.db.session import session_scope

    migrate.upgrade(db_url)
    eng = create_engine(db_url)
    try:
        with session_scope(eng) as s:
            u = models.User(username="ann", password_hash="x", role="supervisor")
            d = models.DatasetRow(name="campus-mini", store_path="datasets/campus-mini", n_scans=10)
            s.add_all([u, d])
            s.flush()
            t = models.TrajectoryRow(dataset_id=d.id, kind="reference", method="mcl", n_poses=10)
            s.add(t)
            s.flush()
            a = models.Annotation(dataset_id=d.id, trajectory_id=t.id, user_id=u.id,
                                  ranges=[{"first": 1, "last": 5, "label": "valid", "comment": ""}])
            s.add(a)
            s.flush()
            s.add(models.AnnotationEvent(annotation_id=a.id, user_id=u.id, seq=1, type="create", payload={}))
        with session_scope(eng) as s:
            a = s.scalars(sa.select(models.Annotation)).one()
            assert a.ranges[0]["last"] == 5 and a.created_at.tzinfo is not None

        for bad in (models.User(username="ann", role="viewer"),          # duplicate username
                    models.User(username="bob", role="superuser")):       # role outside the check
            try:
                with session_scope(eng) as s:
                    s.add(bad)
            except sa.exc.IntegrityError:
                pass
            else:
                raise AssertionError(f"{bad.username}/{bad.role} was accepted")

        with session_scope(eng) as s:  # deleting the dataset cascades to its annotations and events
            s.execute(sa.delete(models.DatasetRow))
        with session_scope(eng) as s:
            assert s.scalar(sa.select(sa.func.count()).select_from(models.AnnotationEvent)) == 0
            assert s.scalar(sa.select(sa.func.count()).select_from(models.Annotation)) == 0
    finally:
        eng.dispose()


def test_sqlite_connection_pragmas(tmp_path):
    eng = create_engine(f"sqlite:///{tmp_path / 'x.db'}")
    try:
        with eng.connect() as c:
            assert c.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
            assert c.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
            assert c.exec_driver_sql("PRAGMA busy_timeout").scalar() >= 1000
    finally:
        eng.dispose()

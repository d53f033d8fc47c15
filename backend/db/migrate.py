"""Apply the Alembic migrations in migrations/ from code (server start, tests, CLI)."""

from __future__ import annotations

from pathlib import Path

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory

from .session import create_engine, normalise_url

ROOT = Path(__file__).resolve().parents[2]
MIGRATIONS = ROOT / "migrations"


def alembic_config(url: str | None = None) -> Config:
    ini = ROOT / "alembic.ini"
    cfg = Config(str(ini)) if ini.exists() else Config()
    cfg.set_main_option("script_location", str(MIGRATIONS))
    cfg.attributes["skip_logging"] = True  # keep the caller's logging set-up
    if url:
        cfg.set_main_option("sqlalchemy.url", normalise_url(url).replace("%", "%%"))
    return cfg


def upgrade(url: str | None = None, rev: str = "head") -> None:
    command.upgrade(alembic_config(url), rev)


def downgrade(url: str | None, rev: str) -> None:
    command.downgrade(alembic_config(url), rev)


def head_revision() -> str:
    return ScriptDirectory.from_config(alembic_config()).get_current_head()


def current_revision(url: str | None = None) -> str | None:
    if url is None:
        from ..settings import get_settings

        url = get_settings().effective_database_url
    engine = create_engine(url)
    try:
        with engine.connect() as c:
            return MigrationContext.configure(c).get_current_revision()
    finally:
        engine.dispose()


def is_up_to_date(url: str | None = None) -> bool:
    return current_revision(url) == head_revision()


def schema_diff(url: str) -> list:
    """Differences between the models and the migrated database at `url` (empty when
    the migrations create exactly what the models describe)."""
    from alembic.autogenerate import compare_metadata

    from . import models  # noqa: F401
    from .base import Base

    engine = create_engine(url)
    try:
        with engine.connect() as c:
            ctx = MigrationContext.configure(c, opts={"compare_type": True})
            return compare_metadata(ctx, Base.metadata)
    finally:
        engine.dispose()


__all__ = ["current_revision", "downgrade", "head_revision", "is_up_to_date", "schema_diff", "upgrade"]

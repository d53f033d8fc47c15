"""Alembic environment: the models' metadata, the URL from -x url / config / settings,
batch mode on SQLite (it cannot ALTER most things in place)."""

from __future__ import annotations

from logging.config import fileConfig

from alembic import context

from backend.db import models  # noqa: F401 - registers the tables on Base.metadata
from backend.db.base import Base
from backend.db.session import create_engine, normalise_url

config = context.config
if config.config_file_name and not config.attributes.get("skip_logging"):
    fileConfig(config.config_file_name, disable_existing_loggers=False)

target_metadata = Base.metadata


def _url() -> str:
    url = context.get_x_argument(as_dictionary=True).get("url") or config.get_main_option("sqlalchemy.url")
    if not url:
        from backend.settings import get_settings

        url = get_settings().effective_database_url
    return normalise_url(url)


def _configure(**kw) -> None:
    context.configure(target_metadata=target_metadata, compare_type=True, render_as_batch=True, **kw)


def run_offline() -> None:
    _configure(url=_url(), literal_binds=True, dialect_opts={"paramstyle": "named"})
    with context.begin_transaction():
        context.run_migrations()


def run_online() -> None:
    conn = config.attributes.get("connection")  # a caller's open connection, e.g. tests
    if conn is not None:
        _configure(connection=conn)
        with context.begin_transaction():
            context.run_migrations()
        return
    engine = create_engine(_url())
    try:
        with engine.connect() as connection:
            _configure(connection=connection)
            with context.begin_transaction():
                context.run_migrations()
    finally:
        engine.dispose()


if context.is_offline_mode():
    run_offline()
else:
    run_online()

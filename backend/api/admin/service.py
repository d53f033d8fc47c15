"""The server's own state for /api/health."""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

import sqlalchemy as sa


def package_version() -> str:
    try:
        return version("refpath")
    except PackageNotFoundError:
        return "unknown"


def database_state(engine: sa.Engine) -> dict:
    from ...db import migrate

    out = {"backend": engine.dialect.name}
    try:
        with engine.connect() as c:
            c.execute(sa.text("select 1"))
            from alembic.runtime.migration import MigrationContext

            rev = MigrationContext.configure(c).get_current_revision()
        head = migrate.head_revision()
        out.update(ok=rev == head, revision=rev, head=head, up_to_date=rev == head)
    except Exception as e:  # noqa: BLE001 - health reports any failure
        out.update(ok=False, error=f"{type(e).__name__}: {str(e).splitlines()[0][:200]}")
    return out


def store_state(store) -> dict:
    try:
        names = store.names()
        return {"ok": True, "root": store.url, "n_datasets": len(names)}
    except Exception as e:  # noqa: BLE001
        return {"ok": False, "root": getattr(store, "url", "?"), "error": f"{type(e).__name__}: {e}"}


def scheduler_state(executor) -> dict:
    if executor is None:
        return {"ok": False, "state": "not started", "n_workers": 0}
    return executor.state()

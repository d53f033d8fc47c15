"""503 instead of 500 when the database cannot be reached (restarting, down, pool
exhausted): the client learns that the request may be retried, not that the server is
broken. The pool drops the dead connections on that first error, so the server recovers
by itself once the database is back."""

from __future__ import annotations

import logging

import sqlalchemy as sa
from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse

log = logging.getLogger(__name__)
RETRY_AFTER_S = 2


def _unavailable(what: str) -> JSONResponse:
    return JSONResponse({"detail": f"the database is unavailable ({what}); your change may not have been saved: "
                                   "reload and try again in a few seconds", "code": "database_unavailable"},
                        status_code=503, headers={"Retry-After": str(RETRY_AFTER_S)})


def install_unavailable_handlers(app: FastAPI) -> None:
    @app.exception_handler(sa.exc.OperationalError)
    @app.exception_handler(sa.exc.InterfaceError)
    async def _db_down(_request: Request, e: sa.exc.DBAPIError):
        log.warning("database unavailable: %s", str(e.orig).strip().splitlines()[0] if e.orig else e)
        return _unavailable(type(e.orig).__name__ if e.orig else type(e).__name__)

    @app.exception_handler(sa.exc.TimeoutError)
    async def _pool_timeout(_request: Request, _e: sa.exc.TimeoutError):
        return _unavailable("no free database connection")

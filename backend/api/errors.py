"""API errors: every 4xx is a JSON body {"detail": message, "code": short-code, ...}."""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.responses import JSONResponse

from ..errors import RefpathError


class ApiError(Exception):
    def __init__(self, status: int, message: str, code: str = "error", headers: dict | None = None, **extra: Any):
        super().__init__(message)
        self.status, self.message, self.code, self.headers, self.extra = status, message, code, headers, extra


def not_found(what: str) -> ApiError:
    return ApiError(404, f"{what} not found", "not_found")


def forbidden(message: str = "your role does not allow this") -> ApiError:
    return ApiError(403, message, "forbidden")


def bad_request(message: str, field: str | None = None) -> ApiError:
    return ApiError(422, message, "invalid", **({"field": field} if field else {}))


def conflict(message: str, **extra: Any) -> ApiError:
    return ApiError(409, message, "conflict", **extra)


def install_handlers(app: FastAPI) -> None:
    @app.exception_handler(ApiError)
    async def _api_error(_request: Request, e: ApiError):
        body = jsonable_encoder({"detail": e.message, "code": e.code, **e.extra})
        return JSONResponse(body, status_code=e.status, headers=e.headers)

    @app.exception_handler(RefpathError)
    async def _refpath_error(_request: Request, e: RefpathError):
        # Bad user input found below the API (a malformed upload, an invalid dataset).
        return JSONResponse({"detail": str(e), "code": "invalid"}, status_code=422)

"""API errors: every 4xx is a JSON body {"detail": message, "code": short-code, ...}."""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from ..errors import RefpathError


class ApiError(Exception):
    def __init__(self, status: int, message: str, code: str = "error", headers: dict | None = None, **extra: Any):
        super().__init__(message)
        self.status, self.message, self.code, self.headers, self.extra = status, message, code, headers, extra

    def __reduce__(self):  # picklable, with its fields: raised in the scoring process, answered by the API's
        return _rebuild_api_error, (self.status, self.message, self.code, self.headers, self.extra)


def _rebuild_api_error(status: int, message: str, code: str, headers: dict | None, extra: dict) -> ApiError:
    return ApiError(status, message, code, headers, **extra)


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

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(_request: Request, e: StarletteHTTPException):
        # Raised by FastAPI/Starlette themselves (unknown route, wrong method, a body that
        # is not JSON): the same shape as ours.
        message = str(e.detail)
        extra = {}
        if e.status_code == 400 and "parsing the body" in message:
            message, extra = "body: not a valid JSON document", {"field": "body", "location": "body"}
        return JSONResponse({"detail": message, "code": _HTTP_CODES.get(e.status_code, "error"), **extra},
                            status_code=e.status_code, headers=getattr(e, "headers", None))

    @app.exception_handler(RequestValidationError)
    async def _validation_error(_request: Request, e: RequestValidationError):
        # FastAPI's default is a list under "detail"; ours is one message that names the
        # field and where it was (query, path, body, header), like every other 4xx.
        errors = [{"loc": [str(x) for x in err.get("loc", ())], "msg": str(err.get("msg", "")),
                   "type": str(err.get("type", ""))} for err in e.errors()]
        location, field = _where(errors[0]["loc"]) if errors else ("request", "request")
        if errors and errors[0]["type"] == "json_invalid":  # its loc is ["body", <character position>]
            location, field = "body", "body"
            errors[0]["msg"] = f"not a valid JSON document (at character {errors[0]['loc'][-1]})"
            errors[0]["loc"] = ["body"]
        parts = [f"{'.'.join(err['loc']) or 'request'}: {err['msg']}" for err in errors[:5]]
        more = f" (and {len(errors) - 5} more)" if len(errors) > 5 else ""
        return JSONResponse({"detail": "; ".join(parts) + more, "code": "invalid", "field": field,
                             "location": location, "errors": errors}, status_code=422)

    @app.exception_handler(OverflowError)
    async def _out_of_range(request: Request, e: OverflowError):
        # An id or count beyond the database's 64-bit integers (SQLite raises this on
        # bind); the request is at fault, so name the parameter. Anything else is a bug.
        for location, params in (("path", request.path_params), ("query", request.query_params)):
            for name, value in params.items():
                if _beyond_int64(value):
                    return JSONResponse({"detail": f"{location}.{name}: {str(value)[:40]} is out of range "
                                                   f"(at most {INT64_MAX})", "code": "invalid", "field": name,
                                         "location": location}, status_code=422)
        raise e

    @app.exception_handler(RefpathError)
    async def _refpath_error(_request: Request, e: RefpathError):
        # Bad user input found below the API (a malformed upload, an invalid dataset).
        return JSONResponse({"detail": str(e), "code": "invalid"}, status_code=422)


INT64_MAX = 2**63 - 1


def _beyond_int64(value) -> bool:
    try:
        return abs(int(str(value))) > INT64_MAX
    except ValueError:
        return False


_HTTP_CODES = {400: "bad_request", 401: "unauthorized", 403: "forbidden", 404: "not_found",
               405: "method_not_allowed", 409: "conflict", 413: "too_large", 415: "unsupported_media_type",
               422: "invalid", 429: "too_many_requests"}


def _where(loc: list[str]) -> tuple[str, str]:
    """(location, field) of a validation error's loc, e.g. ["query", "limit"] -> ("query", "limit")."""
    if not loc:
        return "request", "request"
    if loc[0] in ("query", "path", "header", "cookie", "body") and len(loc) > 1:
        return loc[0], ".".join(loc[1:])
    return loc[0], loc[0]

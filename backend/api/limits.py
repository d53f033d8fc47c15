"""Request limits as ASGI middleware: body size (counted while the body streams in, so
an oversized or chunked or mislabelled body is refused before it is in memory) and a
time limit for the answer to start (a handler past it gets 503; long work belongs in
jobs). Each refusal names the limit, its value and the setting that changes it."""

from __future__ import annotations

import asyncio
import json
import re

from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

# The one route that takes a large body: a submission's trajectory file.
UPLOAD_PATH = re.compile(r"^/api/datasets/[^/]+/submissions/?$")


def _is_upload(scope: Scope) -> bool:
    return scope["method"] == "POST" and bool(UPLOAD_PATH.match(scope["path"]))


class BodyTooLarge(HTTPException):
    """Raised from `receive` once the body passes the limit. An HTTPException, so FastAPI's
    body parsing lets it through and the app's handler answers 413."""

    def __init__(self, limit: int, setting: str):
        self.limit, self.setting = limit, setting
        super().__init__(413, f"request body larger than the limit of {limit} bytes "
                              f"({setting}, REFPATH_{setting.upper()})")

    def body(self) -> dict:
        return {"detail": self.detail, "code": "too_large", "limit": self.setting, "value": self.limit}


async def _send_json(send: Send, status: int, body: dict, headers: dict[str, str] | None = None) -> None:
    raw = json.dumps(body).encode()
    hdrs = [(b"content-type", b"application/json"), (b"content-length", str(len(raw)).encode()),
            (b"connection", b"close")]
    hdrs += [(k.lower().encode(), v.encode()) for k, v in (headers or {}).items()]
    await send({"type": "http.response.start", "status": status, "headers": hdrs})
    await send({"type": "http.response.body", "body": raw})


class BodyLimit:
    def __init__(self, app: ASGIApp, max_request_bytes: int, max_upload_bytes: int):
        self.app, self.max_request, self.max_upload = app, max_request_bytes, max_upload_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        limit, setting = ((self.max_upload, "max_upload_bytes") if _is_upload(scope)
                          else (self.max_request, "max_request_bytes"))
        too_large = BodyTooLarge(limit, setting)
        declared = dict(scope["headers"]).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > limit:
            return await _send_json(send, 413, too_large.body())  # refused before reading a byte
        seen = 0
        started = False

        async def counted() -> Message:
            nonlocal seen
            msg = await receive()
            if msg["type"] == "http.request":
                seen += len(msg.get("body", b""))
                if seen > limit:  # chunked, absent or lying Content-Length: counted here
                    raise too_large
            return msg

        async def tracked(msg: Message) -> None:
            nonlocal started
            if msg["type"] == "http.response.start":
                started = True
            await send(msg)

        try:
            await self.app(scope, counted, tracked)
        except BodyTooLarge as e:
            if started:
                raise
            await _send_json(send, 413, e.body())


class Timeout:
    """The response must start within the limit; streams (server-sent events) that have
    started run on. A sync handler's thread cannot be killed: it finishes unheard."""

    def __init__(self, app: ASGIApp, request_timeout_s: float, upload_timeout_s: float):
        self.app, self.request_timeout, self.upload_timeout = app, request_timeout_s, upload_timeout_s

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        limit, setting = ((self.upload_timeout, "upload_timeout_s") if _is_upload(scope)
                          else (self.request_timeout, "request_timeout_s"))
        loop = asyncio.get_running_loop()
        # Woken by whichever comes first: the response starting, the app ending, the limit.
        # (A future and a timer: cheaper per request than a waiter task and asyncio.wait.)
        first = loop.create_future()
        started = timed_out = False

        def wake(_=None) -> None:
            if not first.done():
                first.set_result(None)

        async def guarded(msg: Message) -> None:
            nonlocal started
            if timed_out:
                return  # the 503 went out already
            if msg["type"] == "http.response.start":
                started = True
                wake()
            await send(msg)

        task = asyncio.ensure_future(self.app(scope, receive, guarded))
        task.add_done_callback(wake)
        timer = loop.call_later(limit, wake)
        try:
            await first
        finally:
            timer.cancel()
        if not task.done() and not started:
            timed_out = True
            task.cancel()
            task.add_done_callback(lambda t: t.cancelled() or t.exception())  # retrieve, do not log twice
            return await _send_json(send, 503, {
                "detail": f"the server did not answer within the limit of {limit:g} s "
                          f"({setting}, REFPATH_{setting.upper()}); long work belongs in a job (POST /api/jobs)",
                "code": "timeout", "limit": setting, "value": limit}, {"Retry-After": "5"})
        await task  # finished, or streaming: runs to its end (and raises what it raises)


def install_limits(app, config) -> None:
    """Timeout outermost, so a body that trickles in slowly counts against it too."""
    from fastapi.responses import JSONResponse

    @app.exception_handler(BodyTooLarge)
    async def _too_large(_request, e: BodyTooLarge):
        return JSONResponse(e.body(), status_code=413, headers={"Connection": "close"})

    app.add_middleware(BodyLimit, max_request_bytes=config.max_request_bytes,
                       max_upload_bytes=config.max_upload_bytes)
    app.add_middleware(Timeout, request_timeout_s=config.request_timeout_s,
                       upload_timeout_s=config.upload_timeout_s)

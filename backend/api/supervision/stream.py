"""Server-sent events for the workspace: the annotations of a reference run and their
consensus, pushed when they change, instead of the browser polling both every 2 s.

Changes are found by a cheap fingerprint query (id, version, state, updated time of each
annotation of the run) every `POLL_S` on the server, so writes made by any server process
(or the CLI) are seen without hooks in the write path; only a change costs the full
snapshot. Each stream ends after `MAX_STREAM_S` and EventSource reconnects by itself,
which bounds what a forgotten tab holds."""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import AsyncIterator
from typing import Annotated

from fastapi import APIRouter, Depends, Query, Request
from fastapi.responses import StreamingResponse
from starlette.concurrency import run_in_threadpool

from ...db.models import User
from ..deps import Config, Sessions, authorize, optional_user
from . import snapshot

router = APIRouter(prefix="/api", tags=["supervision"])


async def stream_reader(request: Request, sessions: Sessions) -> User:
    """The caller, authenticated in a short session of its own rather than through the Db
    dependency: a dependency's session (and its database slot) lives as long as the
    response, and a stream would hold it for its whole life (a few dozen open tabs would
    take the pool). A dependency still, so that 401/403 come before parameter errors."""

    def check() -> User:
        with sessions() as db:
            return authorize(optional_user(request, db), "supervisor", "viewer")

    return await run_in_threadpool(check)

POLL_S = 0.5
HEARTBEAT_S = 15.0
MAX_STREAM_S = 600.0


def sse(event: str, data: dict, event_id: str | None = None) -> bytes:
    head = f"id: {event_id}\n" if event_id else ""
    return f"{head}event: {event}\ndata: {json.dumps(data, separators=(',', ':'))}\n\n".encode()


@router.get("/datasets/{name}/annotations/stream", response_class=StreamingResponse,
            responses={200: {"content": {"text/event-stream": {}},
                             "description": "`snapshot` events {annotations, consensus}; `: ping` comments"}})
async def annotation_stream(name: str, request: Request, _user: Annotated[User, Depends(stream_reader)],
                            sessions: Sessions, config: Config, trajectory_id: int = Query(...)):
    """Server-sent events: a `snapshot` at once and after every change of the run's
    annotations (a `retry` hint of 2 s for reconnects)."""
    quorum = config.quorum
    # 404s here, before the stream starts
    dataset_id = await run_in_threadpool(snapshot.open_run, sessions, name, trajectory_id)

    async def events() -> AsyncIterator[bytes]:
        yield b"retry: 2000\n\n"
        last: tuple | None = None
        started = beat = time.monotonic()
        seq = 0
        while time.monotonic() - started < MAX_STREAM_S:
            if await request.is_disconnected():
                return
            last, snap = await run_in_threadpool(snapshot.tick, sessions, dataset_id, trajectory_id, quorum, last)
            if snap is not None:
                seq += 1
                yield sse("snapshot", snap, str(seq))
                beat = time.monotonic()
            elif time.monotonic() - beat > HEARTBEAT_S:
                yield b": ping\n\n"  # keeps proxies from closing an idle stream
                beat = time.monotonic()
            await asyncio.sleep(POLL_S)

    return StreamingResponse(events(), media_type="text/event-stream",
                             headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"})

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

import sqlalchemy as sa
from fastapi import APIRouter, Depends, Query, Request
from fastapi.responses import StreamingResponse
from starlette.concurrency import run_in_threadpool

from ...db.models import Annotation, DatasetRow, User
from ..datasets.service import get_dataset
from ..deps import authorize, optional_user
from ..errors import ApiError
from . import service
from .schemas import AnnotationOut, ConsensusOut

router = APIRouter(prefix="/api", tags=["supervision"])


async def stream_reader(request: Request) -> User:
    """The caller, authenticated in a short session of its own rather than through the Db
    dependency: a dependency's session (and its database slot) lives as long as the
    response, and a stream would hold it for its whole life (a few dozen open tabs would
    take the pool). A dependency still, so that 401/403 come before parameter errors."""

    def check() -> User:
        with request.app.state.sessions() as db:
            return authorize(optional_user(request, db), "supervisor", "viewer")

    return await run_in_threadpool(check)

POLL_S = 0.5
HEARTBEAT_S = 15.0
MAX_STREAM_S = 600.0
STATES = {"approved", "submitted"}  # what the workspace's consensus shows


def fingerprint(db, dataset_id: int, trajectory_id: int) -> tuple:
    rows = db.execute(sa.select(Annotation.id, Annotation.version, Annotation.state, Annotation.updated_at)
                      .where(Annotation.dataset_id == dataset_id, Annotation.trajectory_id == trajectory_id)
                      .order_by(Annotation.id)).all()
    return tuple((r[0], r[1], r[2], str(r[3])) for r in rows)


def snapshot(db, ds: DatasetRow, trajectory_id: int, quorum: int) -> dict:
    """What GET .../annotations and GET .../consensus?include_submitted&per_scan return."""
    anns = db.scalars(sa.select(Annotation).where(Annotation.dataset_id == ds.id,
                                                  Annotation.trajectory_id == trajectory_id)
                      .order_by(Annotation.id)).all()
    out = [AnnotationOut.model_validate(service.to_out(db, a)).model_dump(mode="json") for a in anns]
    try:
        c = service.consensus_of(db, ds, trajectory_id, quorum, STATES)
        c.pop("_annotations")
        consensus = ConsensusOut.model_validate(c).model_dump(mode="json")
    except ApiError:
        consensus = None
    return {"annotations": out, "consensus": consensus}


def sse(event: str, data: dict, event_id: str | None = None) -> bytes:
    head = f"id: {event_id}\n" if event_id else ""
    return f"{head}event: {event}\ndata: {json.dumps(data, separators=(',', ':'))}\n\n".encode()


@router.get("/datasets/{name}/annotations/stream", response_class=StreamingResponse,
            responses={200: {"content": {"text/event-stream": {}},
                             "description": "`snapshot` events {annotations, consensus}; `: ping` comments"}})
async def annotation_stream(name: str, request: Request, _user: Annotated[User, Depends(stream_reader)],
                            trajectory_id: int = Query(...)):
    """Server-sent events: a `snapshot` at once and after every change of the run's
    annotations (a `retry` hint of 2 s for reconnects)."""
    sessions = request.app.state.sessions
    quorum = request.app.state.config.quorum

    def open_run():
        with sessions() as db:
            ds = get_dataset(db, name)
            service.reference_run(db, ds, trajectory_id)
            return ds.id

    dataset_id = await run_in_threadpool(open_run)  # 404s here, before the stream starts

    def tick(last: tuple | None) -> tuple[tuple, dict | None]:
        with sessions() as db:
            fp = fingerprint(db, dataset_id, trajectory_id)
            if fp == last:
                return fp, None
            return fp, snapshot(db, db.get(DatasetRow, dataset_id), trajectory_id, quorum)

    async def events() -> AsyncIterator[bytes]:
        yield b"retry: 2000\n\n"
        last: tuple | None = None
        started = beat = time.monotonic()
        seq = 0
        while time.monotonic() - started < MAX_STREAM_S:
            if await request.is_disconnected():
                return
            last, snap = await run_in_threadpool(tick, last)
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

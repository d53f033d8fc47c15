"""The 3D view in the browser: POST /api/viewers starts (or reuses) a loopback viser
server for a scan range at a trajectory's poses; /viewer3d/{id}/ forwards HTTP and the
websocket to it for the user who opened it only (viser itself has no login).

viser's client connects its websocket to the page's own URL without the trailing slash
(here /viewer3d/{id}), and its page is one self-contained index.html, so it works under a
sub-path unchanged."""

from __future__ import annotations

import asyncio
import contextlib
import logging
from typing import Annotated
from urllib.parse import urlsplit

import httpx
from fastapi import APIRouter, Depends, Request, WebSocket
from fastapi.requests import HTTPConnection
from fastapi.responses import RedirectResponse, Response
from pydantic import BaseModel, Field
from starlette.concurrency import run_in_threadpool

from ...db.models import User
from ...viewer3d import LOOPBACK
from ..auth import service as auth
from ..deps import SESSION_COOKIE, CurrentUser, Db, Sessions, StoreDep, optional_user
from ..errors import ApiError, forbidden, not_found
from . import service
from .service import ViewerRegistry

log = logging.getLogger(__name__)
OptionalUser = Annotated[User | None, Depends(optional_user)]
router = APIRouter(tags=["datasets"])
# Response headers of viser's own HTTP server worth passing on.
PASS_HEADERS = ("content-type", "content-encoding", "cache-control", "etag", "last-modified")


DbId = Annotated[int, Field(ge=1, le=2**63 - 1)]  # ids beyond the database's integers: 422, not 500


class ViewerIn(BaseModel):
    trajectory_id: DbId
    first: int = Field(ge=1, le=2**63 - 1, description="first scan, 1-based")
    last: int = Field(ge=1, le=2**63 - 1, description="last scan, inclusive")
    extra_trajectory_ids: list[DbId] = Field(default_factory=list, max_length=8,
                                            description="further trajectories drawn as lines")


class ViewerOut(BaseModel):
    id: str
    url: str
    dataset: str
    trajectory_id: int
    first: int
    last: int
    n_points: int
    reused: bool = False


async def viewers(conn: HTTPConnection) -> ViewerRegistry:
    return service.registry(conn.app)


Viewers = Annotated[ViewerRegistry, Depends(viewers)]


def _out(v, reused: bool = False) -> ViewerOut:
    return ViewerOut(id=v.id, url=f"/viewer3d/{v.id}/", dataset=v.dataset, trajectory_id=v.key.trajectory_id,
                     first=v.key.first, last=v.key.last, n_points=v.n_points, reused=reused)


@router.post("/api/viewers", response_model=ViewerOut, status_code=201)
def open_viewer(body: ViewerIn, user: CurrentUser, db: Db, store: StoreDep, reg: Viewers):
    """Start a 3D viewer of scans first..last at the trajectory's poses (the same user
    asking for the same view gets the running one back)."""
    v, reused = service.open_viewer(db, store, reg, user, body.trajectory_id, body.first, body.last,
                                    body.extra_trajectory_ids)
    return _out(v, reused=reused)


@router.get("/api/viewers", response_model=list[ViewerOut])
def my_viewers(user: CurrentUser, reg: Viewers):
    return [_out(v) for v in reg.of_user(user.id)]


@router.delete("/api/viewers/{viewer_id}", status_code=204)
def close_viewer(viewer_id: str, user: CurrentUser, reg: Viewers):
    v = reg.get(viewer_id)
    if v is None:
        raise not_found(f"viewer {viewer_id!r}")
    if v.key.user_id != user.id and user.role != "admin":
        raise forbidden("this 3D viewer was opened by someone else")
    reg.stop(viewer_id)
    return Response(status_code=204)


# --- the proxy -------------------------------------------------------------------------

def _owned(reg: ViewerRegistry, viewer_id: str, user) -> object:
    if user is None:
        raise ApiError(401, "log in to open the 3D view", "unauthenticated")
    v = reg.get(viewer_id)
    if v is None:
        raise not_found(f"viewer {viewer_id!r} (it stops after idle time: open it again from the workspace)")
    if v.key.user_id != user.id:
        raise forbidden("this 3D viewer was opened by someone else")
    return v


@router.get("/viewer3d/{viewer_id}", include_in_schema=False)
def viewer_root(viewer_id: str, user: OptionalUser, reg: Viewers):
    _owned(reg, viewer_id, user)
    return RedirectResponse(f"/viewer3d/{viewer_id}/", status_code=307)


@router.api_route("/viewer3d/{viewer_id}/{path:path}", methods=["GET", "HEAD"], include_in_schema=False)
async def viewer_http(viewer_id: str, path: str, request: Request, user: OptionalUser, reg: Viewers):
    v = _owned(reg, viewer_id, user)
    v.touch()
    url = f"http://{LOOPBACK}:{v.port}/{path}"
    headers = {k: request.headers[k] for k in ("accept", "accept-encoding") if k in request.headers}
    try:
        # Raw bytes: viser's gzip passes through with its Content-Encoding.
        async with httpx.AsyncClient(timeout=30.0) as client, \
                client.stream(request.method, url, params=request.query_params, headers=headers) as r:
            body = b"".join([c async for c in r.aiter_raw()])
    except httpx.HTTPError as e:
        raise ApiError(502, f"the 3D viewer {viewer_id} does not answer ({type(e).__name__})", "bad_gateway") from None
    out = {k: r.headers[k] for k in PASS_HEADERS if k in r.headers}
    out.setdefault("cache-control", "no-store")
    return Response(body, status_code=r.status_code, headers=out)


async def _ws_user(ws: WebSocket, sessions) -> tuple[int, str] | None:
    """The cookie session's user (id, role) of a websocket handshake, or None. A browser
    sends the cookie along from any page, so a foreign Origin is refused (cross-site
    websocket hijacking)."""
    origin = ws.headers.get("origin")
    if origin and urlsplit(origin).netloc != ws.headers.get("host"):
        return None
    cookie = ws.cookies.get(SESSION_COOKIE)
    if not cookie:
        return None
    return await run_in_threadpool(auth.cookie_user, sessions, cookie)


@router.websocket("/viewer3d/{viewer_id}")
@router.websocket("/viewer3d/{viewer_id}/{path:path}")
async def viewer_ws(ws: WebSocket, sessions: Sessions, reg: Viewers, viewer_id: str, path: str = ""):
    import websockets
    from websockets.asyncio.client import connect

    who = await _ws_user(ws, sessions)
    v = reg.get(viewer_id)
    if who is None or v is None or v.key.user_id != who[0]:
        await ws.close(code=1008)  # before accept: the handshake is refused with 403
        return
    offered = [p.strip() for p in ws.headers.get("sec-websocket-protocol", "").split(",") if p.strip()]
    try:
        upstream = await connect(f"ws://{LOOPBACK}:{v.port}/", subprotocols=offered or None, max_size=None,
                                 compression=None, open_timeout=10)
    except (TimeoutError, OSError, websockets.exceptions.WebSocketException):
        await ws.close(code=1011)
        return
    await ws.accept(subprotocol=upstream.subprotocol)
    v.connections += 1

    async def browser_to_viser():
        while True:
            msg = await ws.receive()
            if msg["type"] == "websocket.disconnect":
                return
            data = msg.get("bytes")
            await upstream.send(data if data is not None else msg.get("text", ""))

    async def viser_to_browser():
        async for m in upstream:
            if isinstance(m, bytes):
                await ws.send_bytes(m)
            else:
                await ws.send_text(m)

    tasks = [asyncio.create_task(browser_to_viser()), asyncio.create_task(viser_to_browser())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for t in tasks:
            t.cancel()
        for t in tasks:
            with contextlib.suppress(BaseException):
                await t
        await upstream.close()
        with contextlib.suppress(Exception):
            await ws.close()
        v.connections -= 1
        v.touch()

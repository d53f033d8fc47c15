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
import numpy as np
from fastapi import APIRouter, Depends, Request, WebSocket
from fastapi.responses import RedirectResponse, Response
from pydantic import BaseModel, Field
from starlette.concurrency import run_in_threadpool

from ...db.models import User
from ...errors import DatasetError
from ...viewer3d import LOOPBACK, scene_data
from ..datasets import service as datasets
from ..deps import SESSION_COOKIE, CurrentUser, Db, optional_user
from ..errors import ApiError, bad_request, forbidden, not_found
from .service import ViewerKey, ViewerRegistry, per_scan_poses, points_per_scan

log = logging.getLogger(__name__)
OptionalUser = Annotated[User | None, Depends(optional_user)]
router = APIRouter(tags=["datasets"])
MAX_SCANS = 400  # one viewer's range; longer ranges make the browser crawl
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


def registry(app) -> ViewerRegistry:
    reg = getattr(app.state, "viewers", None)
    if reg is None:
        reg = app.state.viewers = ViewerRegistry()
    return reg


def _out(v, reused: bool = False) -> ViewerOut:
    return ViewerOut(id=v.id, url=f"/viewer3d/{v.id}/", dataset=v.dataset, trajectory_id=v.key.trajectory_id,
                     first=v.key.first, last=v.key.last, n_points=v.n_points, reused=reused)


def _poses(store, ds, traj) -> np.ndarray:
    from ...jobs.results import load_trajectory

    try:
        t = load_trajectory(store, ds.name, traj)
    except (DatasetError, ValueError, KeyError) as e:
        raise not_found(f"poses of trajectory {traj.id} ({e})") from None
    idx = t.indices if t.indices is not None and len(t.indices) == len(t.poses) else None
    return per_scan_poses(t.poses, idx, ds.n_scans)


@router.post("/api/viewers", response_model=ViewerOut, status_code=201)
def open_viewer(body: ViewerIn, request: Request, user: CurrentUser, db: Db):
    """Start a 3D viewer of scans first..last at the trajectory's poses (the same user
    asking for the same view gets the running one back)."""
    traj, ds = datasets.get_trajectory(db, user, body.trajectory_id)
    if not body.first <= body.last <= ds.n_scans:
        raise bad_request(f"first, last: scan range [{body.first}, {body.last}] outside 1..{ds.n_scans}", "last")
    if body.last - body.first + 1 > MAX_SCANS:
        raise bad_request(f"first, last: at most {MAX_SCANS} scans per 3D view (asked for {body.last - body.first + 1})", "last")
    reg = registry(request.app)
    key = ViewerKey(user.id, traj.id, body.first, body.last, tuple(sorted(set(body.extra_trajectory_ids))))
    running = reg.find(key)
    if running is not None:
        running.touch()
        return _out(running, reused=True)
    store = request.app.state.store
    poses = _poses(store, ds, traj)
    paths = {f"{traj.method or traj.kind} #{traj.id}": poses}
    for tid in key.extra:
        if tid == traj.id:
            continue
        other, other_ds = datasets.get_trajectory(db, user, tid)
        if other_ds.id != ds.id:
            raise bad_request(f"extra_trajectory_ids: trajectory {tid} belongs to another dataset", "extra_trajectory_ids")
        paths[f"{other.method or other.kind} #{other.id}"] = _poses(store, ds, other)
    try:
        scans = store.read_dataset(ds.name, parts=["scans"])
        data = scene_data(scans, poses, body.first, body.last, paths,
                          max_points_per_scan=points_per_scan(reg, body.first, body.last))
    except DatasetError as e:
        raise not_found(f"scans of dataset {ds.name!r} ({e})") from None
    except ValueError as e:
        raise bad_request(f"first: {e}", "first") from None
    return _out(reg.start(key, ds.name, data))


@router.get("/api/viewers", response_model=list[ViewerOut])
def my_viewers(request: Request, user: CurrentUser):
    return [_out(v) for v in registry(request.app).of_user(user.id)]


@router.delete("/api/viewers/{viewer_id}", status_code=204)
def close_viewer(viewer_id: str, request: Request, user: CurrentUser):
    reg = registry(request.app)
    v = reg.get(viewer_id)
    if v is None:
        raise not_found(f"viewer {viewer_id!r}")
    if v.key.user_id != user.id and user.role != "admin":
        raise forbidden("this 3D viewer was opened by someone else")
    reg.stop(viewer_id)
    return Response(status_code=204)


# --- the proxy -------------------------------------------------------------------------

def _owned(request_app, viewer_id: str, user) -> object:
    if user is None:
        raise ApiError(401, "log in to open the 3D view", "unauthenticated")
    v = registry(request_app).get(viewer_id)
    if v is None:
        raise not_found(f"viewer {viewer_id!r} (it stops after idle time: open it again from the workspace)")
    if v.key.user_id != user.id:
        raise forbidden("this 3D viewer was opened by someone else")
    return v


@router.get("/viewer3d/{viewer_id}", include_in_schema=False)
def viewer_root(viewer_id: str, request: Request, user: OptionalUser):
    _owned(request.app, viewer_id, user)
    return RedirectResponse(f"/viewer3d/{viewer_id}/", status_code=307)


@router.api_route("/viewer3d/{viewer_id}/{path:path}", methods=["GET", "HEAD"], include_in_schema=False)
async def viewer_http(viewer_id: str, path: str, request: Request, user: OptionalUser):
    v = _owned(request.app, viewer_id, user)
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


async def _ws_user(ws: WebSocket):
    """The cookie session's user of a websocket handshake, or None. A browser sends the
    cookie along from any page, so a foreign Origin is refused (cross-site websocket
    hijacking)."""
    origin = ws.headers.get("origin")
    if origin and urlsplit(origin).netloc != ws.headers.get("host"):
        return None
    cookie = ws.cookies.get(SESSION_COOKIE)
    if not cookie:
        return None
    from ..auth import service as auth

    def lookup():
        with ws.app.state.sessions() as s:
            found = auth.session_for_cookie(s, cookie)
            return None if found is None else (found[1].id, found[1].role)

    return await run_in_threadpool(lookup)


@router.websocket("/viewer3d/{viewer_id}")
@router.websocket("/viewer3d/{viewer_id}/{path:path}")
async def viewer_ws(ws: WebSocket, viewer_id: str, path: str = ""):
    import websockets
    from websockets.asyncio.client import connect

    who = await _ws_user(ws)
    v = registry(ws.app).get(viewer_id)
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

"""The 3D view behind the app: POST /api/viewers starts a loopback viser server, and
/viewer3d/{id}/ forwards its page and websocket only for the user who opened it."""

from __future__ import annotations

import socket
import time

import pytest
from server_fixtures import *
from server_fixtures import add_reference_run, add_user, write_small_dataset
from starlette.websockets import WebSocketDisconnect

PASSWORD = "viewer test password"
pytestmark = pytest.mark.timeout(120)


def _login(app, username: str):
    """A client of its own (own cookie jar) logged in as `username`; (client, csrf headers)."""
    from fastapi.testclient import TestClient

    c = TestClient(app)
    r = c.post("/api/auth/login", json={"username": username, "password": PASSWORD})
    assert r.status_code == 200, r.text
    return c, {"X-CSRF-Token": r.json()["csrf_token"]}


@pytest.fixture
def world(client, server_settings):
    write_small_dataset(server_settings, "loop", 40)
    add_user(server_settings, "ann", "supervisor", PASSWORD)
    add_user(server_settings, "bob", "supervisor", PASSWORD)
    traj, _ = add_reference_run(server_settings, "loop")
    assert client.post("/api/datasets/sync", headers={"Authorization": "Bearer "
                       + add_user(server_settings, "root", "admin")}).status_code == 200
    ann, ann_h = _login(client.app, "ann")
    yield client, ann, ann_h, traj
    if getattr(client.app.state, "viewers", None) is not None:
        client.app.state.viewers.stop_all()


def _viser_protocol() -> str:
    import viser

    return f"viser-v{viser.__version__}"


def test_proxy_refuses_without_session_and_serves_the_owner(world):
    anon, ann, ann_h, traj = world
    assert anon.post("/api/viewers", json={"trajectory_id": traj, "first": 5, "last": 9}).status_code == 401
    # a cookie session needs the CSRF header for the POST
    assert ann.post("/api/viewers", json={"trajectory_id": traj, "first": 5, "last": 9}).status_code == 403
    r = ann.post("/api/viewers", headers=ann_h, json={"trajectory_id": traj, "first": 5, "last": 9})
    assert r.status_code == 201, r.text
    v = r.json()
    assert v["url"] == f"/viewer3d/{v['id']}/" and v["n_points"] == 5 * 20 and not v["reused"]
    port = anon.app.state.viewers.get(v["id"]).port
    with socket.create_connection(("127.0.0.1", port), timeout=1):
        pass  # viser listens on the loopback interface ...
    with pytest.raises(OSError), socket.create_connection((_non_loopback_address(), port), timeout=1):
        pass  # ... only

    # no session: 401 for the page, refused handshake for the websocket
    assert anon.get(v["url"]).status_code == 401
    with pytest.raises(WebSocketDisconnect) as e, anon.websocket_connect(v["url"].rstrip("/")):
        pass
    assert e.value.code == 1008
    # another logged-in user: 403, and no websocket either
    bob, _ = _login(anon.app, "bob")
    assert bob.get(v["url"]).status_code == 403
    with pytest.raises(WebSocketDisconnect), bob.websocket_connect(v["url"].rstrip("/")):
        pass
    # an unknown viewer id
    assert ann.get("/viewer3d/nope/").status_code == 404

    # the owner gets viser's page (gzip passed through) ...
    page = ann.get(v["url"])
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert "<title>Viser</title>" in page.text
    assert ann.get(v["url"].rstrip("/"), follow_redirects=False).status_code == 307
    # ... and the websocket upgrade with viser's subprotocol, and the scene arrives
    with ann.websocket_connect(v["url"].rstrip("/"), subprotocols=[_viser_protocol()]) as ws:
        assert ws.accepted_subprotocol == _viser_protocol()
        first = ws.receive_bytes()
        assert len(first) > 0
        assert anon.app.state.viewers.get(v["id"]).connections == 1
    # a foreign page may not ride on the cookie (cross-site websocket hijacking)
    with pytest.raises(WebSocketDisconnect), ann.websocket_connect(
            v["url"].rstrip("/"), headers={"Origin": "http://evil.example"}):
        pass

    # the same view again is the running viewer; bob cannot stop it, ann can
    again = ann.post("/api/viewers", headers=ann_h, json={"trajectory_id": traj, "first": 5, "last": 9}).json()
    assert again["id"] == v["id"] and again["reused"]
    assert [x["id"] for x in ann.get("/api/viewers").json()] == [v["id"]]
    assert bob.get("/api/viewers").json() == []


def test_viewers_stop_when_idle_and_bad_ranges_are_refused(world):
    _anon, ann, ann_h, traj = world
    bad = ann.post("/api/viewers", headers=ann_h, json={"trajectory_id": traj, "first": 30, "last": 41})
    assert bad.status_code == 422 and "outside 1..40" in bad.json()["detail"]
    assert ann.post("/api/viewers", headers=ann_h, json={"trajectory_id": 9999, "first": 1,
                                                          "last": 2}).status_code == 404
    v = ann.post("/api/viewers", headers=ann_h, json={"trajectory_id": traj, "first": 1, "last": 3}).json()
    reg = ann.app.state.viewers
    port = reg.get(v["id"]).port
    assert reg.reap(time.monotonic() + reg.idle_s / 2) == []  # not idle long enough
    assert reg.reap(time.monotonic() + reg.idle_s + 1) == [v["id"]]
    assert ann.get(v["url"]).status_code == 404
    with pytest.raises(OSError), socket.create_connection(("127.0.0.1", port), timeout=1):
        pass  # the viser server is gone
    # DELETE stops one
    w = ann.post("/api/viewers", headers=ann_h, json={"trajectory_id": traj, "first": 2, "last": 4}).json()
    assert ann.delete(f"/api/viewers/{w['id']}", headers=ann_h).status_code == 204
    assert ann.get(w["url"]).status_code == 404


def _non_loopback_address() -> str:
    """An address of this machine that is not 127.0.0.1 (skips when there is none)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(("192.0.2.1", 9))  # no packet is sent: this only picks the outgoing interface
            addr = s.getsockname()[0]
        except OSError:
            addr = ""
    if not addr or addr.startswith("127."):
        pytest.skip("this machine has no non-loopback IPv4 address to probe")
    return addr

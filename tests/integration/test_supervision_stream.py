"""Server-sent events of a run's annotations and consensus: a snapshot at once, another
after a change made by someone else, none while nothing changes."""

from __future__ import annotations

import json
import threading
import time

import pytest
from server_fixtures import *
from server_fixtures import add_dataset_row, add_user, bearer

pytestmark = pytest.mark.timeout(60)


def _events(body: str) -> list[tuple[str, dict]]:
    out = []
    for block in body.split("\n\n"):
        lines = dict(line.split(": ", 1) for line in block.splitlines() if ": " in line and not line.startswith(":"))
        if "event" in lines:
            out.append((lines["event"], json.loads(lines["data"])))
    return out


@pytest.fixture
def run(client, server_settings, tokens, monkeypatch):
    from backend.api.supervision import stream

    monkeypatch.setattr(stream, "MAX_STREAM_S", 2.5)  # the stream ends; EventSource would reconnect
    monkeypatch.setattr(stream, "POLL_S", 0.1)
    _ds, (traj,) = add_dataset_row(server_settings, "campus-mini", n_scans=100)
    return client, bearer(add_user(server_settings, "ann", "supervisor")), bearer(tokens["viewer"]), traj


def test_stream_sends_a_snapshot_then_each_change(run):
    c, ann, viewer, traj = run
    url = f"/api/datasets/campus-mini/annotations/stream?trajectory_id={traj}"
    a = c.post("/api/datasets/campus-mini/annotations", headers=ann,
               json={"trajectory_id": traj, "ranges": [{"first": 1, "last": 100, "label": "valid"}]}).json()

    def later_edit():
        time.sleep(0.8)
        r = c.put(f"/api/annotations/{a['id']}", headers=ann, json={
            "version": 1, "ranges": [{"first": 1, "last": 49, "label": "valid"},
                                     {"first": 50, "last": 60, "label": "invalid", "comment": "lost"}]})
        assert r.status_code == 200, r.text
        c.post(f"/api/annotations/{a['id']}/submit", headers=ann, json={"version": 2})

    t = threading.Thread(target=later_edit)
    t.start()
    r = c.get(url, headers=viewer)
    t.join()
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/event-stream")
    assert r.text.startswith("retry: 2000")
    snaps = [d for e, d in _events(r.text) if e == "snapshot"]
    # first the state as it was, then the edit and the submit (maybe seen as one change)
    assert snaps[0]["annotations"][0]["version"] == 1 and snaps[0]["consensus"]["annotation_ids"] == []
    assert 2 <= len(snaps) <= 3, [s["annotations"][0]["version"] for s in snaps]
    last = snaps[-1]
    assert last["annotations"][0]["version"] == 3 and last["annotations"][0]["state"] == "submitted"
    assert last["consensus"]["annotation_ids"] == [a["id"]] and last["consensus"]["n_valid"] == 49  # unlabelled 61..100 are not valid
    assert len(last["consensus"]["votes_invalid"]) == 100  # per scan, as the workspace polls it


def test_stream_is_for_readers_of_an_existing_run(run, tokens):
    c, _ann, viewer, traj = run
    assert c.get(f"/api/datasets/campus-mini/annotations/stream?trajectory_id={traj}").status_code == 401
    assert c.get(f"/api/datasets/campus-mini/annotations/stream?trajectory_id={traj}",
                 headers=bearer(tokens["submitter"])).status_code == 403
    assert c.get("/api/datasets/campus-mini/annotations/stream?trajectory_id=999",
                 headers=viewer).status_code == 404
    assert c.get("/api/datasets/nope/annotations/stream?trajectory_id=1", headers=viewer).status_code == 404


def test_an_open_stream_holds_no_database_slot(run, monkeypatch):
    """A stream takes the database only for its ticks: open tabs must not starve the API.
    With one slot for the whole app, a request made while a stream is open still gets in."""
    from backend.api import deps

    c, _ann, viewer, traj = run
    monkeypatch.setattr(deps, "DB_GATE_RESERVE", 10**6)  # the gate admits one request at a time
    c.app.state.__dict__.get("_state", {}).pop("db_gate", None)
    monkeypatch.setattr(c.app.state.engine.pool, "_timeout", 3.0)
    t = threading.Thread(target=lambda: c.get(f"/api/datasets/campus-mini/annotations/stream?trajectory_id={traj}",
                                              headers=viewer))
    t.start()
    time.sleep(0.6)
    t0 = time.monotonic()
    r = c.get("/api/auth/me", headers=viewer)
    waited = time.monotonic() - t0
    t.join()
    assert r.status_code == 200 and waited < 2.0, (r.status_code, waited)

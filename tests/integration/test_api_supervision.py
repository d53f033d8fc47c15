"""Supervision records over HTTP: ranges, states, optimistic locking (409 with the
current state), append-only history with undo/redo, consensus and frozen releases."""

from __future__ import annotations

import pytest
from server_fixtures import *
from server_fixtures import add_dataset_row, add_user, bearer

V = "valid"


def R(first, last, label=V, comment=""):
    return {"first": first, "last": last, "label": label, "comment": comment}


@pytest.fixture
def run(client, server_settings, tokens):
    """(client, headers by name, trajectory id) with two supervisors ann and ben."""
    _ds, (traj,) = add_dataset_row(server_settings, "campus-mini", n_scans=100)
    h = {role: bearer(t) for role, t in tokens.items()}
    h["ann"] = bearer(add_user(server_settings, "ann", "supervisor"))
    h["ben"] = bearer(add_user(server_settings, "ben", "supervisor"))
    return client, h, traj


def test_edit_submit_review_release(run):
    c, h, traj = run
    r = c.post("/api/datasets/campus-mini/annotations", headers=h["ann"],
               json={"trajectory_id": traj, "ranges": [R(51, 100), R(1, 40, comment="good")]})
    assert r.status_code == 201, r.text
    a = r.json()
    assert a["version"] == 1 and a["state"] == "draft" and a["username"] == "ann"
    assert [x["first"] for x in a["ranges"]] == [1, 51]  # kept sorted

    # a second annotation of the same run by the same user: 409 with the existing one
    r = c.post("/api/datasets/campus-mini/annotations", headers=h["ann"], json={"trajectory_id": traj})
    assert r.status_code == 409 and r.json()["current"]["id"] == a["id"]

    r = c.put(f"/api/annotations/{a['id']}", headers=h["ann"], json={"version": 1, "ranges": [R(1, 45), R(51, 100)]})
    assert r.status_code == 200 and r.json()["version"] == 2, r.text
    # a stale writer (still at version 1) gets 409 and the current state
    r = c.put(f"/api/annotations/{a['id']}", headers=h["ann"], json={"version": 1, "ranges": [R(1, 2)]})
    assert r.status_code == 409
    body = r.json()
    assert body["code"] == "conflict" and body["current"]["version"] == 2
    assert body["current"]["ranges"][0]["last"] == 45

    # ben may not edit ann's ranges, and ann may not approve her own
    assert c.put(f"/api/annotations/{a['id']}", headers=h["ben"],
                 json={"version": 2, "ranges": []}).status_code == 403
    assert c.post(f"/api/annotations/{a['id']}/submit", headers=h["ann"], json={"version": 2}).status_code == 200
    assert c.put(f"/api/annotations/{a['id']}", headers=h["ann"],
                 json={"version": 3, "ranges": []}).status_code == 409  # submitted: not editable
    assert c.post(f"/api/annotations/{a['id']}/approve", headers=h["ann"], json={"version": 3}).status_code == 403
    r = c.post(f"/api/annotations/{a['id']}/approve", headers=h["ben"], json={"version": 3, "comment": "ok"})
    assert r.status_code == 200 and r.json()["state"] == "approved" and r.json()["review_comment"] == "ok"

    # consensus of the approved one at quorum 1; quorum 2 cannot be released yet
    r = c.get("/api/datasets/campus-mini/consensus", headers=h["viewer"], params={"trajectory_id": traj})
    assert r.status_code == 200 and r.json()["ranges"] == [[1, 45], [51, 100]]
    r = c.post("/api/datasets/campus-mini/masks", headers=h["ben"], json={"trajectory_id": traj, "quorum": 2})
    assert r.status_code == 409 and r.json()["code"] == "quorum"
    r = c.post("/api/datasets/campus-mini/masks", headers=h["ben"], json={"trajectory_id": traj, "note": "v1"})
    assert r.status_code == 201, r.text
    m1 = r.json()
    assert m1["version"] == 1 and m1["frozen"] and m1["ranges"] == [[1, 45], [51, 100]]
    assert m1["source_annotations"] == [{"id": a["id"], "version": 4, "user_id": m1["source_annotations"][0]["user_id"]}]

    # ben's annotation, approved by ann; quorum 2 now gives the scans both call valid
    b = c.post("/api/datasets/campus-mini/annotations", headers=h["ben"],
               json={"trajectory_id": traj, "ranges": [R(1, 30), R(31, 60, "invalid"), R(61, 100)]}).json()
    c.post(f"/api/annotations/{b['id']}/submit", headers=h["ben"], json={"version": 1})
    assert c.post(f"/api/annotations/{b['id']}/approve", headers=h["ann"], json={"version": 2}).status_code == 200
    r = c.post("/api/datasets/campus-mini/masks", headers=h["admin"], json={"trajectory_id": traj, "quorum": 2})
    m2 = r.json()
    assert r.status_code == 201 and m2["version"] == 2 and m2["ranges"] == [[1, 30], [61, 100]]
    assert m2["agreement"]["n_annotations"] == 2 and m2["agreement"]["contested_ranges"] == [[31, 45], [51, 60]]
    assert c.get("/api/datasets/campus-mini/masks/current", headers=h["submitter"]).json()["version"] == 2
    assert [m["version"] for m in c.get("/api/datasets/campus-mini/masks", headers=h["viewer"]).json()] == [1, 2]

    # reopening an approved annotation leaves the released masks as they were (frozen)
    assert c.post(f"/api/annotations/{b['id']}/reopen", headers=h["ben"], json={"version": 3}).status_code == 200
    assert c.get("/api/datasets/campus-mini/masks", headers=h["viewer"]).json()[1]["ranges"] == [[1, 30], [61, 100]]


def test_undo_redo_and_history(run):
    c, h, traj = run
    a = c.post("/api/datasets/campus-mini/annotations", headers=h["ann"],
               json={"trajectory_id": traj, "ranges": [R(1, 10)]}).json()
    url = f"/api/annotations/{a['id']}"
    assert a["can_undo"] is False
    c.put(url, headers=h["ann"], json={"version": 1, "ranges": [R(1, 20)]})
    r = c.put(url, headers=h["ann"], json={"version": 2, "ranges": [R(1, 30)]})
    assert r.json()["can_undo"] and not r.json()["can_redo"]
    r = c.post(f"{url}/undo", headers=h["ann"], json={"version": 3})
    assert r.json()["ranges"] == [R(1, 20)] and r.json()["can_redo"]
    r = c.post(f"{url}/undo", headers=h["ann"], json={"version": 4})
    assert r.json()["ranges"] == [R(1, 10)] and not r.json()["can_undo"]
    assert c.post(f"{url}/undo", headers=h["ann"], json={"version": 5}).status_code == 409  # nothing left
    r = c.post(f"{url}/redo", headers=h["ann"], json={"version": 5})
    assert r.json()["ranges"] == [R(1, 20)]
    r = c.put(url, headers=h["ann"], json={"version": 6, "ranges": [R(5, 6)]})  # a new edit ends redo
    assert not r.json()["can_redo"]
    assert c.post(f"{url}/redo", headers=h["ann"], json={"version": 7}).status_code == 409

    hist = c.get(f"{url}/history", headers=h["viewer"]).json()
    assert [e["seq"] for e in hist] == list(range(1, 8))
    assert [e["type"] for e in hist] == ["create", "update", "update", "undo", "undo", "redo", "update"]
    assert hist[3]["payload"]["target"] == 3 and hist[3]["payload"]["after"] == [R(1, 20)]


def test_validation_and_roles(run):
    c, h, traj = run
    base = "/api/datasets/campus-mini/annotations"
    r = c.post(base, headers=h["ann"], json={"trajectory_id": traj, "ranges": [R(1, 10), R(10, 20)]})
    assert r.status_code == 422 and "overlap" in r.json()["detail"]
    r = c.post(base, headers=h["ann"], json={"trajectory_id": traj, "ranges": [R(90, 101)]})
    assert r.status_code == 422 and "beyond the last scan 100" in r.json()["detail"]
    assert c.post(base, headers=h["ann"], json={"trajectory_id": traj, "ranges": [R(5, 4)]}).status_code == 422
    assert c.post(base, headers=h["ann"], json={"trajectory_id": traj,
                                                "ranges": [R(1, 4, "maybe")]}).status_code == 422
    assert c.post(base, headers=h["ann"], json={"trajectory_id": 9999}).status_code == 404
    assert c.post(base, headers=h["viewer"], json={"trajectory_id": traj}).status_code == 403
    assert c.post(base, headers=h["submitter"], json={"trajectory_id": traj}).status_code == 403
    assert c.get(base, headers=h["submitter"]).status_code == 403
    assert c.get(base, headers=h["viewer"]).status_code == 200
    # explicit ranges are an admin's privilege
    body = {"trajectory_id": traj, "ranges": [[1, 97], [42, 99]]}
    assert c.post("/api/datasets/campus-mini/masks", headers=h["ann"], json=body).status_code == 403
    r = c.post("/api/datasets/campus-mini/masks", headers=h["admin"], json=body)
    assert r.status_code == 201 and r.json()["ranges"] == [[1, 99]]


def test_concurrent_writers_one_wins(run, server_settings, monkeypatch):
    """Two writers that both read version 1 before either writes: the conditional UPDATE
    lets exactly one through, the other gets 409 with the winner's ranges. (Both are held
    between their read and their write until the other has read too.)"""
    import threading

    from backend.api.errors import ApiError
    from backend.api.supervision import service
    from backend.db import create_engine, session_factory
    from backend.db.models import User

    c, h, traj = run
    a = c.post("/api/datasets/campus-mini/annotations", headers=h["ann"],
               json={"trajectory_id": traj, "ranges": [R(1, 10)]}).json()
    both_read = threading.Barrier(2, timeout=10)
    real = service.normalise_ranges

    def after_both_read(ranges, n_scans):  # called between the read and the write
        both_read.wait()
        return real(ranges, n_scans)

    monkeypatch.setattr(service, "normalise_ranges", after_both_read)
    eng = create_engine(server_settings.effective_database_url)
    sessions = session_factory(eng)
    outcomes: dict = {}
    try:
        with sessions() as s:
            user = s.get(User, a["user_id"])

        def write(last: int):
            try:
                outcomes[last] = service.update_ranges(sessions, user, a["id"], 1, [R(1, last)])
            except ApiError as e:
                outcomes[last] = e

        threads = [threading.Thread(target=write, args=(last,)) for last in (20, 30)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(30)
    finally:
        eng.dispose()
    won = [k for k, v in outcomes.items() if isinstance(v, dict)]
    lost = [v for v in outcomes.values() if isinstance(v, ApiError)]
    assert len(won) == 1 and len(lost) == 1, outcomes
    assert outcomes[won[0]]["version"] == 2
    assert lost[0].status == 409 and lost[0].extra["current"]["ranges"] == [R(1, won[0])]
    assert lost[0].extra["current"]["version"] == 2
    hist = c.get(f"/api/annotations/{a['id']}/history", headers=h["ann"]).json()
    assert [e["type"] for e in hist] == ["create", "update"]


def test_write_responses_tell_the_same_undo_redo_state_as_the_replay(run):
    """A write's response reports can_undo/can_redo without replaying the events (it knows
    what the write did); after every step it must equal what a fresh GET replays."""
    c, h, traj = run
    a = c.post("/api/datasets/campus-mini/annotations", headers=h["ann"],
               json={"trajectory_id": traj, "ranges": [R(1, 10)]}).json()
    url = f"/api/annotations/{a['id']}"
    steps = [("put", [R(1, 20)]), ("put", [R(1, 30)]), ("undo", None), ("put", [R(2, 3)]), ("undo", None),
             ("undo", None), ("redo", None), ("undo", None), ("redo", None), ("redo", None), ("put", [R(7, 9)])]
    version, seen = 1, []
    for action, ranges in steps:
        if action == "put":
            r = c.put(url, headers=h["ann"], json={"version": version, "ranges": ranges})
        else:
            r = c.post(f"{url}/{action}", headers=h["ann"], json={"version": version})
        assert r.status_code == 200, (action, version, r.text)
        out = r.json()
        version = out["version"]
        got = c.get(url, headers=h["viewer"]).json()
        assert (out["can_undo"], out["can_redo"]) == (got["can_undo"], got["can_redo"]), (action, version)
        assert out["ranges"] == got["ranges"]
        seen.append((out["can_undo"], out["can_redo"]))
    assert {(True, True), (True, False), (False, True)} <= set(seen)  # every state was exercised


def test_driver_interface_error_on_the_fast_write_path_is_503_and_the_pool_recovers(run, server_settings,
                                                                                     monkeypatch):
    """The PostgreSQL fast path talks to psycopg directly: a connection closed under it
    (psycopg.InterfaceError) must answer 503 like every other database failure, not 500,
    and the dropped connection must not come back from the pool."""
    if not server_settings.effective_database_url.startswith("postgresql"):
        pytest.skip("the psycopg fast write path exists only on PostgreSQL")
    import psycopg

    from backend.api.supervision import service

    c, h, traj = run
    a = c.post("/api/datasets/campus-mini/annotations", headers=h["ann"],
               json={"trajectory_id": traj, "ranges": [R(1, 10)]}).json()
    real = service.normalise_ranges
    fail = {"once": True}

    def closed_under_us(ranges, n_scans):
        if fail.pop("once", False):
            raise psycopg.InterfaceError("the connection is closed")
        return real(ranges, n_scans)

    monkeypatch.setattr(service, "normalise_ranges", closed_under_us)
    r = c.put(f"/api/annotations/{a['id']}", headers=h["ann"], json={"version": 1, "ranges": [R(1, 20)]})
    assert r.status_code == 503, r.text
    r = c.put(f"/api/annotations/{a['id']}", headers=h["ann"], json={"version": 1, "ranges": [R(1, 30)]})
    assert r.status_code == 200, r.text
    assert r.json()["version"] == 2 and r.json()["ranges"] == [R(1, 30)]

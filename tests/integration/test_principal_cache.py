"""The principal cache of the annotation hot path (backend/api/auth/principals.py): a
revoked token, an ended session, a changed role are refused at once by the process that
made the change, and by any other process once the cache's TTL has passed."""

from __future__ import annotations

import time

from server_fixtures import *
from server_fixtures import add_dataset_row, add_user, bearer, make_client

from backend.api.principals import MISS, Principal, PrincipalCache

RANGES = [{"first": 1, "last": 10, "label": "valid", "comment": ""}]


def _annotation(c, token: str) -> tuple[str, int]:
    _ds, (traj,) = add_dataset_row(c.app.state.settings)
    r = c.post("/api/datasets/campus-mini/annotations", headers=bearer(token), json={"trajectory_id": traj})
    assert r.status_code == 201, r.text
    return f"/api/annotations/{r.json()['id']}", r.json()["version"]


def _put(c, url: str, version: int, headers: dict):
    return c.put(url, headers=headers, json={"version": version, "ranges": RANGES})


def test_revoked_token_is_refused_at_once_in_the_same_process(client, tokens):
    url, v = _annotation(client, tokens["supervisor"])
    h = bearer(tokens["supervisor"])
    new = client.post("/api/auth/tokens", headers=h, json={"name": "laptop"}).json()
    assert _put(client, url, v, bearer(new["token"])).status_code == 200  # now cached
    assert client.delete(f"/api/auth/tokens/{new['id']}", headers=h).status_code == 204
    r = _put(client, url, v + 1, bearer(new["token"]))
    assert r.status_code == 401 and r.json()["code"] == "unauthenticated"
    assert _put(client, url, v + 1, h).status_code == 200  # the other token still works


def test_role_change_counts_at_once_in_the_same_process(client, tokens, server_settings):
    url, v = _annotation(client, tokens["supervisor"])
    h = bearer(tokens["supervisor"])
    assert _put(client, url, v, h).status_code == 200
    r = client.patch("/api/admin/users/supervisor1", headers=bearer(tokens["admin"]), json={"role": "viewer"})
    assert r.status_code == 200, r.text
    assert _put(client, url, v + 1, h).status_code == 403


def test_ended_session_is_refused_at_once_and_csrf_still_checked(client, tokens, server_settings):
    add_user(server_settings, "ann", "supervisor", "correct horse battery")
    r = client.post("/api/auth/login", json={"username": "ann", "password": "correct horse battery"})
    csrf = r.json()["csrf_token"]
    url, v = _annotation(client, client.post("/api/auth/tokens", headers={"X-CSRF-Token": csrf},
                                             json={"name": "t"}).json()["token"])
    assert _put(client, url, v, {}).status_code == 403  # the cookie alone: no CSRF header
    assert _put(client, url, v, {"X-CSRF-Token": "wrong"}).status_code == 403
    assert _put(client, url, v, {"X-CSRF-Token": csrf}).status_code == 200  # cached now
    assert client.post("/api/auth/logout", headers={"X-CSRF-Token": csrf}).status_code == 204
    client.cookies.set("refpath_session", r.cookies["refpath_session"])  # the browser kept it
    assert _put(client, url, v + 1, {"X-CSRF-Token": csrf}).status_code == 401


def test_revocation_in_another_process_counts_within_the_ttl(server_settings, fast_password_hashing):
    ttl = 2.0
    settings = server_settings.model_copy(update={"auth_cache_s": ttl})
    with make_client(settings) as a, make_client(settings) as b:  # two API processes, one database
        token = add_user(settings, "sup", "supervisor")
        url, v = _annotation(a, token)
        tid = b.get("/api/auth/tokens", headers=bearer(token)).json()[0]["id"]
        before_cached = time.monotonic()
        assert _put(a, url, v, bearer(token)).status_code == 200  # a has it cached now
        assert b.delete(f"/api/auth/tokens/{tid}", headers=bearer(token)).status_code == 204
        assert _put(b, url, v + 1, bearer(token)).status_code == 401  # at once where it was revoked
        r = _put(a, url, v + 1, bearer(token))
        if time.monotonic() - before_cached < ttl:  # (a machine slower than the TTL skips this)
            assert r.status_code == 200  # a still trusts its cached lookup: the documented window
            v += 1
        time.sleep(ttl + 0.1)
        assert _put(a, url, v + 1, bearer(token)).status_code == 401


def test_cache_keeps_entries_for_the_ttl_and_drops_stale_lookups():
    p = Principal(1, "u", "supervisor", "token")
    cache = PrincipalCache(ttl_s=0.2)
    g = cache.generation
    cache.put("k", p, g)
    assert cache.get("k") is p
    cache.clear()  # a revoke while a lookup was running: that lookup's answer is dropped
    cache.put("k", p, g)
    assert cache.get("k") is MISS
    cache.put("k", p, cache.generation)
    time.sleep(0.25)
    assert cache.get("k") is MISS
    off = PrincipalCache(ttl_s=0)
    off.put("k", p, off.generation)
    assert off.get("k") is MISS

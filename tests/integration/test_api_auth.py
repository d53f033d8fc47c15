"""Accounts over HTTP: health is public, everything else needs a session or a token;
cookies are HttpOnly/SameSite and need the CSRF header to change state; tokens are
shown once and stored hashed; failed logins are rate limited; roles gate admin."""

from __future__ import annotations

import hashlib

import sqlalchemy as sa
from server_fixtures import *
from server_fixtures import add_user, bearer

from backend.db import create_engine
from backend.db.models import ApiToken


def test_health_is_public_and_reports_parts(client):
    r = client.get("/api/health")
    assert r.status_code == 200
    h = r.json()
    assert h["database"]["ok"] and h["database"]["up_to_date"]
    assert h["store"]["ok"] and h["store"]["n_datasets"] == 0
    assert h["scheduler"]["ok"] is False and h["status"] == "degraded"  # no executor in this app


def test_everything_else_needs_credentials(client):
    for path in ("/api/datasets", "/api/auth/me", "/api/auth/tokens", "/api/admin/users"):
        r = client.get(path)
        assert r.status_code == 401, path
        assert r.json()["code"] == "unauthenticated"
    assert client.get("/api/datasets", headers=bearer("rp_not-a-token")).status_code == 401


def test_login_cookie_and_csrf(client, server_settings):
    add_user(server_settings, "ann", "supervisor", "correct horse battery")
    r = client.post("/api/auth/login", json={"username": "ann", "password": "correct horse battery"})
    assert r.status_code == 200, r.text
    cookie = r.headers["set-cookie"]
    assert "refpath_session=" in cookie and "HttpOnly" in cookie and "SameSite=lax" in cookie
    csrf = r.json()["csrf_token"]
    me = client.get("/api/auth/me").json()
    assert me["user"]["username"] == "ann" and me["auth"] == "session" and me["csrf_token"] == csrf

    # state-changing request with the cookie but without the CSRF header: refused
    r = client.post("/api/auth/tokens", json={"name": "x"})
    assert r.status_code == 403 and r.json()["code"] == "csrf"
    r = client.post("/api/auth/tokens", json={"name": "x"}, headers={"X-CSRF-Token": "wrong"})
    assert r.status_code == 403
    r = client.post("/api/auth/tokens", json={"name": "x"}, headers={"X-CSRF-Token": csrf})
    assert r.status_code == 201

    assert client.post("/api/auth/logout", headers={"X-CSRF-Token": csrf}).status_code == 204
    assert client.get("/api/auth/me").status_code == 401


def test_wrong_password_and_rate_limit(client, server_settings):
    add_user(server_settings, "bob", "viewer", "right password")
    for _ in range(5):
        r = client.post("/api/auth/login", json={"username": "bob", "password": "wrong password"})
        assert r.status_code == 401
    r = client.post("/api/auth/login", json={"username": "bob", "password": "right password"})
    assert r.status_code == 429 and int(r.headers["retry-after"]) >= 1
    r = client.post("/api/auth/login", json={"username": "nobody", "password": "whatever123"})
    assert r.status_code == 429  # the client address is blocked too


def test_token_shown_once_stored_hashed_and_revocable(client, server_settings, tokens):
    h = bearer(tokens["submitter"])
    r = client.post("/api/auth/tokens", json={"name": "laptop"}, headers=h)
    assert r.status_code == 201
    new = r.json()
    secret = new["token"]
    assert secret.startswith("rp_") and secret.startswith(new["prefix"])
    listed = client.get("/api/auth/tokens", headers=h).json()
    assert {t["name"] for t in listed} == {"test", "laptop"}
    assert all("token" not in t for t in listed)

    eng = create_engine(server_settings.effective_database_url)
    with eng.connect() as c:
        hashes = set(c.scalars(sa.select(ApiToken.token_hash)))
    eng.dispose()
    assert hashlib.sha256(secret.encode()).hexdigest() in hashes
    assert secret not in hashes

    assert client.get("/api/auth/me", headers=bearer(secret)).json()["auth"] == "token"
    assert client.delete(f"/api/auth/tokens/{new['id']}", headers=h).status_code == 204
    assert client.get("/api/auth/me", headers=bearer(secret)).status_code == 401


def test_only_admin_manages_users(client, tokens):
    for role in ("supervisor", "submitter", "viewer"):
        assert client.get("/api/admin/users", headers=bearer(tokens[role])).status_code == 403
        assert client.post("/api/admin/users", json={"username": "x", "role": "admin"},
                           headers=bearer(tokens[role])).status_code == 403
    a = bearer(tokens["admin"])
    r = client.post("/api/admin/users", json={"username": "carl", "role": "submitter", "password": "long enough"},
                    headers=a)
    assert r.status_code == 201
    assert client.post("/api/admin/users", json={"username": "carl", "role": "viewer"}, headers=a).status_code == 422
    assert client.post("/api/admin/users", json={"username": "dora", "role": "boss"}, headers=a).status_code == 422
    r = client.patch("/api/admin/users/carl", json={"active": False}, headers=a)
    assert r.status_code == 200 and r.json()["active"] is False
    assert client.post("/api/auth/login", json={"username": "carl", "password": "long enough"}).status_code == 401
    assert {u["username"] for u in client.get("/api/admin/users", headers=a).json()} >= {"admin1", "carl"}

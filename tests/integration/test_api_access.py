"""Access, on SQLite and PostgreSQL: session fixation, CSRF on cookie sessions (every
state-changing route, enumerated from the app), revoked tokens and sessions (every
route), role escalation (every route x role against a declared policy table), IDOR
(iterating ids of another user's submissions, scores, tokens, annotations, jobs,
trajectories, artifacts), and every GET route with a dataset, run, job, score or
artifact parameter searched byte for byte for a hidden dataset's reference and truth."""

from __future__ import annotations

import re
import struct

import numpy as np
import pytest
import sqlalchemy as sa
from server_fixtures import *
from server_fixtures import add_reference_run, add_user, bearer, make_client, write_small_dataset

from backend.db import create_engine
from backend.db.models import Annotation, ApiToken, Job, Score, Submission, TrajectoryRow
from backend.db.models import Session as SessionRow

N = 30
ROLES = ("admin", "supervisor", "submitter", "viewer")
ANY, PUBLIC = set(ROLES), "public"
SUP, SUBM, READER = {"admin", "supervisor"}, {"admin", "submitter"}, {"admin", "supervisor", "viewer"}

# Who may call each route (admin passes every role check). Routes that serve only the
# caller's own rows (tokens, jobs, submissions) are open to every role here and are
# checked by id in test_no_access_to_other_users_rows_by_id. A new route must be added.
POLICY: dict[tuple[str, str], object] = {
    ("GET", "/api/health"): PUBLIC,
    ("POST", "/api/auth/login"): PUBLIC,
    ("GET", "/api/admin/users"): {"admin"},
    ("POST", "/api/admin/users"): {"admin"},
    ("PATCH", "/api/admin/users/{username}"): {"admin"},
    ("POST", "/api/auth/logout"): ANY,
    ("GET", "/api/auth/me"): ANY,
    ("GET", "/api/auth/tokens"): ANY,
    ("POST", "/api/auth/tokens"): ANY,  # for the caller only: there is no user field
    ("DELETE", "/api/auth/tokens/{token_id}"): ANY,
    ("GET", "/api/datasets"): ANY,
    ("POST", "/api/datasets/sync"): {"admin"},
    ("GET", "/api/datasets/{name}"): ANY,
    ("PATCH", "/api/datasets/{name}"): {"admin"},
    ("GET", "/api/datasets/{name}/trajectories"): ANY,
    ("GET", "/api/datasets/{name}/map.bin"): ANY,
    ("GET", "/api/datasets/{name}/{stream}.bin"): ANY,
    ("GET", "/api/datasets/{name}/scans/{number}.bin"): ANY,
    ("GET", "/api/trajectories/{traj_id}"): ANY,
    ("GET", "/api/trajectories/{traj_id}/poses.bin"): ANY,
    ("GET", "/api/trajectories/{traj_id}/arrays"): ANY,
    ("GET", "/api/datasets/{name}/artifacts"): ANY,
    ("GET", "/api/datasets/{name}/artifacts/{kind}/{run_id}/{array}.bin"): ANY,
    ("GET", "/api/trajectories/{traj_id}/arrays/{array}.bin"): ANY,
    ("GET", "/api/jobs/kinds"): ANY,
    ("GET", "/api/jobs"): ANY,
    ("POST", "/api/jobs"): SUP,
    ("GET", "/api/jobs/{job_id}"): ANY,
    ("POST", "/api/jobs/{job_id}/cancel"): ANY,
    ("POST", "/api/jobs/{job_id}/retry"): SUP,
    ("GET", "/api/jobs/{job_id}/events"): ANY,
    ("GET", "/api/jobs/{job_id}/files/{file_name}"): ANY,
    ("GET", "/api/datasets/{name}/annotations"): READER,
    ("POST", "/api/datasets/{name}/annotations"): SUP,
    ("GET", "/api/annotations/{annotation_id}"): READER,
    ("PUT", "/api/annotations/{annotation_id}"): SUP,
    ("POST", "/api/annotations/{annotation_id}/submit"): SUP,
    ("POST", "/api/annotations/{annotation_id}/approve"): SUP,
    ("POST", "/api/annotations/{annotation_id}/reject"): SUP,
    ("POST", "/api/annotations/{annotation_id}/reopen"): SUP,
    ("POST", "/api/annotations/{annotation_id}/undo"): SUP,
    ("POST", "/api/annotations/{annotation_id}/redo"): SUP,
    ("GET", "/api/annotations/{annotation_id}/history"): READER,
    ("GET", "/api/datasets/{name}/annotations/stream"): READER,
    ("GET", "/api/datasets/{name}/consensus"): READER,
    # Supervisors release the consensus of approved annotations (the quorum guards it);
    # only admins may release explicitly given ranges (test_only_admins_release_given_ranges).
    ("POST", "/api/datasets/{name}/masks"): SUP,
    ("GET", "/api/datasets/{name}/masks"): ANY,
    ("GET", "/api/datasets/{name}/masks/current"): ANY,
    ("POST", "/api/datasets/{name}/submissions"): SUBM,
    ("GET", "/api/submissions"): ANY,
    ("GET", "/api/submissions/{submission_id}"): ANY,
    ("GET", "/api/scores/{score_id}"): ANY,
    ("GET", "/api/scores/{score_id}/errors.bin"): ANY,
    ("GET", "/api/datasets/{name}/leaderboard"): ANY,
    ("POST", "/api/datasets/{name}/rescore"): SUP,
    ("PUT", "/api/datasets/{name}/start-pose"): {"admin"},
    # 3D viewers: any role, for trajectories it may see; each viewer for its opener only
    ("GET", "/api/viewers"): ANY,
    ("POST", "/api/viewers"): ANY,
    ("DELETE", "/api/viewers/{viewer_id}"): ANY,
    ("GET", "/viewer3d/{viewer_id}"): ANY,
    ("GET", "/viewer3d/{viewer_id}/{path:path}"): ANY,
}
STATE_CHANGING = {"POST", "PUT", "PATCH", "DELETE"}
PASSWORD = "a long password"


NOT_API = re.compile(r"^/(openapi\.json|docs|redoc)")


def api_routes(app) -> list[tuple[str, str]]:
    """(method, path) of every HTTP route of the app but the API docs, as the router has them."""
    try:
        from fastapi.routing import iter_route_contexts  # FastAPI >= 0.168 nests included routers

        routes = [(rc.methods or set(), rc.path) for rc in iter_route_contexts(app.routes)]
    except ImportError:
        routes = [(getattr(r, "methods", None) or set(), r.path) for r in app.routes]
    return sorted((m, p) for ms, p in routes if not NOT_API.match(p) for m in ms if m != "HEAD")


def _rows(settings, model, *where) -> list[tuple]:
    """ORM rows as 1-tuples (detached, attributes loaded)."""
    from sqlalchemy.orm import Session

    eng = create_engine(settings.effective_database_url)
    try:
        with Session(eng) as db:
            return [(x,) for x in db.scalars(sa.select(model).where(*where)).all()]
    finally:
        eng.dispose()


def _run_pending_jobs(settings):
    """The score jobs, run in this process (the leak test needs their results)."""
    from backend.jobs.runner import run_job

    for job in [r[0].id for r in _rows(settings, Job, Job.status == "queued")]:
        assert run_job(job, settings.effective_database_url, str(settings.data_dir)) in ("succeeded", "failed")


@pytest.fixture
def short_streams(monkeypatch):
    """Server-sent event streams end quickly, so every GET can be read to its end."""
    import importlib

    try:
        monkeypatch.setattr(importlib.import_module("backend.api.supervision.stream"), "MAX_STREAM_S", 0.3)
    except ModuleNotFoundError:
        pass


@pytest.fixture
def site(server_settings, fast_password_hashing, short_streams):
    """Dataset 'loop' with truth, a reference run and a released mask; two users of each
    role but admin; each submitter's scored submission, a supervisor's annotation and job."""
    s = server_settings
    ds = write_small_dataset(s, "loop", N)
    ref_id, ref = add_reference_run(s, "loop")
    tok = {}
    for name, role in (("admin1", "admin"), ("sup1", "supervisor"), ("sup2", "supervisor"),
                       ("sub1", "submitter"), ("sub2", "submitter"), ("viewer1", "viewer"), ("viewer2", "viewer")):
        tok[name] = add_user(s, name, role, PASSWORD)
    tok.update(admin=tok["admin1"], supervisor=tok["sup1"], submitter=tok["sub1"], viewer=tok["viewer1"])
    with make_client(s) as c:
        a = bearer(tok["admin"])
        assert c.post("/api/datasets/loop/masks", headers=a, json={"trajectory_id": ref_id,
                                                                   "ranges": [[1, N]]}).status_code == 201
        # sub1's estimate starts exactly at the origin: with the start alignment, the
        # alignment's translation is then the reference's first position itself.
        est = ds.truth.poses.copy()
        est[:, :2] -= est[0, :2]
        est[:, 5] -= est[0, 5]
        est[:, 0] += np.linspace(0, 1.5, N)
        est[:, 1] += np.linspace(0, 0.7, N)  # (the truth's y starts at 0: without this est's y would be it)
        sub_ids = {}
        for who, poses in (("sub1", est), ("sub2", est * [1, 1.01, 1, 1, 1, 1])):
            lines = "".join(f"{t:.6f} {p[0]:.9f} {p[1]:.9f} 0 0 0 {np.sin(p[5] / 2):.12f} {np.cos(p[5] / 2):.12f}\n"
                            for t, p in zip(ds.truth.timestamps, poses, strict=True))
            r = c.post("/api/datasets/loop/submissions", params={"method": f"m-{who}", "filename": "run.tum"},
                       headers={**bearer(tok[who]), "Content-Type": "application/octet-stream"},
                       content=lines.encode())
            assert r.status_code == 201, r.text
            sub_ids[who] = r.json()["id"]
        ann = c.post("/api/datasets/loop/annotations", headers=bearer(tok["sup1"]),
                     json={"trajectory_id": ref_id, "ranges": [{"first": 1, "last": 5, "label": "invalid"}]})
        assert ann.status_code == 201, ann.text
        job = c.post("/api/jobs", headers=bearer(tok["sup1"]), json={"kind": "selftest", "parameters": {}})
        assert job.status_code == 201, job.text
        _run_pending_jobs(s)
        for sid in sub_ids.values():
            assert c.get(f"/api/submissions/{sid}", headers=a).json()["status"] == "scored"
        yield {"c": c, "settings": s, "tok": tok, "ref_id": ref_id, "ref": ref, "truth": ds.truth,
               "subs": sub_ids, "annotation": ann.json(), "job": job.json()}


def _login(c, user) -> str:
    r = c.post("/api/auth/login", json={"username": user, "password": PASSWORD})
    assert r.status_code == 200, r.text
    return r.json()["csrf_token"]


def _fill(path: str, w: dict) -> str:
    """A concrete URL for a route, with ids of rows that exist."""
    values = {"username": "sub2", "token_id": w["spare_token"], "name": "loop", "stream": "truth", "number": "1",
              "traj_id": w["ref_id"], "kind": "reference", "run_id": "mcl-test", "array": "poses",
              "job_id": w["job"]["id"], "file_name": "report.md", "annotation_id": w["annotation"]["id"],
              "submission_id": w["subs"]["sub1"], "score_id": w["score_id"], "viewer_id": "v-none",
              "path": "index.html"}
    return re.sub(r"\{(\w+)(?::\w+)?\}", lambda m: str(values[m.group(1)]), path)


def _call(c, method, url, headers=None):
    body = {} if method in STATE_CHANGING else None
    if url.endswith("/submissions") and method == "POST":
        return c.request(method, url, params={"method": "m"}, content=b"0 0 0 0 0 0 0 1\n",
                         headers={**(headers or {}), "Content-Type": "application/octet-stream"})
    return c.request(method, url, json=body, headers=headers or {})


def _spare_token(w) -> int:
    return w["c"].post("/api/auth/tokens", headers=bearer(w["tok"]["viewer2"]), json={"name": "spare"}).json()["id"]


def _score_id(w) -> int:
    return _rows(w["settings"], Score, Score.submission_id == w["subs"]["sub1"])[0][0].id


# --- the route table -------------------------------------------------------------------

def test_policy_covers_every_route(site):
    routes = set(api_routes(site["c"].app))
    assert len(routes) >= 50
    assert routes == set(POLICY), (f"routes without a policy: {sorted(routes - set(POLICY))}; "
                                   f"policy without a route: {sorted(set(POLICY) - routes)}")


def test_every_route_x_role_against_the_policy(site):
    """Role escalation: a role outside a route's policy gets 403 (anonymous 401) on every
    route; a role inside it is never refused for its role."""
    w = {**site, "spare_token": _spare_token(site), "score_id": _score_id(site)}
    c, tok = w["c"], w["tok"]
    tried = 0
    for method, path in api_routes(c.app):
        allowed = POLICY[(method, path)]
        url = _fill(path, w)
        if allowed != PUBLIC:
            r = _call(c, method, url)
            assert r.status_code == 401, (method, path, r.status_code, r.text)
            tried += 1
        for role in ROLES:
            r = _call(c, method, url, bearer(tok[role]))
            tried += 1
            assert r.status_code < 500, (method, path, role, r.status_code, r.text)
            if allowed == PUBLIC or role in allowed:
                assert r.status_code not in (401, 403) or r.json().get("code") not in ("forbidden", "unauthenticated"), \
                    (method, path, role, r.status_code, r.text)
            else:
                assert r.status_code == 403 and r.json()["code"] == "forbidden", (method, path, role, r.status_code)
    assert tried >= 250
    print(f"FIGURES routes x roles: {len(api_routes(c.app))} routes, {tried} requests")


def test_no_role_escalation_through_bodies(site):
    """What the route table cannot show: a non-admin cannot make itself admin, make
    users, make tokens for others, release given ranges, or hide a dataset."""
    c, tok = site["c"], site["tok"]
    for role in ("supervisor", "submitter", "viewer"):
        h = bearer(tok[role])
        me = c.get("/api/auth/me", headers=h).json()["user"]["username"]
        assert c.patch(f"/api/admin/users/{me}", headers=h, json={"role": "admin"}).status_code == 403
        assert c.post("/api/admin/users", headers=h, json={"username": f"x{role}", "role": "admin",
                                                           "password": PASSWORD}).status_code == 403
        r = c.post("/api/auth/tokens", headers=h, json={"name": "mine", "user": "admin1", "user_id": 1})
        assert r.status_code == 201
        assert c.get("/api/auth/me", headers=bearer(r.json()["token"])).json()["user"]["username"] == me
        assert c.post("/api/datasets/loop/masks", headers=h,
                      json={"trajectory_id": site["ref_id"], "ranges": [[1, 3]]}).status_code == 403
        assert c.patch("/api/datasets/loop", headers=h, json={"hidden": False}).status_code == 403
        assert c.get("/api/auth/me", headers=h).json()["user"]["role"] == role


def test_only_admins_release_given_ranges(site):
    c, tok = site["c"], site["tok"]
    body = {"trajectory_id": site["ref_id"], "ranges": [[1, 10]]}
    assert c.post("/api/datasets/loop/masks", headers=bearer(tok["sup1"]), json=body).status_code == 403
    assert c.post("/api/datasets/loop/masks", headers=bearer(tok["admin"]), json=body).status_code == 201


# --- sessions: fixation, CSRF, cookies, revocation ---------------------------------------------

def _cookie(value: str) -> dict:
    return {"Cookie": f"refpath_session={value}"}


def _session_of(r) -> str:
    m = re.search(r"refpath_session=([^;]*)", r.headers.get("set-cookie", ""))
    assert m, r.headers
    return m.group(1)


def test_session_fixation(site):
    """Cookies are sent by hand (the test client's jar cleared), as a browser would."""
    import hashlib

    c, s = site["c"], site["settings"]
    body = {"username": "viewer1", "password": PASSWORD}
    # a cookie value the attacker chose is never a session, and the login replaces it
    assert c.get("/api/auth/me", headers=_cookie("attacker-chosen-value")).status_code == 401
    r = c.post("/api/auth/login", json=body, headers=_cookie("attacker-chosen-value"))
    c.cookies.clear()
    assert r.status_code == 200 and _session_of(r) != "attacker-chosen-value"
    # the attacker's own valid session planted in the victim's browser ends at the login
    planted = _session_of(c.post("/api/auth/login", json={"username": "sub2", "password": PASSWORD}))
    c.cookies.clear()
    assert c.get("/api/auth/me", headers=_cookie(planted)).json()["user"]["username"] == "sub2"
    r = c.post("/api/auth/login", json=body, headers=_cookie(planted))
    c.cookies.clear()
    fresh = _session_of(r)
    assert fresh != planted
    assert c.get("/api/auth/me", headers=_cookie(fresh)).json()["user"]["username"] == "viewer1"
    assert c.get("/api/auth/me", headers=_cookie(planted)).status_code == 401  # revoked server-side
    # each login a new secret and a new CSRF token
    r1 = c.post("/api/auth/login", json=body)
    c.cookies.clear()
    r2 = c.post("/api/auth/login", json=body)
    c.cookies.clear()
    assert len({fresh, _session_of(r1), _session_of(r2)}) == 3
    assert r1.json()["csrf_token"] != r2.json()["csrf_token"]
    # logout revokes server-side: the old cookie replayed fails
    old, csrf = _session_of(r2), r2.json()["csrf_token"]
    r = c.post("/api/auth/logout", headers={**_cookie(old), "X-CSRF-Token": csrf})
    assert r.status_code == 204 and "Max-Age=0" in r.headers["set-cookie"]
    c.cookies.clear()
    assert c.get("/api/auth/me", headers=_cookie(old)).status_code == 401
    row = _rows(s, SessionRow, SessionRow.token_hash == hashlib.sha256(old.encode()).hexdigest())[0][0]
    assert row.revoked_at is not None


def test_password_change_ends_every_session_of_the_user(site):
    """Whoever had the old password (and a session from it) is out; the API tokens stay."""
    c, tok = site["c"], site["tok"]
    body = {"username": "viewer2", "password": PASSWORD}
    cookies = []
    for _ in range(2):
        cookies.append(_session_of(c.post("/api/auth/login", json=body)))
        c.cookies.clear()
    other = _session_of(c.post("/api/auth/login", json={"username": "viewer1", "password": PASSWORD}))
    c.cookies.clear()
    r = c.patch("/api/admin/users/viewer2", headers=bearer(tok["admin"]), json={"password": "a new long password"})
    assert r.status_code == 200, r.text
    for cookie in cookies:
        assert c.get("/api/auth/me", headers=_cookie(cookie)).status_code == 401
    assert c.get("/api/auth/me", headers=_cookie(other)).status_code == 200  # other users untouched
    assert c.get("/api/auth/me", headers=bearer(tok["viewer2"])).status_code == 200
    assert c.post("/api/auth/login", json=body).status_code == 401
    c.cookies.clear()
    assert c.post("/api/auth/login", json={**body, "password": "a new long password"}).status_code == 200
    c.cookies.clear()


def test_csrf_on_every_state_changing_route(site):
    """Cookie-authenticated (as admin, so only CSRF can refuse): no header, a wrong one
    and another session's token are all refused with 403 csrf, on every route."""
    w = {**site, "spare_token": _spare_token(site), "score_id": _score_id(site)}
    c = w["c"]
    from fastapi.testclient import TestClient

    with TestClient(c.app) as other:
        other_csrf = _login(other, "sup1")
    csrf = _login(c, "admin1")
    changing = [(m, p) for m, p in api_routes(c.app) if m in STATE_CHANGING and POLICY[(m, p)] != PUBLIC]
    assert len(changing) >= 20
    for method, path in changing:
        url = _fill(path, w)
        for bad in (None, "wrong", other_csrf, csrf + "x", ""):
            r = _call(c, method, url, {} if bad is None else {"X-CSRF-Token": bad})
            assert r.status_code == 403 and r.json()["code"] == "csrf", (method, path, bad, r.status_code)
    print(f"FIGURES csrf: {len(changing)} state-changing routes x 5 bad tokens")
    # and the right token passes (a harmless one)
    assert c.post("/api/auth/tokens", json={"name": "x"}, headers={"X-CSRF-Token": csrf}).status_code == 201
    # login itself cannot be forged from a foreign page: a form can only post text/plain
    r = c.post("/api/auth/login", content=f'{{"username": "sub1", "password": "{PASSWORD}"}}',
               headers={"Content-Type": "text/plain"})
    assert r.status_code == 422


def test_cookie_flags(site, server_settings):
    c = site["c"]
    c.post("/api/auth/login", json={"username": "sub1", "password": PASSWORD})
    r = c.post("/api/auth/login", json={"username": "sub1", "password": PASSWORD})
    cookie = r.headers["set-cookie"]
    assert "HttpOnly" in cookie and "SameSite=lax" in cookie and "Path=/" in cookie and "Secure" not in cookie
    with make_client(server_settings, cookie_secure=True) as sc:
        r = sc.post("/api/auth/login", json={"username": "sub1", "password": PASSWORD})
        cookie = r.headers["set-cookie"]
        assert "Secure" in cookie and "HttpOnly" in cookie
        # (a Secure cookie is not sent over http by the client: sent by hand)
        out = sc.post("/api/auth/logout", headers={**_cookie(_session_of(r)), "X-CSRF-Token": r.json()["csrf_token"]})
        assert out.status_code == 204
        assert "Secure" in out.headers["set-cookie"] and "Max-Age=0" in out.headers["set-cookie"]
    from fastapi.testclient import TestClient

    with TestClient(site["c"].app, base_url="https://testserver") as sc:  # served over https itself
        r = sc.post("/api/auth/login", json={"username": "sub1", "password": PASSWORD})
        assert "Secure" in r.headers["set-cookie"]
    from backend.settings import Settings

    secure = Settings(data_dir=server_settings.data_dir, database_url=server_settings.database_url,
                      cookie_secure=True)
    with make_client(secure) as sc:
        assert "Secure" in sc.post("/api/auth/login", json={"username": "sub1", "password": PASSWORD}
                                   ).headers["set-cookie"]


def test_revoked_token_and_session_fail_on_every_route(site):
    w = {**site, "spare_token": _spare_token(site), "score_id": _score_id(site)}
    c, s = w["c"], w["settings"]
    r = c.post("/api/auth/tokens", headers=bearer(w["tok"]["admin"]), json={"name": "doomed"})
    doomed, doomed_id = r.json()["token"], r.json()["id"]
    assert c.get("/api/auth/me", headers=bearer(doomed)).status_code == 200
    assert c.delete(f"/api/auth/tokens/{doomed_id}", headers=bearer(w["tok"]["admin"])).status_code == 204
    from fastapi.testclient import TestClient

    with TestClient(c.app) as old:
        csrf = _login(old, "admin1")
        cookie = old.cookies.get("refpath_session")
        assert old.post("/api/auth/logout", headers={"X-CSRF-Token": csrf}).status_code == 204
        old.cookies.set("refpath_session", cookie)
        n = 0
        for method, path in api_routes(c.app):
            if POLICY[(method, path)] == PUBLIC:
                continue
            url = _fill(path, w)
            r = _call(c, method, url, bearer(doomed))
            assert r.status_code == 401 and r.json()["code"] == "unauthenticated", (method, path, r.status_code)
            r = _call(old, method, url, {"X-CSRF-Token": csrf})
            assert r.status_code == 401, (method, path, r.status_code)
            n += 1
    assert n >= 50
    print(f"FIGURES revoked: {n} routes x (revoked token, logged-out cookie)")
    # a deactivated user's tokens stop too
    tok = w["tok"]["viewer2"]
    assert c.patch("/api/admin/users/viewer2", headers=bearer(w["tok"]["admin"]), json={"active": False}
                   ).status_code == 200
    assert c.get("/api/auth/me", headers=bearer(tok)).status_code == 401
    assert _rows(s, ApiToken, ApiToken.id == doomed_id)[0][0].revoked_at is not None


# --- IDOR ----------------------------------------------------------------------------------------

def test_no_access_to_other_users_rows_by_id(site):
    c, s, tok = site["c"], site["settings"], site["tok"]
    h2 = bearer(tok["sub2"])
    own_sub = site["subs"]["sub2"]
    max_id = 20
    # submissions and their scores
    for i in range(1, max_id):
        r = c.get(f"/api/submissions/{i}", headers=h2)
        assert r.status_code == (200 if i == own_sub else 404), (i, r.status_code)
    assert [x["id"] for x in c.get("/api/submissions", headers=h2).json()] == [own_sub]
    own_scores = {row[0].id for row in _rows(s, Score, Score.submission_id == own_sub)}
    for i in range(1, max_id):
        for suffix in ("", "/errors.bin"):
            r = c.get(f"/api/scores/{i}{suffix}", headers=h2)
            assert r.status_code == (200 if i in own_scores else 404), (i, suffix, r.status_code)
    # trajectories: another submitter's poses and arrays
    own_traj = c.get(f"/api/submissions/{own_sub}", headers=h2).json()["trajectory_id"]
    others = [row[0].id for row in _rows(s, TrajectoryRow, TrajectoryRow.kind == "submission")
              if row[0].id != own_traj]
    assert others
    for t in others:
        for suffix in ("", "/poses.bin", "/arrays", "/arrays/upload.bin", "/arrays/poses.bin"):
            assert c.get(f"/api/trajectories/{t}{suffix}", headers=h2).status_code == 404, (t, suffix)
    # artifacts of other users' submissions and scores
    listed = c.get("/api/datasets/loop/artifacts", headers=h2).json()
    assert all(a["kind"] != "scores" for a in listed)
    assert [a["run_id"] for a in listed if a["kind"] == "submission"] == [f"sub-{own_sub}"]
    other_sub = site["subs"]["sub1"]
    other_score = _score_id(site)
    for kind, run, arr in (("submission", f"sub-{other_sub}", "poses"), ("submission", f"sub-{other_sub}", "upload"),
                           ("scores", f"score-{other_score}", "e_pos"),
                           ("scores", f"score-{other_score}", "alignment_matrix")):
        r = c.get(f"/api/datasets/loop/artifacts/{kind}/{run}/{arr}.bin", headers=h2)
        assert r.status_code == 404, (kind, run, arr, r.status_code)
    # tokens: sub2 can neither list nor revoke anyone else's
    all_tokens = [row[0] for row in _rows(s, ApiToken)]
    mine = {t["id"] for t in c.get("/api/auth/tokens", headers=h2).json()}
    assert mine == {t.id for t in all_tokens if t.user_id == c.get("/api/auth/me", headers=h2).json()["user"]["id"]}
    for t in all_tokens:
        if t.id not in mine:
            assert c.delete(f"/api/auth/tokens/{t.id}", headers=h2).status_code == 404
    assert all(c.get("/api/auth/me", headers=bearer(tok[u])).status_code == 200 for u in ("sub1", "sup1", "admin1"))
    # jobs of others: not seen, not cancelled, not retried
    jobs_all = [row[0] for row in _rows(s, Job)]
    own_user = c.get("/api/auth/me", headers=h2).json()["user"]["id"]
    for j in jobs_all:
        expect = 200 if j.user_id == own_user else 404
        assert c.get(f"/api/jobs/{j.id}", headers=h2).status_code == expect
        assert c.get(f"/api/jobs/{j.id}/events", headers=h2).status_code == expect
        if j.user_id != own_user:
            assert c.post(f"/api/jobs/{j.id}/cancel", headers=h2).status_code == 404
        assert c.post(f"/api/jobs/{j.id}/retry", headers=h2).status_code == 403
    assert {j["id"] for j in c.get("/api/jobs", headers=h2).json()} == {j.id for j in jobs_all
                                                                       if j.user_id == own_user}
    # annotations: a second supervisor cannot change the author's; submitters cannot read them
    ann = site["annotation"]
    hs2 = bearer(tok["sup2"])
    for a in _rows(s, Annotation):
        aid = a[0].id
        for action in ("submit", "reopen", "undo", "redo"):
            r = c.post(f"/api/annotations/{aid}/{action}", headers=hs2, json={"version": a[0].version})
            assert r.status_code in (403, 409), (aid, action, r.status_code)
            assert r.status_code == 403 or action in ("undo", "redo"), (aid, action, r.status_code)
        r = c.put(f"/api/annotations/{aid}", headers=hs2, json={"version": a[0].version, "ranges": []})
        assert r.status_code == 403
        for role in ("submitter",):
            assert c.get(f"/api/annotations/{aid}", headers=bearer(tok[role])).status_code == 403
            assert c.get(f"/api/annotations/{aid}/history", headers=bearer(tok[role])).status_code == 403
    after = c.get(f"/api/annotations/{ann['id']}", headers=bearer(tok["sup1"])).json()
    assert after["version"] == ann["version"] and after["ranges"] == ann["ranges"]


# --- a hidden dataset's reference and truth ------------------------------------------------------

def _needles(arrays) -> tuple[list[bytes], list[bytes]]:
    """Every way the API formats a number, for each secret coordinate: JSON repr and fixed
    decimals as text, little-endian float64 and float32 as bytes."""
    text, binary = set(), set()
    for a in arrays:
        for v in np.asarray(a, dtype=np.float64).ravel():
            if abs(v) < 0.5 or len(repr(float(v))) < 7:
                continue  # too short to mean anything (and would match unrelated numbers)
            text.update({repr(float(v)).encode(), f"{v:.6f}".encode(), f"{v:.4f}".encode()})
            binary.update({struct.pack("<d", v), struct.pack("<f", v)})
    return sorted(text), sorted(binary)


def _leaks(body: bytes, text: list[bytes], binary: list[bytes]) -> list[bytes]:
    """Text needles count only where a number starts: "34.658621" (a timestamp's seconds)
    is not a leak of 4.6586; a longer or rounded form of the secret still is."""
    return ([n for n in text if n in body and re.search(rb"(?<![0-9.])" + re.escape(n), body)]
            + [n for n in binary if n in body])


def _get_urls(w) -> list[str]:
    """Every GET route with every id/name that exists in the database and the store."""
    c, s = w["c"], w["settings"]
    from backend.store import Store

    store = Store(s.datasets_dir)
    arts = store.list_artifacts("loop", None)
    arrays = sorted({a for art in arts for a in art["arrays"]} | {"poses", "timestamps", "upload"})
    ids = {
        "traj_id": [r[0].id for r in _rows(s, TrajectoryRow)] + [9999],
        "job_id": [r[0].id for r in _rows(s, Job)] + [9999],
        "score_id": [r[0].id for r in _rows(s, Score)] + [9999],
        "submission_id": [r[0].id for r in _rows(s, Submission)] + [9999],
        "annotation_id": [r[0].id for r in _rows(s, Annotation)] + [9999],
        "token_id": [r[0].id for r in _rows(s, ApiToken)],
        "stream": ["truth", "odometry", "odometry_gyro", "reference"],
        "number": ["1", str(N)],
        "name": ["loop"],
        "username": ["sub1"],
        "file_name": ["report.md", "../refpath.db"],
        "array": arrays,
        "viewer_id": ["v-none"],
        "path": ["index.html"],
    }
    urls = []
    for method, path in api_routes(c.app):
        if method != "GET":
            continue
        if "{kind}" in path:
            urls += [path.replace("{name}", "loop").replace("{kind}", a["kind"]).replace("{run_id}", a["run_id"])
                     .replace("{array}", arr) for a in arts for arr in sorted(a["arrays"])]
            continue
        todo = [path]
        for key, values in ids.items():
            pattern = re.compile(r"\{" + key + r"(?::\w+)?\}")
            todo = [pattern.sub(str(v), p) for p in todo for v in values] if pattern.search(path) else todo
        urls += todo
    return urls


QUERY = {"trajectory_id": None, "include_runs": "true", "per_scan": "true", "include_submitted": "true",
         "dtype": "float32"}


@pytest.mark.slow
def test_hidden_dataset_never_shows_reference_or_truth(site):
    c, s, tok = site["c"], site["settings"], site["tok"]
    assert c.patch("/api/datasets/loop", headers=bearer(tok["admin"]), json={"hidden": True}).json()["hidden"]
    # Simulated datasets carry their start pose (a truth pose) in the manifest: put one there.
    from sqlalchemy.orm import Session

    from backend.db.models import DatasetRow

    eng = create_engine(s.effective_database_url)
    with Session(eng) as db:
        row = db.scalar(sa.select(DatasetRow).where(DatasetRow.name == "loop"))
        row.manifest = {**row.manifest, "extra": {"start_pose": [float(v) for v in site["truth"].poses[1]]}}
        db.commit()
    eng.dispose()
    sup_view = c.get("/api/datasets/loop", headers=bearer(tok["supervisor"])).json()
    assert sup_view["manifest"]["extra"]["start_pose"][0] == site["truth"].poses[1, 0]
    # (the reference's scan 1 is the dataset's start pose, where the public odometry starts too)
    text, binary = _needles([site["truth"].poses[:, :2], site["ref"].poses[1:, :2], site["ref"].poses[1:, 5]])
    assert len(text) > 100 and len(binary) > 100
    urls = _get_urls(site)
    q = {**QUERY, "trajectory_id": site["ref_id"]}

    # the search finds what it looks for: a supervisor gets the reference and the truth; an
    # admin the score's alignment matrix (which, before the fix, was in every score's JSON; it
    # moves the submission onto the dataset's start pose, a truth pose, and is checked below)
    sup = bearer(tok["supervisor"])
    assert _leaks(c.get(f"/api/trajectories/{site['ref_id']}/poses.bin", headers=sup).content, text, binary)
    assert _leaks(c.get("/api/datasets/loop/truth.bin", headers=sup).content, text, binary)
    sc = _score_id(site)
    r = c.get(f"/api/datasets/loop/artifacts/scores/score-{sc}/alignment_matrix.bin", headers=bearer(tok["admin"]))
    assert r.status_code == 200 and len(r.content) == 16 * 8

    secret_ids = [r[0].id for r in _rows(s, TrajectoryRow, TrajectoryRow.kind.in_(["reference", "truth"]))]
    assert secret_ids  # the reference (a truth row too where the store sync made one)
    tried = 0
    for who in ("sub1", "sub2", "viewer1"):
        own = c.get("/api/submissions", headers=bearer(tok[who])).json()
        mine = own[0]["trajectory_id"] if own else secret_ids[0]
        for tid in secret_ids:  # a 3D viewer of the reference, or with it drawn as an extra line
            for body in ({"trajectory_id": tid, "first": 1, "last": 3},
                         {"trajectory_id": mine, "first": 1, "last": 3, "extra_trajectory_ids": [tid]}):
                r = c.post("/api/viewers", headers=bearer(tok[who]), json=body)
                assert r.status_code == 404, (who, body, r.status_code, r.text)
        h = bearer(tok[who])
        for url in urls:
            for params in ({}, q):
                r = c.get(url, headers=h, params=params)
                tried += 1
                assert r.status_code < 500, (who, url, r.status_code, r.text[:300])
                found = _leaks(r.content + b"".join(v.encode() for v in r.headers.values()), text, binary)
                assert not found, (who, url, params, r.status_code, found[:3], r.content[:300])
    assert tried > 300
    print(f"FIGURES hidden: {len(urls)} GET URLs x 2 query sets x 3 users = {tried} requests, "
          f"{len(text)} text and {len(binary)} binary needles")
    # the submitter still has the scores of its own submission
    mine = c.get(f"/api/submissions/{site['subs']['sub1']}", headers=bearer(tok["sub1"])).json()
    assert mine["score"]["scores"]["rms_pos"] > 0
    assert mine["score"]["scores"]["alignment"] == {"method": "start-pose", "source": "truth of scan 1"}

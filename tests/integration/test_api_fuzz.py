"""Schemathesis against the app's own OpenAPI spec, every operation, in-process (ASGI).

The app runs on a throwaway SQLite store seeded with one user of each role, a dataset
(with a reference run) and a hidden dataset. Each operation gets valid-looking and
schema-violating requests (Hypothesis, derandomized so CI replays the same cases) as an
admin, as a submitter and without credentials. Checks: never a 5xx, and every 4xx is
the app's JSON error {"detail": message, "code": ...}; a 422 names the field it
rejects (its location and name in the message, and `field`).
"""

from __future__ import annotations

import json
import shutil
from collections import Counter

import pytest
from server_fixtures import *

schemathesis = pytest.importorskip("schemathesis")
from hypothesis import HealthCheck, Phase, given, settings
from schemathesis import GenerationMode

MAX_EXAMPLES = 15  # per operation, auth mode and generation mode (~5,000 requests in all)
AUTH_MODES = ("admin", "submitter", "anonymous")
STATUSES: Counter = Counter()  # (auth mode, status code) of every fuzzing request of this session


@pytest.fixture(scope="module")
def fuzz_app(tmp_path_factory, sqlite_template):
    """(schema, headers per auth mode): the app started once for the whole module."""
    from argon2 import PasswordHasher
    from schemathesis.python import asgi

    from backend.api.app import ApiConfig, create_app
    from backend.api.auth import service
    from backend.settings import Settings

    root = tmp_path_factory.mktemp("fuzz")
    (root / "data").mkdir()
    shutil.copyfile(sqlite_template, root / "refpath.db")
    cfg = Settings(data_dir=root / "data", database_url=f"sqlite:///{root / 'refpath.db'}", secret_key="fuzz")
    # The login operation is fuzzed too: a cheap hash keeps it fast.
    fast = PasswordHasher(time_cost=1, memory_cost=1024, parallelism=1)
    saved = service._hasher, service._DUMMY_HASH
    service._hasher, service._DUMMY_HASH = fast, fast.hash("not a real password")
    write_small_dataset(cfg, "loop", n=20)
    write_small_dataset(cfg, "hidden-loop", n=10, seed=3)
    app = create_app(cfg, ApiConfig(start_executor=False, frontend_dist=None, login_max_failures=10**6,
                                    submission_quota=10**6))
    schema = schemathesis.openapi.from_asgi("/openapi.json", app)  # starts the app's lifespan (migrates, syncs)
    tokens = {role: add_user(cfg, f"{role}1", role, password="correct horse 1") for role in
              ("admin", "supervisor", "submitter", "viewer")}
    traj_id, _ = add_reference_run(cfg, "loop")
    import sqlalchemy as sa

    from backend.db import create_engine, session_scope
    from backend.db.models import DatasetRow

    eng = create_engine(cfg.effective_database_url)
    with session_scope(eng) as s:
        s.execute(sa.update(DatasetRow).where(DatasetRow.name == "hidden-loop").values(hidden=True))
    eng.dispose()
    headers = {"admin": bearer(tokens["admin"]), "submitter": bearer(tokens["submitter"]),
               "anonymous": {}}
    try:
        yield schema, headers, {"name": "loop", "traj_id": traj_id}
    finally:
        asgi.shutdown_lifespans()
        service._hasher, service._DUMMY_HASH = saved
        from backend.db import dispose_engines

        dispose_engines()


def _operations():
    """(method, path) of every operation, read from the spec without starting the app."""
    import tempfile

    from backend.api.app import ApiConfig, create_app
    from backend.settings import Settings

    with tempfile.TemporaryDirectory() as d:
        app = create_app(Settings(data_dir=d, database_url=f"sqlite:///{d}/x.db", secret_key="x"),
                         ApiConfig(start_executor=False, frontend_dist=None))
        spec = app.openapi()
        app.state.engine.dispose()
    return [(m.upper(), p) for p, ops in spec["paths"].items() for m in ops]


OPERATIONS = _operations()


def field_names(spec: dict, method: str, path: str) -> set[str]:
    """Names a message may use for an operation's inputs: its parameters and the properties
    of its JSON body (through $refs, one level of nesting), plus "body"/"file"."""
    op = spec["paths"][path][method.lower()]
    names = {p["name"] for p in op.get("parameters", [])} | {"body", "file"}

    def resolve(s):
        while isinstance(s, dict) and "$ref" in s:
            s = spec["components"]["schemas"][s["$ref"].rsplit("/", 1)[1]]
        return s or {}

    def walk(s, depth=0):
        s = resolve(s)
        for sub in s.get("anyOf", []) + s.get("allOf", []) + s.get("oneOf", []):
            walk(sub, depth)
        if "items" in s:
            walk(s["items"], depth)
        for name, prop in s.get("properties", {}).items():
            names.add(name)
            if depth < 2:
                walk(prop, depth + 1)

    for content in op.get("requestBody", {}).get("content", {}).values():
        walk(content.get("schema", {}))
    return names


def check_response(case, response) -> None:
    """The fuzzing's checks on one response (raises AssertionError naming the request)."""
    where = f"{case.method} {case.formatted_path} query={case.query} -> {response.status_code}"
    assert response.status_code < 500, f"{where}: server error {response.text[:500]}"
    if 400 <= response.status_code < 500:
        try:
            body = response.json()
        except json.JSONDecodeError:
            raise AssertionError(f"{where}: 4xx without a JSON body: {response.text[:200]!r}") from None
        assert isinstance(body, dict) and isinstance(body.get("detail"), str) and body["detail"].strip(), \
            f"{where}: 4xx without a message: {body}"
        assert isinstance(body.get("code"), str), f"{where}: 4xx without a code: {body}"
        if response.status_code == 422:
            # The request-validation handler gives `field` (and its location in the message);
            # the app's own checks name the field in the message.
            field = body.get("field")
            if field == "file":  # an unreadable upload: the message names the uploaded file (and line)
                from pathlib import PurePath

                file_name = PurePath((case.query or {}).get("filename", "trajectory.txt")).name or "upload.txt"
                assert file_name in body["detail"], f"{where}: message does not name the file: {body}"
            elif field:
                assert str(field) in body["detail"], f"{where}: message does not name {field!r}: {body}"
            else:
                names = field_names(case.operation.schema.raw_schema, case.method, case.path)
                assert any(n in body["detail"] for n in names), \
                    f"{where}: 422 that names none of the fields {sorted(names)}: {body}"


@pytest.mark.slow
@pytest.mark.parametrize("auth", AUTH_MODES)
@pytest.mark.parametrize("method,path", OPERATIONS, ids=[f"{m} {p}" for m, p in OPERATIONS])
def test_operation_survives_fuzzing(fuzz_app, method, path, auth):
    schema, headers, known = fuzz_app
    op = schema[path][method]
    revokes = path.startswith("/api/auth/tokens/")
    # An admin may revoke anyone's token: this operation runs under a user of its own, and
    # the shared admin/submitter tokens are made anew afterwards.
    send_headers = _throwaway_headers(schema, auth) if revokes else headers[auth]
    strategy = op.as_strategy(GenerationMode.POSITIVE) | op.as_strategy(GenerationMode.NEGATIVE)
    # Random names and ids mostly find nothing (404); a third of the cases go to the seeded
    # dataset and trajectory, to reach the code behind the lookup.
    seeded = {k: v for k, v in known.items() if "{" + k + "}" in path}
    if seeded:
        strategy = strategy | op.as_strategy(GenerationMode.POSITIVE, path_parameters=seeded)

    @settings(max_examples=MAX_EXAMPLES, derandomize=True, database=None, deadline=None,
              phases=[Phase.explicit, Phase.generate], suppress_health_check=list(HealthCheck))
    @given(case=strategy)
    def run(case):
        response = case.call(headers=send_headers)
        STATUSES[auth, response.status_code] += 1
        check_response(case, response)

    try:
        run()
    finally:
        if revokes:
            for role in ("admin", "submitter"):
                headers[role] = _new_token_headers(schema, f"{role}1")


def _throwaway_headers(schema, auth: str) -> dict:
    if auth == "anonymous":
        return {}
    import secrets

    from backend.api.auth import service
    from backend.db import session_scope

    username = f"tmp-{secrets.token_hex(4)}"
    with session_scope(schema.app.state.engine) as s:
        service.create_user(s, username, auth, None)
    return _new_token_headers(schema, username)


def _new_token_headers(schema, username: str) -> dict:
    from backend.api.auth import service
    from backend.db import session_scope

    with session_scope(schema.app.state.engine) as s:
        _row, secret = service.create_token(s, service.get_user(s, username), "fuzz")
    return bearer(secret)


def test_fuzzing_reached_the_endpoints():
    """The fuzzing above was not all 401s and 404s: authenticated requests got through."""
    if not STATUSES:
        pytest.skip("the fuzzing tests of this module did not run in this session")
    ok = {a: sum(n for (auth, code), n in STATUSES.items() if auth == a and code < 300) for a in AUTH_MODES}
    total = sum(STATUSES.values())
    print(f"fuzzing: {total} requests; statuses {sorted(STATUSES.items())}")
    assert ok["admin"] > 0 and ok["submitter"] > 0, f"no authenticated request succeeded: {STATUSES}"
    assert STATUSES["anonymous", 401] > 0, f"anonymous requests were never refused: {STATUSES}"


# -- the defects the fuzzing found, as plain requests ------------------------------------

@pytest.mark.parametrize("method,url,body,status,field,location", [
    ("GET", "/api/jobs?limit=abc", None, 422, "limit", "query"),
    ("GET", "/api/jobs?limit=-1", None, 422, "limit", "query"),
    ("GET", "/api/jobs?offset=-5", None, 422, "offset", "query"),
    ("GET", "/api/trajectories/99999999999999999999/arrays/x.bin", None, 422, "traj_id", "path"),
    ("GET", "/api/jobs/99999999999999999999/files/log.txt", None, 422, "job_id", "path"),
    ("POST", "/api/viewers", {"trajectory_id": 10**20, "first": 1, "last": 2}, 422, "trajectory_id", "body"),
    ("POST", "/api/jobs", b"{not json", 422, "body", "body"),
    ("POST", "/api/jobs", {"kind": "", "parameters": {}}, 422, "kind", None),
    ("POST", "/api/admin/users", {"username": "", "role": "viewer"}, 422, "username", None),
    ("POST", "/api/admin/users", {"username": "admin1", "role": "viewer"}, 422, "username", None),
    ("GET", "/api/no-such-route", None, 404, None, None),
])
def test_bad_requests_name_their_field(fuzz_app, method, url, body, status, field, location):
    schema, headers, _known = fuzz_app
    from fastapi.testclient import TestClient

    client = TestClient(schema.app)  # the app is started already (no second lifespan)
    kw = {"content": body, "headers": {**headers["admin"], "content-type": "application/json"}} \
        if isinstance(body, bytes) else {"json": body, "headers": headers["admin"]}
    r = client.request(method, url, **kw)
    assert r.status_code == status, r.text
    out = r.json()
    assert isinstance(out["detail"], str) and out["code"], out
    if field:
        assert out.get("field") == field and field in out["detail"], out
    if location:
        assert out.get("location") == location, out

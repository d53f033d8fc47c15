"""Fixtures of the server's tests (database, app), imported by its test modules.

PostgreSQL tests each get a throwaway database `refpath_test_<random>` on the test
server, dropped afterwards, so parallel runs and other developers never collide.
"""

from __future__ import annotations

import uuid
from collections.abc import Iterator

import pytest
import sqlalchemy as sa
from sqlalchemy.engine import make_url

# Test modules do `from server_fixtures import *` to get every fixture.
__all__ = [
    "add_dataset_row",
    "add_reference_run",
    "add_user",
    "bearer",
    "client",
    "dask_client",
    "db_url",
    "executor",
    "fast_password_hashing",
    "make_client",
    "migrated_db_url",
    "pg_database",
    "pg_template",
    "server_settings",
    "sqlite_template",
    "tokens",
    "wait_for",
    "write_small_dataset",
]


def _admin_engine(url: str) -> sa.Engine:
    return sa.create_engine(url, isolation_level="AUTOCOMMIT", connect_args={"connect_timeout": 5})


def make_pg_database(base_url: str, template: str | None = None) -> str:
    name = f"refpath_test_{uuid.uuid4().hex[:12]}"
    eng = _admin_engine(base_url)
    with eng.connect() as c:
        c.execute(sa.text(f'CREATE DATABASE "{name}"' + (f' TEMPLATE "{template}"' if template else "")))
    eng.dispose()
    return make_url(base_url).set(database=name).render_as_string(hide_password=False)


def drop_pg_database(base_url: str, url: str) -> None:
    from backend.db import dispose_engines

    dispose_engines()
    name = make_url(url).database
    eng = _admin_engine(base_url)
    with eng.connect() as c:
        c.execute(sa.text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
    eng.dispose()


@pytest.fixture
def pg_database(postgres_url) -> Iterator[str]:
    """URL of an empty, throwaway PostgreSQL database."""
    url = make_pg_database(postgres_url)
    try:
        yield url
    finally:
        drop_pg_database(postgres_url, url)


@pytest.fixture(params=["sqlite", "postgresql"])
def db_url(request, tmp_path) -> Iterator[str]:
    """An empty database of each backend: a temp SQLite file, a throwaway PostgreSQL database."""
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'refpath.db'}"
        from backend.db import dispose_engines

        dispose_engines()
    else:
        yield request.getfixturevalue("pg_database")


# Each test module imports these fixtures, and pytest then keeps one copy per module even
# for session scope; the expensive things are therefore shared through this module's
# globals (it is imported once) and released when the last copy is torn down.
_shared: dict[str, object] = {}
_users: dict[str, int] = {}


def _acquire(key: str, make):
    if key not in _shared:
        _shared[key] = make()
    _users[key] = _users.get(key, 0) + 1
    return _shared[key]


def _release(key: str, close) -> None:
    _users[key] -= 1
    if _users[key] == 0:
        close(_shared.pop(key))


@pytest.fixture(scope="session")
def sqlite_template(tmp_path_factory) -> Iterator[str]:
    """A migrated SQLite file, copied for each test (much faster than migrating each time)."""
    from backend.db import dispose_engines, migrate

    def make():
        path = tmp_path_factory.mktemp("tmpl") / "template.db"
        migrate.upgrade(f"sqlite:///{path}")
        dispose_engines()
        return str(path)

    yield _acquire("sqlite_template", make)
    _release("sqlite_template", lambda _p: None)


@pytest.fixture(scope="session")
def pg_template(postgres_url) -> Iterator[str]:
    """A migrated PostgreSQL database, used as the TEMPLATE of each test's database."""
    from backend.db import migrate

    def make():
        url = make_pg_database(postgres_url)
        migrate.upgrade(url)
        return url

    url = _acquire("pg_template", make)
    yield make_url(url).database
    _release("pg_template", lambda u: drop_pg_database(postgres_url, u))


@pytest.fixture(params=["sqlite", "postgresql"])
def migrated_db_url(request, tmp_path) -> Iterator[str]:
    """A migrated database of each backend, private to the test."""
    from backend.db import dispose_engines

    if request.param == "sqlite":
        import shutil

        target = tmp_path / "refpath.db"
        shutil.copyfile(request.getfixturevalue("sqlite_template"), target)
        yield f"sqlite:///{target}"
        dispose_engines()
    else:
        base = request.getfixturevalue("postgres_url")
        url = make_pg_database(base, template=request.getfixturevalue("pg_template"))
        try:
            yield url
        finally:
            drop_pg_database(base, url)


# --- the app ---------------------------------------------------------------------------

@pytest.fixture
def server_settings(migrated_db_url, tmp_path):
    """Settings of a fresh server: its own data dir and an empty database of each backend."""
    from backend.settings import Settings

    data = tmp_path / "refpath-data"
    data.mkdir()
    return Settings(data_dir=data, database_url=migrated_db_url, secret_key="test")


def make_client(settings, **config):
    from fastapi.testclient import TestClient

    from backend.api.app import ApiConfig, create_app

    config.setdefault("start_executor", False)
    config.setdefault("frontend_dist", None)
    return TestClient(create_app(settings, ApiConfig(**config)))


@pytest.fixture
def fast_password_hashing(monkeypatch):
    """Argon2 with minimal cost: the tests check the flow, not the hash strength."""
    from argon2 import PasswordHasher

    from backend.api.auth import service

    fast = PasswordHasher(time_cost=1, memory_cost=1024, parallelism=1)
    monkeypatch.setattr(service, "_hasher", fast)
    monkeypatch.setattr(service, "_DUMMY_HASH", fast.hash("not a real password"))


@pytest.fixture
def client(server_settings, fast_password_hashing):
    with make_client(server_settings) as c:
        yield c


def add_user(settings, username: str, role: str, password: str | None = None) -> str:
    """Create a user straight in the database; returns a fresh API token of theirs."""
    from backend.api.auth import service
    from backend.db import create_engine, session_scope

    eng = create_engine(settings.effective_database_url)
    try:
        with session_scope(eng) as s:
            user = service.create_user(s, username, role, password)
            _row, secret = service.create_token(s, user, "test")
        return secret
    finally:
        eng.dispose()


def bearer(token: str) -> dict:
    return {"Authorization": f"Bearer {token}"}


@pytest.fixture
def tokens(client, server_settings) -> dict[str, str]:
    """An API token for one user of each role (after the app has migrated the database)."""
    return {role: add_user(server_settings, f"{role}1", role) for role in ("admin", "supervisor", "submitter",
                                                                           "viewer")}


def add_dataset_row(settings, name: str = "campus-mini", n_scans: int = 100, hidden: bool = False,
                    kinds=("reference",)) -> tuple[int, list[int]]:
    """A dataset row with trajectory rows of `kinds` (no store folder): (dataset id, trajectory ids)."""
    from backend.db import create_engine, session_scope
    from backend.db.models import DatasetRow, TrajectoryRow

    eng = create_engine(settings.effective_database_url)
    try:
        with session_scope(eng) as s:
            ds = DatasetRow(name=name, store_path=f"datasets/{name}", n_scans=n_scans, hidden=hidden,
                            manifest={"name": name, "n_scans": n_scans})
            s.add(ds)
            s.flush()
            trajs = [TrajectoryRow(dataset_id=ds.id, kind=k, method=k, run_id=f"{k}-1", n_poses=n_scans)
                     for k in kinds]
            s.add_all(trajs)
            s.flush()
            return ds.id, [t.id for t in trajs]
    finally:
        eng.dispose()


# --- jobs ------------------------------------------------------------------------------

@pytest.fixture(scope="session")
def dask_client():
    """One real LocalCluster with two worker processes for the whole test session."""

    def make():
        import logging

        from distributed import Client, LocalCluster

        cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                               silence_logs=logging.ERROR)
        return Client(cluster), cluster

    def close(pair):
        client, cluster = pair
        client.close()
        cluster.close()

    client, _cluster = _acquire("dask", make)
    yield client
    _release("dask", close)


@pytest.fixture
def executor(dask_client, server_settings):
    """A JobExecutor on the shared cluster, for the test's database (quick watchdog)."""
    from backend.jobs.executor import JobExecutor

    ex = JobExecutor(server_settings.effective_database_url, server_settings, client=dask_client,
                     watch_interval_s=0.5)
    ex.start()
    try:
        yield ex
    finally:
        ex.close()


def wait_for(predicate, timeout: float = 60.0, interval: float = 0.1, what: str = "condition"):
    """Poll until predicate() is truthy (returns it) or fail after `timeout` seconds."""
    import time

    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(interval)


# --- a small dataset in the store --------------------------------------------------------

def write_small_dataset(settings, name: str = "loop", n: int = 60, seed: int = 0):
    """A simulated-looking dataset (truth, odometry, map, a few points per scan) in the
    settings' store; returns the in-memory Dataset."""
    import numpy as np

    from backend.algorithms.trajectory import Trajectory
    from backend.dataset import Dataset, Manifest, ReferenceMap, Scans
    from backend.store import Store

    rng = np.random.default_rng(seed)
    t = np.arange(n) * 2.0
    a = np.linspace(0, 1.5 * np.pi, n)
    truth = np.zeros((n, 6))
    truth[:, 0], truth[:, 1], truth[:, 5] = 30 * np.cos(a), 30 * np.sin(a), a + np.pi / 2
    odo = truth.copy()
    odo[:, :2] += np.cumsum(rng.normal(0, 0.05, (n, 2)), axis=0)
    clouds = [rng.normal(scale=10, size=(20, 3)).astype(np.float32) for _ in range(n)]
    ds = Dataset(
        manifest=Manifest(name=name, n_scans=n, simulated=True, provenance={"source": "test"},
                          sensors=["scans", "odometry", "map", "truth"]),
        scan_timestamps=t, scans=Scans.from_list(clouds),
        odometry=Trajectory(t, odo, name="odometry"),
        map=ReferenceMap(np.array([[0.0, 0, 10, 0], [10, 0, 10, 10]]), np.array([0, 0], dtype=np.int32)),
        truth=Trajectory(t, truth, indices=np.arange(n), name="truth"))
    Store(settings.datasets_dir).write_dataset(ds)
    return ds


def add_reference_run(settings, dataset: str, noise: float = 0.05, seed: int = 1) -> tuple[int, object]:
    """A 'reference' trajectory (truth plus noise, as MCL would give) with its row; (id, Trajectory)."""
    import numpy as np

    from backend.algorithms.trajectory import Trajectory
    from backend.db import create_engine, session_scope
    from backend.jobs.results import dataset_row, save_trajectory
    from backend.store import Store

    store = Store(settings.datasets_dir)
    truth = store.read_dataset(dataset, parts=["truth"]).truth
    poses = truth.poses + np.random.default_rng(seed).normal(0, noise, truth.poses.shape) * [1, 1, 0, 0, 0, 0.01]
    # At scan 1 it agrees with the dataset's known start pose, by which scores align a submission:
    # the reference itself, submitted, then scores 0.
    poses[0] = truth.poses[0]
    ref = Trajectory(truth.timestamps, poses, indices=truth.indices, name="reference")
    eng = create_engine(settings.effective_database_url)
    try:
        with session_scope(eng) as s:
            row = save_trajectory(s, store, dataset_row(s, store, dataset), "reference", "mcl", "mcl-test", ref,
                                  meta={"method": "mcl"})
            return row.id, ref
    finally:
        eng.dispose()

"""Shared fixtures: the real data in ../shared/data, a throwaway store, PostgreSQL.

Strict CI (REFPATH_STRICT_CI=1, set by .ci/run): a missing service (PostgreSQL, Chromium,
the built frontend) or a missing installed dependency fails the run instead of thinning it
out by skips; see `require` and the report hooks below. The real data folder being absent
stays a skip (some machines do not have it); a file missing from a folder that is there fails.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("REFPATH_SHARED_DATA", ROOT.parent / "shared" / "data"))
POSTGRES_URL = os.environ.get("REFPATH_TEST_POSTGRES", "postgresql+psycopg://postgres@127.0.0.1:5432/test")
STRICT_ENV = "REFPATH_STRICT_CI"
# Skip reasons that mean "a service or an installed dependency is missing" (also in skips of
# modules that do not call `require`, e.g. pytest.importorskip's "could not import ...").
MISSING_REASON = re.compile(r"could not import|not installed|is not built|not reachable|no LAZ backend|"
                            r"no installed refpath command", re.IGNORECASE)


def strict_ci() -> bool:
    """True under REFPATH_STRICT_CI=1: what CI must have is there, and its absence fails."""
    return os.environ.get(STRICT_ENV, "").strip() not in ("", "0")


def require(reason: str):
    """A service or dependency the test needs is missing: skip on a developer's machine,
    fail under strict CI."""
    if strict_ci():
        pytest.fail(f"{reason} ({STRICT_ENV}=1: CI must provide it)", pytrace=False)
    pytest.skip(reason)


def _skip_reason(rep) -> str:
    lr = rep.longrepr
    return str(lr[2]) if isinstance(lr, tuple) and len(lr) == 3 else str(lr)


def _fail_missing(rep) -> None:
    """Strict CI: a skip because something is not installed or not reachable becomes a failure."""
    if not (rep.skipped and strict_ci()) or hasattr(rep, "wasxfail"):
        return
    reason = _skip_reason(rep)
    if MISSING_REASON.search(reason):
        rep.outcome = "failed"
        rep.longrepr = f"{reason} ({STRICT_ENV}=1: a missing service or dependency fails in CI)"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    _fail_missing(outcome.get_result())


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector):
    outcome = yield  # a module-level importorskip skips the whole module at collection
    _fail_missing(outcome.get_result())


def pytest_report_header(config):
    data = "present" if SHARED_DATA.is_dir() else "absent (its tests skip)"
    strict = "1 (missing services fail)" if strict_ci() else "off"
    return [f"refpath: {STRICT_ENV}={strict}; real data {SHARED_DATA}: {data}"]


# Byte digests of simulated data (the ideal profile "as the earlier simulator made it") depend on
# which SIMD kernels numpy dispatches: its AVX-512 loops round some float operations differently
# from the AVX2 ones the digests were made with. A test marked `x86_v3_digest` runs, where numpy
# would take AVX-512 kernels, in a child pytest with those kernels switched off
# (NPY_DISABLE_CPU_FEATURES), so the digest means the same on every x86-64 machine with AVX2.
_ABOVE_X86_V3 = ("X86_V4", "AVX512_ICL", "AVX512_SPR")
_CHILD_ENV = "REFPATH_DIGEST_CHILD"


def _dispatched_above_x86_v3() -> tuple[bool, list[str]]:
    """(numpy dispatches the AVX2 level here, the features above it it would take)."""
    from numpy._core._multiarray_umath import __cpu_features__ as features

    return bool(features.get("X86_V3")), [f for f in _ABOVE_X86_V3 if features.get(f)]


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_call(item):
    if item.get_closest_marker("x86_v3_digest") is None or os.environ.get(_CHILD_ENV):
        return
    has_v3, above = _dispatched_above_x86_v3()
    if not has_v3:
        pytest.skip("the digest was made with numpy's AVX2 (X86_V3) kernels; this CPU has none")
    if not above:
        return  # numpy takes the AVX2 kernels here: run in this process
    import subprocess
    import sys

    env = {**os.environ, "NPY_DISABLE_CPU_FEATURES": " ".join(above), _CHILD_ENV: "1"}
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "no:randomly",
                        item.nodeid], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    if r.returncode != 0:
        pytest.fail(f"at numpy's AVX2 kernels (NPY_DISABLE_CPU_FEATURES={' '.join(above)}):\n"
                    f"{r.stdout[-3000:]}{r.stderr[-1000:]}", pytrace=False)
    item.runtest = lambda: None  # passed in the child


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The folder of real recordings; tests that need it skip when it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real data folder {SHARED_DATA} is absent")
    return SHARED_DATA


def real_file(rel: str) -> Path:
    """A file of ../shared/data, or skip naming the missing file (fail under strict CI when
    the folder is there but the file is not: a renamed or lost file must not go unnoticed)."""
    p = SHARED_DATA / rel
    if not p.exists():
        if strict_ci() and SHARED_DATA.is_dir():
            pytest.fail(f"real data file {p} is missing from {SHARED_DATA}", pytrace=False)
        pytest.skip(f"real data file {p} is absent")
    return p


@pytest.fixture
def data_file():
    return real_file


def postgres_reachable(url: str = POSTGRES_URL) -> str | None:
    """None when PostgreSQL answers, else the reason it does not."""
    try:
        import sqlalchemy as sa

        eng = sa.create_engine(url, connect_args={"connect_timeout": 3})
        with eng.connect() as c:
            c.execute(sa.text("select 1"))
        eng.dispose()
        return None
    except Exception as e:  # noqa: BLE001 - any failure means: not reachable
        return f"PostgreSQL at {url} not reachable: {type(e).__name__}: {str(e).splitlines()[0][:200]}"


@pytest.fixture(scope="session")
def postgres_url() -> str:
    reason = postgres_reachable()
    if reason:
        require(reason)
    return POSTGRES_URL


@pytest.fixture
def store_dir(tmp_path, monkeypatch) -> Path:
    """An empty refpath data dir, made the default for the code under test."""
    d = tmp_path / "refpath-data"
    d.mkdir()
    monkeypatch.setenv("REFPATH_DATA_DIR", str(d))
    from backend.settings import get_settings

    get_settings.cache_clear()
    yield d
    get_settings.cache_clear()

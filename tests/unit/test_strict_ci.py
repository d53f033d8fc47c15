"""Strict CI (REFPATH_STRICT_CI=1, set by .ci/run): a missing service or dependency fails the
run instead of skipping; refpath's own modules and its core dependencies are imported plainly
(issue 21, item 5)."""

from __future__ import annotations

import os
import re
from pathlib import Path

pytest_plugins = ["pytester"]

ROOT = Path(__file__).resolve().parents[2]
TESTS = ROOT / "tests"

PROBE = '''
import pytest
from tests.conftest import real_file, require

def test_postgres(postgres_url):
    pass

def test_chromium():
    require("/nonexistent/chromium is not installed")

def test_optional_module():
    pytest.importorskip("refpath_no_such_module")

def test_machine_limit():
    pytest.skip("mounting a size-limited tmpfs needs root")

def test_missing_real_file():
    real_file("no/such/file.txt")
'''


def _run(pytester, strict: bool, data: Path):
    pytester.makeconftest("from tests.conftest import *  # noqa: F403\n")
    pytester.makepyfile(test_probe=PROBE)
    env = {"PYTHONPATH": str(ROOT), "REFPATH_SHARED_DATA": str(data), "PYTEST_DISABLE_PLUGIN_AUTOLOAD": "1",
           # nothing listens on port 1: PostgreSQL "unreachable" within the connect timeout
           "REFPATH_TEST_POSTGRES": "postgresql+psycopg://postgres@127.0.0.1:1/test"}
    if strict:
        env["REFPATH_STRICT_CI"] = "1"
    old = {k: os.environ.get(k) for k in [*env, "REFPATH_STRICT_CI"]}
    os.environ.update(env)
    if not strict:
        os.environ.pop("REFPATH_STRICT_CI", None)
    try:
        r = pytester.runpytest_subprocess("-rA", "-p", "no:cacheprovider")
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return r


def test_missing_services_skip_on_a_developer_machine(pytester, tmp_path):
    r = _run(pytester, strict=False, data=tmp_path)
    r.assert_outcomes(skipped=5)


def test_missing_services_fail_under_strict_ci(pytester, tmp_path):
    r = _run(pytester, strict=True, data=tmp_path)  # the data folder is there: a missing file is an error
    o = r.parseoutcomes()
    # postgres_url fails in its fixture (an error), the others fail in the test; only the
    # machine's own limit stays a skip
    assert o.get("skipped") == 1 and o.get("failed", 0) + o.get("errors", 0) == 4, r.outlines
    text = "\n".join(r.outlines)
    assert "REFPATH_STRICT_CI=1" in text and "not reachable" in text and "could not import" in text


def test_absent_real_data_folder_stays_a_skip_under_strict_ci(pytester, tmp_path):
    r = _run(pytester, strict=True, data=tmp_path / "absent")
    o = r.parseoutcomes()
    assert o.get("skipped") == 2 and o.get("failed", 0) + o.get("errors", 0) == 3, r.outlines


def test_no_importorskip_of_refpath_or_its_core_dependencies():
    """An import error in refpath (or in rosbags, laspy, ... it depends on) is a failure everywhere."""
    core = ("backend", "rosbags", "laspy", "numpy", "scipy", "open3d", "sqlalchemy", "fastapi", "pyproj")
    bad = []
    for p in TESTS.rglob("*.py"):
        for n, line in enumerate(p.read_text().splitlines(), 1):
            m = re.search(r"importorskip\(\s*[\"']([\w.]+)", line)
            if m and m.group(1).split(".")[0] in core:
                bad.append(f"{p.relative_to(ROOT)}:{n}: {line.strip()}")
    assert not bad, bad


def test_ci_entry_point_is_strict_and_needs_postgres():
    run = (ROOT / ".ci" / "run").read_text()
    assert "export REFPATH_STRICT_CI=1" in run and re.search(r"^make test$", run, re.MULTILINE)
    assert "|| true" not in run  # PostgreSQL not starting is a failure of the CI run


def test_browser_tests_run_on_postgresql_too():
    from tests.e2e import conftest as e2e

    assert e2e.DATABASES == ("sqlite", "postgresql")
    assert "test_supervisors_mark_submit_and_agree" in e2e.ON_POSTGRES

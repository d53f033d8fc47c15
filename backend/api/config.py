"""The API's own configuration (`app.state.config`), apart from app.py so that the
request dependencies (deps.py) can name its type."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


@dataclass
class ApiConfig:
    """Server behaviour that is not deployment settings (tests change these)."""

    migrate_on_start: bool = True
    start_executor: bool = True  # start/connect the Dask job executor with the app
    sync_store_on_start: bool = True  # register datasets found in the store
    cookie_secure: bool = False  # True behind HTTPS: also set Secure (so does settings.cookie_secure)
    quorum: int = 1  # approved annotations needed for a scan to enter a released mask
    # Limits; None: the settings' value (REFPATH_*), see backend/settings.py.
    login_max_failures: int | None = None
    login_window_s: float | None = None
    submission_quota: int | None = None  # per user and dataset in any 24 h, unless the user row says otherwise
    max_upload_bytes: int | None = None
    max_request_bytes: int | None = None
    request_timeout_s: float | None = None
    upload_timeout_s: float | None = None
    frontend_dist: Path | None = field(default_factory=lambda: ROOT / "frontend" / "dist")
    executor: object | None = None  # an already started JobExecutor to use (tests share one)
    # A server process: after start-up, move everything alive into the GC's permanent
    # generation, so full collections (pauses of tens of ms under load) no longer walk
    # the app's own modules and tables. Not for tests, which make many apps in one process.
    freeze_gc_after_start: bool = False
    # A server process: score small submissions in a spawned process beside this one
    # (submissions/scoring_process.py), not under this process's GIL. Off for tests, which make many apps.
    score_in_subprocess: bool = False
    # A server process: build every route's dependency tree at start-up (FastAPI builds an
    # included router's on its first request: 0.3-0.8 s in the first submitter's request).
    build_routes_on_start: bool = False

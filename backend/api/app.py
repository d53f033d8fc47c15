"""The FastAPI app factory. One router per domain; shared state on `app.state`:
settings, config, engine, sessions (a sessionmaker), store, executor (the Dask job
executor, or None), login_limiter. Routers take these as dependencies (deps.py) and
leave the reading and writing to their services."""

from __future__ import annotations

import logging
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles

from ..db import get_engine, migrate, session_factory
from ..settings import Settings, get_settings
from .auth.service import LoginLimiter
from .config import ApiConfig
from .errors import install_handlers
from .limits import install_limits
from .principals import PrincipalCache
from .unavailable import install_unavailable_handlers

log = logging.getLogger(__name__)


TAGS = [
    {"name": "admin", "description": "Health and user administration."},
    {"name": "auth", "description": "Login with a session cookie, or API tokens for scripts."},
    {"name": "datasets", "description": "Datasets, trajectories and binary arrays for the UI."},
    {"name": "jobs", "description": "Pipeline runs on the Dask cluster, with live progress."},
    {"name": "supervision", "description": "Annotations of valid scan ranges, review, consensus, mask releases."},
    {"name": "submissions", "description": "Upload a trajectory to be scored."},
    {"name": "results", "description": "Scores and leaderboards."},
]


LIMITS = ("login_max_failures", "login_window_s", "max_upload_bytes", "max_request_bytes", "request_timeout_s",
          "upload_timeout_s")


def _resolve_limits(settings: Settings, config: ApiConfig) -> ApiConfig:
    """Fill the limits the config leaves open from the settings."""
    for name in LIMITS:
        if getattr(config, name) is None:
            setattr(config, name, getattr(settings, name))
    if config.submission_quota is None:
        config.submission_quota = settings.submission_quota_per_day
    config.cookie_secure = config.cookie_secure or settings.cookie_secure
    return config


def _build_routes(app: FastAPI) -> None:
    # FastAPI's own lazy build (0.16x: _IncludedRouter.effective_candidates and
    # effective_low_priority_routes), walked through; where a version lacks them, nothing to do.
    stack = list(app.router.routes)
    for _ in range(10_000):
        if not stack:
            return
        route = stack.pop()
        for name in ("effective_candidates", "effective_low_priority_routes"):
            build = getattr(route, name, None)
            if callable(build):
                stack.extend(r for r in build() if hasattr(r, "effective_candidates"))


async def _start_scoring_process(url: str, settings: Settings):
    import asyncio
    import logging

    from .submissions.scoring_process import ScoringProcess

    try:
        return await asyncio.to_thread(ScoringProcess, url, str(settings.datasets_dir))
    except Exception as e:  # noqa: BLE001 - the server still scores, in its own process
        logging.getLogger(__name__).warning("no scoring process (%s: %s): submissions are scored in the API "
                                            "process", type(e).__name__, e)
        from .submissions.service import warm_up

        warm_up()
        return None


def create_app(settings: Settings | None = None, config: ApiConfig | None = None) -> FastAPI:
    settings = settings or get_settings()
    config = _resolve_limits(settings, config or ApiConfig())
    url = settings.effective_database_url
    # The process-wide engine: submissions scored inside the request (jobs.runner.run_claimed)
    # then use this pool and its statement cache, not a second pool opened on the first one.
    engine = get_engine(url)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        from ..store import Store

        if config.migrate_on_start:
            migrate.upgrade(url)
        if "://" not in str(settings.datasets_dir):
            Path(settings.datasets_dir).mkdir(parents=True, exist_ok=True)
        app.state.store = Store(settings.datasets_dir)
        if config.sync_store_on_start:
            from .datasets.service import sync_datasets

            with app.state.sessions() as s:
                sync_datasets(s, app.state.store)
        own_executor = None
        if config.executor is not None:
            app.state.executor = config.executor
        elif config.start_executor:
            from ..jobs.executor import JobExecutor

            own_executor = JobExecutor(url, settings)
            own_executor.start()
            app.state.executor = own_executor
        if app.state.executor is not None:
            app.state.executor.recover_and_resubmit()
            _rescore_all(app)
            if config.score_in_subprocess:
                app.state.scoring_process = await _start_scoring_process(url, settings)
            else:
                from .submissions.service import warm_up

                warm_up()
        if config.build_routes_on_start:
            _build_routes(app)
        if config.freeze_gc_after_start:
            import gc

            gc.collect()
            gc.freeze()
        try:
            yield
        finally:
            if app.state.scoring_process is not None:
                app.state.scoring_process.close()
            if own_executor is not None:
                own_executor.close()
            if getattr(app.state, "viewers", None) is not None:
                app.state.viewers.stop_all()  # the 3D viewers' viser servers
            engine.dispose()

    app = FastAPI(title="refpath", version=_version(), lifespan=lifespan, openapi_tags=TAGS,
                  description="Supervised reference paths for urban 6D SLAM, and scores against them.")
    app.state.settings = settings
    app.state.config = config
    app.state.engine = engine
    app.state.sessions = session_factory(engine)
    app.state.executor = None
    app.state.scoring_process = None
    app.state.store = None
    app.state.principals = PrincipalCache(settings.auth_cache_s)  # the hot path's callers
    app.state.login_limiter = LoginLimiter(app.state.sessions, config.login_max_failures, config.login_window_s)
    install_handlers(app)
    install_limits(app, config)
    install_unavailable_handlers(app)
    if settings.server_timing:  # outermost: the whole app's time, middleware included
        from .timing import ServerTiming

        app.add_middleware(ServerTiming)

    from .admin.router import router as admin_router
    from .auth.router import router as auth_router
    from .datasets.router import router as datasets_router
    from .jobs.router import router as jobs_router
    from .results.router import router as results_router
    from .submissions.router import router as submissions_router
    from .supervision.router import hot_router as supervision_hot_router
    from .supervision.router import router as supervision_router
    from .supervision.stream import router as supervision_stream_router
    from .viewer.router import router as viewer_router

    # The annotation save first: FastAPI tries routes in order, and matching costs CPU.
    for r in (supervision_hot_router, admin_router, auth_router, datasets_router, jobs_router, supervision_router,
              submissions_router, results_router, viewer_router, supervision_stream_router):
        app.include_router(r)
    dist = config.frontend_dist
    if dist is not None and (dist / "index.html").is_file():
        # Last, so /api/* wins; html=True serves index.html for "/".
        app.mount("/", StaticFiles(directory=dist, html=True), name="frontend")
    return app


def _rescore_all(app: FastAPI) -> None:
    """Results scored with an older metric version or mask are queued again."""
    import sqlalchemy as sa

    from ..db.models import DatasetRow
    from .results.service import rescore_stale

    with app.state.sessions() as s:
        for ds in s.scalars(sa.select(DatasetRow)).all():
            rescore_stale(s, ds, app.state.executor)


def _version() -> str:
    from .admin.service import package_version

    return package_version()

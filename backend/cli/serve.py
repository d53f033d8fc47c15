"""`refpath serve`: the REST API (and the built UI) with uvicorn; `refpath worker`: a
Dask worker for an existing scheduler.

With `--workers N` (N > 1) uvicorn runs N API processes on one port (one Python
process serves ~100 writes/s before the GIL and its thread pool queue requests). The
jobs are owned by exactly one process, the parent: it migrates the database, starts or
connects the Dask cluster, recovers interrupted jobs, and its watchdog hands every
queued job row to the cluster. The API processes only write job rows (`QueueOnlyExecutor`),
so no job is submitted twice by two processes that cannot see each other's futures."""

from __future__ import annotations

import json
import logging
import os
import threading

import typer

WORKER_CONFIG_ENV = "REFPATH_SERVE_WORKER_CONFIG"  # parent -> API worker processes
# The parent's watchdog is the only path from a queued row to the cluster in multi-process
# mode, so it looks more often than the single-process default (2 s, a cheap query).
MULTI_WORKER_WATCH_S = 0.25

log = logging.getLogger(__name__)


class QueueOnlyExecutor:
    """The job executor of an API worker process: job rows are queued in the database
    (what the routers already do) and the parent's JobExecutor submits them; cancel is
    the row's cancel request; state() asks the scheduler the parent uses."""

    def __init__(self, db_url: str, scheduler: str | None):
        from ..db import create_engine, session_factory

        self.scheduler = scheduler
        self.engine = create_engine(db_url, pool_size=2, max_overflow=2)
        self.sessions = session_factory(self.engine)
        self._client = None
        self._lock = threading.Lock()

    def submit(self, job_id: int) -> None:
        """Nothing to do: the row is queued; the job-owning process picks it up."""

    def cancel(self, job_id: int):
        from ..jobs import service

        with self.sessions() as db:
            return service.request_cancel(db, job_id)

    def recover_and_resubmit(self, reason: str = "") -> dict[str, list[int]]:
        """The parent did this before starting the API processes."""
        return {"requeued": [], "failed": []}

    def state(self) -> dict:
        if not self.scheduler:
            return {"ok": False, "state": "no scheduler address from the job-owning process", "n_workers": 0}
        try:
            with self._lock:
                if self._client is None:
                    from distributed import Client

                    self._client = Client(self.scheduler, timeout="10s")
            info = self._client.scheduler_info()
            n = len(info.get("workers", {}))
            return {"ok": n > 0, "state": "running", "address": info.get("address"), "n_workers": n,
                    "local": False, "jobs_owner": "parent process"}
        except Exception as e:  # noqa: BLE001
            return {"ok": False, "state": f"unreachable: {type(e).__name__}: {e}", "n_workers": 0}

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
        self.engine.dispose()


def worker_app():
    """The app of one API worker process (uvicorn factory; configured by the parent)."""
    from ..api.app import ApiConfig, create_app
    from ..settings import get_settings

    cfg = json.loads(os.environ[WORKER_CONFIG_ENV])
    s = get_settings()
    executor = QueueOnlyExecutor(s.effective_database_url, cfg["scheduler"]) if cfg["jobs"] else None
    return create_app(s, ApiConfig(migrate_on_start=False, sync_store_on_start=False, start_executor=False,
                                   executor=executor, cookie_secure=cfg["secure_cookies"],
                                   freeze_gc_after_start=s.gc_freeze, score_in_subprocess=s.score_process,
                                           build_routes_on_start=True))


def _prepare_and_own_jobs(s, jobs: bool):
    """What the single-process app's start-up does, once, in the parent."""
    import sqlalchemy as sa

    from ..api.datasets.service import sync_datasets
    from ..api.results.service import rescore_stale
    from ..db import create_engine, migrate, session_factory
    from ..db.models import DatasetRow
    from ..store import Store

    url = s.effective_database_url
    migrate.upgrade(url)
    store = Store(s.datasets_dir)
    engine = create_engine(url, pool_size=2, max_overflow=2)
    sessions = session_factory(engine)
    with sessions() as db:
        sync_datasets(db, store)
    executor = None
    if jobs:
        from ..jobs.executor import JobExecutor

        executor = JobExecutor(url, s, watch_interval_s=MULTI_WORKER_WATCH_S).start()
        executor.recover_and_resubmit()
        with sessions() as db:
            for ds in db.scalars(sa.select(DatasetRow)).all():
                rescore_stale(db, ds, executor)
    engine.dispose()
    return executor


def register(app: typer.Typer) -> None:
    @app.command()
    def serve(host: str = typer.Option(None, help="address to listen on (default: settings, 127.0.0.1)"),
              port: int = typer.Option(None, help="port (default: settings, 8000)"),
              workers: int = typer.Option(1, min=1, max=16,
                                          help="API processes (the jobs stay with one parent process); "
                                               "each holds up to 30 database connections"),
              no_jobs: bool = typer.Option(False, "--no-jobs", help="do not start or connect a Dask cluster"),
              secure_cookies: bool = typer.Option(False, "--secure-cookies",
                                                  help="mark the session cookie Secure (behind an HTTPS proxy)"),
              log_level: str = typer.Option("info")) -> None:
        """Run the server: migrate the database, start (or connect to REFPATH_SCHEDULER) the Dask
        cluster, serve /api and, when built, frontend/dist at /."""
        import uvicorn

        from ..settings import get_settings

        s = get_settings()
        # Keep-alive above uvicorn's 5 s: busy clients (and proxies) reuse their connections.
        common = {"host": host or s.host, "port": port or s.port, "log_level": log_level, "timeout_keep_alive": 30}
        if workers == 1:
            from ..api.app import ApiConfig, create_app

            app_ = create_app(s, ApiConfig(start_executor=not no_jobs, cookie_secure=secure_cookies,
                                           freeze_gc_after_start=s.gc_freeze, score_in_subprocess=s.score_process,
                                           build_routes_on_start=True))
            uvicorn.run(app_, **common)
            return
        executor = _prepare_and_own_jobs(s, not no_jobs)
        try:
            scheduler = executor.client.scheduler.address if executor is not None else None
            os.environ[WORKER_CONFIG_ENV] = json.dumps({"jobs": executor is not None, "scheduler": scheduler,
                                                        "secure_cookies": secure_cookies})
            uvicorn.run("backend.cli.serve:worker_app", factory=True, workers=workers, **common)
        finally:
            if executor is not None:
                executor.close()

    @app.command()
    def worker(scheduler: str = typer.Argument(None, help="scheduler address (default: REFPATH_SCHEDULER)"),
               nthreads: int = typer.Option(1, help="threads per worker (jobs are CPU-bound)")) -> None:
        """Run a Dask worker for refpath's jobs (the same as `dask worker ADDRESS`)."""
        import asyncio

        from distributed import Worker

        from ..settings import get_settings
        from ._common import fail

        address = scheduler or get_settings().scheduler
        if not address:
            fail("give the scheduler address or set REFPATH_SCHEDULER=tcp://host:8786")

        async def run() -> None:
            async with Worker(address, nthreads=nthreads) as w:
                await w.finished()

        asyncio.run(run())

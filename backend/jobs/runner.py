"""What a Dask worker runs for one job: claim the row, run the kind with a context that
writes progress (and notices cancellation), keep a heartbeat, write the outcome."""

from __future__ import annotations

import logging
import threading
import time
import traceback

import sqlalchemy as sa

from ..db import get_engine, session_factory
from ..errors import RefpathError
from ..json_values import jsonable
from . import service
from .registry import JobCancelled, get_kind
from .worker import worker_name

HEARTBEAT_S = 5.0
FINISH_RETRY_S = 120.0  # how long a finished job waits for the database to come back
PROGRESS_MIN_INTERVAL_S = 0.25  # progress callbacks may come per scan: write at most 4 per second

log = logging.getLogger(__name__)


class JobSuperseded(Exception):
    """This attempt no longer owns the job (it was failed or re-run elsewhere)."""


class JobContext:
    """Handed to a job kind: its parameters, the store, progress reporting."""

    def __init__(self, job_id: int, attempt: int, params: dict, db_url: str, data_dir: str):
        from ..settings import Settings
        from ..store import Store

        self.job_id, self.attempt, self.params = job_id, attempt, params
        self.db_url = db_url
        self.settings = Settings(data_dir=data_dir, database_url=db_url)
        self.store = Store(self.settings.datasets_dir)
        self.sessions = session_factory(get_engine(db_url))
        self._last_write = 0.0
        self._last_message = ""

    def progress(self, fraction: float, message: str = "", force: bool = False) -> None:
        """Report progress 0..1; raises JobCancelled when a cancel was requested."""
        now = time.monotonic()
        if not force and message == self._last_message and now - self._last_write < PROGRESS_MIN_INTERVAL_S:
            return
        self._last_write, self._last_message = now, message
        try:
            with self.sessions() as db:
                state = service.set_progress(db, self.job_id, self.attempt, fraction, message)
        except sa.exc.DBAPIError as e:
            # Progress is advisory: a database outage (a restart) must not fail the job; the
            # next update or the outcome is written once the database is back.
            log.warning("job %s: progress not written (%s)", self.job_id, type(e.orig).__name__)
            return
        if state is None:
            raise JobSuperseded(f"job {self.job_id} attempt {self.attempt} was superseded")
        if state:
            raise JobCancelled()

    def callback(self, message: str, start: float = 0.0, end: float = 1.0):
        """A `progress(done, total)` callable for pipeline functions, mapped into [start, end]."""

        def cb(done, total=None):
            frac = done / total if total else 0.0
            self.progress(start + (end - start) * frac, f"{message} {done}/{total}" if total else message)

        return cb


def _heartbeat(ctx: JobContext, stop: threading.Event) -> None:
    while not stop.wait(HEARTBEAT_S):
        try:
            with ctx.sessions() as db:
                if not service.heartbeat(db, ctx.job_id, ctx.attempt):
                    return
        except sa.exc.DBAPIError as e:
            # Keep beating through a database outage: a dead heartbeat thread would let the
            # watchdog re-queue a job that is still running.
            log.warning("job %s: heartbeat not written (%s)", ctx.job_id, type(e.orig).__name__)


def _sweep_dead_writers(ctx: JobContext) -> None:
    """A re-run after a lost worker: remove the half-written folders the dead one left."""
    try:
        gone = ctx.store.cleanup(dead_writers_only=True)
    except (OSError, RefpathError) as e:
        log.warning("job %s: could not sweep leftovers of dead writers: %s", ctx.job_id, e)
        return
    if gone:
        log.warning("job %s: removed leftovers of a dead writer: %s", ctx.job_id, gone)


def _finish(sessions, job_id: int, attempt: int, *args) -> None:
    """Write the outcome, waiting out a database outage (up to FINISH_RETRY_S): the work is
    done and must not be lost to a restart of the database."""
    deadline = time.monotonic() + FINISH_RETRY_S
    delay = 0.5
    while True:
        try:
            with sessions() as db:
                service.finish(db, job_id, attempt, *args)
            return
        except (sa.exc.OperationalError, sa.exc.InterfaceError) as e:  # an outage, not a bad row
            if time.monotonic() + delay > deadline:
                raise
            log.warning("job %s: outcome not written yet (%s); retrying", job_id, type(e.orig).__name__)
            time.sleep(delay)
            delay = min(delay * 2, 5.0)


def run_job(job_id: int, db_url: str, data_dir: str) -> str:
    """Run job `job_id` to its end; returns the final status (for logs; the row is the truth)."""
    sessions = session_factory(get_engine(db_url))
    with sessions() as db:
        attempt = service.claim(db, job_id, worker_name())
        if attempt is None:
            job = db.get(service.Job, job_id)
            return job.status if job else "missing"
        job = db.get(service.Job, job_id)
        kind, params = job.kind, dict(job.parameters)
    return run_claimed(job_id, attempt, kind, params, db_url, data_dir)


def run_claimed(job_id: int, attempt: int, kind: str, params: dict, db_url: str, data_dir: str) -> str:
    """Run attempt `attempt` of a job this process has claimed (the row is 'running' with
    that attempt number) and write its outcome."""
    sessions = session_factory(get_engine(db_url))
    ctx = JobContext(job_id, attempt, params, db_url, str(data_dir))
    if attempt > 1:
        _sweep_dead_writers(ctx)
    stop = threading.Event()
    beat = threading.Thread(target=_heartbeat, args=(ctx, stop), daemon=True, name=f"heartbeat-{job_id}")
    beat.start()
    status, result, error, message = "failed", None, None, ""
    try:
        k = get_kind(kind)
        result = k.fn(ctx, k.params.model_validate(params)) or {}
        status, message = "succeeded", "done"
    except JobCancelled:
        status, message = "cancelled", "cancelled while running"
    except JobSuperseded:
        return "superseded"
    except (RefpathError, ValueError, FileNotFoundError) as e:
        error, message = f"{type(e).__name__}: {e}", "failed"
    except Exception as e:  # noqa: BLE001 - any failure of a job ends in its row, with the traceback
        error = f"{type(e).__name__}: {e}\n{''.join(traceback.format_exc(limit=8))[-4000:]}"
        message = "failed"
    finally:
        stop.set()
    _finish(sessions, job_id, attempt, status, jsonable(result), error, message)
    return status

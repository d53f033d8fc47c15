"""Small submissions scored in a process of their own, beside the API process.

Scoring inside the upload request saves the client a Dask round trip and polling, but
its ~100 ms of Python (parsing, ORM rows, the store) held the API process's GIL: every
annotation write in flight waited for it, which made the write tail. In one spawned
process (started and warmed with the server) the scoring runs on the other core and
the API's event loop only awaits a future. The child runs the same `service.submit` on
its own engine and store; errors come back as the same ApiError; if the child dies, the
pool is replaced and the request fails with 503, while the job row it had claimed is
re-queued by the executor's watchdog like any job whose heartbeat stopped.
"""

from __future__ import annotations

import asyncio
import logging
import multiprocessing
import os
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

from ..errors import ApiError

log = logging.getLogger(__name__)

_child: dict = {}  # in the child: engine, sessions and store, made once by _init


def _init(db_url: str, datasets_dir: str) -> None:
    from ...db import get_engine, session_factory
    from ...store import Store
    from .service import warm_up

    threading.Thread(target=_exit_with_parent, args=(os.getppid(),), daemon=True, name="parent-watch").start()
    warm_up()
    _child.update(sessions=session_factory(get_engine(db_url)), store=Store(datasets_dir))


def _exit_with_parent(parent: int) -> None:
    # A server killed with -9 cannot stop its pool: without this the child (and its database
    # connection) would outlive it, idle on a queue nobody writes to.
    while os.getppid() == parent:
        time.sleep(1.0)
    os._exit(0)


def _ready() -> bool:
    with _child["sessions"]() as db:  # the first connection, before the first submitter
        db.connection()
    return True


class _JobsForParent:
    """The child has no cluster: jobs too large to score here go back to the parent,
    which hands them to its executor."""

    def __init__(self):
        self.job_ids: list[int] = []

    def submit(self, job_id: int) -> None:
        self.job_ids.append(job_id)


def _submit(user_id: int, dataset: str, method: str, file_name: str, data: bytes, fmt: str | None,
            default_quota: int, db_url: str, data_dir: str) -> tuple[dict, list[int]]:
    from ...db.models import User
    from . import service

    jobs = _JobsForParent()
    with _child["sessions"]() as db:
        out = service.submit_out(db, _child["store"], jobs, db.get(User, user_id), dataset, method, file_name, data,
                                 fmt, default_quota, db_url=db_url, data_dir=data_dir)
        return out, jobs.job_ids


class ScoringProcess:
    def __init__(self, db_url: str, datasets_dir: str):
        self._args = (db_url, datasets_dir)
        self._lock = threading.Lock()
        self._pool = self._start()

    def _start(self) -> ProcessPoolExecutor:
        # spawn, not fork: the API process has threads (the database pool, Dask's client).
        pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_init, initargs=self._args)
        pool.submit(_ready).result(timeout=120)
        return pool

    async def submit(self, executor, user_id: int, dataset: str, method: str, file_name: str, data: bytes,
                     fmt: str | None, default_quota: int, db_url: str, data_dir: str) -> dict:
        args = (user_id, dataset, method, file_name, data, fmt, default_quota, db_url, data_dir)
        pool = self._pool
        try:
            fut = pool.submit(_submit, *args)
        except BrokenProcessPool:  # it died while idle: nothing of this request ran yet
            await asyncio.to_thread(self._replace, pool)
            pool = self._pool
            fut = pool.submit(_submit, *args)
        try:
            out, job_ids = await asyncio.wrap_future(fut)
        except BrokenProcessPool:
            log.error("the scoring process died; starting a new one")
            await asyncio.to_thread(self._replace, pool)
            raise ApiError(503, "the scoring process stopped during this submission; its job is re-run "
                                "(GET /api/submissions to see it)", "unavailable") from None
        for job_id in job_ids:
            executor.submit(job_id)
        return out

    def _replace(self, broken: ProcessPoolExecutor) -> None:
        with self._lock:
            if self._pool is broken:
                self._pool = self._start()

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)

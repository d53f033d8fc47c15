"""Runs job rows on Dask distributed: a LocalCluster of worker processes by default, or
an existing scheduler (REFPATH_SCHEDULER=tcp://host:8786). A watchdog thread hands
queued rows to the cluster (also rows made by other processes) and recovers running
rows whose heartbeat stopped (their worker died)."""

from __future__ import annotations

import logging
import threading
import uuid
from datetime import timedelta

from ..db import create_engine, session_factory
from . import service
from .runner import HEARTBEAT_S, run_job

log = logging.getLogger(__name__)


class JobExecutor:
    def __init__(self, db_url: str, settings, client=None, n_workers: int | None = None,
                 watch_interval_s: float = 2.0, stale_after_s: float = 6 * HEARTBEAT_S):
        self.db_url = db_url
        self.data_dir = str(settings.data_dir.resolve()) if hasattr(settings.data_dir, "resolve") \
            else str(settings.data_dir)
        self.scheduler = settings.scheduler
        self.n_workers = n_workers or settings.n_workers
        self.client = client
        self._own_client = client is None
        self.cluster = None
        self.engine = create_engine(db_url)
        self.sessions = session_factory(self.engine)
        self.futures: dict[int, object] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._watch_interval = watch_interval_s
        self.stale_after = timedelta(seconds=stale_after_s)
        self._watchdog: threading.Thread | None = None

    # -- life cycle ---------------------------------------------------------------------

    def start(self) -> JobExecutor:
        if self.client is None:
            from distributed import Client, LocalCluster

            if self.scheduler:
                self.client = Client(self.scheduler, timeout="20s")
            else:
                # Processes, one thread each: jobs are CPU-bound numpy/open3d and must not
                # share the GIL; a crash takes down one worker, not the server.
                self.cluster = LocalCluster(n_workers=self.n_workers, threads_per_worker=1, processes=True,
                                            dashboard_address=None, silence_logs=logging.WARNING)
                self.client = Client(self.cluster)
        self._watchdog = threading.Thread(target=self._watch, daemon=True, name="refpath-job-watchdog")
        self._watchdog.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._watchdog is not None:
            self._watchdog.join(timeout=10)
        if self._own_client and self.client is not None:
            self.client.close()
            if self.cluster is not None:
                self.cluster.close()
        self.engine.dispose()

    # -- jobs ---------------------------------------------------------------------------

    def submit(self, job_id: int) -> None:
        with self._lock:
            fut = self.futures.get(job_id)
            if fut is not None and not fut.done():
                return
            fut = self.client.submit(run_job, job_id, self.db_url, self.data_dir, pure=False,
                                     key=f"refpath-job-{job_id}-{uuid.uuid4().hex[:8]}")
            self.futures[job_id] = fut
        fut.add_done_callback(lambda f, j=job_id: self._done(j, f))

    def _done(self, job_id: int, fut) -> None:
        """The Dask task ended. If it raised (e.g. KilledWorker after repeated worker
        deaths), the runner could not write the outcome: fail the row here."""
        if fut.status != "error":
            return
        try:
            exc = fut.exception()
            with self.sessions() as db:
                job = db.get(service.Job, job_id)
                if job is not None and job.status in ("queued", "running"):
                    service.fail_lost(db, job, f"the cluster gave up on the job: {type(exc).__name__}: {exc}")
        except Exception:
            log.exception("recording the failure of job %s", job_id)

    def cancel(self, job_id: int):
        with self.sessions() as db:
            job = service.request_cancel(db, job_id)
        if job is not None and job.status == "cancelled":
            fut = self.futures.get(job_id)
            if fut is not None:
                fut.cancel()
        return job

    def recover_and_resubmit(self, reason: str = "the server restarted") -> dict[str, list[int]]:
        """At start-up: every row left 'running' was interrupted (with a LocalCluster its
        worker died with the server; with an external cluster only stale heartbeats count)."""
        stale = self.stale_after if self.scheduler and not self.cluster else None
        with self.sessions() as db:
            out = service.recover_interrupted(db, reason, stale_after=stale)
        if out["requeued"] or out["failed"]:
            log.warning("recovered interrupted jobs: %s", out)
        if self.cluster is not None:
            self._sweep_store()
        self._submit_queued()
        return out

    def _sweep_store(self) -> None:
        """Remove the temporary folders of writes that died with the previous server (its
        LocalCluster's workers were the only writers, and none of ours runs yet)."""
        import os

        from ..store import Store

        try:
            gone = Store(os.path.join(self.data_dir, "datasets")).cleanup()
        except (OSError, ValueError) as e:
            log.warning("could not sweep the store's temporary folders: %s", e)
            return
        if gone:
            log.warning("removed leftovers of interrupted writes: %s", gone)

    def _submit_queued(self) -> None:
        with self.sessions() as db:
            ids = service.queued_ids(db)
        for job_id in ids:
            self.submit(job_id)

    def _watch(self) -> None:
        while not self._stop.wait(self._watch_interval):
            try:
                with self.sessions() as db:
                    out = service.recover_interrupted(db, "its worker stopped sending heartbeats",
                                                      stale_after=self.stale_after)
                if out["requeued"]:
                    log.warning("re-queued jobs with a lost worker: %s", out["requeued"])
                self._submit_queued()
            except Exception:
                log.exception("job watchdog")

    def state(self) -> dict:
        try:
            info = self.client.scheduler_info()
            n = len(info.get("workers", {}))
            return {"ok": n > 0, "state": "running", "address": info.get("address"), "n_workers": n,
                    "local": self.cluster is not None}
        except Exception as e:  # noqa: BLE001
            return {"ok": False, "state": f"unreachable: {type(e).__name__}: {e}", "n_workers": 0}

"""The service: the store, storage, worker pool, webhook sender, sweeper and metrics, started and stopped together.
The API builds one and calls the job functions in service.jobs.service with it.

Embedded mode runs the worker pool in this process tree. Distributed mode (MESHBAKE_QUEUE=redis://…) runs no
workers here: each new job's message goes to Dramatiq once its row is committed, `meshbake worker` processes bake,
and a reconciler keeps the broker in step with the job table. Everything else (the API, SSE, cancel, the cache,
idempotency, webhooks, retention) is the same code on the same job table."""
from __future__ import annotations

import logging
import secrets
import shutil
import threading
from pathlib import Path

from .config import ServiceConfig
from .db import make_engine
from .jobs.models import SUCCEEDED, TERMINAL
from .jobs.store import JobStore
from .metrics import Metrics
from .storage import make_storage
from .uploads.archive import ZipLimits
from .webhooks.sender import WebhookSender
from .workers.pool import WorkerPool

log = logging.getLogger("meshbake.service")


class Service:
    FOLLOW = 0.5  # seconds between reads of new status events, for the metrics

    def __init__(self, config: ServiceConfig):
        self.config = config
        self.data = Path(config.data).resolve()
        self.data.mkdir(parents=True, exist_ok=True)
        self.engine = make_engine(config.resolved_database_url)
        self.store = JobStore(self.engine, retention_seconds=config.retention_seconds)
        self.storage = make_storage(config)
        self.zip_limits = ZipLimits(config.max_unzipped_bytes, config.max_zip_ratio, config.max_zip_members)
        self.metrics = Metrics(self)
        self.queue = self.reconciler = None
        if config.distributed:
            from .queue.broker import DramatiqQueue
            from .queue.reconciler import Reconciler

            if config.database_url is None:
                log.warning("distributed mode without MESHBAKE_DATABASE_URL: the job store is SQLite in %s, which "
                            "only workers that share that file can see", self.data)
            self.queue = DramatiqQueue(config)
            self.reconciler = Reconciler(self.store, self.queue, config)
            self.pool = RemoteWorkers(self.queue)
        else:
            self.pool = WorkerPool(config, self.store, self.metrics, work_root=self.data / "work")
        self.webhooks = WebhookSender(config, self.store, self.metrics)
        self.files_lock = threading.Lock()  # between storing uploads for a new job and sweeping unreferenced files
        self._sweep_lock = self.files_lock
        if config.distributed and self.engine.dialect.name == "postgresql":
            # Several API replicas share the files: submissions hold the lock shared (they run side by side), a
            # sweep holds it exclusively, across every process on the database.
            self.files_lock = AdvisoryLock(self.engine, shared=True)
            self._sweep_lock = AdvisoryLock(self.engine, shared=False)
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._started = False

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        self.store.create_schema()
        shutil.rmtree(self.data / "ingest", ignore_errors=True)
        # Partial writes a crash left behind. A storage shared with other processes (distributed mode) may hold
        # their writes in progress: only old ones are swept there.
        self.storage.sweep_tmp(3600 if self.queue is not None else 0)
        self.pool.start()
        if self.reconciler is not None:
            self.reconciler.start()
        self.webhooks.start()
        for target, name in ((self._follow, "meshbake-metrics"), (self._sweep_loop, "meshbake-sweeper")):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        self._started = True
        if self.queue is not None:
            log.info("meshbake service started (distributed: queue %s:%s), data in %s", self.config.queue_namespace,
                     self.config.queue_name, self.data)
        else:
            log.info("meshbake service started: %d worker(s), data in %s", self.config.workers, self.data)

    def stop(self) -> None:
        if not self._started:
            return
        self._stop.set()
        if self.reconciler is not None:
            self.reconciler.stop()
        self.pool.stop()
        self.webhooks.stop()
        for t in self._threads:
            t.join(5)
        if self.queue is not None:
            self.queue.close()
        self.engine.dispose()
        self._started = False

    # ------------------------------------------------------------------ health
    def readiness(self) -> dict:
        try:
            store_ok = self.store.ping()
        except Exception as exc:
            store_ok, error = False, f"{type(exc).__name__}: {exc}"
        else:
            error = None
        workers = self.pool.counts()
        if self.queue is None:
            ready = store_ok and workers["warm"] > 0
            return {"ready": ready, "store": "ok" if store_ok else error, "workers": workers}
        # Distributed: the API takes jobs whenever the store and the queue answer; they wait for a worker.
        try:
            queue = "ok" if self.queue.ping() else "no answer"
        except Exception as exc:
            queue = f"{type(exc).__name__}: {exc}"
        return {"ready": store_ok and queue == "ok", "store": "ok" if store_ok else error, "queue": queue,
                "workers": workers}

    # ------------------------------------------------------------------ queue
    def announce(self, job_id: str) -> None:
        """A queued job's row is committed: send its message (distributed mode). If the broker does not answer,
        the job is still safe in the table, and the reconciler sends its message once the broker is back."""
        if self.queue is None:
            return
        try:
            self.queue.enqueue(job_id)
        except Exception as exc:
            log.warning("job %s: message not sent (%s: %s); the reconciler will send it", job_id,
                        type(exc).__name__, exc)

    # ------------------------------------------------------------------ files
    def scratch_dir(self) -> Path:
        path = self.data / "ingest" / secrets.token_hex(8)
        path.mkdir(parents=True)
        return path

    def collect_files(self, *, result_keys=(), upload_keys=()) -> None:
        """Delete results and uploads that no remaining (unexpired) job refers to."""
        from .jobs.service import result_prefix

        with self._sweep_lock:
            for key in set(result_keys) - self.store.referenced_results(list(set(result_keys))):
                for name in list(self.storage.list(result_prefix(key))):
                    self.storage.delete(name)
            for key in set(upload_keys) - self.store.referenced_uploads(list(set(upload_keys))):
                self.storage.delete(key)

    def sweep(self) -> int:
        """Expire finished jobs past their retention and remove the files only they used."""
        expired = self.store.expire_due()
        if expired:
            self.collect_files(result_keys=[j.result_key for j in expired],
                               upload_keys=[v["key"] for j in expired for v in j.inputs.values()])
            log.info("swept %d expired job(s)", len(expired))
        self.storage.sweep_tmp(3600)
        return len(expired)

    def _sweep_loop(self) -> None:
        while not self._stop.wait(self.config.sweep_interval):
            try:
                self.sweep()
            except Exception:
                log.exception("sweep failed")

    def _follow(self) -> None:
        last = self.store.last_event_id()
        while not self._stop.wait(self.FOLLOW):
            try:
                for event in self.store.status_events_after(last):
                    last = event.id
                    if event.status not in TERMINAL:
                        continue
                    seconds = None
                    if event.status == SUCCEEDED and not (event.detail or {}).get("cache_hit"):
                        job = self.store.get(event.job_id)
                        if job is not None and job.started_at and job.finished_at:
                            seconds = (job.finished_at - job.started_at).total_seconds()
                    self.metrics.finished(event.status, seconds)
            except Exception:
                log.exception("metrics follower failed")


class AdvisoryLock:
    """A PostgreSQL session-level advisory lock, shared or exclusive, as a context manager. It lives on a pooled
    connection of its own for as long as it is held, and goes with that connection if the process dies."""

    KEY = 0x6D62_6669  # "mbfi": the files of uploads and results

    def __init__(self, engine, *, shared: bool):
        self.engine, self.shared = engine, shared
        self._local = threading.local()

    def __enter__(self):
        from sqlalchemy import text

        conn = self.engine.connect()
        try:
            conn.execute(text(f"SELECT pg_advisory_lock{'_shared' if self.shared else ''}(:k)"), {"k": self.KEY})
            conn.commit()
        except BaseException:
            conn.close()
            raise
        self._local.__dict__.setdefault("held", []).append(conn)
        return self

    def __exit__(self, *exc):
        from sqlalchemy import text

        conn = self._local.held.pop()
        try:
            conn.execute(text(f"SELECT pg_advisory_unlock{'_shared' if self.shared else ''}(:k)"), {"k": self.KEY})
            conn.commit()
        except BaseException:
            conn.invalidate()  # never back to the pool with the lock still held
            raise
        finally:
            conn.close()
        return False


class RemoteWorkers:
    """Distributed mode's stand-in for the worker pool: the `meshbake worker` processes that registered in Redis."""

    def __init__(self, queue):
        self.queue = queue

    def start(self) -> None:
        pass

    def stop(self) -> None:
        pass

    def pids(self) -> list[int]:
        return []

    def counts(self) -> dict[str, int]:
        try:
            return self.queue.worker_counts()
        except Exception:
            return {"configured": 0, "alive": 0, "warm": 0}

"""The embedded service: the store, storage, worker pool, webhook sender, sweeper and metrics, started and
stopped together. The API builds one and calls the job functions in service.jobs.service with it."""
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
from .storage import LocalStorage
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
        self.storage = LocalStorage(self.data)
        self.zip_limits = ZipLimits(config.max_unzipped_bytes, config.max_zip_ratio, config.max_zip_members)
        self.metrics = Metrics(self)
        self.pool = WorkerPool(config, self.store, self.metrics, work_root=self.data / "work")
        self.webhooks = WebhookSender(config, self.store, self.metrics)
        self.files_lock = threading.Lock()  # between storing uploads for a new job and sweeping unreferenced files
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._started = False

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        self.store.create_schema()
        shutil.rmtree(self.data / "ingest", ignore_errors=True)
        self.storage.sweep_tmp(0)
        self.pool.start()
        self.webhooks.start()
        for target, name in ((self._follow, "meshbake-metrics"), (self._sweep_loop, "meshbake-sweeper")):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        self._started = True
        log.info("meshbake service started: %d worker(s), data in %s", self.config.workers, self.data)

    def stop(self) -> None:
        if not self._started:
            return
        self._stop.set()
        self.pool.stop()
        self.webhooks.stop()
        for t in self._threads:
            t.join(5)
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
        ready = store_ok and workers["warm"] > 0
        return {"ready": ready, "store": "ok" if store_ok else error, "workers": workers}

    # ------------------------------------------------------------------ files
    def scratch_dir(self) -> Path:
        path = self.data / "ingest" / secrets.token_hex(8)
        path.mkdir(parents=True)
        return path

    def collect_files(self, *, result_keys=(), upload_keys=()) -> None:
        """Delete results and uploads that no remaining (unexpired) job refers to."""
        from .jobs.service import result_prefix

        with self.files_lock:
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

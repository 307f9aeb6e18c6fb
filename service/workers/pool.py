"""The supervisor: spawns the worker processes, replaces those that die, re-queues (or fails) their jobs,
re-queues jobs whose lease expired, and kills a worker whose canceled bake does not stop in time."""
from __future__ import annotations

import logging
import multiprocessing
import os
import secrets
import shutil
import signal
import socket
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from .worker import EXIT_PARENT_GONE, EXIT_WARM_UP_FAILED, WorkerSpec, worker_main

log = logging.getLogger("meshbake.supervisor")


def describe_exit(code: int | None, warm: bool) -> str:
    if code is None:
        return "worker vanished"
    if code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = "unknown signal"
        return f"worker exited with signal {-code} ({name})"
    if code == EXIT_WARM_UP_FAILED:
        return "worker failed to warm up"
    if code == EXIT_PARENT_GONE:
        return "worker lost its supervisor"
    return f"worker exited with code {code}" + ("" if warm else " during warm-up")


@dataclass
class Slot:
    index: int
    generation: int = 0
    worker_id: str = ""
    process: multiprocessing.process.BaseProcess | None = None
    ready: object = None  # receiving end of the worker's pipe
    warm: bool = False
    respawn_at: float = 0.0
    backoff: float = 0.0
    workdir: Path | None = None
    restarts: int = 0
    started: float = field(default_factory=time.monotonic)


class WorkerPool:
    MONITOR = 0.2  # seconds between looks at the workers
    EXPIRY_CHECK = 1.0

    def __init__(self, config, store, metrics, *, work_root: Path, target=worker_main, on_requeued=None,
                 processes: int | None = None):
        """target(spec, ready) is each worker process's main: the embedded worker, or `meshbake worker`'s
        Dramatiq worker (service/workers/distributed.py). on_requeued(job_ids) hears of every job this supervisor
        put back in the queue (there the jobs need a new message)."""
        self.config, self.store, self.metrics = config, store, metrics
        self.target, self.on_requeued = target, on_requeued
        self.ctx = multiprocessing.get_context("spawn")
        self.instance = f"{socket.gethostname()}-{os.getpid()}-{secrets.token_hex(3)}"
        self.work_root = Path(work_root)
        self.slots = [Slot(i) for i in range(config.workers if processes is None else processes)]
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        shutil.rmtree(self.work_root, ignore_errors=True)  # left by a previous run; its jobs' leases will expire
        self.work_root.mkdir(parents=True, exist_ok=True)
        for slot in self.slots:
            self._spawn(slot)
        self._thread = threading.Thread(target=self._monitor, name="meshbake-supervisor", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 15.0) -> None:
        self._stopping.set()
        if self._thread is not None:
            self._thread.join(5)
        for slot in self.slots:  # SIGTERM: workers cancel their bake, give the job back to the queue, and exit
            if slot.process is not None and slot.process.is_alive():
                slot.process.terminate()
        deadline = time.monotonic() + timeout
        for slot in self.slots:
            if slot.process is not None:
                slot.process.join(max(0.0, deadline - time.monotonic()))
        for slot in self.slots:
            p = slot.process
            if p is not None and p.is_alive():
                log.warning("worker %s did not stop in %.0f s; killing it", slot.worker_id, timeout)
                p.kill()
                p.join(5)
            if p is not None:
                self._requeued(self.store.lost_worker(slot.worker_id, "service stopped during the bake",
                                                      self.config.max_attempts))
            if slot.ready is not None:
                slot.ready.close()

    # ------------------------------------------------------------------ state
    def counts(self) -> dict[str, int]:
        alive = warm = 0
        for slot in self.slots:
            p = slot.process
            if p is not None and p.is_alive():
                alive += 1
                warm += self._is_warm(slot)
        return {"configured": len(self.slots), "alive": alive, "warm": warm}

    def pids(self) -> list[int]:
        return [s.process.pid for s in self.slots if s.process is not None and s.process.is_alive()]

    # ------------------------------------------------------------------ internals
    def _requeued(self, changes) -> None:
        ids = [job_id for job_id, status in changes if status == "queued"]
        if ids and self.on_requeued is not None:
            try:
                self.on_requeued(ids)
            except Exception:  # the broker is away: the reconciler sends them when it is back
                log.exception("could not announce re-queued jobs %s", ids)

    def _is_warm(self, slot: Slot) -> bool:
        with self._lock:  # the API's readiness check and the monitor both ask
            if not slot.warm and slot.ready is not None:
                try:
                    if slot.ready.poll():
                        slot.warm = slot.ready.recv() == "warm"
                except (EOFError, OSError):
                    pass
            return slot.warm

    def _spawn(self, slot: Slot) -> None:
        slot.generation += 1
        slot.worker_id = f"{self.instance}/w{slot.index}.{slot.generation}"
        slot.workdir = self.work_root / f"w{slot.index}.{slot.generation}"
        c = self.config
        spec = WorkerSpec(
            worker_id=slot.worker_id, database_url=c.resolved_database_url, data=str(Path(c.data).resolve()),
            workdir=str(slot.workdir), threads=c.threads_per_worker(), lease_seconds=c.lease_seconds,
            poll_interval=c.poll_interval, parent_pid=os.getpid(), zip_max_total=c.max_unzipped_bytes,
            zip_max_ratio=c.max_zip_ratio, zip_max_members=c.max_zip_members, retention_seconds=c.retention_seconds,
            storage=c.storage, s3_endpoint_url=c.s3_endpoint_url, s3_region=c.s3_region, max_attempts=c.max_attempts)
        slot.ready, sender = self.ctx.Pipe(duplex=False)
        slot.warm = False
        slot.process = self.ctx.Process(target=self.target, args=(spec, sender),
                                        name=f"meshbake-worker-{slot.index}", daemon=True)
        slot.process.start()
        sender.close()  # the worker holds the only sending end
        slot.started = time.monotonic()
        log.info("started worker %s (pid %d, %d threads)", slot.worker_id, slot.process.pid, spec.threads)

    def _reap(self, slot: Slot) -> None:
        p = slot.process
        warm = self._is_warm(slot)
        reason = describe_exit(p.exitcode, warm)
        p.join(0)
        slot.process = None
        with self._lock:
            slot.ready.close()
            slot.ready, slot.warm = None, False
        if slot.workdir is not None:
            shutil.rmtree(slot.workdir, ignore_errors=True)
        changes = self.store.lost_worker(slot.worker_id, reason, self.config.max_attempts)
        for job_id, status in changes:
            log.warning("job %s: %s; now %s", job_id, reason, status)
        self._requeued(changes)
        if self._stopping.is_set():
            return
        slot.restarts += 1
        self.metrics.worker_restart()
        # A worker that dies before it is warm would die again at once: back off, up to a minute.
        slot.backoff = 0.0 if warm else min(60.0, max(1.0, slot.backoff * 2))
        slot.respawn_at = time.monotonic() + slot.backoff
        log.warning("%s (%s); replacing it%s", reason, slot.worker_id,
                    f" in {slot.backoff:.0f} s" if slot.backoff else "")

    def _enforce_cancels(self) -> None:
        by_id = {s.worker_id: s for s in self.slots if s.process is not None}
        for job_id, owner in self.store.overdue_cancels(self.config.cancel_grace):
            slot = by_id.get(owner)
            if slot is None:
                continue  # another instance's worker, or one already gone: its lease will expire
            reason = (f"canceled by request; the bake did not stop within {self.config.cancel_grace:g} s, "
                      "so its worker was replaced")
            if self.store.force_cancel(job_id, reason):
                log.warning("job %s: %s", job_id, reason)
                slot.process.kill()

    def _enforce_time_limit(self) -> None:
        """Fail a bake that has run past MESHBAKE_JOB_TIMEOUT and replace its worker: a stuck kernel does not
        look at its cancel flag, so only the process can be stopped."""
        limit = self.config.job_timeout
        if not limit:
            return
        from ..jobs.models import utcnow
        from ..problems import problem

        by_id = {s.worker_id: s for s in self.slots if s.process is not None}
        for job in self.store.list(None, status="running", limit=1000):
            slot = by_id.get(job.lease_owner)
            if slot is None:
                continue  # another instance's worker
            began = [e.at for e in self.store.events_after(job.id) if e.kind == "status" and e.status == "running"]
            if not began or (utcnow() - began[-1]).total_seconds() <= limit:
                continue
            detail = (f"the bake ran longer than the time limit of {limit:g} s (MESHBAKE_JOB_TIMEOUT) and was "
                      "stopped; its worker was replaced")
            if self.store.fail(job.id, slot.worker_id, problem(422, "Time limit exceeded", detail,
                                                               slug="time-limit-exceeded",
                                                               limit="MESHBAKE_JOB_TIMEOUT", limit_value=limit)):
                log.warning("job %s: %s", job.id, detail)
                slot.process.kill()

    def _monitor(self) -> None:
        last_expiry = 0.0
        while not self._stopping.is_set():
            try:
                for slot in self.slots:
                    if slot.process is not None and not slot.process.is_alive():
                        self._reap(slot)
                    if slot.process is None and not self._stopping.is_set() and time.monotonic() >= slot.respawn_at:
                        self._spawn(slot)
                self._enforce_cancels()
                self._enforce_time_limit()
                if time.monotonic() - last_expiry >= self.EXPIRY_CHECK:
                    last_expiry = time.monotonic()
                    changes = self.store.requeue_expired(self.config.max_attempts)
                    for job_id, status in changes:
                        log.warning("job %s: lease expired; now %s", job_id, status)
                    self._requeued(changes)
            except Exception:
                log.exception("supervisor step failed")
            self._stopping.wait(self.MONITOR)

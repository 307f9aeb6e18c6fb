"""`meshbake worker`: the bake workers of distributed mode, as Dramatiq workers on Redis.

The command is a small supervisor (the embedded mode's own, pool.py) over worker processes, one by default. Each
process sets its numba threads (all the cores it may use, or MESHBAKE_THREADS), compiles or loads the kernels
(baker.pipeline.warm_up), then runs a Dramatiq worker with one thread: one bake at a time per process, prefetching
no message it cannot start at once. The kernels release the GIL (nogil=True), so the broker's heartbeats, the
lease's heartbeat and the cancel checks all keep running during a long bake.

A message names a job. The worker claims the job's row if it is queued (a duplicate, a late or a stale message
claims nothing and is acked), then bakes it with the very code the embedded workers run (worker.run_job):
progress goes to the job store, cancels are read from it, a worker that dies is seen by its supervisor (or, when
the whole machine is gone, by the lease running out) and its job queued again.

How a bake ends decides what becomes of its message:
- succeeded, canceled, or failed because of its input: acked, never retried;
- storage unreachable (worker.run_job queued the job again, counting a try): the actor raises RetryLater and
  Dramatiq sends the message again after its backoff (MESHBAKE_RETRY_BACKOFF, doubling);
- the same with the tries spent (MESHBAKE_MAX_ATTEMPTS; the job is failed with every reason): GiveUp, and the
  message is dead-lettered;
- the worker told to stop (SIGTERM) mid-bake: the job goes back to the queue without spending a try, and a new
  message is sent for it before this one is acked.
"""
from __future__ import annotations

import functools
import json
import logging
import os
import signal
import socket
import sys
import threading
import time
import traceback
from pathlib import Path

from .worker import EXIT_WARM_UP_FAILED, WorkerSpec, _die_with_parent, _test_hook, run_job

log = logging.getLogger("meshbake.worker")

REGISTER_EVERY = 5.0  # seconds between a supervisor's "alive" notes in Redis (they expire after three)
HEALTH_FILE = "worker-health"  # touched in DATA by a healthy supervisor; the container HEALTHCHECK reads it


def _last_reason(store, job_id: str) -> str:
    rows = [e for e in store.events_after(job_id) if e.kind == "status"]
    return ((rows[-1].detail or {}).get("reason") or "") if rows else ""


def handle_message(ctx, job_id: str) -> None:
    """The actor's body: claim the job if it is queued, bake it, and tell Dramatiq how it ended."""
    from sqlalchemy.exc import SQLAlchemyError

    from ..jobs.models import FAILED, QUEUED
    from ..queue.broker import GiveUp, RetryLater

    spec, store = ctx["spec"], ctx["store"]
    try:
        job = store.claim_job(job_id, spec.worker_id, spec.lease_seconds, pid=os.getpid())
    except SQLAlchemyError as exc:  # the database is away: the message comes back after its backoff
        raise RetryLater(f"job store unreachable: {type(exc).__name__}") from exc
    if job is None:
        now = store.get(job_id)
        if now is not None and now.status == FAILED and _given_up(now):
            # A stale message of a job given up on the infrastructure (a dead worker's, handed back by Dramatiq):
            # it joins the job's other messages among the dead letters.
            raise GiveUp(now.error.get("detail", "given up"))
        log.info("job %s: not queued (finished, running elsewhere, canceled or deleted); message dropped", job_id)
        return
    try:
        run_job(spec, store, ctx["storage"], ctx["zip_limits"], job, ctx["shutdown"], ctx["hook"], ctx["pipeline"])
    except BaseException as exc:
        from dramatiq.middleware import TimeLimitExceeded

        if isinstance(exc, TimeLimitExceeded):  # Dramatiq's backstop for MESHBAKE_JOB_TIMEOUT
            from ..problems import problem

            store.fail(job_id, spec.worker_id, problem(422, "Time limit exceeded", "the bake ran longer than its "
                                                       "time limit (MESHBAKE_JOB_TIMEOUT)", slug="time-limit"))
            return
        raise
    after = store.get(job_id)
    if after is None:
        return
    if after.status == QUEUED:
        reason = _last_reason(store, job_id)
        if reason.startswith("storage unreachable"):
            raise RetryLater(reason)
        ctx["queue"].enqueue(job_id)  # given back at shutdown: a new message, then this one is acked
    elif after.status == FAILED and _given_up(after):
        raise GiveUp(after.error.get("detail", "infrastructure failure"))


def _given_up(job) -> bool:
    """Failed after its tries were spent on the infrastructure: storage unreachable, or its workers lost."""
    return (job.error or {}).get("type", "").endswith((":infrastructure", ":worker-lost"))


def process_main(config_json: str, spec: WorkerSpec, ready) -> None:
    """One worker process (spawned by the supervisor): warm up, then run a one-thread Dramatiq worker."""
    from service.config import ServiceConfig

    _die_with_parent(spec.parent_pid)
    config = ServiceConfig.model_validate_json(config_json)
    shutdown = threading.Event()
    warm = False

    def on_sigterm(*_):
        shutdown.set()
        if not warm:
            raise SystemExit(0)

    signal.signal(signal.SIGTERM, on_sigterm)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    logging.basicConfig(level=logging.INFO, format=f"%(asctime)s {spec.worker_id} %(levelname)s %(message)s")
    logging.getLogger("dramatiq").setLevel(logging.WARNING)
    try:
        import numba

        numba.set_num_threads(min(spec.threads, numba.config.NUMBA_NUM_THREADS))
        from baker import pipeline

        t0 = time.monotonic()
        pipeline.keep_freed_memory()  # bake after bake without faulting in fresh pages each time
        pipeline.warm_up()
        log.info("warm in %.1f s with %d threads", time.monotonic() - t0, numba.get_num_threads())
    except Exception:
        log.error("warm-up failed:\n%s", traceback.format_exc())
        sys.exit(EXIT_WARM_UP_FAILED)

    import dramatiq

    from ..db import make_engine
    from ..jobs.store import JobStore
    from ..queue.broker import ACTOR_NAME, DramatiqQueue, time_limit_ms
    from ..storage import make_storage
    from ..uploads.archive import ZipLimits

    queue = DramatiqQueue(config)
    ctx = {
        "spec": spec, "queue": queue, "shutdown": shutdown, "pipeline": pipeline, "hook": _test_hook(),
        "store": JobStore(make_engine(spec.database_url), retention_seconds=spec.retention_seconds),
        "storage": make_storage(spec),
        "zip_limits": ZipLimits(spec.zip_max_total, spec.zip_max_ratio, spec.zip_max_members),
    }
    dramatiq.actor(functools.partial(handle_message, ctx), broker=queue.broker, actor_name=ACTOR_NAME,
                   queue_name=config.queue_name, time_limit=time_limit_ms(config))
    worker = dramatiq.Worker(queue.broker, worker_threads=1, worker_timeout=500)
    worker.queue_prefetch = 1  # hold no message that another, idle, worker could start now
    worker.start()
    warm = True
    ready.send("warm")
    ready.close()
    log.info("consuming %s:%s", config.queue_namespace, config.queue_name)
    while not shutdown.wait(1.0):
        pass
    worker.stop(timeout=30_000)
    ctx["store"].engine.dispose()
    queue.close()


class _NoMetrics:
    def worker_restart(self) -> None:
        pass


def main(config, *, processes: int = 1) -> int:
    """`meshbake worker`: migrate, then supervise `processes` Dramatiq worker processes until SIGTERM/SIGINT."""
    from ..db import make_engine
    from ..jobs.store import JobStore
    from ..queue.broker import DramatiqQueue
    from ..queue.reconciler import Reconciler
    from .pool import WorkerPool

    if not config.distributed:
        print("meshbake worker: MESHBAKE_QUEUE is not set; it needs a Redis URL (redis://host:6379/0). Without "
              "one, `meshbake serve --workers N` runs the workers in the server.", file=sys.stderr)
        return 2
    data = Path(config.data).resolve()
    data.mkdir(parents=True, exist_ok=True)
    if config.database_url is None:
        log.warning("MESHBAKE_DATABASE_URL is not set: this worker uses SQLite in %s, which only processes that "
                    "share that file see; jobs submitted to a server with another job store never reach it", data)
    store = JobStore(make_engine(config.resolved_database_url), retention_seconds=config.retention_seconds)
    store.create_schema()
    queue = DramatiqQueue(config)
    threads = config.threads or max(1, _cores() // processes)
    config = config.model_copy(update={"threads": threads})
    _clear_stale_work(data / "work")
    pool = WorkerPool(config, store, _NoMetrics(), work_root=data / "work" / f"worker-{os.getpid()}",
                      target=functools.partial(process_main, config.model_dump_json()),
                      on_requeued=queue.enqueue_many, processes=processes)
    reconciler = Reconciler(store, queue, config)
    instance = f"{socket.gethostname()}-{os.getpid()}"
    health = data / HEALTH_FILE
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    pool.start()
    reconciler.start()  # where no API runs, the workers still recover lost messages
    log.info("meshbake worker: %d process(es), %d numba thread(s) each, queue %s:%s", processes, threads,
             config.queue_namespace, config.queue_name)
    try:
        while True:
            counts = pool.counts()
            try:
                queue.register_workers(instance, counts, ttl=3 * REGISTER_EVERY)
                if counts["warm"] > 0:
                    health.write_text(json.dumps({**counts, "at": time.time()}))
            except Exception as exc:
                log.warning("could not register with Redis: %s: %s", type(exc).__name__, exc)
            # Often while the processes warm up (so readiness shows them soon), then every few seconds.
            if stop.wait(REGISTER_EVERY if counts["warm"] == counts["configured"] else 0.5):
                break
    finally:
        reconciler.stop()
        pool.stop()
        try:
            queue.unregister_workers(instance)
        except Exception:
            pass
        health.unlink(missing_ok=True)
        store.engine.dispose()
        queue.close()
    return 0


def _clear_stale_work(root: Path) -> None:
    """Scratch folders of `meshbake worker`s on this machine that are gone (several may share one DATA)."""
    import shutil

    for folder in root.glob("worker-*") if root.is_dir() else []:
        pid = folder.name.partition("-")[2]
        if pid.isdigit() and not Path(f"/proc/{pid}").exists():
            shutil.rmtree(folder, ignore_errors=True)


def _cores() -> int:
    from ..config import available_cores

    return available_cores()

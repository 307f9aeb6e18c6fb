"""One worker process: set its thread count, warm the kernels, then claim and bake one job at a time.

Spawned (never forked) by the supervisor in pool.py. It talks to the job store directly; a heartbeat thread renews
the job's lease and watches the cancel flag (numba kernels release the GIL, so the thread runs during a bake).

Test-only hook: MESHBAKE_TEST_HOOK, read only here, makes a job's first attempt pause inside the bake's first
progress callback, so that tests can cancel or kill a bake that is surely running (a retry runs at full speed).
"stall:S" pauses up to S seconds and gives up the pause when the bake is canceled; "hang:S" pauses S seconds and
ignores cancels (as a stuck kernel would). Never set it in production.
"""
from __future__ import annotations

import logging
import os
import shutil
import signal
import sys
import threading
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger("meshbake.worker")

EXIT_WARM_UP_FAILED = 3
EXIT_PARENT_GONE = 4


@dataclass(frozen=True)
class WorkerSpec:
    worker_id: str
    database_url: str
    data: str
    workdir: str
    threads: int
    lease_seconds: float
    poll_interval: float
    parent_pid: int
    zip_max_total: int
    zip_max_ratio: float
    zip_max_members: int
    retention_seconds: float
    storage: str | None = None  # MESHBAKE_STORAGE (None: the data folder), and how to reach an S3 bucket
    s3_endpoint_url: str | None = None
    s3_region: str | None = None
    max_attempts: int = 3  # tries of a job whose storage did not answer


def _die_with_parent(parent_pid: int) -> None:
    """Linux: the kernel kills this process when the supervisor's thread dies (even by SIGKILL)."""
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL("libc.so.6", use_errno=True)
            libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except OSError:
            pass
    if os.getppid() != parent_pid:
        os._exit(EXIT_PARENT_GONE)


def _test_hook() -> tuple[str, float] | None:
    value = os.environ.get("MESHBAKE_TEST_HOOK", "")
    if not value:
        return None
    mode, _, seconds = value.partition(":")
    if mode not in ("stall", "hang"):
        return None
    return mode, float(seconds or 1)


class Heartbeat(threading.Thread):
    """Renews the lease, and raises `stop` when the job is canceled, lost or deleted, or the service stops."""

    CHECK = 0.25  # seconds between looks at the cancel flag

    def __init__(self, store, job_id: str, worker_id: str, lease: float, shutdown, parent_pid: int):
        super().__init__(name=f"heartbeat-{job_id}", daemon=True)
        self.store, self.job_id, self.worker_id, self.lease = store, job_id, worker_id, lease
        self.shutdown, self.parent_pid = shutdown, parent_pid
        self.stop = threading.Event()
        self.lost = False  # the job is no longer ours (lease taken, deleted)
        self._done = threading.Event()

    def run(self):
        renew_every = max(self.CHECK, self.lease / 3)
        last_renew = time.monotonic()
        while not self._done.wait(self.CHECK):
            if os.getppid() != self.parent_pid:
                os._exit(EXIT_PARENT_GONE)
            try:
                if time.monotonic() - last_renew >= renew_every:
                    ours, cancel = self.store.heartbeat(self.job_id, self.worker_id, self.lease)
                    last_renew = time.monotonic()
                    self.lost = not ours
                    stop = cancel or not ours
                else:
                    stop = self.store.should_stop(self.job_id, self.worker_id)
            except Exception:  # the database is busy or away: try again, the lease has slack
                log.exception("heartbeat for %s failed", self.job_id)
                continue
            if stop or self.shutdown.is_set():
                self.stop.set()

    def finish(self):
        self._done.set()
        self.join(timeout=5)


def worker_main(spec: WorkerSpec, ready) -> None:
    """`ready` is the sending end of a pipe: one message once warm. SIGTERM asks for a graceful stop: the bake
    in hand is canceled and its job goes back to the queue."""
    _die_with_parent(spec.parent_pid)
    shutdown, warm = threading.Event(), False

    def on_sigterm(*_):
        shutdown.set()
        if not warm:  # nothing in hand: no need to sit out a warm-up that may take long
            raise SystemExit(0)

    signal.signal(signal.SIGTERM, on_sigterm)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group; the supervisor stops us
    logging.basicConfig(level=logging.INFO, format=f"%(asctime)s {spec.worker_id} %(levelname)s %(message)s")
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

    from ..db import make_engine
    from ..jobs.store import JobStore
    from ..storage import make_storage
    from ..uploads.archive import ZipLimits

    store = JobStore(make_engine(spec.database_url), retention_seconds=spec.retention_seconds)
    storage = make_storage(spec)
    zip_limits = ZipLimits(spec.zip_max_total, spec.zip_max_ratio, spec.zip_max_members)
    hook = _test_hook()
    warm = True
    ready.send("warm")
    ready.close()
    while not shutdown.is_set():
        try:
            job = store.claim(spec.worker_id, spec.lease_seconds, pid=os.getpid())
        except Exception:
            log.exception("claim failed")
            job = None
        if job is None:
            shutdown.wait(spec.poll_interval)
            continue
        run_job(spec, store, storage, zip_limits, job, shutdown, hook, pipeline)


def run_job(spec: WorkerSpec, store, storage, zip_limits, job, shutdown, hook, pipeline) -> None:
    from baker.errors import BakeError, Canceled
    from baker.settings import BakeSettings

    from ..jobs.service import result_prefix
    from ..problems import problem, problem_from_error
    from ..storage import StorageUnavailable
    from ..uploads.ingest import materialize

    log.info("job %s: attempt %d", job.id, job.attempts)
    workdir = Path(spec.workdir) / job.id
    beat = Heartbeat(store, job.id, spec.worker_id, spec.lease_seconds, shutdown, spec.parent_pid)
    beat.start()
    cancel = beat.stop.is_set
    last = {"stage": None, "fraction": -1.0, "at": 0.0, "hooked": False}

    def progress(stage: str, fraction: float) -> None:
        now = time.monotonic()
        if stage != last["stage"] or (fraction - last["fraction"] >= 0.01 and now - last["at"] >= 0.25):
            last.update(stage=stage, fraction=fraction, at=now)
            try:
                store.progress(job.id, spec.worker_id, stage, fraction)
            except Exception:
                log.exception("progress of %s not recorded", job.id)
        if hook and not last["hooked"] and job.attempts == 1:  # test-only: see the module's docstring
            last["hooked"] = True
            mode, seconds = hook
            end = time.monotonic() + seconds
            while time.monotonic() < end and (mode == "hang" or not cancel()):
                time.sleep(0.05)

    try:
        settings = BakeSettings.model_validate(job.settings)
        paths = {role: materialize(storage, role, spec_, workdir, zip_limits) for role, spec_ in job.inputs.items()}
        outdir = workdir / "out"
        outdir.mkdir(parents=True, exist_ok=True)
        t0 = time.monotonic()
        if "high" in paths:
            report, outputs = pipeline.bake_files(paths["low"], paths["high"], outdir, settings,
                                                  cage=paths.get("cage"), progress=progress, cancel=cancel)
        else:  # one file holds both sides (match: name)
            from .one_file import bake_one_file

            report, outputs = bake_one_file(pipeline, paths["low"], outdir, settings, cage=paths.get("cage"),
                                            progress=progress, cancel=cancel)
        seconds = time.monotonic() - t0
    except Canceled:
        if shutdown.is_set() and not store.should_stop(job.id, spec.worker_id):
            store.release(job.id, spec.worker_id)  # the service is stopping: back to the queue, no attempt lost
            log.info("job %s: released at shutdown", job.id)
        else:
            store.canceled(job.id, spec.worker_id)
            log.info("job %s: canceled", job.id)
        return
    except StorageUnavailable as exc:  # the infrastructure's fault, not the input's: queued again while tries are left
        reason = f"storage unreachable ({exc})"
        status = store.retry_later(job.id, spec.worker_id, reason, spec.max_attempts)
        log.warning("job %s: %s; now %s", job.id, reason, status)
        return
    except Exception as exc:
        found = problem_from_error(exc)
        if found is None:
            log.error("job %s: bake crashed:\n%s", job.id, traceback.format_exc())
            found = problem(500, "Bake crashed", f"the bake stopped on an internal error: {type(exc).__name__}: {exc}",
                            slug="bake-crashed")
        # A client sees its own file names, never the server's work folders.
        found["detail"] = str(found.get("detail", "")).replace(f"{workdir}{os.sep}", "").replace(str(workdir), "")
        store.fail(job.id, spec.worker_id, found)
        log.info("job %s: failed: %s", job.id, found["detail"])
        return
    else:
        try:
            files = _publish(storage, result_prefix(job.result_key), outdir, outputs)
        except StorageUnavailable as exc:
            reason = f"storage unreachable ({exc})"
            log.warning("job %s: %s; now %s", job.id, reason,
                        store.retry_later(job.id, spec.worker_id, reason, spec.max_attempts))
            return
        report = {**(report or {}), "cache_hit": False, "service_seconds": round(seconds, 3)}
        if store.succeed(job.id, spec.worker_id, report=report, outputs=files):
            log.info("job %s: succeeded in %.2f s", job.id, seconds)
        else:
            log.info("job %s: finished but no longer ours (canceled, lost or deleted); result dropped", job.id)
    finally:
        beat.finish()
        shutil.rmtree(workdir, ignore_errors=True)


def _publish(storage, prefix: str, outdir: Path, outputs) -> list[dict]:
    """Store every output under the result key, report.json last: its presence marks a whole result. The key is
    the content hash of the inputs and settings and each write is atomic, so a duplicate run (a message run twice,
    a stale worker finishing late) rewrites the same objects, and a reader never sees half of one."""
    sources = {Path(o.path).name: (o.map, o.format, Path(o.path)) for o in outputs}
    if "report.json" not in sources and (outdir / "report.json").is_file():
        sources["report.json"] = ("report", "json", outdir / "report.json")
    for name in sorted(sources, key=lambda n: n == "report.json"):
        storage.put_file(prefix + name, sources[name][2])
    return [{"map": m, "format": f, "filename": name} for name, (m, f, _) in sources.items()]

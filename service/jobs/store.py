"""The job store: the only code that changes a job's status, always in one transaction with an event row.

Workers, the supervisor, the webhook sender, the sweeper and the API all go through it. Every method is one
transaction; objects come back detached (read them, don't write them).
"""
from __future__ import annotations

import contextlib
from datetime import datetime, timedelta
from typing import Iterator, Sequence

from sqlalchemy import Engine, delete, func, select, text, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from ..db import WRITE, is_postgres
from .models import (
    CANCELED,
    FAILED,
    QUEUED,
    RUNNING,
    STATUSES,
    SUCCEEDED,
    TERMINAL,
    TRANSITIONS,
    Base,
    Job,
    JobEvent,
    utcnow,
)


class InvalidTransition(RuntimeError):
    pass


class JobRunning(RuntimeError):
    """The job is running: it must be canceled (and have stopped) before it can be deleted."""


class IdempotencyConflict(RuntimeError):
    """A job with this owner and Idempotency-Key exists already (a race between two equal requests)."""


def _times(n: int) -> str:
    return {1: "once", 2: "twice"}.get(n, f"{n} times")


def give_up_reason(reasons: Sequence[str]) -> str:
    """'worker exited with signal 9 (SIGKILL) twice; giving up', or each reason in turn when they differ."""
    if reasons and all(r == reasons[0] for r in reasons):
        return f"{reasons[0]} {_times(len(reasons))}; giving up"
    return "; ".join(reasons) + "; giving up"


def lost_problem(detail: str) -> dict:
    return {"type": "urn:meshbake:problem:worker-lost", "title": "Worker lost", "status": 500, "detail": detail}


def infrastructure_problem(detail: str) -> dict:
    """A job given up on after failures that were not its input's fault (storage unreachable, …)."""
    return {"type": "urn:meshbake:problem:infrastructure", "title": "Infrastructure failure", "status": 503,
            "detail": detail}


class JobStore:
    def __init__(self, engine: Engine, *, retention_seconds: float = 7 * 86400):
        self.engine = engine
        self.retention = timedelta(seconds=retention_seconds)
        self._write_engine = engine.execution_options(**WRITE)
        self._pg = is_postgres(engine)

    # ----------------------------------------------------------------- plumbing
    def create_schema(self) -> None:
        """Bring the database to the newest migration (Alembic; see service/migrations)."""
        from ..migrations import upgrade

        upgrade(self.engine)

    def ping(self) -> bool:
        with self.engine.connect() as conn:
            conn.execute(text("SELECT 1"))
        return True

    @contextlib.contextmanager
    def _read(self) -> Iterator[Session]:
        with Session(self.engine, expire_on_commit=False) as s, s.begin():
            yield s

    @contextlib.contextmanager
    def _write(self) -> Iterator[Session]:
        with Session(self._write_engine, expire_on_commit=False) as s, s.begin():
            yield s

    def _transition(self, s: Session, job: Job, new: str, now: datetime, **detail) -> None:
        if new not in TRANSITIONS[job.status]:
            raise InvalidTransition(f"job {job.id}: {job.status} -> {new} is not a transition")
        job.status = new
        job.updated_at = now
        if new in TERMINAL:
            job.finished_at = now
            job.expires_at = now + self.retention
            job.lease_owner = None
            job.lease_expires_at = None
            if job.webhook_url:
                job.webhook_state = "pending"
                job.webhook_next_at = now
        s.add(JobEvent(job_id=job.id, at=now, kind="status", status=new, stage=job.progress_stage,
                       fraction=job.progress_fraction, detail={k: v for k, v in detail.items() if v is not None} or None))

    @staticmethod
    def _locked(s: Session, job_id: str, owner: str | None = None) -> Job | None:
        q = select(Job).where(Job.id == job_id)
        if owner is not None:
            q = q.where(Job.owner == owner)
        return s.scalars(q.with_for_update()).first()

    # ----------------------------------------------------------------- submission
    def create(self, *, id: str, owner: str, settings: dict, inputs: dict, result_key: str,
               webhook_url: str | None = None, idempotency_key: str | None = None,
               request_fingerprint: str | None = None, cached_from: Job | None = None) -> Job:
        """A new queued job; or, given `cached_from` (a succeeded job with the same result key), a succeeded one."""
        now = utcnow()
        job = Job(id=id, owner=owner, status=QUEUED, settings=settings, inputs=inputs, result_key=result_key,
                  webhook_url=webhook_url, idempotency_key=idempotency_key,
                  request_fingerprint=request_fingerprint, created_at=now, updated_at=now, progress_fraction=0.0,
                  attempts=0, failures=[], webhook_attempts=0, webhook_log=[], expired=False)
        try:
            with self._write() as s:
                if cached_from is not None:
                    # Only a result that no sweep has claimed counts (the sweeper decides in its own transaction).
                    src = s.scalars(select(Job).where(Job.id == cached_from.id, Job.status == SUCCEEDED,
                                                      Job.expired.is_(False))).first()
                    if src is None:
                        cached_from = None
                s.add(job)
                s.add(JobEvent(job_id=id, at=now, kind="status", status=QUEUED, fraction=0.0))
                s.flush()
                if cached_from is not None:
                    job.report = {**(cached_from.report or {}), "cache_hit": True, "cached_from": cached_from.id}
                    job.outputs = list(cached_from.outputs or [])
                    job.started_at = now
                    job.progress_stage, job.progress_fraction = "done", 1.0
                    # Through running to succeeded, so that the event log reads as for any bake.
                    self._transition(s, job, RUNNING, now, cache_hit=True)
                    self._transition(s, job, SUCCEEDED, now, cache_hit=True)
        except IntegrityError as exc:
            if idempotency_key is not None:
                raise IdempotencyConflict(idempotency_key) from exc
            raise
        return job

    def find_idempotent(self, owner: str, key: str) -> Job | None:
        with self._read() as s:
            return s.scalars(select(Job).where(Job.owner == owner, Job.idempotency_key == key)).first()

    def find_cached(self, owner: str, result_key: str) -> Job | None:
        with self._read() as s:
            return s.scalars(
                select(Job).where(Job.owner == owner, Job.result_key == result_key, Job.status == SUCCEEDED,
                                  Job.expired.is_(False), Job.outputs.is_not(None))
                .order_by(Job.seq.desc()).limit(1)
            ).first()

    def count_queued(self, owner: str) -> int:
        with self._read() as s:
            return s.scalar(select(func.count()).select_from(Job).where(Job.owner == owner, Job.status == QUEUED))

    # ----------------------------------------------------------------- reading
    def get(self, job_id: str, owner: str | None = None) -> Job | None:
        with self._read() as s:
            q = select(Job).where(Job.id == job_id)
            if owner is not None:
                q = q.where(Job.owner == owner)
            return s.scalars(q).first()

    def list(self, owner: str | None, *, status: str | None = None, limit: int = 50,
             before_seq: int | None = None) -> list[Job]:
        """Newest first. Keyset pagination on the submission sequence."""
        with self._read() as s:
            q = select(Job)
            if owner is not None:
                q = q.where(Job.owner == owner)
            if status is not None:
                q = q.where(Job.status == status)
            if before_seq is not None:
                q = q.where(Job.seq < before_seq)
            return list(s.scalars(q.order_by(Job.seq.desc()).limit(limit)))

    def counts_by_status(self) -> dict[str, int]:
        with self._read() as s:
            rows = s.execute(select(Job.status, func.count()).group_by(Job.status)).all()
        counts = dict.fromkeys(STATUSES, 0)
        counts.update({status: n for status, n in rows})
        return counts

    def events_after(self, job_id: str, after_id: int = 0, limit: int = 500) -> list[JobEvent]:
        with self._read() as s:
            return list(s.scalars(select(JobEvent).where(JobEvent.job_id == job_id, JobEvent.id > after_id)
                                  .order_by(JobEvent.id).limit(limit)))

    def status_events_after(self, after_id: int, limit: int = 500) -> list[JobEvent]:
        """Status events of every job, oldest first: what the metrics follower reads."""
        with self._read() as s:
            return list(s.scalars(select(JobEvent).where(JobEvent.id > after_id, JobEvent.kind == "status")
                                  .order_by(JobEvent.id).limit(limit)))

    def last_event_id(self) -> int:
        with self._read() as s:
            return s.scalar(select(func.max(JobEvent.id))) or 0

    # ----------------------------------------------------------------- workers
    def claim(self, worker_id: str, lease_seconds: float, pid: int | None = None) -> Job | None:
        """Take the oldest queued job atomically: UPDATE … WHERE status='queued' … RETURNING, with a lease."""
        now = utcnow()
        with self._write() as s:
            pick = select(Job.seq).where(Job.status == QUEUED, Job.cancel_requested_at.is_(None))
            pick = pick.order_by(Job.seq).limit(1)
            if self._pg:
                pick = pick.with_for_update(skip_locked=True)
            stmt = (
                update(Job)
                .where(Job.seq == pick.scalar_subquery(), Job.status == QUEUED)
                .values(status=RUNNING, lease_owner=worker_id, lease_expires_at=now + timedelta(seconds=lease_seconds),
                        worker_pid=pid, attempts=Job.attempts + 1, updated_at=now,
                        started_at=func.coalesce(Job.started_at, now))
                .returning(Job.id)
                .execution_options(synchronize_session=False)
            )
            job_id = s.execute(stmt).scalar()
            if job_id is None:
                return None
            job = s.scalars(select(Job).where(Job.id == job_id)).one()
            s.add(JobEvent(job_id=job_id, at=now, kind="status", status=RUNNING, stage=job.progress_stage,
                           fraction=job.progress_fraction, detail={"attempt": job.attempts}))
            return job

    def claim_job(self, job_id: str, worker_id: str, lease_seconds: float, pid: int | None = None) -> Job | None:
        """Take one given job, if it is queued (the distributed worker's claim: its message names the job).
        None when it is not queued: running elsewhere, finished, canceled or deleted; the message is then a
        duplicate and is dropped."""
        now = utcnow()
        with self._write() as s:
            stmt = (
                update(Job)
                .where(Job.id == job_id, Job.status == QUEUED, Job.cancel_requested_at.is_(None))
                .values(status=RUNNING, lease_owner=worker_id, lease_expires_at=now + timedelta(seconds=lease_seconds),
                        worker_pid=pid, attempts=Job.attempts + 1, updated_at=now,
                        started_at=func.coalesce(Job.started_at, now))
                .execution_options(synchronize_session=False)
            )
            if not s.execute(stmt).rowcount:
                return None
            job = s.scalars(select(Job).where(Job.id == job_id)).one()
            s.add(JobEvent(job_id=job_id, at=now, kind="status", status=RUNNING, stage=job.progress_stage,
                           fraction=job.progress_fraction, detail={"attempt": job.attempts}))
            return job

    def heartbeat(self, job_id: str, worker_id: str, lease_seconds: float) -> tuple[bool, bool]:
        """Renew the lease. Returns (still ours, cancel requested)."""
        now = utcnow()
        with self._write() as s:
            n = s.execute(
                update(Job).where(Job.id == job_id, Job.lease_owner == worker_id, Job.status == RUNNING)
                .values(lease_expires_at=now + timedelta(seconds=lease_seconds))
                .execution_options(synchronize_session=False)
            ).rowcount
            if not n:
                return False, True
            cancel = s.scalar(select(Job.cancel_requested_at).where(Job.id == job_id))
            return True, cancel is not None

    def should_stop(self, job_id: str, worker_id: str) -> bool:
        """A cheap read for the bake's cancel callback: canceled, lost or deleted."""
        with self._read() as s:
            row = s.execute(select(Job.status, Job.lease_owner, Job.cancel_requested_at)
                            .where(Job.id == job_id)).first()
        return row is None or row.status != RUNNING or row.lease_owner != worker_id or row.cancel_requested_at is not None

    def progress(self, job_id: str, worker_id: str, stage: str, fraction: float) -> bool:
        now = utcnow()
        fraction = min(1.0, max(0.0, float(fraction)))
        with self._write() as s:
            n = s.execute(
                update(Job).where(Job.id == job_id, Job.lease_owner == worker_id, Job.status == RUNNING)
                .values(progress_stage=stage, progress_fraction=fraction, updated_at=now)
                .execution_options(synchronize_session=False)
            ).rowcount
            if n:
                s.add(JobEvent(job_id=job_id, at=now, kind="progress", status=RUNNING, stage=stage, fraction=fraction))
            return bool(n)

    def _owned_running(self, s: Session, job_id: str, worker_id: str) -> Job | None:
        job = self._locked(s, job_id)
        if job is None or job.status != RUNNING or job.lease_owner != worker_id:
            return None
        return job

    def succeed(self, job_id: str, worker_id: str, *, report: dict, outputs: list[dict]) -> bool:
        """Finish a bake. False when the job is no longer this worker's (lost lease, canceled, deleted): the
        caller then drops its result, so a job succeeds exactly once."""
        now = utcnow()
        with self._write() as s:
            job = self._owned_running(s, job_id, worker_id)
            if job is None:
                return False
            if job.cancel_requested_at is not None:
                self._transition(s, job, CANCELED, now, reason="canceled by request")
                return False
            job.report, job.outputs = report, outputs
            job.progress_stage, job.progress_fraction = "done", 1.0
            self._transition(s, job, SUCCEEDED, now)
            return True

    def fail(self, job_id: str, worker_id: str, problem: dict) -> bool:
        now = utcnow()
        with self._write() as s:
            job = self._owned_running(s, job_id, worker_id)
            if job is None:
                return False
            job.error = problem
            self._transition(s, job, FAILED, now, reason=problem.get("detail"))
            return True

    def canceled(self, job_id: str, worker_id: str) -> bool:
        """The worker stopped a bake whose cancel flag was set."""
        now = utcnow()
        with self._write() as s:
            job = self._owned_running(s, job_id, worker_id)
            if job is None:
                return False
            self._transition(s, job, CANCELED, now, reason="canceled by request")
            return True

    def release(self, job_id: str, worker_id: str) -> bool:
        """Give a running job back to the queue (graceful shutdown). The attempt does not count."""
        now = utcnow()
        with self._write() as s:
            job = self._owned_running(s, job_id, worker_id)
            if job is None:
                return False
            if job.cancel_requested_at is not None:
                self._transition(s, job, CANCELED, now, reason="canceled by request")
                return True
            job.attempts = max(0, job.attempts - 1)
            job.progress_stage, job.progress_fraction = None, 0.0
            self._transition(s, job, QUEUED, now, reason="service shutting down")
            return True

    def retry_later(self, job_id: str, worker_id: str, reason: str, max_attempts: int) -> str | None:
        """The bake in hand failed on the infrastructure (storage unreachable): queued again while tries are
        left, else failed with every reason. Returns the new status, or None when the job is no longer ours."""
        now = utcnow()
        with self._write() as s:
            job = self._owned_running(s, job_id, worker_id)
            if job is None:
                return None
            return self._lose(s, job, reason, max_attempts, now, make_problem=infrastructure_problem)

    def _lose(self, s: Session, job: Job, reason: str, max_attempts: int, now: datetime,
              make_problem=lost_problem) -> str:
        """A running job whose worker is gone: queue it again, or fail it when its tries are spent."""
        job.failures = [*(job.failures or []), {"attempt": job.attempts, "reason": reason, "at": now.isoformat()}]
        if job.cancel_requested_at is not None:
            self._transition(s, job, CANCELED, now, reason="canceled by request; " + reason)
            return CANCELED
        if job.attempts >= max_attempts:
            detail = give_up_reason([f["reason"] for f in job.failures])
            job.error = make_problem(detail)
            self._transition(s, job, FAILED, now, reason=detail)
            return FAILED
        job.lease_owner = job.lease_expires_at = None
        job.worker_pid = None
        job.progress_stage, job.progress_fraction = None, 0.0
        self._transition(s, job, QUEUED, now, reason=reason + "; queued again")
        return QUEUED

    def lost_worker(self, worker_id: str, reason: str, max_attempts: int) -> list[tuple[str, str]]:
        """Every job this worker held: re-queued or failed. Returns [(job id, new status)]."""
        now = utcnow()
        with self._write() as s:
            jobs = s.scalars(select(Job).where(Job.status == RUNNING, Job.lease_owner == worker_id)
                             .with_for_update()).all()
            return [(job.id, self._lose(s, job, reason, max_attempts, now)) for job in jobs]

    def requeue_expired(self, max_attempts: int) -> list[tuple[str, str]]:
        """Running jobs whose lease ran out (their worker, or the whole service, died)."""
        now = utcnow()
        with self._write() as s:
            q = select(Job).where(Job.status == RUNNING, Job.lease_expires_at < now)
            if self._pg:
                q = q.with_for_update(skip_locked=True)
            jobs = s.scalars(q).all()
            return [(job.id, self._lose(s, job, f"lease expired (worker {job.lease_owner} stopped heartbeating)",
                                        max_attempts, now)) for job in jobs]

    def queued_since_before(self, cutoff: datetime, limit: int = 10000) -> list[str]:
        """Queued jobs (no cancel asked) that became queued before cutoff, oldest first: the reconciler checks
        that the broker holds a message for each."""
        with self._read() as s:
            return list(s.scalars(select(Job.id).where(Job.status == QUEUED, Job.cancel_requested_at.is_(None),
                                                       Job.updated_at < cutoff).order_by(Job.seq).limit(limit)))

    def touch_queued(self, job_id: str) -> bool:
        """Mark a queued job as just sent again (its updated_at), so the reconciler leaves it a grace period.
        False when it is no longer queued."""
        now = utcnow()
        with self._write() as s:
            return bool(s.execute(update(Job).where(Job.id == job_id, Job.status == QUEUED).values(updated_at=now)
                                  .execution_options(synchronize_session=False)).rowcount)

    # ----------------------------------------------------------------- cancel and delete
    def request_cancel(self, job_id: str, owner: str | None = None) -> Job | None:
        """Queued: canceled at once. Running: the flag is set and the worker (or the supervisor) stops it."""
        now = utcnow()
        with self._write() as s:
            job = self._locked(s, job_id, owner)
            if job is None:
                return None
            if job.status == QUEUED:
                job.cancel_requested_at = now
                self._transition(s, job, CANCELED, now, reason="canceled by request")
            elif job.status == RUNNING and job.cancel_requested_at is None:
                job.cancel_requested_at = now
                job.updated_at = now
            return job

    def overdue_cancels(self, grace_seconds: float) -> list[tuple[str, str]]:
        """Running jobs whose cancel was asked more than the grace ago: [(job id, lease owner)]."""
        limit = utcnow() - timedelta(seconds=grace_seconds)
        with self._read() as s:
            rows = s.execute(select(Job.id, Job.lease_owner).where(
                Job.status == RUNNING, Job.cancel_requested_at.is_not(None), Job.cancel_requested_at < limit)).all()
        return [(r.id, r.lease_owner) for r in rows]

    def force_cancel(self, job_id: str, reason: str) -> bool:
        now = utcnow()
        with self._write() as s:
            job = self._locked(s, job_id)
            if job is None or job.status != RUNNING:
                return False
            self._transition(s, job, CANCELED, now, reason=reason)
            return True

    def delete(self, job_id: str, owner: str | None = None) -> Job | None:
        """Remove a job that is not running, with its events. Returns the removed job (for its files)."""
        with self._write() as s:
            job = self._locked(s, job_id, owner)
            if job is None:
                return None
            if job.status == RUNNING:
                raise JobRunning(job_id)
            s.execute(delete(JobEvent).where(JobEvent.job_id == job_id))
            s.delete(job)
            return job

    # ----------------------------------------------------------------- files still needed
    def referenced_results(self, keys: Sequence[str]) -> set[str]:
        """Result keys that a job still points to (any job that is not expired, in any state)."""
        if not keys:
            return set()
        with self._read() as s:
            return set(s.scalars(select(Job.result_key).where(Job.result_key.in_(list(keys)),
                                                             Job.expired.is_(False))))

    def referenced_uploads(self, keys: Sequence[str]) -> set[str]:
        """Upload keys that a job that may still run or be re-run from the cache holds."""
        keys = set(keys)
        if not keys:
            return set()
        used = set()
        with self._read() as s:
            for inputs in s.scalars(select(Job.inputs).where(Job.expired.is_(False))):
                used.update(v["key"] for v in (inputs or {}).values() if v and v.get("key") in keys)
        return used

    def expire_due(self, now: datetime | None = None) -> list[Job]:
        """Mark finished jobs past their retention as expired. Returns them (their files may now be swept)."""
        now = now or utcnow()
        with self._write() as s:
            jobs = s.scalars(select(Job).where(Job.expired.is_(False), Job.status.in_(TERMINAL),
                                               Job.expires_at < now).with_for_update()).all()
            for job in jobs:
                job.expired = True
                job.updated_at = now
            return list(jobs)

    # ----------------------------------------------------------------- webhooks
    def claim_webhooks(self, lease_seconds: float, limit: int = 20) -> list[Job]:
        """Deliveries that are due. Each is leased (next try pushed out) so that one sender takes it."""
        now = utcnow()
        with self._write() as s:
            q = select(Job).where(Job.webhook_state == "pending", Job.webhook_next_at <= now).order_by(
                Job.webhook_next_at).limit(limit)
            if self._pg:
                q = q.with_for_update(skip_locked=True)
            jobs = s.scalars(q).all()
            for job in jobs:
                job.webhook_next_at = now + timedelta(seconds=lease_seconds)
            return list(jobs)

    def record_webhook(self, job_id: str, attempt: dict, *, delivered: bool, retry_at: datetime | None) -> None:
        with self._write() as s:
            job = self._locked(s, job_id)
            if job is None:
                return
            job.webhook_attempts += 1
            job.webhook_log = [*(job.webhook_log or []), attempt][-20:]
            if delivered:
                job.webhook_state, job.webhook_next_at = "delivered", None
            elif retry_at is None:
                job.webhook_state, job.webhook_next_at = "failed", None
            else:
                job.webhook_state, job.webhook_next_at = "pending", retry_at

    def terminal_event_id(self, job_id: str) -> int | None:
        with self._read() as s:
            return s.scalar(select(JobEvent.id).where(JobEvent.job_id == job_id, JobEvent.kind == "status",
                                                     JobEvent.status.in_(TERMINAL)).order_by(JobEvent.id.desc()))

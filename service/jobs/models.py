"""Storage models of the job store (SQLAlchemy 2). The API's public schemas live apart, in api/bakes/schemas.py.

The jobs table is the source of truth: the queue is `status = 'queued'`, a worker's claim is a lease on the row,
and every change of status writes a row to job_events in the same transaction.
"""
from __future__ import annotations

from datetime import datetime, timezone

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    String,
    Text,
    TypeDecorator,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

QUEUED, RUNNING, SUCCEEDED, FAILED, CANCELED = "queued", "running", "succeeded", "failed", "canceled"
STATUSES = (QUEUED, RUNNING, SUCCEEDED, FAILED, CANCELED)
TERMINAL = frozenset({SUCCEEDED, FAILED, CANCELED})

# The only moves the store makes. Creation enters at queued (or at succeeded, for a cache hit).
TRANSITIONS = {
    QUEUED: {RUNNING, CANCELED},
    RUNNING: {SUCCEEDED, FAILED, CANCELED, QUEUED},  # queued again: its worker was lost and a retry is left
    SUCCEEDED: set(),
    FAILED: set(),
    CANCELED: set(),
}


def utcnow() -> datetime:
    return datetime.now(timezone.utc)


class UTCDateTime(TypeDecorator):
    """Aware UTC datetimes in Python, naive UTC in the database (the same on SQLite and PostgreSQL)."""

    impl = DateTime(timezone=False)
    cache_ok = True

    def process_bind_param(self, value, dialect):
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError("naive datetime given to the job store; use an aware UTC datetime")
        return value.astimezone(timezone.utc).replace(tzinfo=None)

    def process_result_value(self, value, dialect):
        return None if value is None else value.replace(tzinfo=timezone.utc)


AutoId = BigInteger().with_variant(Integer, "sqlite")  # SQLite autoincrements only INTEGER PRIMARY KEY


class Base(DeclarativeBase):
    pass


class Job(Base):
    __tablename__ = "jobs"
    __table_args__ = (
        UniqueConstraint("owner", "idempotency_key", name="uq_jobs_owner_idempotency_key"),
        Index("ix_jobs_status_seq", "status", "seq"),
        Index("ix_jobs_owner_seq", "owner", "seq"),
        Index("ix_jobs_result_key", "result_key"),
    )

    seq: Mapped[int] = mapped_column(AutoId, primary_key=True, autoincrement=True)  # order of submission
    id: Mapped[str] = mapped_column(String(32), unique=True, nullable=False)  # public, unguessable
    owner: Mapped[str] = mapped_column(String(64), nullable=False, default="")  # sha256 of the API key, "" without auth
    status: Mapped[str] = mapped_column(String(16), nullable=False)

    settings: Mapped[dict] = mapped_column(JSON, nullable=False)  # BakeSettings, as JSON
    webhook_url: Mapped[str | None] = mapped_column(Text)
    inputs: Mapped[dict] = mapped_column(JSON, nullable=False)  # role -> {key, filename, sha256, size, format}
    result_key: Mapped[str] = mapped_column(String(64), nullable=False)

    idempotency_key: Mapped[str | None] = mapped_column(String(255))
    request_fingerprint: Mapped[str | None] = mapped_column(String(64))

    created_at: Mapped[datetime] = mapped_column(UTCDateTime, nullable=False)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime, nullable=False)
    started_at: Mapped[datetime | None] = mapped_column(UTCDateTime)
    finished_at: Mapped[datetime | None] = mapped_column(UTCDateTime)

    progress_stage: Mapped[str | None] = mapped_column(String(64))
    progress_fraction: Mapped[float] = mapped_column(Float, nullable=False, default=0.0)

    attempts: Mapped[int] = mapped_column(Integer, nullable=False, default=0)
    failures: Mapped[list] = mapped_column(JSON, nullable=False, default=list)  # attempts lost to dead workers
    lease_owner: Mapped[str | None] = mapped_column(String(128))
    lease_expires_at: Mapped[datetime | None] = mapped_column(UTCDateTime)
    worker_pid: Mapped[int | None] = mapped_column(Integer)
    cancel_requested_at: Mapped[datetime | None] = mapped_column(UTCDateTime)

    report: Mapped[dict | None] = mapped_column(JSON)
    outputs: Mapped[list | None] = mapped_column(JSON)  # [{map, format, filename}]
    error: Mapped[dict | None] = mapped_column(JSON)  # a problem object (RFC 9457)

    expires_at: Mapped[datetime | None] = mapped_column(UTCDateTime)
    expired: Mapped[bool] = mapped_column(Boolean, nullable=False, default=False)

    webhook_state: Mapped[str | None] = mapped_column(String(16))  # pending | delivering | delivered | failed
    webhook_attempts: Mapped[int] = mapped_column(Integer, nullable=False, default=0)
    webhook_next_at: Mapped[datetime | None] = mapped_column(UTCDateTime)
    webhook_log: Mapped[list] = mapped_column(JSON, nullable=False, default=list)

    @property
    def is_terminal(self) -> bool:
        return self.status in TERMINAL

    @property
    def cancel_requested(self) -> bool:
        return self.cancel_requested_at is not None


class JobEvent(Base):
    """One change of a job: a status transition, or progress. SSE, webhooks and metrics read these."""

    __tablename__ = "job_events"

    id: Mapped[int] = mapped_column(AutoId, primary_key=True, autoincrement=True)
    job_id: Mapped[str] = mapped_column(String(32), ForeignKey("jobs.id", ondelete="CASCADE"), index=True)
    at: Mapped[datetime] = mapped_column(UTCDateTime, nullable=False)
    kind: Mapped[str] = mapped_column(String(16), nullable=False)  # status | progress
    status: Mapped[str] = mapped_column(String(16), nullable=False)
    stage: Mapped[str | None] = mapped_column(String(64))
    fraction: Mapped[float | None] = mapped_column(Float)
    detail: Mapped[dict | None] = mapped_column(JSON)

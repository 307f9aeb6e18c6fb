"""The service's configuration: environment variables with the prefix MESHBAKE_, overridden by CLI flags.

Every field is documented in README.md ("Configuration"). Sizes are bytes, times are seconds.
"""
from __future__ import annotations

import os
from pathlib import Path

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict
from typing import Annotated


def available_cores() -> int:
    """Cores this process may run on (a container's cpuset counts, not the host's)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


class ServiceConfig(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="MESHBAKE_", extra="ignore", frozen=True)

    # Where things live.
    data: Path = Field(Path("meshbake-data"), description="Folder for the job database, uploads and results.")
    database_url: str | None = Field(
        None, description="SQLAlchemy URL of the job store. Default: SQLite at DATA/meshbake.db."
    )
    storage: str | None = Field(
        None, description="Where uploads and results go: a folder (shared between machines in distributed mode) "
                          "or s3://bucket/prefix. Default: DATA."
    )
    s3_endpoint_url: str | None = Field(
        None, description="Endpoint of an S3-compatible store (MinIO: http://minio:9000). Default: AWS S3."
    )
    s3_region: str | None = Field(None, description="Region of the S3 bucket. Default: boto3's own configuration.")

    # Distributed mode.
    queue: str | None = Field(
        None, description="redis://… runs jobs through Dramatiq on that Redis (distributed mode: `meshbake worker` "
                          "bakes, `meshbake serve` runs the API alone). Default: embedded worker pool."
    )
    queue_name: str = Field("meshbake-bakes", pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$",
                            description="Dramatiq queue of the bake messages.")
    queue_namespace: str = Field("meshbake", pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$",
                                 description="Prefix of every Redis key the queue uses.")
    reconcile_interval: float = Field(
        5.0, gt=0, description="Seconds between passes of the reconciler, which re-queues jobs whose lease ran out "
                               "and re-sends the messages of queued jobs that the broker lost."
    )
    retry_backoff: float = Field(
        5.0, gt=0, description="Seconds before the first retry of a job that failed on the infrastructure (storage "
                               "unreachable); doubles after each."
    )

    # Serving.
    host: str = Field("127.0.0.1", description="Address the HTTP server listens on.")
    port: int = Field(8000, ge=0, le=65535, description="Port the HTTP server listens on.")
    workers: int = Field(1, ge=0, le=256, description="Worker processes; the cores are split between them.")
    threads: int | None = Field(
        None, ge=1, description="Numba threads per worker. Default: the available cores divided by the workers."
    )

    # Auth and webhooks.
    api_keys: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="Comma-separated bearer keys. Empty: no auth."
    )
    webhook_secret: str | None = Field(
        None, description="Secret for webhook signatures: 'whsec_' + base64 (Standard Webhooks), or plain text."
    )
    webhook_timeout: float = Field(10.0, gt=0, description="Seconds one webhook delivery may take.")
    webhook_max_attempts: int = Field(8, ge=1, description="Delivery tries before a webhook is given up.")
    webhook_backoff: float = Field(2.0, gt=0, description="Seconds before the first retry; doubles after each.")

    # Jobs and workers.
    lease_seconds: float = Field(30.0, gt=0, description="A running job's lease; a worker renews it by heartbeat.")
    max_attempts: int = Field(3, ge=1, description="Tries of a job whose worker died before it gives up.")
    cancel_grace: float = Field(
        2.0, ge=0, description="Seconds a worker has to stop a canceled bake before it is killed and replaced."
    )
    poll_interval: float = Field(0.1, gt=0, description="Seconds an idle worker waits between looks at the queue.")
    job_timeout: float | None = Field(
        3600.0, gt=0, description="Seconds one attempt of a bake may run; then it is stopped, its job failed with "
                                  "the reason and its worker replaced. Empty: no limit."
    )

    # Limits (each refusal names the variable).
    max_upload_bytes: int = Field(512 * 2**20, ge=1, description="Total bytes of the files in one submission.")
    max_unzipped_bytes: int = Field(2 * 2**30, ge=1, description="Total bytes a .zip upload may expand to.")
    max_zip_ratio: float = Field(200.0, gt=1, description="Largest expansion ratio of one member of a .zip.")
    max_zip_members: int = Field(1000, ge=1, description="Files a .zip upload may hold.")
    max_triangles: int = Field(50_000_000, ge=1, description="Triangles in any one mesh of a submission.")
    max_map_size: int = Field(8192, ge=1, description="Largest width or height of a map.")
    max_samples: int = Field(64, ge=1, description="Largest samples setting.")
    max_ao_rays: int = Field(1024, ge=1, description="Largest ao_rays setting.")
    max_queued_per_key: int = Field(100, ge=1, description="Queued jobs one API key (or everyone, without auth) may have.")

    # Retention.
    retention_seconds: float = Field(7 * 86400, gt=0, description="How long a finished job's files are kept.")
    sweep_interval: float = Field(300.0, gt=0, description="Seconds between sweeps of expired results.")

    @field_validator("api_keys", mode="before")
    @classmethod
    def _split_keys(cls, value):
        if value is None:
            return []
        if isinstance(value, str):
            value = value.split(",")
        return [k.strip() for k in value if k and k.strip()]

    @field_validator("database_url", "storage", "queue", "s3_endpoint_url", "s3_region", "job_timeout", mode="before")
    @classmethod
    def _empty_is_unset(cls, value):
        # Compose files pass `VAR: ${VAR:-}`: an empty value means the default.
        return None if isinstance(value, str) and not value.strip() else value

    @field_validator("queue")
    @classmethod
    def _check_queue(cls, value):
        if value is not None and not value.startswith(("redis://", "rediss://", "unix://")):
            raise ValueError("must be a Redis URL (redis://host:port/db), or unset for the embedded worker pool")
        return value

    @property
    def distributed(self) -> bool:
        """Jobs go through Dramatiq and are baked by `meshbake worker` processes."""
        return self.queue is not None

    @property
    def resolved_database_url(self) -> str:
        return self.database_url or f"sqlite:///{(self.data / 'meshbake.db').resolve()}"

    def threads_per_worker(self, cores: int | None = None) -> int:
        if self.threads:
            return self.threads
        cores = cores or available_cores()
        return max(1, cores // max(1, self.workers))

"""Public JSON schemas of /v1/bakes (pydantic). The storage models are service/jobs/models.py; `from_job` maps one
to the other, so the database can change without changing the API."""
from __future__ import annotations

import json
from datetime import datetime
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, HttpUrl, ValidationError

from baker.settings import BakeSettings
from service.errors import InvalidSettings

Status = Literal["queued", "running", "succeeded", "failed", "canceled"]

SETTINGS_DESCRIPTION = (
    "JSON object: the bake settings (the fields of BakeSettings, as the CLI takes them: size, maps, space, front, "
    "back, samples, …) plus the service's own fields: webhook_url. Empty or absent: all defaults."
)


class JobOptions(BaseModel):
    """Fields of the settings JSON that belong to the service, not to the bake (they don't change the maps)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    webhook_url: HttpUrl | None = Field(None, description="Gets a signed POST when the bake ends.")


SERVICE_FIELDS = tuple(JobOptions.model_fields)


def parse_settings(text: str | None) -> tuple[BakeSettings, JobOptions]:
    """Split and validate the settings JSON. Errors name each field as settings.<name>."""
    data = {}
    if text is not None and text.strip():
        try:
            data = json.loads(text)
        except (ValueError, RecursionError) as exc:  # JSONDecodeError is a ValueError
            raise InvalidSettings(f"settings is not valid JSON: {exc}", field="settings") from None
        if not isinstance(data, dict):
            raise InvalidSettings("settings must be a JSON object", field="settings")
    own = {k: data.pop(k) for k in SERVICE_FIELDS if k in data}
    errors, bake, options = [], None, None
    for model, values in ((BakeSettings, data), (JobOptions, own)):
        try:
            result = model.model_validate(values)
        except ValidationError as exc:
            for err in exc.errors():
                field = ".".join(["settings", *(str(p) for p in err["loc"])])
                errors.append({"field": field, "message": err["msg"]})
            continue
        if model is BakeSettings:
            bake = result
        else:
            options = result
    if errors:
        detail = "; ".join(f"{e['field']}: {e['message']}" for e in errors)
        raise InvalidSettings(detail, field=errors[0]["field"], errors=errors)
    return bake, options


class Problem(BaseModel):
    """RFC 9457 problem details. Extra members: field (the input at fault), errors, limit, limit_value."""

    model_config = ConfigDict(extra="allow")

    type: str
    title: str
    status: int
    detail: str


class Progress(BaseModel):
    stage: str | None = Field(None, description="The bake stage running now.")
    fraction: float = Field(0.0, ge=0, le=1, description="Fraction of the whole bake done.")


class Output(BaseModel):
    map: str
    format: str
    filename: str
    url: str


class InputFile(BaseModel):
    filename: str
    sha256: str
    size: int
    format: str
    archive: bool = False
    member: str | None = None
    triangles: int
    warnings: list[str] = []


class Webhook(BaseModel):
    url: str
    state: str | None = Field(None, description="pending, delivered or failed")
    attempts: int = 0
    deliveries: list[dict] = Field([], description="The latest attempts: time, status code or error.")


class Bake(BaseModel):
    id: str
    status: Status
    progress: Progress
    settings: BakeSettings
    created_at: datetime
    updated_at: datetime
    started_at: datetime | None = None
    finished_at: datetime | None = None
    expires_at: datetime | None = Field(None, description="When the outputs are swept.")
    expired: bool = False
    attempts: int = 0
    cancel_requested: bool = False
    inputs: dict[str, InputFile]
    report: dict | None = Field(None, description="The baker's report, with cache_hit.")
    outputs: list[Output] = []
    error: Problem | None = None
    webhook: Webhook | None = None

    @classmethod
    def from_job(cls, job) -> "Bake":
        base = f"/v1/bakes/{job.id}"
        outputs = [] if job.expired else [
            Output(map=o["map"], format=o["format"], filename=o["filename"], url=f"{base}/outputs/{o['filename']}")
            for o in (job.outputs or [])
        ]
        webhook = None
        if job.webhook_url:
            webhook = Webhook(url=job.webhook_url, state=job.webhook_state, attempts=job.webhook_attempts,
                              deliveries=list(job.webhook_log or [])[-5:])
        return cls(
            id=job.id, status=job.status,
            progress=Progress(stage=job.progress_stage, fraction=job.progress_fraction or 0.0),
            settings=BakeSettings.model_validate(job.settings), created_at=job.created_at, updated_at=job.updated_at,
            started_at=job.started_at, finished_at=job.finished_at, expires_at=job.expires_at, expired=job.expired,
            attempts=job.attempts, cancel_requested=job.cancel_requested_at is not None,
            inputs={role: InputFile(**{k: v for k, v in spec.items() if k != "key"})
                    for role, spec in job.inputs.items()},
            report=job.report, outputs=outputs, error=job.error, webhook=webhook,
        )


class BakeList(BaseModel):
    items: list[Bake]
    next_cursor: str | None = Field(None, description="Pass as ?cursor= for the next (older) page.")


class Event(BaseModel):
    """The data of one Server-Sent Event (its `event:` is the type)."""

    id: int
    type: Literal["status", "progress"]
    status: Status
    stage: str | None = None
    fraction: float | None = None
    at: datetime
    detail: dict | None = None

    @classmethod
    def from_row(cls, row) -> "Event":
        return cls(id=row.id, type=row.kind, status=row.status, stage=row.stage, fraction=row.fraction, at=row.at,
                   detail=row.detail)

"""Errors of the service layer. With baker.errors.BakeError they are everything the API turns into problem+json,
in one place (api/problems.py). Each carries an HTTP status, a title and a detail written for the user."""
from __future__ import annotations


class ServiceError(Exception):
    status = 400
    title = "Bad request"
    slug = "bad-request"

    def __init__(self, detail: str, *, field: str | None = None, headers: dict | None = None, **extra):
        super().__init__(detail)
        self.detail = detail
        self.field = field
        self.headers = headers or {}
        self.extra = extra


class InvalidRequest(ServiceError):
    status, title, slug = 422, "Invalid request", "invalid-request"


class NotFound(ServiceError):
    status, title, slug = 404, "Not found", "not-found"


class Conflict(ServiceError):
    status, title, slug = 409, "Conflict", "conflict"


class Gone(ServiceError):
    status, title, slug = 410, "Gone", "gone"


class InvalidUpload(ServiceError):
    """An upload that is not a usable mesh file or archive (bad zip, unsafe names, unknown format)."""

    status, title, slug = 422, "Invalid upload", "invalid-upload"


class LimitExceeded(ServiceError):
    """A configured limit. `limit` names the MESHBAKE_ variable, so the message says which one and how to raise it."""

    status, title, slug = 413, "Limit exceeded", "limit-exceeded"

    def __init__(self, detail: str, *, limit: str, value: int | float, status: int | None = None, **kw):
        super().__init__(detail, limit=limit, limit_value=value, **kw)
        if status is not None:
            self.status = status


class TooManyQueued(LimitExceeded):
    status, title, slug = 429, "Too many queued jobs", "too-many-queued"


class IdempotencyMismatch(ServiceError):
    status, title, slug = 422, "Idempotency-Key reused", "idempotency-key-reused"


class Unauthorized(ServiceError):
    status, title, slug = 401, "Unauthorized", "unauthorized"


class NotReady(ServiceError):
    status, title, slug = 503, "Not ready", "not-ready"


class InvalidSettings(ServiceError):
    """The settings JSON does not validate; `errors` lists each field (as settings.<name>) and its message."""

    status, title, slug = 422, "Invalid settings", "invalid-settings"

"""Problem objects (RFC 9457) for errors: one function, used by the worker (a failed job's `error`) and by the
API (every error response)."""
from __future__ import annotations

import re

from baker.errors import BakeError

from .errors import ServiceError

TYPE_PREFIX = "urn:meshbake:problem:"


def slugify(title: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", title.lower()).strip("-") or "error"


def problem(status: int, title: str, detail: str, *, slug: str | None = None, **extra) -> dict:
    body = {"type": TYPE_PREFIX + (slug or slugify(title)), "title": title, "status": status, "detail": detail}
    body.update({k: v for k, v in extra.items() if v is not None})
    return body


def problem_from_error(exc: Exception) -> dict | None:
    """The problem object of an error that is the input's fault; None for anything else."""
    if isinstance(exc, ServiceError):
        return problem(exc.status, exc.title, exc.detail, slug=exc.slug, field=exc.field, **exc.extra)
    if isinstance(exc, BakeError):
        return problem(int(exc.status), exc.title, exc.detail, field=exc.field)
    return None

"""What the sync and the async client share and that does no I/O: retry decisions, request pieces, response
parsing, and the Server-Sent Events parser."""
from __future__ import annotations

import email.utils
import json
import random
import secrets
import time
from dataclasses import dataclass
from pathlib import PurePosixPath
from typing import Any, Callable, Mapping

import httpx
from pydantic import ValidationError

from api.bakes.schemas import Bake, Event, Problem
from baker.settings import BakeSettings

from .errors import MeshbakeError, ProblemError

TERMINAL = frozenset({"succeeded", "failed", "canceled"})
DEFAULT_SERVER = "http://127.0.0.1:8000"
# Answers that say "try again later": the request was not acted on, or (with an Idempotency-Key) is safe to resend.
RETRY_STATUSES = frozenset({408, 425, 429, 502, 503, 504})
# Transport errors worth a retry. Not LocalProtocolError or UnsupportedProtocol: resending can't fix those.
RETRY_ERRORS = (httpx.TimeoutException, httpx.NetworkError, httpx.RemoteProtocolError)

OnRetry = Callable[[int, float, str], None]  # (try number that failed, seconds until the next, why)


@dataclass(frozen=True)
class RetryPolicy:
    """Exponential backoff with jitter: try n (from 0) waits backoff·2ⁿ·U(0.5, 1), at most max_delay; a server's
    Retry-After wins when it is longer (still capped by max_delay). `retries` is how many times a request is
    sent again after its first try."""

    retries: int = 5
    backoff: float = 0.5
    max_delay: float = 30.0

    def delay(self, attempt: int, retry_after: float | None = None) -> float:
        wait = min(self.max_delay, self.backoff * (2 ** attempt)) * random.uniform(0.5, 1.0)
        if retry_after is not None:
            wait = max(wait, min(retry_after, self.max_delay))
        return wait


def retry_after(response: httpx.Response) -> float | None:
    """Retry-After as seconds: delta-seconds or an HTTP date."""
    value = response.headers.get("retry-after")
    if not value:
        return None
    value = value.strip()
    if value.isdigit():
        return float(value)
    try:
        when = email.utils.parsedate_to_datetime(value)
    except (TypeError, ValueError):
        return None
    return max(0.0, when.timestamp() - time.time())


def problem_of(response: httpx.Response) -> ProblemError:
    """The ProblemError of an error response; a body that is not problem+json (a proxy's HTML page) becomes a
    problem with the status and the start of the text."""
    try:
        body = response.json()
        if isinstance(body, dict):
            return ProblemError(Problem.model_validate(body), retry_after=retry_after(response))
    except (ValueError, ValidationError):
        pass
    text = " ".join(response.text.split())[:300]
    phrase = response.reason_phrase or "Error"
    return ProblemError(Problem(type="about:blank", title=phrase, status=response.status_code,
                                detail=text or phrase), retry_after=retry_after(response))


def parse_model(model, response: httpx.Response):
    try:
        return model.model_validate_json(response.content)
    except ValidationError as exc:
        raise MeshbakeError(f"the server's answer to {response.request.method} {response.request.url.path} is "
                            f"not a {model.__name__}: {exc}") from None


def new_idempotency_key() -> str:
    return "mbc-" + secrets.token_urlsafe(24)


def settings_field(settings: BakeSettings | Mapping[str, Any] | None, webhook_url: str | None) -> str | None:
    """The `settings` form field: the fields that were set (the server fills in the same defaults from the same
    model), plus webhook_url."""
    if settings is None:
        data: dict = {}
    elif isinstance(settings, BakeSettings):
        data = settings.model_dump(mode="json", exclude_unset=True)
    else:
        data = dict(settings)
    if webhook_url is not None:
        data["webhook_url"] = str(webhook_url)
    return json.dumps(data) if data else None


def headers(api_key: str | None, user_agent: str) -> dict[str, str]:
    h = {"User-Agent": user_agent, "Accept": "application/json, application/problem+json"}
    if api_key:
        h["Authorization"] = f"Bearer {api_key}"
    return h


def safe_filename(name: str) -> str:
    """An output's filename as a plain name inside OUTDIR; anything with a folder in it is refused."""
    if not name or name in (".", "..") or "/" in name or "\\" in name or "\x00" in name \
            or PurePosixPath(name).name != name:
        raise MeshbakeError(f"the server listed an output with an unsafe name: {name!r}")
    return name


def check_downloadable(bake: Bake) -> None:
    from .errors import BakeFailed

    if bake.status in ("failed", "canceled"):
        raise BakeFailed(bake)
    if bake.status != "succeeded":
        raise MeshbakeError(f"bake {bake.id} is {bake.status}; wait for it to succeed before downloading")
    if bake.expired:
        raise ProblemError(Problem(type="urn:meshbake:problem:gone", title="Gone", status=410,
                                   detail=f"the outputs of bake {bake.id} have expired"))


def deleted_problem(job_id: str) -> ProblemError:
    return ProblemError(Problem(type="urn:meshbake:problem:not-found", title="Not found", status=404,
                                detail=f"bake {job_id!r} was deleted while it was being followed"))


class SSEParser:
    """Server-Sent Events, line by line (the WHATWG rules this API needs: event, data, id; comments ignored).
    feed() returns the finished events as (event type, id or None, data text)."""

    def __init__(self):
        self._event, self._data, self._id = "", [], None

    def feed(self, line: str) -> tuple[str, str | None, str] | None:
        if line == "":
            if not self._data:
                self._event, self._id = "", None
                return None
            out = (self._event or "message", self._id, "\n".join(self._data))
            self._event, self._data, self._id = "", [], None
            return out
        if line.startswith(":"):
            return None
        name, _, value = line.partition(":")
        if value.startswith(" "):
            value = value[1:]
        if name == "event":
            self._event = value
        elif name == "data":
            self._data.append(value)
        elif name == "id":
            self._id = value
        return None


def parse_event(kind: str, data: str, job_id: str) -> Event | None:
    """A status or progress Event; raises the 404 problem for `deleted`; None for anything else."""
    if kind == "deleted":
        raise deleted_problem(job_id)
    if kind not in ("status", "progress"):
        return None
    try:
        return Event.model_validate_json(data)
    except ValidationError as exc:
        raise MeshbakeError(f"an event of bake {job_id} is not an Event: {exc}") from None

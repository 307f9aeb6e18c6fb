"""The synchronous client (httpx.Client). api/client/aio.py is the same over httpx.AsyncClient; what they share
without I/O is in _common.py."""
from __future__ import annotations

import os
import time
from contextlib import ExitStack
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, TypeVar
from urllib.parse import quote

import httpx

import baker
from api.bakes.schemas import Bake, BakeList, Event, Status
from baker.settings import BakeSettings

from ._common import (DEFAULT_SERVER, RETRY_ERRORS, RETRY_STATUSES, TERMINAL, OnRetry, RetryPolicy, SSEParser,
                      check_downloadable, headers, new_idempotency_key, parse_event, parse_model, problem_of,
                      safe_filename, settings_field)
from .errors import BakeFailed, ProblemError, Unreachable
from .uploads import prepare

T = TypeVar("T")
ProgressCallback = Callable[[Event], None]


class _Transient(Exception):
    """An answer that asks for a retry (429, 503, …); carries the ProblemError to raise when retries run out."""

    def __init__(self, error: ProblemError):
        self.error = error


def _path(job_id: str, *rest: str) -> str:
    return "/v1/bakes/" + "/".join(quote(str(p), safe="") for p in (job_id, *rest))


def resolve_server(server: str | None) -> str:
    """The server's base URL: the argument, else MESHBAKE_SERVER, else the default of `meshbake serve`."""
    url = (server or os.environ.get("MESHBAKE_SERVER") or DEFAULT_SERVER).strip().rstrip("/")
    parsed = httpx.URL(url)
    if parsed.scheme not in ("http", "https") or not parsed.host:
        raise ValueError(f"server URL {url!r} is not an http:// or https:// URL")
    return url


def _check(response: httpx.Response) -> httpx.Response:
    if response.status_code >= 400:
        response.read()
        error = problem_of(response)
        if response.status_code in RETRY_STATUSES:
            raise _Transient(error)
        raise error
    return response


class Client:
    """A client of one meshbake server.

    server: base URL (default MESHBAKE_SERVER, else http://127.0.0.1:8000); api_key: the bearer key (default
    MESHBAKE_API_KEY). Every request is retried on connection errors, timeouts and 408/425/429/502/503/504, with
    exponential backoff (and the server's Retry-After); a submit sends an Idempotency-Key, so a retried submit
    never makes a second job. Errors: ProblemError (the server's problem object), Unreachable, BakeFailed.
    """

    def __init__(self, server: str | None = None, *, api_key: str | None = None, timeout: float = 60.0,
                 retry: RetryPolicy | None = None, on_retry: OnRetry | None = None,
                 transport: httpx.BaseTransport | None = None):
        self.server = resolve_server(server)
        key = api_key if api_key is not None else os.environ.get("MESHBAKE_API_KEY")
        self.retry = retry or RetryPolicy()
        self.on_retry = on_retry
        self._http = httpx.Client(base_url=self.server, timeout=httpx.Timeout(timeout, connect=min(timeout, 10.0)),
                                  headers=headers(key, f"meshbake-client/{baker.__version__}"), transport=transport)

    # ------------------------------------------------------------------ plumbing
    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _retrying(self, what: str, attempt_once: Callable[[], T]) -> T:
        attempt = 0
        while True:
            try:
                return attempt_once()
            except _Transient as t:
                error, cause, after = t.error, None, t.error.retry_after
                reason = f"{error.status} {error.problem.title}: {error.problem.detail}"
            except RETRY_ERRORS as exc:
                error, cause, after = None, exc, None
                reason = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
            if attempt >= self.retry.retries:
                if error is not None:
                    raise error
                raise Unreachable(f"cannot reach {self.server} ({what}): {reason}") from cause
            delay = self.retry.delay(attempt, after)
            if self.on_retry is not None:
                self.on_retry(attempt + 1, delay, f"{what}: {reason}")
            time.sleep(delay)
            attempt += 1

    def _call(self, what: str, method: str, url: str, model=None, **kw):
        def once():
            response = _check(self._http.request(method, url, **kw))
            return parse_model(model, response) if model is not None else None
        return self._retrying(what, once)

    # ------------------------------------------------------------------ the API
    def submit(self, low: str | os.PathLike, high: str | os.PathLike | None, *,
               cage: str | os.PathLike | None = None,
               settings: BakeSettings | Mapping[str, Any] | None = None, webhook_url: str | None = None,
               idempotency_key: str | None = None) -> Bake:
        """Upload a bake; returns it as queued (or succeeded at once, from the server's cache). An OBJ or .gltf
        is sent in a zip with the files it names (see uploads.py). high may be None with settings match "name":
        low then holds both the _low and the _high parts. Raises OSError for a file it cannot read."""
        key = idempotency_key or new_idempotency_key()
        field = settings_field(settings, webhook_url)
        uploads = prepare(low, high, cage)

        def once() -> Bake:
            with ExitStack() as stack:
                files = {u.role: (u.filename, stack.enter_context(u.open()), "application/octet-stream")
                         for u in uploads}
                response = self._http.post("/v1/bakes", files=files, data={"settings": field} if field else None,
                                           headers={"Idempotency-Key": key})
            return parse_model(Bake, _check(response))

        try:
            return self._retrying("submitting", once)
        finally:
            for u in uploads:
                u.close()

    def get(self, job_id: str) -> Bake:
        return self._call(f"reading bake {job_id}", "GET", _path(job_id), Bake)

    def list(self, *, status: Status | None = None, limit: int | None = None,
             cursor: str | None = None) -> BakeList:
        """One page, newest first; pass the page's next_cursor as cursor for the next one."""
        params = {k: v for k, v in (("status", status), ("limit", limit), ("cursor", cursor)) if v is not None}
        return self._call("listing bakes", "GET", "/v1/bakes", BakeList, params=params)

    def cancel(self, job_id: str) -> Bake:
        """Cancel a queued or running bake (a running one stops at its next check: see cancel_requested)."""
        return self._call(f"canceling bake {job_id}", "POST", _path(job_id, "cancel"), Bake)

    def delete(self, job_id: str) -> None:
        self._call(f"deleting bake {job_id}", "DELETE", _path(job_id))

    def events(self, job_id: str, *, last_event_id: int | str | None = None) -> Iterator[Event]:
        """The bake's events from one connection (no reconnecting), until the server ends the stream."""
        hdrs = {"Last-Event-ID": str(last_event_id)} if last_event_id is not None else {}
        with self._http.stream("GET", _path(job_id, "events"), headers=hdrs,
                               timeout=httpx.Timeout(self._http.timeout.connect, read=None)) as response:
            if response.status_code >= 400:
                response.read()
                raise problem_of(response)
            parser = SSEParser()
            for line in response.iter_lines():
                item = parser.feed(line)
                if item is not None:
                    event = parse_event(item[0], item[2], job_id)
                    if event is not None:
                        yield event

    def wait(self, job_id: str, *, progress: ProgressCallback | None = None, check: bool = True) -> Bake:
        """Follow the bake's events until it ends and return its final state. progress(event) sees every status
        and progress event. A broken stream is resumed where it stopped (Last-Event-ID). With check, a failed or
        canceled bake raises BakeFailed (carrying the job's problem)."""
        state = {"last": None}
        quiet = 0
        while True:
            seen = self._retrying(f"following bake {job_id}", lambda: self._follow(job_id, state, progress))
            bake = self.get(job_id)
            if bake.status in TERMINAL:
                if check and bake.status != "succeeded":
                    raise BakeFailed(bake)
                return bake
            # The stream closed before the bake ended (a server restart, a proxy's idle timeout): resume.
            quiet = 0 if seen else quiet + 1
            if quiet:
                time.sleep(self.retry.delay(min(quiet - 1, 6)))

    def _follow(self, job_id: str, state: dict, progress: ProgressCallback | None) -> bool:
        """One connection to /events. Returns whether it brought any event; a connection that breaks after
        bringing some returns normally (the caller resumes) rather than spending a retry."""
        hdrs = {"Last-Event-ID": state["last"]} if state["last"] else {}
        seen = False
        try:
            with self._http.stream("GET", _path(job_id, "events"), headers=hdrs) as response:
                _check(response)
                parser = SSEParser()
                for line in response.iter_lines():
                    item = parser.feed(line)
                    if item is None:
                        continue
                    kind, event_id, data = item
                    event = parse_event(kind, data, job_id)
                    if event_id:
                        state["last"] = event_id
                    if event is None:
                        continue
                    seen = True
                    if progress is not None:
                        progress(event)
                    if event.type == "status" and event.status in TERMINAL:
                        break
        except RETRY_ERRORS:
            if not seen:
                raise
        return seen

    def download(self, bake: Bake | str, outdir: str | os.PathLike) -> list[Path]:
        """Download every output of a succeeded bake into outdir (each file written whole, or not at all).
        Returns the paths. A failed or canceled bake raises BakeFailed."""
        if isinstance(bake, str):
            bake = self.get(bake)
        check_downloadable(bake)
        out = Path(outdir)
        out.mkdir(parents=True, exist_ok=True)
        paths = []
        for output in bake.outputs:
            target = out / safe_filename(output.filename)
            self._retrying(f"downloading {output.filename}", lambda: self._download(output.url, target))
            paths.append(target)
        return paths

    def _download(self, url: str, target: Path) -> None:
        part = target.with_name(f".{target.name}.part")
        try:
            with self._http.stream("GET", url) as response:
                _check(response)
                with open(part, "wb") as f:
                    for chunk in response.iter_bytes(1 << 20):
                        f.write(chunk)
            os.replace(part, target)
        finally:
            part.unlink(missing_ok=True)

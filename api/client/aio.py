"""The asynchronous client (httpx.AsyncClient): the same methods as api/client/sync.py's Client, awaited.
`meshbake submit --manifest` runs its bakes with it."""
from __future__ import annotations

import asyncio
import os
from contextlib import ExitStack
from pathlib import Path
from typing import Any, AsyncIterator, Awaitable, Callable, Mapping, TypeVar

import httpx

import baker
from api.bakes.schemas import Bake, BakeList, Event, Status
from baker.settings import BakeSettings

from ._common import (RETRY_ERRORS, RETRY_STATUSES, TERMINAL, OnRetry, RetryPolicy, SSEParser, check_downloadable,
                      headers, new_idempotency_key, parse_event, parse_model, problem_of, safe_filename,
                      settings_field)
from .errors import BakeFailed, Unreachable
from .sync import ProgressCallback, _path, _Transient, resolve_server
from .uploads import prepare

T = TypeVar("T")


async def _check(response: httpx.Response) -> httpx.Response:
    if response.status_code >= 400:
        await response.aread()
        error = problem_of(response)
        if response.status_code in RETRY_STATUSES:
            raise _Transient(error)
        raise error
    return response


class AsyncClient:
    """An asyncio client of one meshbake server: the arguments, retries and errors of Client, every method
    awaited (close with `await aclose()` or `async with`)."""

    def __init__(self, server: str | None = None, *, api_key: str | None = None, timeout: float = 60.0,
                 retry: RetryPolicy | None = None, on_retry: OnRetry | None = None,
                 transport: httpx.AsyncBaseTransport | None = None):
        self.server = resolve_server(server)
        key = api_key if api_key is not None else os.environ.get("MESHBAKE_API_KEY")
        self.retry = retry or RetryPolicy()
        self.on_retry = on_retry
        self._http = httpx.AsyncClient(base_url=self.server,
                                       timeout=httpx.Timeout(timeout, connect=min(timeout, 10.0)),
                                       headers=headers(key, f"meshbake-client/{baker.__version__}"),
                                       transport=transport)

    # ------------------------------------------------------------------ plumbing
    async def aclose(self) -> None:
        await self._http.aclose()

    async def __aenter__(self) -> "AsyncClient":
        return self

    async def __aexit__(self, *exc) -> None:
        await self.aclose()

    async def _retrying(self, what: str, attempt_once: Callable[[], Awaitable[T]]) -> T:
        attempt = 0
        while True:
            try:
                return await attempt_once()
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
            await asyncio.sleep(delay)
            attempt += 1

    async def _call(self, what: str, method: str, url: str, model=None, **kw):
        async def once():
            response = await _check(await self._http.request(method, url, **kw))
            return parse_model(model, response) if model is not None else None
        return await self._retrying(what, once)

    # ------------------------------------------------------------------ the API
    async def submit(self, low: str | os.PathLike, high: str | os.PathLike | None, *,
               cage: str | os.PathLike | None = None,
               settings: BakeSettings | Mapping[str, Any] | None = None, webhook_url: str | None = None,
               idempotency_key: str | None = None) -> Bake:
        """Upload a bake; returns it as queued (or succeeded at once, from the server's cache). An OBJ or .gltf
        is sent in a zip with the files it names (see uploads.py). high may be None with settings match "name":
        low then holds both the _low and the _high parts. Raises OSError for a file it cannot read."""
        key = idempotency_key or new_idempotency_key()
        field = settings_field(settings, webhook_url)
        uploads = prepare(low, high, cage)

        async def once() -> Bake:
            with ExitStack() as stack:
                files = {u.role: (u.filename, stack.enter_context(u.open()), "application/octet-stream")
                         for u in uploads}
                response = await self._http.post("/v1/bakes", files=files, data={"settings": field} if field else None,
                                           headers={"Idempotency-Key": key})
            return parse_model(Bake, await _check(response))

        try:
            return await self._retrying("submitting", once)
        finally:
            for u in uploads:
                u.close()

    async def get(self, job_id: str) -> Bake:
        return await self._call(f"reading bake {job_id}", "GET", _path(job_id), Bake)

    async def list(self, *, status: Status | None = None, limit: int | None = None,
                   cursor: str | None = None) -> BakeList:
        """One page, newest first; pass the page's next_cursor as cursor for the next one."""
        params = {k: v for k, v in (("status", status), ("limit", limit), ("cursor", cursor)) if v is not None}
        return await self._call("listing bakes", "GET", "/v1/bakes", BakeList, params=params)

    async def cancel(self, job_id: str) -> Bake:
        """Cancel a queued or running bake (a running one stops at its next check: see cancel_requested)."""
        return await self._call(f"canceling bake {job_id}", "POST", _path(job_id, "cancel"), Bake)

    async def delete(self, job_id: str) -> None:
        await self._call(f"deleting bake {job_id}", "DELETE", _path(job_id))

    async def events(self, job_id: str, *, last_event_id: int | str | None = None) -> AsyncIterator[Event]:
        """The bake's events from one connection (no reconnecting), until the server ends the stream."""
        hdrs = {"Last-Event-ID": str(last_event_id)} if last_event_id is not None else {}
        async with self._http.stream("GET", _path(job_id, "events"), headers=hdrs,
                                     timeout=httpx.Timeout(self._http.timeout.connect, read=None)) as response:
            if response.status_code >= 400:
                await response.aread()
                raise problem_of(response)
            parser = SSEParser()
            async for line in response.aiter_lines():
                item = parser.feed(line)
                if item is not None:
                    event = parse_event(item[0], item[2], job_id)
                    if event is not None:
                        yield event

    async def wait(self, job_id: str, *, progress: ProgressCallback | None = None, check: bool = True) -> Bake:
        """Follow the bake's events until it ends and return its final state. progress(event) sees every status
        and progress event. A broken stream is resumed where it stopped (Last-Event-ID). With check, a failed or
        canceled bake raises BakeFailed (carrying the job's problem)."""
        state = {"last": None}
        quiet = 0
        while True:
            seen = await self._retrying(f"following bake {job_id}", lambda: self._follow(job_id, state, progress))
            bake = await self.get(job_id)
            if bake.status in TERMINAL:
                if check and bake.status != "succeeded":
                    raise BakeFailed(bake)
                return bake
            # The stream closed before the bake ended (a server restart, a proxy's idle timeout): resume.
            quiet = 0 if seen else quiet + 1
            if quiet:
                await asyncio.sleep(self.retry.delay(min(quiet - 1, 6)))

    async def _follow(self, job_id: str, state: dict, progress: ProgressCallback | None) -> bool:
        """One connection to /events. Returns whether it brought any event; a connection that breaks after
        bringing some returns normally (the caller resumes) rather than spending a retry."""
        hdrs = {"Last-Event-ID": state["last"]} if state["last"] else {}
        seen = False
        try:
            async with self._http.stream("GET", _path(job_id, "events"), headers=hdrs) as response:
                await _check(response)
                parser = SSEParser()
                async for line in response.aiter_lines():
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

    async def download(self, bake: Bake | str, outdir: str | os.PathLike) -> list[Path]:
        """Download every output of a succeeded bake into outdir (each file written whole, or not at all).
        Returns the paths. A failed or canceled bake raises BakeFailed."""
        if isinstance(bake, str):
            bake = await self.get(bake)
        check_downloadable(bake)
        out = Path(outdir)
        out.mkdir(parents=True, exist_ok=True)
        paths = []
        for output in bake.outputs:
            target = out / safe_filename(output.filename)
            await self._retrying(f"downloading {output.filename}", lambda: self._download(output.url, target))
            paths.append(target)
        return paths

    async def _download(self, url: str, target: Path) -> None:
        part = target.with_name(f".{target.name}.part")
        try:
            async with self._http.stream("GET", url) as response:
                await _check(response)
                with open(part, "wb") as f:
                    async for chunk in response.aiter_bytes(1 << 20):
                        f.write(chunk)
            os.replace(part, target)
        finally:
            part.unlink(missing_ok=True)

"""ASGI middleware: bearer-key auth, and the request-body limit for uploads. Both answer with problem+json."""
from __future__ import annotations

import hashlib
import hmac
import json

from starlette.datastructures import Headers

from service.problems import problem

from .problems import PROBLEM_JSON, ProblemException

OPEN_PATHS = frozenset({"/healthz", "/readyz"})


async def _send_problem(send, body: dict, headers: dict | None = None) -> None:
    raw = json.dumps(body).encode()
    hdrs = [(b"content-type", PROBLEM_JSON.encode()), (b"content-length", str(len(raw)).encode())]
    hdrs += [(k.lower().encode(), v.encode()) for k, v in (headers or {}).items()]
    await send({"type": "http.response.start", "status": body["status"], "headers": hdrs})
    await send({"type": "http.response.body", "body": raw})


def owner_of(key: str) -> str:
    """What a job stores about its key: a hash, never the key."""
    return hashlib.sha256(key.encode()).hexdigest()


class AuthMiddleware:
    """With keys configured, every path but /healthz and /readyz needs `Authorization: Bearer <key>`.
    Sets scope['state']['owner'] to the key's hash ('' when auth is off)."""

    def __init__(self, app, keys: list[str]):
        self.app = app
        self.keys = [k.encode() for k in keys]

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        state = scope.setdefault("state", {})
        if not self.keys or scope["path"] in OPEN_PATHS:
            state["owner"] = ""
            return await self.app(scope, receive, send)
        header = Headers(scope=scope).get("authorization", "")
        scheme, _, given = header.partition(" ")
        given_bytes = given.strip().encode()
        matched = None
        if scheme.lower() == "bearer" and given_bytes:
            for key in self.keys:  # compare with every key, in constant time each, without stopping early
                if hmac.compare_digest(key, given_bytes):
                    matched = key
        if matched is None:
            detail = ("missing Authorization header: send 'Authorization: Bearer <key>'" if not header
                      else "the bearer key is not valid")
            return await _send_problem(send, problem(401, "Unauthorized", detail, slug="unauthorized"),
                                       {"WWW-Authenticate": 'Bearer realm="meshbake"'})
        state["owner"] = owner_of(matched.decode())
        return await self.app(scope, receive, send)


class BodyLimitMiddleware:
    """Refuses a POST body over the upload limit: at once from Content-Length, or as soon as the bytes pass it."""

    def __init__(self, app, *, limit: int, upload_limit: int, paths: tuple[str, ...] = ("/v1/bakes",)):
        self.app, self.limit, self.upload_limit, self.paths = app, limit, upload_limit, paths

    def _problem(self) -> dict:
        return problem(413, "Limit exceeded", f"the upload is over the limit of {self.upload_limit:,} bytes "
                       "(MESHBAKE_MAX_UPLOAD_BYTES)", slug="limit-exceeded", limit="MESHBAKE_MAX_UPLOAD_BYTES",
                       limit_value=self.upload_limit)

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or scope["method"] != "POST" or scope["path"].rstrip("/") not in self.paths:
            return await self.app(scope, receive, send)
        length = Headers(scope=scope).get("content-length")
        if length is not None and length.isdigit() and int(length) > self.limit:
            return await _send_problem(send, self._problem(), {"Connection": "close"})
        seen = 0

        async def limited():
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.limit:
                    raise ProblemException(self._problem(), {"Connection": "close"})
            return message

        return await self.app(scope, limited, send)

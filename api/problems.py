"""Every error the API answers is application/problem+json (RFC 9457). This is the one place errors become
responses: the service's and the baker's errors, FastAPI's own (404, 405, validation), and anything unexpected."""
from __future__ import annotations

import errno
import logging
from http import HTTPStatus

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import OperationalError
from starlette.exceptions import HTTPException as StarletteHTTPException

from baker.errors import BakeError
from service.errors import ServiceError
from service.problems import problem, problem_from_error

PROBLEM_JSON = "application/problem+json"
log = logging.getLogger("meshbake.api")


class ProblemException(StarletteHTTPException):
    """An HTTPException that carries a whole problem object (raised where only HTTPExceptions get through)."""

    def __init__(self, body: dict, headers: dict | None = None):
        super().__init__(status_code=body["status"], detail=body["detail"], headers=headers)
        self.problem = body


def problem_response(body: dict, headers: dict | None = None) -> JSONResponse:
    return JSONResponse(body, status_code=body["status"], media_type=PROBLEM_JSON, headers=headers)


def _phrase(status: int) -> str:
    try:
        return HTTPStatus(status).phrase
    except ValueError:
        return "Error"


def _field(loc) -> str:
    parts = [str(p) for p in loc]
    if parts and parts[0] in ("body", "query", "path", "header", "cookie"):
        parts = parts[1:]
    return ".".join(parts) or "request"


async def _service_error(request: Request, exc: Exception):
    return problem_response(problem_from_error(exc), getattr(exc, "headers", None) or None)


async def _http_error(request: Request, exc: StarletteHTTPException):
    body = getattr(exc, "problem", None)
    if body is None:
        phrase = _phrase(exc.status_code)
        detail = exc.detail if isinstance(exc.detail, str) and exc.detail != phrase else None
        if exc.status_code == 404 and detail in (None, "Not Found"):
            detail = f"no such resource: {request.url.path}"
        elif exc.status_code == 405:
            detail = f"{request.method} is not allowed on {request.url.path}"
        body = {"type": "about:blank", "title": phrase, "status": exc.status_code, "detail": detail or phrase}
    return problem_response(body, exc.headers)


async def _validation_error(request: Request, exc: RequestValidationError):
    errors = []
    for err in exc.errors():
        field = _field(err.get("loc", ()))
        message = err.get("msg", "invalid")
        if err.get("type") == "missing":
            message = "required"
        errors.append({"field": field, "message": message})
    detail = "; ".join(f"{e['field']}: {e['message']}" for e in errors) or "the request is not valid"
    body = problem(422, "Invalid request", detail, slug="invalid-request", field=errors[0]["field"] if errors else None,
                   errors=errors)
    return problem_response(body)


_FULL = (errno.ENOSPC, errno.EDQUOT)
_READ_ONLY = (errno.EROFS,)


def storage_problem(exc: BaseException) -> dict | None:
    """A 507 for a full disk and a 503 for a read-only one, found anywhere in the exception's chain (an OSError
    from a file write, or SQLite's 'database or disk is full' / 'readonly database' through SQLAlchemy)."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        code = getattr(exc, "errno", None)
        text = str(exc).lower()
        if code in _FULL or "database or disk is full" in text:
            return problem(507, "Insufficient storage", "the server's data folder is full; the request was not "
                           "stored and nothing stored before was changed. Try again later", slug="storage-full")
        if code in _READ_ONLY or "readonly database" in text or "read-only file system" in text:
            return problem(503, "Storage unavailable", "the server's data folder is read-only; the request was not "
                           "stored and nothing stored before was changed. Try again later", slug="storage-read-only")
        exc = exc.__cause__ or exc.__context__
    return None


async def _unexpected(request: Request, exc: Exception):
    found = storage_problem(exc)
    if found is not None:
        log.error("%s %s: %s (%s)", request.method, request.url.path, found["title"], exc)
        return problem_response(found, {"Retry-After": "30"})
    log.exception("unhandled error on %s %s", request.method, request.url.path)
    return problem_response(problem(500, "Internal server error", "the server failed; the error is logged",
                                    slug="internal"))


def install(app: FastAPI) -> None:
    app.add_exception_handler(ServiceError, _service_error)
    app.add_exception_handler(BakeError, _service_error)
    app.add_exception_handler(StarletteHTTPException, _http_error)
    app.add_exception_handler(RequestValidationError, _validation_error)
    # OSError and the database's operational errors have handlers of their own, so that a full or read-only disk
    # is answered (507, 503) like any problem; Exception's handler runs last, and its error is raised again.
    app.add_exception_handler(OSError, _unexpected)
    app.add_exception_handler(OperationalError, _unexpected)
    app.add_exception_handler(Exception, _unexpected)


PROBLEM_RESPONSE = {"content": {PROBLEM_JSON: {"schema": {"$ref": "#/components/schemas/Problem"}}}}


def responses(*codes: int) -> dict:
    """OpenAPI entries for the error responses of a route."""
    return {code: {"description": _phrase(code), **PROBLEM_RESPONSE} for code in codes}

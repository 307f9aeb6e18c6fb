"""/v1/bakes: thin routes that call service.jobs.service and map its results to the public schemas."""
from __future__ import annotations

import asyncio
import json
import re
from typing import Annotated

from fastapi import APIRouter, Depends, File, Form, Header, Query, Request, Response, UploadFile
from fastapi.responses import FileResponse, StreamingResponse
from starlette.concurrency import run_in_threadpool

from service.errors import InvalidRequest
from service.jobs import service as jobs
from service.jobs.models import TERMINAL
from service.runtime import Service

from ..deps import bearer, get_owner, get_service
from ..problems import responses
from .schemas import SETTINGS_DESCRIPTION, Bake, BakeList, Event, Status, parse_settings

router = APIRouter(prefix="/v1/bakes", tags=["bakes"], dependencies=[Depends(bearer)],
                   responses=responses(401, 404))

Svc = Annotated[Service, Depends(get_service)]
Owner = Annotated[str, Depends(get_owner)]
_IDEMPOTENCY_KEY = re.compile(r"^[\x21-\x7e]{1,255}$")
SSE_POLL = 0.25
SSE_KEEPALIVE = 15.0


@router.post("", status_code=202, response_model=Bake, summary="Submit a bake",
             responses=responses(413, 422, 429))
def create_bake(
    response: Response, svc: Svc, owner: Owner,
    low: Annotated[UploadFile, File(description="Low-poly mesh: OBJ, glTF, GLB, FBX, USD (.usd, .usda, .usdc, "
                                                ".usdz), or a .zip of one with its files.")],
    high: Annotated[UploadFile | None, File(description="High-poly mesh, in the same formats. Required, except with "
                                                        "settings match: name, where a low file that holds the "
                                                        "<name>_high parts too serves as both.")] = None,
    cage: Annotated[UploadFile | None, File(description="Optional cage mesh.")] = None,
    settings: Annotated[str | None, Form(description=SETTINGS_DESCRIPTION)] = None,
    idempotency_key: Annotated[str | None, Header(alias="Idempotency-Key",
                                                  description="Repeat a request safely: same key, same job.")] = None,
):
    if idempotency_key is not None and not _IDEMPOTENCY_KEY.match(idempotency_key):
        raise InvalidRequest("Idempotency-Key must be 1 to 255 visible ASCII characters", field="Idempotency-Key")
    bake_settings, options = parse_settings(settings)
    files = {role: (f.filename, f.file) for role, f in (("low", low), ("high", high), ("cage", cage)) if f is not None}
    result = jobs.submit(svc, owner=owner, settings=bake_settings,
                         webhook_url=str(options.webhook_url) if options.webhook_url else None,
                         files=files, idempotency_key=idempotency_key)
    response.headers["Location"] = f"/v1/bakes/{result.job.id}"
    if result.replayed:
        response.headers["Idempotent-Replayed"] = "true"
    return Bake.from_job(result.job)


@router.get("", response_model=BakeList, summary="List bakes, newest first", responses=responses(422))
def list_bakes(
    svc: Svc, owner: Owner,
    status: Annotated[Status | None, Query(description="Only bakes in this state.")] = None,
    limit: Annotated[int, Query(ge=1, le=200)] = 50,
    cursor: Annotated[str | None, Query(description="next_cursor of the previous page.")] = None,
):
    items, next_cursor = jobs.list_jobs(svc, owner, status=status, limit=limit, cursor=cursor)
    return BakeList(items=[Bake.from_job(j) for j in items], next_cursor=next_cursor)


@router.get("/{job_id}", response_model=Bake, summary="A bake's status, report and outputs")
def get_bake(job_id: str, svc: Svc, owner: Owner):
    return Bake.from_job(jobs.get(svc, job_id, owner))


@router.get("/{job_id}/outputs/{filename}", summary="Download one output file", responses=responses(410),
            response_class=FileResponse)
def get_output(job_id: str, filename: str, svc: Svc, owner: Owner):
    out = jobs.open_output(svc, job_id, owner, filename)
    headers = {"Cache-Control": "private, max-age=86400, immutable"}
    if out.path is not None:
        return FileResponse(out.path, media_type=out.media_type, filename=filename, headers=headers,
                            content_disposition_type="inline")
    return StreamingResponse(jobs.iter_output(svc, out.key), media_type=out.media_type, headers=headers)


@router.get("/{job_id}/events", summary="Server-Sent Events of status and progress until the bake ends",
            response_class=StreamingResponse,
            responses={200: {"content": {"text/event-stream": {}}, "description": "An event stream."}})
async def bake_events(
    job_id: str, request: Request, svc: Svc, owner: Owner,
    last_event_id: Annotated[str | None, Header(alias="Last-Event-ID")] = None,
):
    await run_in_threadpool(jobs.get, svc, job_id, owner)  # 404 before the stream starts
    after = int(last_event_id) if last_event_id and re.fullmatch(r"[0-9]{1,18}", last_event_id) else 0

    async def stream():
        nonlocal after
        yield "retry: 2000\n\n"
        quiet, ended = 0.0, False
        while True:
            rows = await run_in_threadpool(jobs.events, svc, job_id, owner, after)
            for row in rows:
                after = row.id
                data = Event.from_row(row).model_dump_json()
                yield f"id: {row.id}\nevent: {row.kind}\ndata: {data}\n\n"
                if row.kind == "status" and row.status in TERMINAL:
                    return
            if rows:
                quiet = 0.0
                continue
            if await request.is_disconnected():
                return
            job = await run_in_threadpool(jobs.find, svc, job_id, owner)
            if job is None:
                yield f"event: deleted\ndata: {json.dumps({'id': job_id})}\n\n"
                return
            if job.status in TERMINAL:
                # Its last event was committed with the status: read once more, then stop (this also ends a
                # stream resumed past the end with Last-Event-ID).
                if ended:
                    return
                ended = True
                continue
            quiet += SSE_POLL
            if quiet >= SSE_KEEPALIVE:
                quiet = 0.0
                yield ": keep-alive\n\n"
            await asyncio.sleep(SSE_POLL)

    return StreamingResponse(stream(), media_type="text/event-stream",
                             headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})


@router.post("/{job_id}/cancel", status_code=202, response_model=Bake, summary="Cancel a queued or running bake",
             responses=responses(409))
def cancel_bake(job_id: str, svc: Svc, owner: Owner):
    return Bake.from_job(jobs.cancel(svc, job_id, owner))


@router.delete("/{job_id}", status_code=204, summary="Delete a bake and its files", responses=responses(409))
def delete_bake(job_id: str, svc: Svc, owner: Owner):
    jobs.delete(svc, job_id, owner)
    return Response(status_code=204)

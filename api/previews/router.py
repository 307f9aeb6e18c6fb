"""/v1/bakes/{id}/previews/{filename} (browser-sized PNGs of the maps, EXR included) and
/v1/bakes/{id}/inputs/{role} (the uploads as sent): what the dashboard shows. Thin routes over service.previews."""
from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Query, Response
from fastapi.responses import StreamingResponse

from service import previews
from service.runtime import Service

from ..deps import bearer, get_owner, get_service
from ..problems import responses

router = APIRouter(prefix="/v1/bakes", tags=["bakes"], dependencies=[Depends(bearer)],
                   responses=responses(401, 404))

Svc = Annotated[Service, Depends(get_service)]
Owner = Annotated[str, Depends(get_owner)]


@router.get("/{job_id}/previews/{filename}", summary="A browser-sized PNG preview of one output map",
            response_class=Response, responses={200: {"content": {"image/png": {}}}, **responses(410, 422)})
def get_preview(
    job_id: str, filename: str, svc: Svc, owner: Owner,
    max_side: Annotated[int, Query(ge=previews.MIN_SIDE, le=previews.MAX_SIDE,
                                   description="Longest side of the preview in pixels.")] = previews.DEFAULT_SIDE,
):
    """8-bit PNG, box-filtered down from the map (PNG or EXR). A map whose values leave 0..1 is stretched over its
    range, given in the `X-Preview-Scale` header as `min max`."""
    result = previews.preview(svc, job_id, owner, filename, max_side)
    headers = {"Cache-Control": "private, max-age=86400, immutable"}
    if result.scale is not None:
        headers["X-Preview-Scale"] = f"{result.scale[0]:.6g} {result.scale[1]:.6g}"
    return Response(result.png, media_type="image/png", headers=headers)


@router.get("/{job_id}/inputs/{role}", summary="Download an uploaded input as it was sent",
            response_class=StreamingResponse, responses=responses(410))
def get_input(job_id: str, role: str, svc: Svc, owner: Owner):
    ref = previews.open_input(svc, job_id, owner, role)

    def chunks():
        with ref.file as f:
            while chunk := f.read(1 << 20):
                yield chunk

    return StreamingResponse(chunks(), media_type=ref.media_type, headers={
        "Cache-Control": "private, max-age=86400, immutable",
        "Content-Disposition": f'attachment; filename="{ref.filename}"'})

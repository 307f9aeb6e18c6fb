"""POST /v1/bakes/{id}/retry: the same inputs and settings again, as a new job (service.retry)."""
from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Response

from service import retry as retries
from service.runtime import Service

from ..bakes.schemas import Bake
from ..deps import bearer, get_owner, get_service
from ..problems import responses

router = APIRouter(prefix="/v1/bakes", tags=["bakes"], dependencies=[Depends(bearer)],
                   responses=responses(401, 404))


@router.post("/{job_id}/retry", status_code=202, response_model=Bake, summary="Submit a finished bake again",
             responses=responses(409, 410, 413, 422, 429))
def retry_bake(job_id: str, response: Response, svc: Annotated[Service, Depends(get_service)],
               owner: Annotated[str, Depends(get_owner)]):
    """A new job from the stored uploads and settings of a succeeded, failed or canceled one. The new job's
    Location is in the header; an unchanged bake whose result is still stored comes back succeeded at once."""
    result = retries.retry(svc, job_id, owner)
    response.headers["Location"] = f"/v1/bakes/{result.job.id}"
    return Bake.from_job(result.job)

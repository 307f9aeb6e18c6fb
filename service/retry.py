"""Retry: submit a finished job's stored inputs and settings again, as a new job.

It goes through jobs.submit like any upload (the same checks, limits, queue cap and result cache), reading the
files from storage instead of from the request, so the browser does not have to keep or re-send them.
"""
from __future__ import annotations

from contextlib import ExitStack

from baker.settings import BakeSettings

from .errors import Conflict, Gone
from .jobs import service as jobs
from .jobs.models import TERMINAL


def retry(svc, job_id: str, owner: str) -> jobs.Submitted:
    job = jobs.get(svc, job_id, owner)
    if job.status not in TERMINAL:
        raise Conflict(f"bake {job_id} is {job.status}; only a finished bake can be retried", status_now=job.status)
    with ExitStack() as stack:
        files = {}
        for role, spec in job.inputs.items():
            try:
                files[role] = (spec["filename"], stack.enter_context(svc.storage.open(spec["key"])))
            except KeyError:
                raise Gone(f"the {role} upload of bake {job_id} is no longer stored (MESHBAKE_RETENTION_SECONDS); "
                           "submit the files again") from None
        return jobs.submit(svc, owner=owner, settings=BakeSettings.model_validate(job.settings),
                           webhook_url=job.webhook_url, files=files)

"""What the API can do with jobs. Routers call these functions and nothing below them."""
from __future__ import annotations

import hashlib
import json
import re
import secrets
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Iterator

import baker
from baker.settings import BakeSettings

from ..errors import Conflict, Gone, IdempotencyMismatch, InvalidRequest, NotFound, TooManyQueued
from ..limits import check_settings
from ..uploads.groups import check_names, split_sides
from ..uploads.ingest import ROLES, receive, store
from .models import Job, JobEvent
from .store import IdempotencyConflict, JobRunning

MEDIA_TYPES = {".png": "image/png", ".exr": "image/x-exr", ".json": "application/json",
               ".glb": "model/gltf-binary"}
_OUTPUT_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}(\.1[0-9]{3})?\.(png|exr|json|glb)$")  # UDIM: normal.1001.png


def new_job_id() -> str:
    """128 random bits, URL-safe, never starting with '-': a command line (`meshbake status ID`) would take
    such an id for an option (one id in 64 did)."""
    while True:
        job_id = secrets.token_urlsafe(16)
        if job_id[0] != "-":
            return job_id


def result_key(inputs: dict[str, str | None], settings: BakeSettings) -> str:
    """The cache key: the inputs' hashes, the canonical settings and the baker's version."""
    text = json.dumps({"inputs": inputs, "settings": settings.canonical_json(), "baker": baker.__version__},
                      sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def result_prefix(key: str) -> str:
    return f"results/{key}/"


def _fingerprint(hashes: dict, settings: BakeSettings, webhook_url: str | None) -> str:
    text = json.dumps({"inputs": hashes, "settings": settings.canonical_json(), "webhook_url": webhook_url},
                      sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


@dataclass
class Submitted:
    job: Job
    replayed: bool  # an earlier request with the same Idempotency-Key made this job


def submit(svc, *, owner: str, settings: BakeSettings, webhook_url: str | None,
           files: dict[str, tuple[str | None, BinaryIO]], idempotency_key: str | None = None) -> Submitted:
    config = svc.config
    check_settings(settings, config)
    if "low" not in files:
        raise InvalidRequest("low is required: a mesh file", field="low")
    grouped = settings.match == "name"
    if "high" not in files and not grouped:
        raise InvalidRequest("high is required: a mesh file (or, with match: name, a low file that holds the "
                             "<name>_high parts too)", field="high")
    both_sides = "high" not in files  # the low file's _high parts are the high mesh (worker: one_file.py)
    scratch = svc.scratch_dir()
    try:
        received, budget = {}, config.max_upload_bytes
        for role in ROLES:
            if role in files:
                filename, src = files[role]
                item, path = receive(role, filename, src, scratch, budget=budget,
                                     upload_limit=config.max_upload_bytes, zip_limits=svc.zip_limits,
                                     max_triangles=config.max_triangles, uv_set=settings.uv_set,
                                     parts=grouped and role != "cage", both_sides=both_sides)
                budget -= item.size
                received[role] = (item, path)
        if grouped:
            _check_groups(settings, received)
        hashes = {role: (received[role][0].sha256 if role in received else None) for role in ROLES}
        fingerprint = _fingerprint(hashes, settings, webhook_url)

        if idempotency_key is not None:
            earlier = svc.store.find_idempotent(owner, idempotency_key)
            if earlier is not None:
                return _replay(earlier, fingerprint, idempotency_key)
        key = result_key(hashes, settings)
        try:
            with svc.files_lock:  # no sweep may take these files before the job that holds them exists
                cached = svc.store.find_cached(owner, key)
                if cached is not None and not svc.storage.exists(result_prefix(key) + "report.json"):
                    cached = None
                if cached is None and svc.store.count_queued(owner) >= config.max_queued_per_key:
                    raise TooManyQueued(f"{config.max_queued_per_key} jobs are queued already, the limit per key "
                                        "(MESHBAKE_MAX_QUEUED_PER_KEY); wait for some to finish",
                                        limit="MESHBAKE_MAX_QUEUED_PER_KEY", value=config.max_queued_per_key,
                                        headers={"Retry-After": "30"})
                for item, path in received.values():
                    store(svc.storage, item, path)
                job = svc.store.create(
                    id=new_job_id(), owner=owner, settings=settings.model_dump(mode="json"),
                    inputs={role: item.to_json() for role, (item, _) in received.items()}, result_key=key,
                    webhook_url=webhook_url, idempotency_key=idempotency_key, request_fingerprint=fingerprint,
                    cached_from=cached)
        except IdempotencyConflict:  # an equal request won the race
            return _replay(svc.store.find_idempotent(owner, idempotency_key), fingerprint, idempotency_key)
        svc.metrics.submitted(cache_hit=job.status == "succeeded")
        if job.status == "queued" and getattr(svc, "queue", None) is not None:
            svc.announce(job.id)  # distributed mode: the message goes only once the row is committed
        return Submitted(job, False)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _check_groups(settings: BakeSettings, received: dict) -> None:
    """match: name: the part names are matched now, as the bake will match them (one file, or low and high)."""
    low = received["low"][0]
    if "high" in received:
        high = received["high"][0]
        check_names(settings, f"low: {low.filename}", low.parts, f"high: {high.filename}", high.parts)
    else:
        low_parts, high_parts = split_sides(low.filename, low.parts)
        check_names(settings, f"low: {low.filename}", low_parts, f"low: {low.filename}", high_parts)


def _replay(earlier: Job, fingerprint: str, key: str) -> Submitted:
    if earlier.request_fingerprint != fingerprint:
        raise IdempotencyMismatch(f"Idempotency-Key {key!r} was used for a different request (other files, "
                                  "settings or webhook_url); use a new key for a new request",
                                  field="Idempotency-Key")
    return Submitted(earlier, True)


def get(svc, job_id: str, owner: str) -> Job:
    job = svc.store.get(job_id, owner)
    if job is None:
        raise NotFound(f"no bake {job_id!r}")
    return job


def list_jobs(svc, owner: str, *, status: str | None, limit: int, cursor: str | None) -> tuple[list[Job], str | None]:
    before = decode_cursor(cursor) if cursor else None
    jobs = svc.store.list(owner, status=status, limit=limit + 1, before_seq=before)
    more = len(jobs) > limit
    jobs = jobs[:limit]
    return jobs, (encode_cursor(jobs[-1].seq) if more and jobs else None)


def encode_cursor(seq: int) -> str:
    return f"s{seq}"


def decode_cursor(cursor: str) -> int:
    if not re.fullmatch(r"s[0-9]{1,18}", cursor):
        raise InvalidRequest("cursor is not one this API gave out", field="cursor")
    return int(cursor[1:])


def cancel(svc, job_id: str, owner: str) -> Job:
    job = svc.store.request_cancel(job_id, owner)
    if job is None:
        raise NotFound(f"no bake {job_id!r}")
    if job.status in ("succeeded", "failed"):
        raise Conflict(f"bake {job_id} has {job.status} already; there is nothing to cancel", status_now=job.status)
    return job


def delete(svc, job_id: str, owner: str) -> None:
    try:
        job = svc.store.delete(job_id, owner)
    except JobRunning:
        raise Conflict(f"bake {job_id} is running; cancel it, wait for it to stop, then delete it") from None
    if job is None:
        raise NotFound(f"no bake {job_id!r}")
    svc.collect_files(result_keys=[job.result_key], upload_keys=[v["key"] for v in job.inputs.values()])


@dataclass
class OutputRef:
    key: str
    media_type: str
    path: Path | None  # a local file, when the storage has one (lets the API use sendfile and ranges)


def open_output(svc, job_id: str, owner: str, filename: str) -> OutputRef:
    """Where one of a job's outputs is, and its media type."""
    if not _OUTPUT_NAME.match(filename):
        raise NotFound(f"{filename!r} is not an output name")
    job = get(svc, job_id, owner)
    names = {o["filename"] for o in (job.outputs or [])}
    if filename not in names:
        raise NotFound(f"bake {job_id} has no output {filename!r}")
    if job.expired:
        raise Gone(f"the outputs of bake {job_id} have expired (MESHBAKE_RETENTION_SECONDS)")
    key = result_prefix(job.result_key) + filename
    if not svc.storage.exists(key):
        raise Gone(f"output {filename!r} of bake {job_id} is no longer stored")
    local = getattr(svc.storage, "path", None)
    return OutputRef(key, MEDIA_TYPES[filename[filename.rindex("."):]], local(key) if local else None)


def find(svc, job_id: str, owner: str) -> Job | None:
    return svc.store.get(job_id, owner)


def events(svc, job_id: str, owner: str, after: int) -> list[JobEvent]:
    return svc.store.events_after(job_id, after)


def iter_output(svc, key: str) -> Iterator[bytes]:
    with svc.storage.open(key) as f:
        while chunk := f.read(1 << 20):
            yield chunk

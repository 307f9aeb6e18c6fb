"""A full or read-only data folder: submissions fail with a problem that says so (507, 503), not a 500; the jobs
and uploads stored before are untouched; once the disk is back, submissions work again. The data folder is a small
tmpfs of its own (mounted here as root), filled with a ballast file, then remounted read-only: real ENOSPC and EROFS,
from the kernel, with nothing in the service patched."""
from __future__ import annotations

import hashlib
import json
import os
import subprocess
from pathlib import Path

import pytest

from tests.api.server import Server

from . import tally
from .conftest import HIGH_OBJ, KEYS, LOW_OBJ, SMALL
from .guards import is_problem


def _mount(point: Path) -> bool:
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=16m,mode=0755", "tmpfs", str(point)],
                       capture_output=True, text=True)
    return r.returncode == 0


@pytest.fixture
def small_disk(tmp_path):
    point = tmp_path / "disk"
    point.mkdir()
    if os.geteuid() != 0 or not _mount(point):
        pytest.skip("cannot mount a tmpfs here (needs root and CAP_SYS_ADMIN)")
    try:
        yield point
    finally:
        subprocess.run(["umount", "-l", str(point / "data")], capture_output=True)  # a bind left by a failure
        subprocess.run(["umount", "-l", str(point)], capture_output=True)


def submit(c, seed):
    return c.post("/v1/bakes", files={"low": ("low.obj", LOW_OBJ), "high": ("high.obj", HIGH_OBJ)},
                  data={"settings": json.dumps({**SMALL, "seed": seed})})


def snapshot(c, data: Path, ids):
    jobs = {i: c.get(f"/v1/bakes/{i}").json() for i in ids}
    keep = {i: (j["status"], j["settings"], j["inputs"]) for i, j in jobs.items()}
    blobs = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in (data / "sha256").rglob("*") if p.is_file()}
    assert all(name == digest for name, digest in blobs.items())  # content-addressed: each blob is its hash
    return keep, blobs


def test_full_then_read_only_data_folder(small_disk, tmp_path):
    data = small_disk / "data"
    server = Server(data, workers=0, env={"MESHBAKE_API_KEYS": KEYS[0]})
    server.log_path = tmp_path / "server.log"  # off the small disk
    server.start(wait_ready=False)
    try:
        with server.client(KEYS[0]) as c:
            ids = []
            for seed in range(3):
                r = submit(c, seed)
                assert r.status_code == 202, r.text
                ids.append(r.json()["id"])
            before = snapshot(c, data, ids)

            ballast = small_disk / "ballast"
            with open(ballast, "wb") as f:  # fill the disk to the last block
                try:
                    while True:
                        f.write(b"\0" * (1 << 16))
                        f.flush()
                except OSError:
                    pass
            r = submit(c, 100)
            body = is_problem(r)
            assert r.status_code == 507 and "full" in body["detail"], body
            tally.record("durability", "disk full: 507")
            assert [c.get(f"/v1/bakes/{i}").status_code for i in ids] == [200] * 3
            ballast.unlink()
            assert snapshot(c, data, ids) == before
            assert submit(c, 101).status_code == 202
            tally.record("durability", "disk freed: submit works, jobs intact")

            # Read-only: a bind mount of the data folder over itself, made read-only. (A remount of the tmpfs is
            # refused while the database is open for writing; files opened before stay writable, as on a disk that
            # the kernel turns read-only after an error, and every new file fails with EROFS.)
            run = lambda *a: subprocess.run(a, capture_output=True, text=True)
            assert run("mount", "--bind", str(data), str(data)).returncode == 0
            assert run("mount", "-o", "remount,bind,ro", str(data)).returncode == 0
            try:
                r = submit(c, 102)
                body = is_problem(r)
                assert r.status_code == 503 and "read-only" in body["detail"], body
                tally.record("durability", "read-only: 503")
                listing = c.get("/v1/bakes")
                assert listing.status_code == 200 or is_problem(listing)["status"] == 503
            finally:
                assert run("umount", str(data)).returncode == 0
            assert snapshot(c, data, ids) == before
            r = submit(c, 103)
            assert r.status_code == 202, r.text
            tally.record("durability", "writable again: submit works, jobs intact")
        assert "Traceback" not in server.log(), server.log()[-4000:]
    finally:
        server.stop()

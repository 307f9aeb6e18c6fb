"""Helpers the hostile tests share: a hang guard, an audit of the files a block of code opens, and the outcome of
one submission to the API (refused at once, or accepted and then baked or failed with a problem)."""
from __future__ import annotations

import contextlib
import json
import signal
import sys
import time
from pathlib import Path

import httpx

FORBIDDEN = (Path("/etc/passwd"), Path("/etc/shadow"))


class Hang(Exception):
    pass


@contextlib.contextmanager
def no_hang(seconds: float):
    """Raise Hang in the main thread when the block runs past `seconds` (SIGALRM; main thread only)."""
    def on_alarm(*_):
        raise Hang(f"still running after {seconds:g} s")

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


class FileAudit:
    """Every file the process opens while active (an audit hook cannot be removed, so it idles between uses)."""

    active: list | None = None
    installed = False

    @classmethod
    def _install(cls):
        if cls.installed:
            return

        def hook(event, args):
            if cls.active is None:
                return
            if event == "open" and args and isinstance(args[0], (str, bytes, Path)):
                path = args[0].decode() if isinstance(args[0], bytes) else str(args[0])
                mode = args[1] if len(args) > 1 and isinstance(args[1], str) else "r"
                flags = args[2] if len(args) > 2 and isinstance(args[2], int) else 0
                writes = any(ch in mode for ch in "wax+") or bool(flags & 0o3)
                cls.active.append((path, writes))
            elif event in ("os.rename", "os.replace", "shutil.move", "os.symlink", "os.link") and len(args) > 1:
                cls.active.append((str(args[1]), True))
            elif event == "os.mkdir" and args:
                cls.active.append((str(args[0]), True))

        sys.addaudithook(hook)
        cls.installed = True

    def __enter__(self):
        self._install()
        FileAudit.active = self.events = []
        return self

    def __exit__(self, *exc):
        FileAudit.active = None

    def written_outside(self, folder: Path) -> list[str]:
        """Files written (or folders made) outside folder, leaving out numba's kernel cache and bytecode."""
        import os

        allowed = [folder.resolve()]
        if os.environ.get("NUMBA_CACHE_DIR"):
            allowed.append(Path(os.environ["NUMBA_CACHE_DIR"]).resolve())
        return [p for p, w in self.events if w and "__pycache__" not in p
                and not any(Path(p).resolve().is_relative_to(a) for a in allowed)]

    def read_forbidden(self) -> list[str]:
        return [p for p, _ in self.events if Path(p).resolve() in {f.resolve() for f in FORBIDDEN}]


def contains(text: str, needles) -> list[str]:
    low = text.lower()
    return [n for n in needles if n.lower() not in low]


def is_problem(r: httpx.Response) -> dict:
    assert r.headers.get("content-type", "").startswith("application/problem+json"), (r.status_code, r.text[:300])
    body = r.json()
    assert {"type", "title", "status", "detail"} <= body.keys(), body
    assert body["status"] == r.status_code and isinstance(body["detail"], str) and body["detail"], body
    return body


def api_outcome(client: httpx.Client, r: httpx.Response, timeout: float = 120) -> tuple[str, str, dict]:
    """(outcome, text to search for needles, body) of one submission. Outcomes: refused-4xx, baked,
    job-failed-4xx. Anything else (a 5xx, a job that fails with a 5xx problem, a job still running after
    `timeout`) fails the test."""
    assert r.status_code < 500, (r.status_code, r.text[:500])
    if r.status_code != 202:
        assert 400 <= r.status_code < 500, (r.status_code, r.text[:300])
        body = is_problem(r)
        return "refused-4xx", json.dumps(body), body
    job_id = r.json()["id"]
    deadline = time.monotonic() + timeout
    while True:
        job = client.get(f"/v1/bakes/{job_id}")
        assert job.status_code == 200, job.text[:300]
        body = job.json()
        if body["status"] in ("succeeded", "failed", "canceled"):
            break
        assert time.monotonic() < deadline, f"bake {job_id} still {body['status']} after {timeout} s"
        time.sleep(0.05)
    if body["status"] == "succeeded":
        return "baked", json.dumps(body.get("report") or {}), body
    assert body["status"] == "failed", body
    err = body["error"]
    assert err and 400 <= err["status"] < 500 and err["detail"], err
    return "job-failed-4xx", json.dumps(err), body

"""A real meshbake server for tests: `python -m api.cli serve` in a subprocess on a free port, driven with httpx."""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[2]
WARM_TIMEOUT = 900  # first start on a new machine compiles every kernel


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    def __init__(self, data: Path, *, workers: int = 1, env: dict | None = None):
        self.data = Path(data)
        self.workers = workers
        self.env = env or {}
        self.proc: subprocess.Popen | None = None
        self.port = 0
        self.log_path = self.data.parent / f"{self.data.name}-server.log"

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self, wait_ready: bool = True) -> "Server":
        self.port = free_port()
        env = {k: v for k, v in os.environ.items() if not k.startswith("MESHBAKE_")}
        env.update({"PYTHONUNBUFFERED": "1", **self.env})
        self._log = open(self.log_path, "ab")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "api.cli", "serve", "--host", "127.0.0.1", "--port", str(self.port),
             "--data", str(self.data), "--workers", str(self.workers), "--log-level", "warning"],
            cwd=ROOT, env=env, stdout=self._log, stderr=subprocess.STDOUT)
        self.wait_for("/healthz", 60)
        if wait_ready:
            self.wait_for("/readyz", WARM_TIMEOUT)
        return self

    def wait_for(self, path: str, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited with {self.proc.returncode}:\n{self.log()}")
            try:
                if httpx.get(self.url + path, timeout=2).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        raise TimeoutError(f"{path} not OK after {timeout} s:\n{self.log()[-4000:]}")

    def client(self, key: str | None = None, **kw) -> httpx.Client:
        headers = {"Authorization": f"Bearer {key}"} if key else {}
        return httpx.Client(base_url=self.url, headers=headers, timeout=60, **kw)

    def kill(self, sig: int = signal.SIGKILL) -> None:
        os.kill(self.proc.pid, sig)
        self.proc.wait(60)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(40)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        if getattr(self, "_log", None):
            self._log.close()

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def store(self):
        """The job store behind this server (its SQLite file), for looking at what the API does not show."""
        from service.db import make_engine
        from service.jobs.store import JobStore

        return JobStore(make_engine(f"sqlite:///{self.data / 'meshbake.db'}"))


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is dead too
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except FileNotFoundError:
        return False


# ---------------------------------------------------------------------- client helpers
def submit(client: httpx.Client, low: tuple, high: tuple, settings: dict | str | None = None,
           cage: tuple | None = None, headers: dict | None = None) -> httpx.Response:
    """low/high/cage: (filename, bytes). settings: a dict (sent as JSON) or raw text."""
    files = {"low": low, "high": high}
    if cage:
        files["cage"] = cage
    data = {}
    if settings is not None:
        data["settings"] = settings if isinstance(settings, str) else json.dumps(settings)
    return client.post("/v1/bakes", files=files, data=data, headers=headers or {})


def wait_status(client: httpx.Client, job_id: str, statuses=("succeeded", "failed", "canceled"),
                timeout: float = 600) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        body = client.get(f"/v1/bakes/{job_id}").json()
        if body.get("status") in statuses:
            return body
        if time.monotonic() > deadline:
            raise TimeoutError(f"bake {job_id} still {body.get('status')} after {timeout} s")
        time.sleep(0.1)


def sse_events(client: httpx.Client, job_id: str, last_event_id: int | None = None,
               timeout: float = 600) -> list[dict]:
    """Follow /events until the server ends the stream. Returns [{id, event, data}]."""
    headers = {"Last-Event-ID": str(last_event_id)} if last_event_id is not None else {}
    events, current = [], {}
    with client.stream("GET", f"/v1/bakes/{job_id}/events", headers=headers, timeout=timeout) as r:
        assert r.status_code == 200, r.read()
        assert r.headers["content-type"].startswith("text/event-stream")
        for line in r.iter_lines():
            if line == "":
                if "data" in current:
                    current["data"] = json.loads(current["data"])
                    events.append(current)
                current = {}
            elif line.startswith(":"):
                continue
            else:
                name, _, value = line.partition(":")
                current[name] = value[1:] if value.startswith(" ") else value
    return events


def assert_problem(response: httpx.Response, status: int, *needles: str) -> dict:
    assert response.status_code == status, (response.status_code, response.text)
    assert response.headers["content-type"].startswith("application/problem+json"), response.headers
    body = response.json()
    assert {"type", "title", "status", "detail"} <= body.keys(), body
    assert body["status"] == status
    text = json.dumps(body)
    for needle in needles:
        assert needle in text, (needle, body)
    return body

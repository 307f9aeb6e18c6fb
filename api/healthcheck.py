"""The container's health check, standard library only (it runs every few seconds):

    python -m api.healthcheck [api|worker]

api: GET http://127.0.0.1:$MESHBAKE_PORT/healthz answers 200. worker: the `meshbake worker` supervisor wrote
$MESHBAKE_DATA/worker-health in the last 30 seconds (it does while a process is warm and Redis answers).
Without an argument it looks at the container's main command (PID 1, or the `init` it runs under).
Exit code 0: healthy; 1: not.
"""
from __future__ import annotations

import os
import sys
import time
import urllib.request
from pathlib import Path

STALE = 30.0


def _role() -> str:
    for pid in ("1", str(os.getppid())):
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"worker" in cmd:
            return "worker"
        if b"serve" in cmd:
            return "api"
    return "api"


def check(role: str) -> str | None:
    """None when healthy, else why not."""
    if role == "worker":
        path = Path(os.environ.get("MESHBAKE_DATA", "meshbake-data")) / "worker-health"
        try:
            age = time.time() - path.stat().st_mtime
        except FileNotFoundError:
            return f"{path} is missing: no worker process is warm yet"
        return None if age < STALE else f"{path} is {age:.0f} s old"
    port = os.environ.get("MESHBAKE_PORT", "8000")
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=4) as r:
            return None if r.status == 200 else f"/healthz answered {r.status}"
    except OSError as exc:
        return f"/healthz: {exc}"


def main(argv: list[str]) -> int:
    role = argv[0] if argv else _role()
    if role not in ("api", "worker"):
        print("usage: python -m api.healthcheck [api|worker]", file=sys.stderr)
        return 2
    why = check(role)
    if why:
        print(f"unhealthy ({role}): {why}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

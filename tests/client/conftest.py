"""Fixtures for the client tests: real servers (tests/api/server.py), a fresh API key per test so each test sees
only its own jobs, and `meshbake` run as a subprocess the way a build farm runs it."""
import itertools
import os
import subprocess
import sys
from dataclasses import dataclass

import pytest

from tests.api.server import Server
from tests.conftest import MESHES, ROOT

SPOT = MESHES / "spot"
LOW, HIGH = SPOT / "spot_low.obj", SPOT / "spot_high.obj"
FAST = ["--front", "0.06", "--back", "0.06"]
KEYS = [f"client-test-{i}" for i in range(60)]
_keys = itertools.count()

# Roomy enough for a 16384² EXR bake to pass intake and be refused by the worker's memory limit (a failed bake),
# small enough that a 3 MB upload is refused (413).
FARM_ENV = {
    "MESHBAKE_API_KEYS": ",".join(KEYS),
    "MESHBAKE_MAX_MAP_SIZE": "16384",
    "MESHBAKE_MAX_UPLOAD_BYTES": str(3_000_000),
}


@pytest.fixture(scope="session")
def farm(tmp_path_factory):
    """The build farm's server: auth on, one worker."""
    s = Server(tmp_path_factory.mktemp("farm") / "data", env=FARM_ENV)
    s.start()
    yield s
    s.stop()


@pytest.fixture
def key() -> str:
    """A key no other test uses: the server shows a key only its own jobs."""
    return KEYS[next(_keys)]


@dataclass
class Run:
    returncode: int
    stdout: str
    stderr: str


def meshbake(*args, env: dict | None = None, timeout: float = 600) -> Run:
    """`python -m api.cli ARGS` with none of the test process's MESHBAKE_ variables, plus env."""
    base = {k: v for k, v in os.environ.items() if not k.startswith("MESHBAKE_")}
    p = subprocess.run([sys.executable, "-m", "api.cli", *map(str, args)], cwd=ROOT, capture_output=True,
                       text=True, timeout=timeout, env={**base, **(env or {})})
    return Run(p.returncode, p.stdout, p.stderr)


def connect(server: Server | str, key: str | None) -> list[str]:
    url = server if isinstance(server, str) else server.url
    return ["--server", url] + (["--api-key", key] if key else [])


@pytest.fixture(scope="session")
def idle(tmp_path_factory):
    """A server without workers: its jobs stay queued, and /readyz answers 503. Two queued jobs per key."""
    s = Server(tmp_path_factory.mktemp("idle") / "data", workers=0,
               env={**FARM_ENV, "MESHBAKE_MAX_QUEUED_PER_KEY": "2"})
    s.start(wait_ready=False)
    yield s
    s.stop()

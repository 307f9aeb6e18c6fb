"""The hostile-input suite: fixtures, and the per-category count of every case tried, printed at the end of the
session (whatever -s says) and written to tests/artifacts/hostile-cases.json."""
from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from tests.api.conftest import LIMITS
from tests.api.server import Server

from . import tally

ROOT = Path(__file__).resolve().parents[2]
ARTIFACTS = ROOT / "tests" / "artifacts"
KEYS = ("hostile-key-alpha-7f3c", "hostile-key-beta-91d2")
SMALL = {"size": 16, "front": 0.1, "back": 0.1}

# A unit quad with UVs (the low mesh of most cases) and a gently bumped 4 x 4 grid over it (a valid high mesh).
LOW_OBJ = b"v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nf 1/1 2/2 3/3 4/4\n"


def grid_obj(n: int = 4, bump: float = 0.02) -> bytes:
    lines = []
    for j in range(n + 1):
        for i in range(n + 1):
            z = bump * ((i + j) % 2)
            lines.append(f"v {i / n} {j / n} {z}\nvt {i / n} {j / n}")
    for j in range(n):
        for i in range(n):
            a = j * (n + 1) + i + 1
            lines.append(f"f {a}/{a} {a + 1}/{a + 1} {a + n + 2}/{a + n + 2} {a + n + 1}/{a + n + 1}")
    return ("\n".join(lines) + "\n").encode()


HIGH_OBJ = grid_obj()


def pytest_terminal_summary(terminalreporter):
    if not tally.COUNTS and not tally.FAILED and not tally.FIGURES:
        return
    tr = terminalreporter
    tr.section("hostile input: cases tried, by category and outcome")
    for line in tally.table():
        tr.write_line(line)
    for name, values in tally.FIGURES.items():
        tr.write_line(f"{name}: " + ", ".join(f"{k} {v}" for k, v in values.items()))
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    out = {"written": time.strftime("%Y-%m-%dT%H:%M:%S"),
           "counts": {c: dict(v) for c, v in sorted(tally.COUNTS.items())},
           "failed": dict(tally.FAILED), "figures": tally.FIGURES}
    (ARTIFACTS / "hostile-cases.json").write_text(json.dumps(out, indent=2))
    tr.write_line(f"written to {ARTIFACTS / 'hostile-cases.json'}")


@pytest.fixture(scope="session")
def hostile_server(tmp_path_factory):
    """One real server for the API cases, the auth checks and the load test: two API keys, one worker, the API
    tests' small limits, room for the load test's queue."""
    s = Server(tmp_path_factory.mktemp("hostile") / "data",
               env={**LIMITS, "MESHBAKE_API_KEYS": ",".join(KEYS), "MESHBAKE_MAX_QUEUED_PER_KEY": "500"})
    s.start()
    yield s
    s.stop()


@pytest.fixture
def hclient(hostile_server):
    with hostile_server.client(KEYS[0]) as c:
        yield c

"""Fault containment: bakes that segfault, run out of memory (MemoryError past an RLIMIT_AS, and the kernel
OOM killer's SIGKILL) or hang past the job time limit each fail their own job with a reason that says what happened;
the worker is replaced where it died, and the jobs queued between them all succeed.

The faults are injected by tests/hostile/inject/sitecustomize.py (test-only, on this server's PYTHONPATH alone):
bakes whose settings.seed is listed misbehave on every attempt."""
from __future__ import annotations

import time
from pathlib import Path

import pytest

from tests.api.server import Server

from . import tally
from .conftest import HIGH_OBJ, LOW_OBJ, SMALL

INJECT = Path(__file__).resolve().parent / "inject"
FAULTS = {11: "segv", 13: "oom", 14: "oomkill", 15: "hang:60"}
TIME_LIMIT = 4


@pytest.fixture(scope="module")
def crash_server(tmp_path_factory):
    s = Server(tmp_path_factory.mktemp("crash") / "data", env={
        "PYTHONPATH": str(INJECT),
        "MESHBAKE_HOSTILE_CRASH": ",".join(f"{k}={v}" for k, v in FAULTS.items()),
        "MESHBAKE_MAX_ATTEMPTS": "1", "MESHBAKE_JOB_TIMEOUT": str(TIME_LIMIT), "MESHBAKE_LEASE_SECONDS": "5"})
    s.start()
    yield s
    s.stop()


def wait(client, job_id, timeout):
    deadline = time.monotonic() + timeout
    while True:
        body = client.get(f"/v1/bakes/{job_id}").json()
        if body["status"] in ("succeeded", "failed", "canceled") or time.monotonic() > deadline:
            return body
        time.sleep(0.1)


# (seed, what the failed job's reason must say)
EXPECT = {
    11: ["signal 11", "SIGSEGV"],
    13: ["MemoryError"],
    14: ["signal 9", "SIGKILL"],
    15: ["time limit"],
}


def test_each_fault_fails_its_job_and_the_jobs_between_succeed(crash_server):
    plan = []
    for seed in FAULTS:
        plan += [seed, 100 + seed]  # a fault, then an ordinary bake behind it in the queue
    with crash_server.client() as c:
        ids = {}
        for seed in plan:
            files = {"low": ("low.obj", LOW_OBJ), "high": ("high.obj", HIGH_OBJ)}
            r = c.post("/v1/bakes", files=files, data={"settings": __import__("json").dumps({**SMALL, "seed": seed})})
            assert r.status_code == 202, r.text
            ids[seed] = r.json()["id"]
        results = {seed: wait(c, ids[seed], 240) for seed in plan}
        failures = []
        for seed, job in results.items():
            if seed in FAULTS:
                ok = job["status"] == "failed" and job["error"] and all(
                    w.lower() in job["error"]["detail"].lower() for w in EXPECT[seed])
                outcome = f"{FAULTS[seed].split(':')[0]}: job failed with the reason" if ok else "NOT CONTAINED"
                if not ok:
                    failures.append((FAULTS[seed], job["status"], job.get("error")))
            else:
                ok = job["status"] == "succeeded"
                outcome = "next job succeeded" if ok else "NEXT JOB DID NOT SUCCEED"
                if not ok:
                    failures.append((seed, job["status"], job.get("error")))
            tally.record("containment", outcome) if ok else tally.failed("containment")
        assert c.get("/readyz").status_code == 200 or crash_server.wait_for("/readyz", 300) is None
        assert not failures, failures
    log = crash_server.log()
    assert log.count("replacing it") >= 3, log[-3000:]  # segv, oomkill and the hang each cost a worker

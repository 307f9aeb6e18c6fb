"""A restart loses no job: ten jobs queued, the whole service killed with SIGKILL, started again: all ten succeed,
each exactly once. The running job's lease expires and it is queued again."""
import os
import time

import pytest

from tests.api.server import Server, pid_alive, submit, wait_status

SETTINGS = {"size": 64, "front": 0.06, "back": 0.06}


@pytest.mark.slow
def test_ten_jobs_survive_sigkill_of_the_service(tmp_path, spot_low, spot_high):
    data = tmp_path / "data"
    env = {"MESHBAKE_LEASE_SECONDS": "3"}
    first = Server(data, env={**env, "MESHBAKE_TEST_HOOK": "stall:60"}).start()
    try:
        with first.client() as c:
            ids = [submit(c, spot_low, spot_high, {**SETTINGS, "seed": i}).json()["id"] for i in range(10)]
            deadline = time.monotonic() + 120
            while c.get(f"/v1/bakes/{ids[0]}").json()["progress"]["stage"] is None:
                assert time.monotonic() < deadline
                time.sleep(0.05)
            statuses = [c.get(f"/v1/bakes/{i}").json()["status"] for i in ids]
            assert statuses == ["running"] + ["queued"] * 9
        worker = first.store().get(ids[0]).worker_pid
        first.kill()  # SIGKILL: no shutdown code runs
        deadline = time.monotonic() + 30
        while pid_alive(worker) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not pid_alive(worker), "the worker outlived its supervisor"
    finally:
        first.stop()

    second = Server(data, env=env, workers=2).start()  # started again with two workers, splitting the cores
    try:
        with second.client() as c:
            done = [wait_status(c, i, timeout=600) for i in ids]
            assert [j["status"] for j in done] == ["succeeded"] * 10
            threads = max(1, len(os.sched_getaffinity(0)) // 2)
            assert {j["report"]["threads"] for j in done} == {threads}  # numba threads each worker bakes with
            assert c.get("/readyz").json()["workers"] == {"configured": 2, "alive": 2, "warm": 2}
            store = second.store()
            for job_id in ids:
                succeeded = [e for e in store.events_after(job_id) if e.kind == "status" and e.status == "succeeded"]
                assert len(succeeded) == 1
            assert done[0]["attempts"] == 2  # the bake that was running when the service died
            assert all(j["attempts"] == 1 for j in done[1:])
    finally:
        second.stop()


def test_graceful_stop_gives_the_running_job_back_without_spending_an_attempt(tmp_path, spot_low, spot_high):
    data = tmp_path / "data"
    first = Server(data, env={"MESHBAKE_TEST_HOOK": "stall:60"}).start()
    try:
        with first.client() as c:
            job_id = submit(c, spot_low, spot_high, {**SETTINGS, "seed": 1}).json()["id"]
            deadline = time.monotonic() + 120
            while c.get(f"/v1/bakes/{job_id}").json()["progress"]["stage"] is None:
                assert time.monotonic() < deadline
                time.sleep(0.05)
    finally:
        first.stop()  # SIGTERM
    assert first.proc.returncode in (0, -15)  # uvicorn re-raises SIGTERM once it has shut down
    job = first.store().get(job_id)
    assert (job.status, job.attempts) == ("queued", 0)
    second = Server(data).start()
    try:
        with second.client() as c:
            done = wait_status(c, job_id)
            assert (done["status"], done["attempts"]) == ("succeeded", 1)
    finally:
        second.stop()

"""Cancel while queued and while running, a bake that ignores its cancel, and a worker killed mid-bake.

These servers set the test-only hook MESHBAKE_TEST_HOOK (service/workers/worker.py): a job's first attempt pauses
inside the bake's first progress callback, so a test can act on a bake that is surely running."""
import os
import signal
import time

import pytest

from .server import Server, assert_problem, pid_alive, sse_events, submit, wait_status

SMALL = {"size": 64, "front": 0.06, "back": 0.06}


@pytest.fixture(scope="module")
def stall_server(tmp_path_factory):
    s = Server(tmp_path_factory.mktemp("stall") / "data", env={"MESHBAKE_TEST_HOOK": "stall:30"})
    s.start()
    yield s
    s.stop()


def wait_running(client, job_id, timeout=120):
    """Running, and inside the bake (its first progress event, where the hook pauses, has been recorded)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = client.get(f"/v1/bakes/{job_id}").json()
        if job["status"] == "running" and job["progress"]["stage"] is not None:
            return job
        time.sleep(0.05)
    raise TimeoutError(f"bake {job_id} never ran: {job}")


def test_cancel_running_then_queued(stall_server, spot_low, spot_high):
    with stall_server.client() as c:
        running = submit(c, spot_low, spot_high, {**SMALL, "seed": 1}).json()
        wait_running(c, running["id"])
        queued = submit(c, spot_low, spot_high, {**SMALL, "seed": 2}).json()
        assert c.get(f"/v1/bakes/{queued['id']}").json()["status"] == "queued"

        # Queued: canceled at once, by the store.
        r = c.post(f"/v1/bakes/{queued['id']}/cancel")
        assert r.status_code == 202 and r.json()["status"] == "canceled"

        # Running: the worker's cancel callback sees the flag; the bake raises Canceled.
        r = c.post(f"/v1/bakes/{running['id']}/cancel")
        assert r.status_code == 202 and r.json()["cancel_requested"] is True
        t0 = time.monotonic()
        done = wait_status(c, running["id"], timeout=60)
        print(f"running bake canceled {time.monotonic() - t0:.2f} s after the request")
        assert done["status"] == "canceled" and done["outputs"] == []
        statuses = [e["data"]["status"] for e in sse_events(c, running["id"]) if e["event"] == "status"]
        assert statuses == ["queued", "running", "canceled"]
        assert c.post(f"/v1/bakes/{running['id']}/cancel").json()["status"] == "canceled"  # idempotent
        # The worker was not replaced: it stopped the bake itself and is warm for the next job.
        assert "replacing" not in stall_server.log()
        assert c.get("/readyz").status_code == 200


def test_delete_of_a_running_job_is_refused(stall_server, spot_low, spot_high):
    with stall_server.client() as c:
        job = submit(c, spot_low, spot_high, {**SMALL, "seed": 3}).json()
        wait_running(c, job["id"])
        assert_problem(c.delete(f"/v1/bakes/{job['id']}"), 409, "cancel it")
        c.post(f"/v1/bakes/{job['id']}/cancel")
        wait_status(c, job["id"])
        assert c.delete(f"/v1/bakes/{job['id']}").status_code == 204


def test_worker_killed_mid_bake_the_job_succeeds_exactly_once(stall_server, spot_low, spot_high):
    with stall_server.client() as c:
        job = submit(c, spot_low, spot_high, {**SMALL, "seed": 4}).json()
        wait_running(c, job["id"])
        pid = stall_server.store().get(job["id"]).worker_pid
        assert pid and pid_alive(pid)
        os.kill(pid, signal.SIGKILL)
        done = wait_status(c, job["id"], timeout=600)
        assert done["status"] == "succeeded", done
        assert done["attempts"] == 2
        events = sse_events(c, job["id"])
        statuses = [e["data"]["status"] for e in events if e["event"] == "status"]
        assert statuses == ["queued", "running", "queued", "running", "succeeded"]
        requeue = [e for e in events if e["event"] == "status" and e["data"]["status"] == "queued"][1]
        assert "worker exited with signal 9 (SIGKILL)" in requeue["data"]["detail"]["reason"]
        assert c.get(f"/v1/bakes/{job['id']}/outputs/normal.png").status_code == 200
        new_pid = stall_server.store().get(job["id"]).worker_pid
        assert new_pid != pid and not pid_alive(pid)


@pytest.fixture(scope="module")
def hang_server(tmp_path_factory):
    s = Server(tmp_path_factory.mktemp("hang") / "data",
               env={"MESHBAKE_TEST_HOOK": "hang:120", "MESHBAKE_CANCEL_GRACE": "1"})
    s.start()
    yield s
    s.stop()


def test_a_bake_that_ignores_cancel_is_stopped_by_replacing_its_worker(hang_server, spot_low, spot_high):
    with hang_server.client() as c:
        job = submit(c, spot_low, spot_high, {**SMALL, "seed": 5}).json()
        wait_running(c, job["id"])
        pid = hang_server.store().get(job["id"]).worker_pid
        c.post(f"/v1/bakes/{job['id']}/cancel")
        done = wait_status(c, job["id"], timeout=60)
        assert done["status"] == "canceled"
        last = [e for e in sse_events(c, job["id"]) if e["event"] == "status"][-1]
        assert "worker was replaced" in last["data"]["detail"]["reason"]
        deadline = time.monotonic() + 30
        while pid_alive(pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not pid_alive(pid)
        hang_server.wait_for("/readyz", 900)  # a new worker warms up and takes the next job
        again = submit(c, spot_low, spot_high, {**SMALL, "seed": 6}).json()
        wait_running(c, again["id"])
        c.post(f"/v1/bakes/{again['id']}/cancel")
        assert wait_status(c, again["id"], timeout=60)["status"] == "canceled"

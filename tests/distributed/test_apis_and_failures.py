"""Distributed mode's other promises, each on a small stack of real processes:
- two API processes behind one database: a bake submitted through one is seen and canceled through the other;
- Redis restarted (its data lost) while bakes are queued: none is lost, the reconciler sends their messages again;
- a storage that does not answer: the bake is retried up to MESHBAKE_MAX_ATTEMPTS, then failed with the reason and
  its message dead-lettered; a bake whose input is at fault fails at once, never retried."""
import time

import pytest

from tests.api.server import sse_events, submit, wait_status

from .conftest import REDIS_URL, free_port

SMALL = {"size": 64, "front": 0.06, "back": 0.06}


def wait_running(client, job_id, timeout=300):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = client.get(f"/v1/bakes/{job_id}").json()
        if job["status"] == "running" and job["progress"]["stage"] is not None:
            return job
        time.sleep(0.05)
    raise TimeoutError(f"bake {job_id} never ran: {job}")


@pytest.mark.redis
@pytest.mark.postgres
def test_two_apis_one_database(pg_url, redis_ns, tmp_path, make_stack, spot_low, spot_high):
    stack = make_stack(database_url=pg_url, queue_url=REDIS_URL, namespace=redis_ns, storage=str(tmp_path / "shared"))
    a, b = stack.api("api-a"), stack.api("api-b")
    stack.worker("worker", env={"MESHBAKE_TEST_HOOK": "stall:120"})
    stack.wait_warm(a, 1)
    with a.client() as ca, b.client() as cb:
        # Submitted through A, seen through B: by id, in the list, with the same state.
        running = submit(ca, spot_low, spot_high, {**SMALL, "seed": 1}).json()
        assert cb.get(f"/v1/bakes/{running['id']}").json()["id"] == running["id"]
        assert running["id"] in [j["id"] for j in cb.get("/v1/bakes").json()["items"]]
        wait_running(cb, running["id"])
        queued = submit(ca, spot_low, spot_high, {**SMALL, "seed": 2}).json()
        assert cb.get(f"/v1/bakes/{queued['id']}").json()["status"] == "queued"

        # Canceled through B: the queued one at once, the running one by its worker, on another process.
        r = cb.post(f"/v1/bakes/{queued['id']}/cancel")
        assert r.status_code == 202 and r.json()["status"] == "canceled"
        assert ca.get(f"/v1/bakes/{queued['id']}").json()["status"] == "canceled"
        r = cb.post(f"/v1/bakes/{running['id']}/cancel")
        assert r.status_code == 202 and r.json()["cancel_requested"] is True
        done = wait_status(ca, running["id"], timeout=60)
        assert done["status"] == "canceled" and done["outputs"] == []
        statuses = [e["data"]["status"] for e in sse_events(ca, running["id"]) if e["event"] == "status"]
        assert statuses == ["queued", "running", "canceled"]
        assert cb.delete(f"/v1/bakes/{queued['id']}").status_code == 204
        assert ca.get(f"/v1/bakes/{queued['id']}").status_code == 404

        # Idempotency holds across the replicas: the same key through B replays A's job.
        key = {"Idempotency-Key": "farm-asset-17"}
        first = submit(ca, spot_low, spot_high, {**SMALL, "seed": 3}, headers=key)
        again = submit(cb, spot_low, spot_high, {**SMALL, "seed": 3}, headers=key)
        assert again.json()["id"] == first.json()["id"] and again.headers.get("idempotent-replayed") == "true"
        cb.post(f"/v1/bakes/{first.json()['id']}/cancel")
        assert wait_status(ca, first.json()["id"], timeout=60)["status"] == "canceled"


@pytest.mark.redis
@pytest.mark.postgres
def test_redis_restart_loses_no_queued_job(pg_url, own_redis, tmp_path, make_stack, spot_low, spot_high):
    """Redis (the test's own, without persistence) restarts while one bake runs and two wait: every message is
    lost. The worker reconnects, the reconciler sends the waiting jobs' messages again, and all of them succeed, each
    in one attempt. A bake submitted while Redis is down is accepted too."""
    stack = make_stack(database_url=pg_url, queue_url=own_redis.url, namespace="meshbake",
                       storage=str(tmp_path / "shared"))
    api = stack.api()
    # Each bake's first attempt pauses 8 s (the test-only hook): the first is surely running while Redis restarts.
    worker = stack.worker("worker", env={"MESHBAKE_TEST_HOOK": "stall:8"})
    stack.wait_warm(api, 1)
    with api.client() as c:
        ids = [submit(c, spot_low, spot_high, {**SMALL, "seed": i}).json()["id"] for i in range(3)]
        wait_running(c, ids[0])
        assert [c.get(f"/v1/bakes/{i}").json()["status"] for i in ids[1:]] == ["queued"] * 2
        queue = stack.queue()
        assert queue.present_job_ids() == set(ids)  # the running one's message is held, unacked, by its worker
        queue.close()

        own_redis.stop()  # no persistence: the messages are gone
        assert [c.get(f"/v1/bakes/{i}").json()["status"] for i in ids] == ["running", "queued", "queued"]
        r = c.get("/readyz")
        assert r.status_code == 503 and "queue" in r.json()["detail"]
        late = submit(c, spot_low, spot_high, {**SMALL, "seed": 9})  # accepted: the table has it, a message follows
        assert late.status_code == 202
        ids.append(late.json()["id"])
        own_redis.start()

        done = [wait_status(c, i, timeout=600) for i in ids]
        assert [j["status"] for j in done] == ["succeeded"] * 4, [(j["status"], j["error"]) for j in done]
        assert all(j["attempts"] == 1 for j in done)
        assert c.get("/readyz").status_code == 200
    # The API and the worker both run the reconciler; whichever holds the period's lock makes the pass.
    assert "re-sent the messages" in api.log() + worker.log()


@pytest.mark.redis
@pytest.mark.postgres
def test_storage_failures_retry_then_dead_letter_and_input_faults_fail_at_once(
        pg_url, redis_ns, bucket, s3_server, make_stack, spot_low, spot_high):
    stack = make_stack(database_url=pg_url, queue_url=REDIS_URL, namespace=redis_ns, storage=f"s3://{bucket}/farm",
                       s3_endpoint=s3_server)
    api = stack.api()
    # This worker's storage endpoint answers nothing (a closed port): every attempt fails on the infrastructure.
    cut_off = stack.worker("worker-cut-off", env={"MESHBAKE_S3_ENDPOINT_URL": f"http://127.0.0.1:{free_port()}"})
    stack.wait_warm(api, 1)
    with api.client() as c:
        job = submit(c, spot_low, spot_high, {**SMALL, "seed": 1}).json()
        done = wait_status(c, job["id"], timeout=300)
        assert done["status"] == "failed", done
        assert done["attempts"] == 3  # MESHBAKE_MAX_ATTEMPTS
        assert done["error"]["type"] == "urn:meshbake:problem:infrastructure"
        assert "storage unreachable" in done["error"]["detail"] and "3 times; giving up" in done["error"]["detail"]
        statuses = [e["data"]["status"] for e in sse_events(c, job["id"]) if e["event"] == "status"]
        assert statuses == ["queued", "running", "queued", "running", "queued", "running", "failed"]
        queue = stack.queue()
        deadline = time.monotonic() + 30
        while job["id"] not in [m.args[0] for m in queue.dead_letters()]:
            assert time.monotonic() < deadline, "the message was not dead-lettered"
            time.sleep(0.1)
        assert queue.present_job_ids() == set()
        cut_off.stop()

        stack.worker("worker")
        stack.wait_warm(api, 1)
        # The cage's topology differs from the low mesh's: the input's fault, so one attempt and the error.
        bad = submit(c, spot_low, spot_high, {**SMALL, "seed": 2}, cage=spot_high).json()
        failed = wait_status(c, bad["id"], timeout=300)
        assert failed["status"] == "failed" and failed["attempts"] == 1, failed
        assert "cage" in failed["error"]["detail"] and failed["error"]["status"] == 422
        time.sleep(1.0)
        assert bad["id"] not in [m.args[0] for m in queue.dead_letters()]
        assert queue.present_job_ids() == set()
        queue.close()


@pytest.mark.redis
@pytest.mark.postgres
def test_worker_supervisor_replaces_a_bake_deaf_to_cancel_and_a_killed_bake_process(
        pg_url, redis_ns, tmp_path, make_stack, spot_low, spot_high):
    """As in embedded mode: a bake that ignores its cancel has its process replaced after MESHBAKE_CANCEL_GRACE,
    and a bake process killed by SIGKILL is seen by its supervisor at once (no lease to wait out), its job queued
    again with the exit's reason."""
    import os
    import signal

    from tests.api.server import pid_alive

    stack = make_stack(database_url=pg_url, queue_url=REDIS_URL, namespace=redis_ns, storage=str(tmp_path / "shared"),
                       extra={"MESHBAKE_CANCEL_GRACE": "1", "MESHBAKE_LEASE_SECONDS": "60"})
    api = stack.api()
    worker = stack.worker("worker", env={"MESHBAKE_TEST_HOOK": "hang:120"})
    stack.wait_warm(api, 1)
    store = stack.store()
    with api.client() as c:
        deaf = submit(c, spot_low, spot_high, {**SMALL, "seed": 1}).json()
        wait_running(c, deaf["id"])
        pid = store.get(deaf["id"]).worker_pid
        c.post(f"/v1/bakes/{deaf['id']}/cancel")
        done = wait_status(c, deaf["id"], timeout=60)
        assert done["status"] == "canceled"
        last = [e for e in sse_events(c, deaf["id"]) if e["event"] == "status"][-1]
        assert "worker was replaced" in last["data"]["detail"]["reason"]
        deadline = time.monotonic() + 30
        while pid_alive(pid):
            assert time.monotonic() < deadline, "the deaf bake's process is still alive"
            time.sleep(0.1)

        killed = submit(c, spot_low, spot_high, {**SMALL, "seed": 2}).json()  # the new process takes it
        wait_running(c, killed["id"])
        pid = store.get(killed["id"]).worker_pid
        os.kill(pid, signal.SIGKILL)
        done = wait_status(c, killed["id"], timeout=300)
        assert done["status"] == "succeeded" and done["attempts"] == 2, done
        events = [e for e in sse_events(c, killed["id"]) if e["event"] == "status"]
        assert [e["data"]["status"] for e in events] == ["queued", "running", "queued", "running", "succeeded"]
        assert "worker exited with signal 9 (SIGKILL)" in events[2]["data"]["detail"]["reason"]
        assert worker.alive()

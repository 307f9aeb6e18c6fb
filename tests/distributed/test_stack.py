"""The distributed stack as compose runs it, as local processes: the API and two `meshbake worker` processes on
this machine's PostgreSQL and Redis, with files in S3 (moto's server on loopback). Ten bakes; one worker is killed
with SIGKILL in the middle of a bake (the loss of its machine: its supervisor and its bake process die together);
every bake succeeds once, with one result, and the API shows only states a bake can be in."""
import collections
import re
import threading
import time

import pytest

from tests.api.server import sse_events, submit, wait_status

from .conftest import REDIS_URL

SMALL = {"size": 64, "front": 0.06, "back": 0.06}
ORDER = {"queued": 0, "running": 1, "succeeded": 2}


class Watcher(threading.Thread):
    """Polls the API's list of bakes throughout and records what each bake was seen as, in order."""

    def __init__(self, api):
        super().__init__(daemon=True)
        self.api, self.seen, self.errors = api, collections.defaultdict(list), []
        self.halt = threading.Event()

    def run(self):
        with self.api.client() as c:
            while not self.halt.is_set():
                try:
                    r = c.get("/v1/bakes", params={"limit": 50})
                    if r.status_code != 200:
                        self.errors.append(f"GET /v1/bakes answered {r.status_code}")
                    for job in r.json()["items"]:
                        states = self.seen[job["id"]]
                        if not states or states[-1] != job["status"]:
                            states.append(job["status"])
                except Exception as exc:  # noqa: BLE001 - recorded and asserted on
                    self.errors.append(f"{type(exc).__name__}: {exc}")
                self.halt.wait(0.1)


def valid_path(states: list[str]) -> bool:
    """queued (running queued)* running succeeded, as polling may see it (it can miss short states)."""
    if not states or states[0] not in ("queued", "running", "succeeded"):
        return False
    if any(s not in ORDER for s in states):
        return False
    for a, b in zip(states, states[1:]):
        if a == "succeeded" or (a == "running" and b not in ("queued", "succeeded")) or \
                (a == "queued" and b not in ("running", "succeeded")):
            return False
    return True


@pytest.mark.slow
@pytest.mark.redis
@pytest.mark.postgres
def test_ten_bakes_two_workers_one_killed_mid_bake(pg_url, redis_ns, bucket, s3_server, make_stack, spot_low,
                                                     spot_high):
    stack = make_stack(database_url=pg_url, queue_url=REDIS_URL, namespace=redis_ns, storage=f"s3://{bucket}/farm",
                       s3_endpoint=s3_server)
    api = stack.api()
    # The doomed worker pauses inside the first attempt of each bake it takes (the test-only hook), so it is
    # surely mid-bake when it dies; the other bakes at full speed.
    doomed = stack.worker("worker-1", env={"MESHBAKE_TEST_HOOK": "stall:120"})
    stack.wait_warm(api, 1)
    healthy = stack.worker("worker-2")
    stack.wait_warm(api, 2)
    watcher = Watcher(api)
    watcher.start()
    with api.client() as c:
        ids = [submit(c, spot_low, spot_high, {**SMALL, "seed": i}).json()["id"] for i in range(10)]
        store = stack.store()
        deadline = time.monotonic() + 300
        victim = None
        while victim is None:
            assert time.monotonic() < deadline, "the doomed worker never took a bake"
            for job_id in ids:
                job = store.get(job_id)
                if job.status == "running" and job.progress_stage is not None and job.lease_owner and \
                        job.lease_owner.startswith(_instance_prefix(doomed)):
                    victim = job_id
            time.sleep(0.05)
        assert c.get(f"/v1/bakes/{victim}").json()["status"] == "running"
        doomed.kill()  # SIGKILL of the `meshbake worker` process; its bake process dies with it
        t_kill = time.monotonic()
        done = [wait_status(c, job_id, timeout=600) for job_id in ids]
        print(f"the killed worker's bake succeeded {time.monotonic() - t_kill:.1f} s after the kill")
        watcher.halt.set()
        watcher.join(10)

        assert [j["status"] for j in done] == ["succeeded"] * 10, [(j["id"], j["status"], j["error"]) for j in done]
        assert not watcher.errors, watcher.errors[:5]
        for job_id in ids:
            assert valid_path(watcher.seen[job_id]), (job_id, watcher.seen[job_id])
        assert "queued" in watcher.seen[victim][1:] or done[ids.index(victim)]["attempts"] == 2

        # Each bake succeeded exactly once: one succeeded event, one success in the workers' logs.
        logs = doomed.log() + healthy.log()
        for job in done:
            events = sse_events(c, job["id"])
            statuses = [e["data"]["status"] for e in events if e["event"] == "status"]
            assert statuses.count("succeeded") == 1 and statuses[-1] == "succeeded", (job["id"], statuses)
            assert len(re.findall(rf"job {re.escape(job['id'])}: succeeded in", logs)) == 1
            if job["id"] == victim:
                assert statuses == ["queued", "running", "queued", "running", "succeeded"]
                requeue = [e for e in events if e["event"] == "status"][2]["data"]["detail"]["reason"]
                assert "lease expired" in requeue, requeue
                assert job["attempts"] == 2
            else:
                assert job["attempts"] == 1
            r = c.get(f"/v1/bakes/{job['id']}/outputs/normal.png")
            assert r.status_code == 200 and r.content[:8] == b"\x89PNG\r\n\x1a\n"

    # One result per bake in the bucket: results/<content hash>/…, written once per key, nothing stray.
    from .conftest import s3_client

    objects = [o["Key"] for page in s3_client(s3_server).get_paginator("list_objects_v2").paginate(
        Bucket=bucket, Prefix="farm/results/") for o in page.get("Contents", [])]
    by_result = collections.defaultdict(list)
    for key in objects:
        by_result[key.split("/")[2]].append(key.split("/", 3)[3])
    assert len(by_result) == 10
    for job in done:
        files = sorted(by_result[store.get(job["id"]).result_key])
        assert files == sorted(o["filename"] for o in job["outputs"]), files
    # Every message is acked, but for the dead worker's: Dramatiq hands it back once its heartbeats are overdue.
    assert stack.queue().present_job_ids() <= {victim}
    assert healthy.alive() and api.alive()


def _instance_prefix(worker) -> str:
    """Lease owners are '<host>-<supervisor pid>-<token>/w<slot>.<generation>'."""
    import socket

    return f"{socket.gethostname()}-{worker.proc.pid}-"

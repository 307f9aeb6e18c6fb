"""The job store on SQLite and PostgreSQL: transitions with their events, atomic claims, leases, retries."""
import threading
import time
from datetime import timedelta

import pytest

from service.jobs.models import utcnow
from service.jobs.store import IdempotencyConflict, InvalidTransition, JobRunning


def new(store, job_id, owner="", **kw):
    return store.create(id=job_id, owner=owner, settings={"size": [64, 64]}, inputs={"low": {"key": "sha256/aa/a"}},
                        result_key=kw.pop("result_key", "r-" + job_id), **kw)


def statuses(store, job_id):
    return [e.status for e in store.events_after(job_id) if e.kind == "status"]


def test_lifecycle_writes_one_event_per_transition(store):
    new(store, "j1")
    job = store.claim("w1", lease_seconds=30, pid=123)
    assert (job.id, job.status, job.attempts, job.worker_pid) == ("j1", "running", 1, 123)
    assert store.progress("j1", "w1", "raycast", 0.5)
    assert store.succeed("j1", "w1", report={"total_s": 1.0}, outputs=[{"map": "normal", "format": "png16",
                                                                        "filename": "normal.png"}])
    job = store.get("j1")
    assert job.status == "succeeded" and job.report == {"total_s": 1.0}
    assert job.finished_at >= job.started_at >= job.created_at
    assert job.expires_at - job.finished_at == timedelta(seconds=3600)
    assert statuses(store, "j1") == ["queued", "running", "succeeded"]
    kinds = [e.kind for e in store.events_after("j1")]
    assert kinds == ["status", "status", "progress", "status"]
    # A finished job takes no more writes from its worker.
    assert not store.fail("j1", "w1", {"detail": "late"})
    assert not store.progress("j1", "w1", "late", 0.9)
    assert statuses(store, "j1") == ["queued", "running", "succeeded"]


def test_claim_takes_oldest_and_only_queued(store):
    for i in range(3):
        new(store, f"j{i}")
    assert store.claim("w1", 30).id == "j0"
    assert store.claim("w2", 30).id == "j1"
    assert store.claim("w3", 30).id == "j2"
    assert store.claim("w4", 30) is None


def test_concurrent_claims_take_each_job_exactly_once(store):
    n = 40
    for i in range(n):
        new(store, f"j{i:02d}")
    claimed, lock = [], threading.Lock()

    def worker(name):
        while (job := store.claim(name, 30)) is not None:
            with lock:
                claimed.append(job.id)

    threads = [threading.Thread(target=worker, args=(f"w{k}",)) for k in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(claimed) == [f"j{i:02d}" for i in range(n)]


def test_lost_worker_requeues_then_gives_up_with_reason(store):
    new(store, "j1")
    store.claim("w1", 30)
    assert store.lost_worker("w1", "worker exited with signal 9 (SIGKILL)", max_attempts=2) == [("j1", "queued")]
    job = store.claim("w2", 30)
    assert job.id == "j1" and job.attempts == 2
    assert store.lost_worker("w2", "worker exited with signal 9 (SIGKILL)", max_attempts=2) == [("j1", "failed")]
    job = store.get("j1")
    assert job.error["detail"] == "worker exited with signal 9 (SIGKILL) twice; giving up"
    assert job.error["status"] == 500 and job.error["title"] == "Worker lost"
    assert statuses(store, "j1") == ["queued", "running", "queued", "running", "failed"]
    assert [f["attempt"] for f in job.failures] == [1, 2]


def test_expired_lease_is_requeued_and_old_worker_cannot_finish(store):
    new(store, "j1")
    store.claim("w1", lease_seconds=0.2)
    assert store.requeue_expired(max_attempts=3) == []  # not yet
    time.sleep(0.3)
    assert store.requeue_expired(max_attempts=3) == [("j1", "queued")]
    assert store.heartbeat("j1", "w1", 30) == (False, True)  # the lost worker learns to stop
    store.claim("w2", 30)
    assert not store.succeed("j1", "w1", report={}, outputs=[])  # exactly once: only the lease holder finishes
    assert store.succeed("j1", "w2", report={}, outputs=[])
    assert statuses(store, "j1").count("succeeded") == 1


def test_heartbeat_extends_lease_and_reports_cancel(store):
    new(store, "j1")
    store.claim("w1", lease_seconds=0.3)
    time.sleep(0.2)
    assert store.heartbeat("j1", "w1", lease_seconds=30) == (True, False)
    time.sleep(0.2)
    assert store.requeue_expired(3) == []
    store.request_cancel("j1")
    assert store.heartbeat("j1", "w1", 30) == (True, True)
    assert store.should_stop("j1", "w1")
    assert store.canceled("j1", "w1")
    assert store.get("j1").status == "canceled"


def test_cancel_queued_is_immediate_and_running_is_flagged(store):
    new(store, "q")
    new(store, "r")
    assert store.claim("w1", 30).id == "q"  # oldest first; cancel the other while queued
    assert store.request_cancel("r").status == "canceled"
    assert store.claim("w2", 30) is None
    job = store.request_cancel("q")
    assert job.status == "running" and job.cancel_requested_at is not None
    assert store.overdue_cancels(grace_seconds=60) == []
    time.sleep(0.05)
    assert store.overdue_cancels(grace_seconds=0) == [("q", "w1")]
    assert store.force_cancel("q", "did not stop")
    assert statuses(store, "q")[-1] == "canceled"
    # A success that arrives after a cancel was asked for ends as canceled.
    new(store, "s")
    store.claim("w3", 30)
    store.request_cancel("s")
    assert not store.succeed("s", "w3", report={}, outputs=[])
    assert store.get("s").status == "canceled"


def test_no_transition_out_of_a_terminal_state(store):
    new(store, "j1")
    store.request_cancel("j1")
    with store._write() as s:
        job = store._locked(s, "j1")
        with pytest.raises(InvalidTransition):
            store._transition(s, job, "running", utcnow())


def test_release_gives_job_back_without_spending_an_attempt(store):
    new(store, "j1")
    store.claim("w1", 30)
    assert store.release("j1", "w1")
    job = store.get("j1")
    assert job.status == "queued" and job.attempts == 0


def test_idempotency_key_is_unique_per_owner(store):
    new(store, "a", owner="k1", idempotency_key="key-1")
    new(store, "b", owner="k2", idempotency_key="key-1")  # another owner may use the same key
    with pytest.raises(IdempotencyConflict):
        new(store, "c", owner="k1", idempotency_key="key-1")
    assert store.find_idempotent("k1", "key-1").id == "a"
    new(store, "d", owner="", idempotency_key=None)
    new(store, "e", owner="", idempotency_key=None)  # no key: no constraint


def test_cache_hit_creates_a_succeeded_job_with_events(store):
    new(store, "src", result_key="R")
    store.claim("w1", 30)
    store.succeed("src", "w1", report={"total_s": 2}, outputs=[{"map": "normal", "format": "png16",
                                                                "filename": "normal.png"}])
    cached = store.find_cached("", "R")
    assert cached.id == "src"
    assert store.find_cached("someone-else", "R") is None
    job = new(store, "hit", result_key="R", cached_from=cached)
    assert job.status == "succeeded" and job.report["cache_hit"] is True and job.outputs == cached.outputs
    assert statuses(store, "hit") == ["queued", "running", "succeeded"]


def test_list_is_newest_first_with_keyset_pages_and_owner_filter(store):
    for i in range(7):
        new(store, f"j{i}", owner="me" if i != 3 else "other")
    store.request_cancel("j5")
    page1 = store.list("me", limit=3)
    assert [j.id for j in page1] == ["j6", "j5", "j4"]
    page2 = store.list("me", limit=3, before_seq=page1[-1].seq)
    assert [j.id for j in page2] == ["j2", "j1", "j0"]
    assert [j.id for j in store.list("me", status="canceled")] == ["j5"]
    assert store.count_queued("me") == 5
    assert store.counts_by_status()["queued"] == 6


def test_delete_refuses_running_and_removes_events(store):
    new(store, "j1")
    store.claim("w1", 30)
    with pytest.raises(JobRunning):
        store.delete("j1")
    store.fail("j1", "w1", {"detail": "bad mesh"})
    assert store.delete("j1").id == "j1"
    assert store.get("j1") is None and store.events_after("j1") == []


def test_webhook_pending_in_same_transaction_then_retried(store):
    new(store, "j1", webhook_url="http://127.0.0.1:9/hook")
    assert store.claim_webhooks(lease_seconds=5) == []
    store.claim("w1", 30)
    store.succeed("j1", "w1", report={}, outputs=[])
    due = store.claim_webhooks(lease_seconds=5)
    assert [j.id for j in due] == ["j1"]
    assert store.claim_webhooks(lease_seconds=5) == []  # leased to the first sender
    store.record_webhook("j1", {"error": "refused"}, delivered=False, retry_at=utcnow())
    store.record_webhook("j1", {"status_code": 204}, delivered=True, retry_at=None)
    job = store.get("j1")
    assert (job.webhook_state, job.webhook_attempts, len(job.webhook_log)) == ("delivered", 2, 2)


def test_expiry_marks_and_reference_checks(store):
    new(store, "old", result_key="R")
    new(store, "live", result_key="R")
    store.request_cancel("old")
    assert store.expire_due(utcnow()) == []
    expired = store.expire_due(utcnow() + timedelta(hours=2))
    assert [j.id for j in expired] == ["old"]
    assert store.referenced_results(["R"]) == {"R"}  # "live" still holds it
    assert store.referenced_uploads(["sha256/aa/a", "sha256/bb/b"]) == {"sha256/aa/a"}


def test_job_ids_never_start_with_a_dash():
    """A command line takes an argument that starts with '-' for an option: `meshbake status -b67…` failed."""
    from service.jobs.service import new_job_id

    ids = [new_job_id() for _ in range(5000)]  # a leading '-' would come once in 64 draws
    assert all(i[0] != "-" for i in ids)
    assert len(set(ids)) == len(ids) and all(len(i) == 22 for i in ids)

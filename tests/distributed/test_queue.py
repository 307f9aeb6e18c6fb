"""The queue's parts in one process, on the machine's Redis (a fresh namespace) and a SQLite job store: the Redis
layout the reconciler reads, the reconciler's two repairs, and the actor's answer to a duplicate message."""
import time

import pytest

from service.config import ServiceConfig
from service.db import make_engine
from service.jobs.store import JobStore
from service.queue import make_queue
from service.queue import reconciler as reconciler_module
from service.queue.broker import DramatiqQueue
from service.queue.reconciler import Reconciler

from .conftest import REDIS_URL

pytestmark = pytest.mark.redis


@pytest.fixture
def config(redis_ns):
    return ServiceConfig(queue=REDIS_URL, queue_namespace=redis_ns, max_attempts=2, reconcile_interval=0.2)


@pytest.fixture
def queue(config):
    q = DramatiqQueue(config)
    yield q
    q.close()


@pytest.fixture
def jobs(tmp_path):
    store = JobStore(make_engine(f"sqlite:///{tmp_path / 'jobs.db'}"))
    store.create_schema()
    yield store
    store.engine.dispose()


def new(store, job_id):
    return store.create(id=job_id, owner="", settings={"size": [64, 64]}, inputs={}, result_key="r-" + job_id)


def test_embedded_mode_has_no_queue():
    assert make_queue(ServiceConfig()) is None
    with pytest.raises(ValueError):
        ServiceConfig(queue="http://127.0.0.1:6379")


def test_a_message_is_present_until_acked_delayed_ones_too(queue):
    """Pins the Dramatiq Redis layout that present_job_ids reads (a Dramatiq upgrade that changes it fails here)."""
    assert queue.present_job_ids() == set()
    queue.enqueue("job-a")
    queue.broker.enqueue(queue.message("job-b"), delay=60_000)  # a retry waiting out its backoff
    assert queue.present_job_ids() == {"job-a", "job-b"}
    consumer = queue.broker.consume(queue.queue_name, prefetch=1, timeout=100)
    message = None
    for _ in range(50):
        message = next(consumer)
        if message is not None:
            break
    assert message is not None and message.args == ("job-a",)
    assert queue.present_job_ids() == {"job-a", "job-b"}  # fetched, not acked: a worker holds it
    consumer.ack(message)
    assert queue.present_job_ids() == {"job-b"}
    consumer.close()


def test_reconciler_resends_lost_messages_only(queue, jobs, config, monkeypatch):
    monkeypatch.setattr(reconciler_module, "GRACE", 0.0)
    new(jobs, "has-message")
    queue.enqueue("has-message")
    new(jobs, "lost")
    time.sleep(0.01)
    r = Reconciler(jobs, queue, config)
    assert r.run_once() == {"requeued": [], "resent": ["lost"]}
    assert queue.present_job_ids() == {"has-message", "lost"}
    assert r.run_once() == {"requeued": [], "resent": []}
    # A job that ended is never sent again, whatever the broker holds.
    jobs.request_cancel("lost")
    queue.client.delete(f"{queue.namespace}:{queue.queue_name}.msgs")
    assert r.run_once()["resent"] == ["has-message"]


def test_reconciler_requeues_expired_leases_and_gives_up_at_the_limit(queue, jobs, config, monkeypatch):
    monkeypatch.setattr(reconciler_module, "GRACE", 3600.0)
    r = Reconciler(jobs, queue, config)
    new(jobs, "j")
    for attempt in (1, 2):
        assert jobs.claim_job("j", "dead-worker", lease_seconds=0.01).attempts == attempt
        time.sleep(0.05)
        done = r.run_once()
        if attempt == 1:
            assert done["requeued"] == ["j"] and queue.present_job_ids() == {"j"}
        else:
            assert done["requeued"] == []
    job = jobs.get("j")
    assert job.status == "failed" and "lease expired" in job.error["detail"] and "giving up" in job.error["detail"]


def test_one_reconciler_per_period(queue, jobs, config):
    a, b = Reconciler(jobs, queue, config), Reconciler(jobs, queue, config)
    assert a.step() is not None
    assert b.step() is None
    time.sleep(config.reconcile_interval)
    assert b.step() is not None


def test_a_duplicate_message_bakes_nothing(jobs):
    """The actor claims queued rows only: a message for a job that succeeded (or runs elsewhere) is dropped."""
    from service.workers.distributed import handle_message
    from service.workers.worker import WorkerSpec

    spec = WorkerSpec(worker_id="w", database_url="", data="", workdir="", threads=1, lease_seconds=30,
                      poll_interval=0.1, parent_pid=0, zip_max_total=1, zip_max_ratio=2, zip_max_members=1,
                      retention_seconds=60)
    ctx = {"spec": spec, "store": jobs}  # nothing else is touched when there is nothing to bake
    new(jobs, "done")
    jobs.claim_job("done", "first", 30)
    jobs.succeed("done", "first", report={}, outputs=[])
    new(jobs, "elsewhere")
    jobs.claim_job("elsewhere", "other", 30)
    for job_id in ("done", "elsewhere", "deleted"):
        assert handle_message(ctx, job_id) is None
    assert jobs.get("done").attempts == 1 and jobs.get("elsewhere").lease_owner == "other"
    # A stale message of a job given up after its workers were lost goes to the dead letters.
    from service.queue.broker import GiveUp, retry_when

    new(jobs, "lost")
    jobs.claim_job("lost", "gone", 30)
    assert jobs.lost_worker("gone", "worker exited with signal 9 (SIGKILL)", max_attempts=1) == [("lost", "failed")]
    with pytest.raises(GiveUp):
        handle_message(ctx, "lost")
    from service.queue.broker import RetryLater

    assert not retry_when(0, GiveUp("x")) and retry_when(0, RetryLater("x"))


@pytest.mark.postgres
def test_the_files_lock_spans_processes_on_postgres(pg_url):
    """Distributed mode's lock between submissions (shared) and sweeps (exclusive) is the database's, so a sweep on
    one API replica never removes an upload that a submission on another is about to use."""
    import psycopg

    from service.runtime import AdvisoryLock

    engine = make_engine(pg_url)
    try:
        other = psycopg.connect("host=127.0.0.1 port=5432 user=postgres dbname=test", autocommit=True)
        held = lambda: not other.execute("SELECT pg_try_advisory_lock(%s)", (AdvisoryLock.KEY,)).fetchone()[0]  # noqa: E731
        shared_only = lambda: other.execute("SELECT pg_try_advisory_lock_shared(%s)",  # noqa: E731
                                            (AdvisoryLock.KEY,)).fetchone()[0]
        with AdvisoryLock(engine, shared=True), AdvisoryLock(engine, shared=True):  # submissions side by side
            assert held()  # a sweep elsewhere would wait
            assert shared_only()  # another submission would not
            other.execute("SELECT pg_advisory_unlock_shared(%s)", (AdvisoryLock.KEY,))
        assert not held()
        other.execute("SELECT pg_advisory_unlock(%s)", (AdvisoryLock.KEY,))
        with AdvisoryLock(engine, shared=False):
            assert not shared_only()
        assert shared_only()
        other.execute("SELECT pg_advisory_unlock_shared(%s)", (AdvisoryLock.KEY,))
        other.close()
    finally:
        engine.dispose()

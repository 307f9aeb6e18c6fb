"""Dramatiq on Redis: the broker, the bake message, and what the reconciler asks of Redis.

One message per job, `meshbake_bake(job_id)`, on MESHBAKE_QUEUE_NAME. The engine gives what a home-made queue
would have to build: messages are acked only after the actor returns (late acks), a worker's unacked messages go
back to the queue when its heartbeats stop, failed messages are retried with exponential backoff, and those whose
retries are spent are dead-lettered (kept in Redis under `<namespace>:<queue>.XQ` for a week).

The message carries only the job's id; the row says what to bake, so a message that arrives twice, late, or for a
job that ended meanwhile is harmless (the worker's claim takes queued rows only).
"""
from __future__ import annotations

import json
import logging
import secrets
import socket
import os

log = logging.getLogger("meshbake.queue")

ACTOR_NAME = "meshbake_bake"
RETRY_CAP = 50  # Dramatiq retries of one message at most (the job's own tries are counted in the job table)
MAX_BACKOFF_MS = 10 * 60 * 1000


class RetryLater(Exception):
    """Raised by the actor when the job was queued again after an infrastructure failure: Dramatiq retries the
    message after its backoff."""


class GiveUp(Exception):
    """Raised by the actor when the job failed for good on the infrastructure: the message is dead-lettered."""


def retry_when(retries: int, exc: BaseException) -> bool:
    return isinstance(exc, RetryLater) and retries < RETRY_CAP


def redis_client(url: str):
    import redis

    # Short timeouts: a Redis that went away must not hang an API request or a worker's heartbeat for long.
    return redis.Redis.from_url(url, socket_connect_timeout=5, socket_timeout=15, health_check_interval=10)


def make_broker(config, client=None):
    from dramatiq.brokers.redis import RedisBroker
    from dramatiq.middleware import CurrentMessage, Retries, TimeLimit

    client = client or redis_client(config.queue)
    middleware = [TimeLimit(), Retries(max_retries=RETRY_CAP, min_backoff=int(config.retry_backoff * 1000),
                                       max_backoff=MAX_BACKOFF_MS, retry_when=retry_when), CurrentMessage()]
    return RedisBroker(client=client, namespace=config.queue_namespace, middleware=middleware)


def time_limit_ms(config) -> float:
    """Dramatiq's time limit for a bake (its default, 10 minutes, would interrupt long bakes): the job's own limit
    (MESHBAKE_JOB_TIMEOUT, where the configuration has one) with a minute to spare, since the worker enforces that
    limit itself and fails the job with its reason; no limit otherwise."""
    limit = getattr(config, "job_timeout", None)
    return float("inf") if not limit else (float(limit) + 60.0) * 1000.0


class DramatiqQueue:
    def __init__(self, config):
        self.config = config
        self.client = redis_client(config.queue)
        self.broker = make_broker(config, self.client)
        self.queue_name = config.queue_name
        self.namespace = config.queue_namespace

    # ----------------------------------------------------------------- messages
    def message(self, job_id: str):
        from dramatiq import Message

        return Message(queue_name=self.queue_name, actor_name=ACTOR_NAME, args=(job_id,), kwargs={}, options={})

    def enqueue(self, job_id: str) -> None:
        """Send the job's message. Call it only after the job's row is committed."""
        self.broker.enqueue(self.message(job_id))

    def enqueue_many(self, job_ids) -> None:
        for job_id in job_ids:
            self.enqueue(job_id)

    def ping(self) -> bool:
        return bool(self.client.ping())

    def _key(self, name: str) -> str:
        return f"{self.namespace}:{name}"

    def present_job_ids(self) -> set[str]:
        """Jobs that have a message in the broker: waiting, delayed for a retry, or fetched and not yet acked.

        This reads the Redis broker's layout, which Dramatiq documents in its dispatch script: each queue's
        messages are a hash `<namespace>:<queue>.msgs` (id -> encoded message) that keeps a message until it is
        acked, and delayed messages live in the same way under `<queue>.DQ`. tests/distributed pins the layout.
        """
        from dramatiq import Message

        ids = set()
        for key in (self._key(f"{self.queue_name}.msgs"), self._key(f"{self.queue_name}.DQ.msgs")):
            for raw in self.client.hvals(key):
                try:
                    message = Message.decode(raw)
                except Exception:
                    continue
                if message.actor_name == ACTOR_NAME and message.args:
                    ids.add(str(message.args[0]))
        return ids

    def dead_letters(self) -> list:
        """Dead-lettered bake messages (decoded), newest last."""
        from dramatiq import Message

        return [Message.decode(raw) for raw in self.client.hvals(self._key(f"{self.queue_name}.XQ.msgs"))]

    # ----------------------------------------------------------------- coordination
    def try_lock(self, name: str, seconds: float) -> bool:
        """At most one holder per period across every process (the reconciler's pass)."""
        return bool(self.client.set(self._key(f"meshbake:lock:{name}"), secrets.token_hex(4), nx=True,
                                    px=max(1, int(seconds * 1000))))

    def register_workers(self, instance: str, counts: dict, ttl: float) -> None:
        """A `meshbake worker` supervisor says it is alive, with its processes' counts."""
        body = json.dumps({**counts, "host": socket.gethostname(), "pid": os.getpid()})
        self.client.set(self._key(f"meshbake:workers:{instance}"), body, px=max(1, int(ttl * 1000)))

    def unregister_workers(self, instance: str) -> None:
        self.client.delete(self._key(f"meshbake:workers:{instance}"))

    def worker_counts(self) -> dict:
        """Processes of every live `meshbake worker`, added up: {configured, alive, warm}."""
        keys = list(self.client.scan_iter(match=self._key("meshbake:workers:*"), count=500))
        total = {"configured": 0, "alive": 0, "warm": 0}
        for raw in (self.client.mget(keys) if keys else []):
            if raw is None:
                continue
            try:
                body = json.loads(raw)
            except ValueError:
                continue
            for k in total:
                total[k] += int(body.get(k, 0))
        return total

    def close(self) -> None:
        try:
            self.broker.close()
        finally:
            self.client.close()

"""Delivers webhooks for ended jobs. The store marks a delivery pending in the same transaction as the job's end,
so a restart loses none; failures are retried with exponential backoff and every attempt is logged on the job."""
from __future__ import annotations

import json
import logging
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from datetime import timedelta

from ..jobs.models import utcnow
from .signing import sign

log = logging.getLogger("meshbake.webhooks")


def payload(job) -> dict:
    return {
        "type": f"bake.{job.status}",
        "timestamp": (job.finished_at or utcnow()).isoformat().replace("+00:00", "Z"),
        "data": {
            "id": job.id,
            "status": job.status,
            "created_at": job.created_at.isoformat().replace("+00:00", "Z"),
            "finished_at": job.finished_at.isoformat().replace("+00:00", "Z") if job.finished_at else None,
            "cache_hit": bool((job.report or {}).get("cache_hit")),
            "outputs": [{"map": o["map"], "format": o["format"], "filename": o["filename"]}
                        for o in (job.outputs or [])],
            "error": job.error,
        },
    }


class WebhookSender:
    POLL = 0.25

    def __init__(self, config, store, metrics):
        self.config, self.store, self.metrics = config, store, metrics
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._pool = ThreadPoolExecutor(max_workers=4, thread_name_prefix="meshbake-webhook")
        self._client = None

    def start(self) -> None:
        import httpx

        self._client = httpx.Client(timeout=self.config.webhook_timeout, follow_redirects=False,
                                    headers={"user-agent": "meshbake-webhooks"})
        self._thread = threading.Thread(target=self._run, name="meshbake-webhooks", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5)
        self._pool.shutdown(wait=True, cancel_futures=True)
        if self._client is not None:
            self._client.close()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                jobs = self.store.claim_webhooks(lease_seconds=self.config.webhook_timeout * 2 + 5)
                for job in jobs:
                    self._pool.submit(self.deliver, job)
            except Exception:
                log.exception("webhook poll failed")
            self._stop.wait(self.POLL)

    def deliver(self, job) -> None:
        body = json.dumps(payload(job), separators=(",", ":")).encode()
        msg_id = f"msg_{job.id}_{self.store.terminal_event_id(job.id) or 0}"  # the same on every retry
        timestamp = int(time.time())
        headers = {"content-type": "application/json", "webhook-id": msg_id, "webhook-timestamp": str(timestamp)}
        if self.config.webhook_secret:
            headers["webhook-signature"] = sign(self.config.webhook_secret, msg_id, timestamp, body)
        attempt = {"at": utcnow().isoformat(), "attempt": job.webhook_attempts + 1}
        t0 = time.monotonic()
        try:
            response = self._client.post(job.webhook_url, content=body, headers=headers)
            attempt["status_code"] = response.status_code
            ok = 200 <= response.status_code < 300
            if not ok:
                attempt["error"] = f"HTTP {response.status_code}"
        except Exception as exc:  # connection refused, timeout, bad URL: all retried
            attempt["error"] = f"{type(exc).__name__}: {exc}"[:300]
            ok = False
        attempt["seconds"] = round(time.monotonic() - t0, 3)
        retry_at = None
        if not ok and attempt["attempt"] < self.config.webhook_max_attempts:
            delay = self.config.webhook_backoff * 2 ** (attempt["attempt"] - 1)
            retry_at = utcnow() + timedelta(seconds=min(delay, 3600))
            attempt["retry_in"] = round(min(delay, 3600), 3)
        self.store.record_webhook(job.id, attempt, delivered=ok, retry_at=retry_at)
        self.metrics.webhook("delivered" if ok else ("retrying" if retry_at else "failed"))
        if not ok:
            log.warning("webhook for %s: %s%s", job.id, attempt.get("error"),
                        f"; retry in {attempt['retry_in']} s" if retry_at else "; giving up")

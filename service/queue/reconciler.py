"""The reconciler: keeps the broker's messages in step with the job table, which is the truth.

Each pass (every MESHBAKE_RECONCILE_INTERVAL seconds, by one process at a time across the deployment):
1. Running jobs whose lease ran out (their worker's machine died, or it stopped heartbeating) are queued again,
   or failed when their tries are spent, exactly as the embedded supervisor does, and the queued ones get a new
   message.
2. Queued jobs that have no message in the broker get one: the API crashed between its commit and its send, or
   Redis restarted (or failed over) and lost its data. Jobs queued in the last few seconds are left alone, since
   their message may still be on its way.
A message too many is harmless (a worker claims queued rows only), so the pass errs on the side of sending.
"""
from __future__ import annotations

import logging
import threading
from datetime import timedelta

from ..jobs.models import QUEUED, utcnow

log = logging.getLogger("meshbake.reconciler")

GRACE = 3.0  # seconds a newly queued job has for its message to arrive


class Reconciler:
    def __init__(self, store, queue, config):
        self.store, self.queue, self.config = store, queue, config
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def run_once(self) -> dict:
        """One pass. Returns what it did: {"requeued": [...], "resent": [...]}."""
        done = {"requeued": [], "resent": []}
        for job_id, status in self.store.requeue_expired(self.config.max_attempts):
            log.warning("job %s: lease expired; now %s", job_id, status)
            if status == QUEUED:
                self.queue.enqueue(job_id)
                done["requeued"].append(job_id)
        # The job table first, then the broker: a job in this list whose message is missing from the broker read
        # after it had its message sent (if ever) seconds before.
        waiting = self.store.queued_since_before(utcnow() - timedelta(seconds=GRACE))
        if waiting:
            present = self.queue.present_job_ids()
            for job_id in waiting:
                if job_id not in present and self.store.touch_queued(job_id):
                    self.queue.enqueue(job_id)
                    done["resent"].append(job_id)
            if done["resent"]:
                log.warning("re-sent the messages of %d queued job(s) the broker did not hold: %s",
                            len(done["resent"]), ", ".join(done["resent"][:20]))
        return done

    def step(self) -> dict | None:
        """A pass if no other process has taken this period's."""
        if not self.queue.try_lock("reconciler", self.config.reconcile_interval * 0.9):
            return None
        return self.run_once()

    def start(self) -> None:
        self._thread = threading.Thread(target=self._loop, name="meshbake-reconciler", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5)

    def _loop(self) -> None:
        while not self._stop.wait(self.config.reconcile_interval):
            try:
                self.step()
            except Exception as exc:  # Redis or the database away: the next pass tries again
                log.warning("reconciler pass failed: %s: %s", type(exc).__name__, exc)

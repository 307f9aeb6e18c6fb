"""Prometheus metrics. Gauges (jobs by status, queue depth, workers) are read from the store and the pool at
each scrape; counters and the duration histogram are fed by the service (a follower reads the status events)."""
from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Histogram, generate_latest
from prometheus_client.core import GaugeMetricFamily

DURATION_BUCKETS = (0.25, 0.5, 1, 2, 5, 10, 20, 30, 60, 120, 300, 600, 1800, 3600)


class _StateCollector:
    def __init__(self, service):
        self.service = service

    def collect(self):
        counts = self.service.store.counts_by_status()
        jobs = GaugeMetricFamily("meshbake_jobs", "Jobs in the store, by status.", labels=["status"])
        for status, n in counts.items():
            jobs.add_metric([status], n)
        yield jobs
        yield GaugeMetricFamily("meshbake_queue_depth", "Jobs waiting for a worker.", value=counts["queued"])
        workers = GaugeMetricFamily("meshbake_workers", "Worker processes, by state.", labels=["state"])
        for state, n in self.service.pool.counts().items():
            workers.add_metric([state], n)
        yield workers


class Metrics:
    CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"

    def __init__(self, service):
        self.registry = CollectorRegistry(auto_describe=False)
        self.registry.register(_StateCollector(service))
        self._submitted = Counter("meshbake_jobs_submitted", "Jobs submitted.", ["cache_hit"], registry=self.registry)
        self._finished = Counter("meshbake_jobs_finished", "Jobs that ended, by status.", ["status"],
                                 registry=self.registry)
        self._duration = Histogram("meshbake_bake_duration_seconds",
                                   "Seconds from a bake's start to its success (cache hits not counted).",
                                   buckets=DURATION_BUCKETS, registry=self.registry)
        self._restarts = Counter("meshbake_worker_restarts", "Workers that died and were replaced.",
                                 registry=self.registry)
        self._webhooks = Counter("meshbake_webhook_deliveries", "Webhook delivery attempts, by outcome.", ["outcome"],
                                 registry=self.registry)

    def submitted(self, cache_hit: bool) -> None:
        self._submitted.labels(cache_hit=str(cache_hit).lower()).inc()

    def finished(self, status: str, seconds: float | None) -> None:
        self._finished.labels(status=status).inc()
        if seconds is not None:
            self._duration.observe(seconds)

    def worker_restart(self) -> None:
        self._restarts.inc()

    def webhook(self, outcome: str) -> None:
        self._webhooks.labels(outcome=outcome).inc()

    def render(self) -> bytes:
        return generate_latest(self.registry)

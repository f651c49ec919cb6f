"""Prometheus metrics, in a registry per app (so tests can run several apps in one process)."""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Iterator

from prometheus_client import CollectorRegistry, Counter, Histogram
from prometheus_client.core import GaugeMetricFamily, Metric
from prometheus_client.registry import Collector

STAGE_BUCKETS = (0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60, 120, 300)
LOOP_LAG_BUCKETS = (0.001, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5)
LOOP_TICK_S = 0.05
HTTP_BUCKETS = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60)


class Metrics:
    def __init__(self) -> None:
        r = self.registry = CollectorRegistry(auto_describe=True)
        self.submissions = Counter(
            "fracture_submissions_total",
            "Fracture submissions by outcome: computed (new job), deduplicated (joined a job in "
            "flight), cached (result already there), rejected (queue full / bad request)",
            ["outcome"],
            registry=r,
        )
        self.cache_hits = Counter("fracture_cache_hits_total", "Submissions answered from the cache", registry=r)
        self.cache_misses = Counter(
            "fracture_cache_misses_total", "Submissions that had to compute a result", registry=r
        )
        self.jobs_started = Counter("fracture_jobs_started_total", "Jobs a worker started computing", registry=r)
        self.jobs_finished = Counter(
            "fracture_jobs_finished_total",
            "Jobs that ended, by status and error code",
            ["status", "code"],
            registry=r,
        )
        self.stage_seconds = Histogram(
            "fracture_stage_duration_seconds",
            "Time spent in each engine stage",
            ["stage"],
            buckets=STAGE_BUCKETS,
            registry=r,
        )
        self.job_seconds = Histogram(
            "fracture_job_duration_seconds",
            "Wall time of a job in its worker",
            buckets=STAGE_BUCKETS,
            registry=r,
        )
        self.bytes_served = Counter(
            "fracture_bytes_served_total", "Result bytes sent, by artifact", ["artifact"], registry=r
        )
        self.worker_restarts = Counter(
            "fracture_worker_restarts_total", "Workers replaced, by reason", ["reason"], registry=r
        )
        self.http_requests = Counter(
            "fracture_http_requests_total",
            "HTTP requests by route and status",
            ["method", "route", "status"],
            registry=r,
        )
        self.http_seconds = Histogram(
            "fracture_http_request_duration_seconds",
            "HTTP request latency by route",
            ["method", "route"],
            buckets=HTTP_BUCKETS,
            registry=r,
        )

        self.loop_lag = Histogram(
            "fracture_event_loop_lag_seconds",
            f"How late the event loop ran a {LOOP_TICK_S:g} s timer: time something blocked the loop",
            buckets=LOOP_LAG_BUCKETS,
            registry=r,
        )

    async def watch_loop(self) -> None:
        """Measure the event loop's lag until cancelled (a task started with the app)."""
        loop = asyncio.get_running_loop()
        while True:
            before = loop.time()
            await asyncio.sleep(LOOP_TICK_S)
            self.loop_lag.observe(max(0.0, loop.time() - before - LOOP_TICK_S))

    def add_gauges(self, sample: Callable[[], dict[str, object]]) -> None:
        """Gauges read at scrape time from ``sample()`` (see ``LocalBackend.gauges``)."""
        self.registry.register(_GaugeCollector(sample))


class _GaugeCollector(Collector):
    def __init__(self, sample: Callable[[], dict[str, object]]) -> None:
        self.sample = sample

    def collect(self) -> Iterator[Metric]:
        values = self.sample()
        jobs = GaugeMetricFamily("fracture_jobs", "Jobs in the store by status", labels=["status"])
        by_status = values.get("jobs", {})
        assert isinstance(by_status, dict)
        for status in ("queued", "running", "succeeded", "failed", "cancelled"):
            jobs.add_metric([status], float(by_status.get(status, 0)))
        yield jobs
        for name, doc in (
            ("queue_depth", "Jobs waiting for a worker"),
            ("workers_busy", "Workers running a job"),
            ("workers_alive", "Worker processes alive"),
            ("cache_bytes", "Bytes held in the result cache"),
            ("cache_evictions", "Blobs evicted from the cache since start"),
            ("cache_corruptions", "Corrupted blobs detected (and discarded) since start"),
        ):
            value = values.get(name, 0)
            assert isinstance(value, int | float)
            yield GaugeMetricFamily(f"fracture_{name}", doc, value=float(value))

    def describe(self) -> Iterator[Metric]:
        return iter(())

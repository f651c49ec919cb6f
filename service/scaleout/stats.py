"""Cluster-wide job metrics in Redis, so that every API replica's ``/metrics`` shows them.

In scale-out mode the jobs run in Celery workers, which have no ``/metrics`` endpoint; what
the embedded default counts in its own process is counted here in one Redis hash
(``<p>:stats``) instead:

- ``jobs:<status>``: job records by status now (the ``fracture_jobs`` gauge), kept in step
  with every record change inside the same ``MULTI`` (``state.JobState``);
- ``started``, ``finished:<status>:<code>``: the job counters, same transaction;
- ``evictions``, ``corruptions``: store blobs evicted / found damaged, by any node;
- ``h:<metric>:<label>:<bucket>``, ``h:<metric>:<label>:sum``: the stage and job duration
  histograms the workers observe (bucket counts, not cumulative; made cumulative on export).

``ClusterMetrics`` exports them under the embedded default's metric names, so dashboards
work the same in both modes. Request metrics (HTTP, submissions, bytes served) stay per
replica: each replica counts what it answered.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import redis
from prometheus_client.core import CounterMetricFamily, HistogramMetricFamily, Metric
from prometheus_client.registry import Collector

from ..metrics import STAGE_BUCKETS, Metrics

JOB = "job"
STAGE = "stage"


def stats_key(prefix: str) -> str:
    return f"{prefix.rstrip(':')}:stats"


def _bucket(seconds: float) -> str:
    for bound in STAGE_BUCKETS:
        if seconds <= bound:
            return repr(float(bound))
    return "+Inf"


def observe_durations(client: redis.Redis, prefix: str, stages: dict[str, float]) -> None:
    """Add one job's stage timings (and their sum, the job's time) to the histograms."""
    if not stages:
        return
    key = stats_key(prefix)
    pipe = client.pipeline(transaction=False)
    for name, label, seconds in [
        *((STAGE, stage, float(s)) for stage, s in stages.items()),
        (JOB, "", float(sum(stages.values()))),
    ]:
        pipe.hincrby(key, f"h:{name}:{label}:{_bucket(seconds)}", 1)
        pipe.hincrbyfloat(key, f"h:{name}:{label}:sum", seconds)
    pipe.execute()


def count(client: redis.Redis, prefix: str, field: str, by: int = 1) -> None:
    client.hincrby(stats_key(prefix), field, by)


def read(client: redis.Redis, prefix: str) -> dict[str, float]:
    raw: dict[Any, Any] = client.hgetall(stats_key(prefix))
    return {(k.decode() if isinstance(k, bytes) else str(k)): float(v) for k, v in raw.items()}


def job_counts(values: dict[str, float]) -> dict[str, int]:
    return {k.split(":", 1)[1]: max(0, int(v)) for k, v in values.items() if k.startswith("jobs:")}


class ClusterMetrics(Collector):
    """The job counters and histograms from Redis, under the embedded default's names."""

    def __init__(self, client: redis.Redis, prefix: str) -> None:
        self.client = client
        self.prefix = prefix

    def collect(self) -> Iterator[Metric]:
        try:
            values = read(self.client, self.prefix)
        except redis.RedisError:
            return  # Redis is away: no job metrics in this scrape (gauges read 0)
        started = CounterMetricFamily("fracture_jobs_started", "Jobs a worker started computing (all workers)")
        started.add_metric([], values.get("started", 0.0))
        yield started
        finished = CounterMetricFamily(
            "fracture_jobs_finished",
            "Jobs that ended, by status and error code (all workers)",
            labels=["status", "code"],
        )
        for field, value in sorted(values.items()):
            if field.startswith("finished:"):
                _, status, code = field.split(":", 2)
                finished.add_metric([status, code], value)
        yield finished
        yield self._histogram(
            values, STAGE, "fracture_stage_duration_seconds", "Time spent in each engine stage (all workers)", "stage"
        )
        yield self._histogram(
            values, JOB, "fracture_job_duration_seconds", "Wall time of a job in its worker (all workers)", None
        )

    @staticmethod
    def _histogram(
        values: dict[str, float], name: str, metric: str, doc: str, label: str | None
    ) -> HistogramMetricFamily:
        family = HistogramMetricFamily(metric, doc, labels=[label] if label else None)
        labels = sorted({k.split(":")[2] for k in values if k.startswith(f"h:{name}:")})
        for value in labels:
            cumulative = 0.0
            buckets: list[tuple[str, float]] = []
            for bound in [*(repr(float(b)) for b in STAGE_BUCKETS), "+Inf"]:
                cumulative += values.get(f"h:{name}:{value}:{bound}", 0.0)
                buckets.append((bound, cumulative))
            family.add_metric([value] if label else [], buckets, values.get(f"h:{name}:{value}:sum", 0.0))
        return family

    def describe(self) -> Iterator[Metric]:
        return iter(())


def use_cluster_metrics(metrics: Metrics, client: redis.Redis, prefix: str) -> None:
    """Replace the per-process job metrics (always zero in an API replica) with Redis's."""
    for local in (metrics.jobs_started, metrics.jobs_finished, metrics.stage_seconds, metrics.job_seconds):
        metrics.registry.unregister(local)
    metrics.registry.register(ClusterMetrics(client, prefix))

"""The Celery app both sides share: the API sends ``fracture.run`` with it, workers run it.

Delivery is at-least-once: a task is acknowledged only after it returned
(``task_acks_late``), a worker takes one task at a time (``worker_prefetch_multiplier=1``),
a pool child that dies puts its task back (``task_reject_on_worker_lost``), and a task whose
worker vanished altogether is delivered again after the visibility timeout. Duplicate
deliveries are harmless: the task claims the job in Redis first (``state.JobState.claim``).
"""

from __future__ import annotations

from celery import Celery

from ..config import Settings
from .settings import ScaleoutSettings

TASK_NAME = "fracture.run"


def visibility_timeout_s(settings: Settings, so: ScaleoutSettings) -> float:
    """Longer than any job may run: a shorter one would redeliver tasks that are still running."""
    return so.visibility_timeout_s or 2 * settings.job_timeout_s + 60


def make_celery(settings: Settings, so: ScaleoutSettings) -> Celery:
    if not settings.broker_url:
        raise ValueError("FRACTURE_BROKER_URL is not set")
    app = Celery("fracture", broker=settings.broker_url, set_as_current=False)
    app.conf.update(
        task_acks_late=True,
        worker_prefetch_multiplier=1,
        task_reject_on_worker_lost=True,
        task_ignore_result=True,
        task_default_queue=so.queue,
        task_serializer="json",
        accept_content=["json"],
        task_soft_time_limit=settings.job_timeout_s,
        # the hard limit kills a pool process the soft one could not stop (stuck in native code);
        # the job then fails as job-timeout (worker._hard_time_limit)
        task_time_limit=settings.job_timeout_s + so.time_limit_grace_s,
        broker_transport_options={
            "visibility_timeout": visibility_timeout_s(settings, so),
            "socket_timeout": so.redis_timeout_s,
            "socket_connect_timeout": so.redis_timeout_s,
            "retry_on_timeout": True,
            "health_check_interval": 10,
        },
        broker_connection_retry_on_startup=True,
        broker_connection_max_retries=None,  # a worker waits for Redis as long as it takes
        broker_connection_timeout=so.redis_timeout_s,
        task_publish_retry=True,
        task_publish_retry_policy={"max_retries": 2, "interval_start": 0, "interval_step": 0.5, "interval_max": 1},
        worker_cancel_long_running_tasks_on_connection_loss=False,
        worker_hijack_root_logger=False,
        worker_send_task_events=False,
        enable_utc=True,
    )
    return app

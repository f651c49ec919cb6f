"""The scale-out backend (issue 6): Celery workers on Redis, blobs in an S3-compatible store.

Picked instead of the embedded default when ``FRACTURE_BROKER_URL`` is set. The parts:

- ``settings``   the scale-out knobs (same ``FRACTURE_`` prefix as the service's settings)
- ``state``      job records, leases and events in Redis, shared by every API replica and worker
- ``s3store``    the ``BlobStore`` on S3 (boto3), LRU-bounded through a Redis sorted set
- ``patterns``   saved fracture patterns: in the object store, indexed in Redis
- ``worker``     the Celery app and the fracture task (``celery -A service.scaleout.worker``)
- ``backend``    ``CeleryBackend``: the job core (``service.jobs.core``) on Redis and Celery
                 (``RedisJobStates``, ``CeleryRunner``), plus the reaper
"""

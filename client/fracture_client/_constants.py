"""Defaults of the client in one place: timeouts, retry policy, chunk sizes, environment names."""

from __future__ import annotations

import httpx

#: environment variables read when the constructor arguments are left out
ENV_BASE_URL = "FRACTURE_URL"
ENV_API_KEY = "FRACTURE_API_KEY"

DEFAULT_BASE_URL = "http://127.0.0.1:8000"

#: 60 s to read a response (uploads of large meshes, `Prefer: wait`), 5 s to connect
DEFAULT_TIMEOUT = httpx.Timeout(60.0, connect=5.0)
DEFAULT_MAX_RETRIES = 3

#: backoff: INITIAL_RETRY_DELAY * 2**attempt, capped at MAX_RETRY_DELAY, minus up to 25 % jitter
INITIAL_RETRY_DELAY = 0.5
MAX_RETRY_DELAY = 8.0
#: a server's Retry-After is honoured up to this many seconds; longer ones fall back to backoff
MAX_RETRY_AFTER = 60.0

#: statuses worth another try; safe for POST too because the job id is the content hash
RETRYABLE_STATUSES = frozenset({408, 429, 500, 502, 503, 504})

#: while waiting for a job
DEFAULT_POLL_INTERVAL = 0.5
MAX_POLL_INTERVAL = 5.0
#: an SSE stream with no bytes for this long is dropped and reopened (after a status check)
SSE_READ_TIMEOUT = 30.0
#: with wait(timeout=None), how long the service may stay unreachable before wait() gives up
MAX_OUTAGE = 120.0

#: download chunk size and the size over which results are spooled to disk instead of memory
CHUNK_SIZE = 1 << 20
SPOOL_MAX_MEMORY = 32 << 20

API_PREFIX = "/v1"
PROBLEM_TYPE_PREFIX = "/problems/"

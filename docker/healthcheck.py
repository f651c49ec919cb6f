"""HEALTHCHECK of the image, for either role (the entrypoint records which one runs).

api: ``/readyz`` answers 200 (Redis and the store reachable). worker: this worker's entry in
Redis's worker set was refreshed in the last 30 s (the worker is alive and reaches Redis).
"""

from __future__ import annotations

import os
import socket
import sys
import tempfile
import time
import urllib.request
from pathlib import Path


def main() -> int:
    role_file = Path(os.environ.get("TMPDIR") or tempfile.gettempdir()) / "fracture-role"
    role = role_file.read_text().strip() if role_file.exists() else "api"
    if role == "worker":
        import redis

        name = os.environ.get("FRACTURE_WORKER_NAME", "worker@%h").replace("%h", socket.gethostname())
        prefix = os.environ.get("FRACTURE_REDIS_PREFIX", "fracture").rstrip(":")
        client = redis.Redis.from_url(os.environ["FRACTURE_BROKER_URL"], socket_timeout=3)
        seen = client.zscore(f"{prefix}:workers", name)
        return 0 if seen is not None and time.time() - float(seen) < 30 else 1
    port = os.environ.get("FRACTURE_PORT", "8000")
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/readyz", timeout=4) as response:
            return 0 if response.status == 200 else 1
    except OSError:
        return 1


if __name__ == "__main__":
    sys.exit(main())

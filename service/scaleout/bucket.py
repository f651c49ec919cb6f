"""``python -m service.scaleout.bucket``: wait for the S3 store and create the bucket if missing.

Compose runs it once before api and worker start (service ``s3-init``); so does
scripts/scaleout_local.py. With a managed store (AWS S3) the bucket is infrastructure and
this step is skipped.
"""

from __future__ import annotations

import sys
import time

from botocore.exceptions import BotoCoreError, ClientError

from ..config import load_settings
from .s3store import make_s3_client
from .settings import ScaleoutSettings, parse_store_url


def ensure_bucket(timeout_s: float = 120.0) -> str:
    settings = load_settings()
    so = ScaleoutSettings()
    if not settings.store_url:
        raise SystemExit("FRACTURE_STORE_URL is not set")
    bucket, prefix = parse_store_url(settings.store_url)
    s3 = make_s3_client(so.s3_endpoint_url, so.s3_region)
    deadline = time.monotonic() + timeout_s
    last: Exception | None = None
    while time.monotonic() < deadline:
        try:
            try:
                s3.head_bucket(Bucket=bucket)
            except ClientError:
                s3.create_bucket(Bucket=bucket)
            # a write proves the whole path (gateway, filer, volumes) is up, not just the port
            probe = f"{prefix}/.ready" if prefix else ".ready"
            s3.put_object(Bucket=bucket, Key=probe, Body=b"")
            return bucket
        except (BotoCoreError, ClientError) as exc:
            last = exc
            time.sleep(0.5)
    raise SystemExit(f"the S3 store at {so.s3_endpoint_url or 'AWS'} did not answer: {last}")


def main() -> int:
    print(f"bucket {ensure_bucket()} ready", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Settings only the scale-out mode reads, from ``FRACTURE_`` environment variables.

They live apart from ``service.config.Settings`` so that the embedded default does not grow
knobs it never uses; the README lists each with its default.
"""

from __future__ import annotations

from urllib.parse import urlparse

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from ..config import ENV_PREFIX


class ScaleoutSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix=ENV_PREFIX, extra="ignore", frozen=True)

    s3_endpoint_url: str | None = Field(default=None, description="S3 endpoint; unset: AWS")
    s3_region: str = "us-east-1"
    #: Redis key prefix; different deployments may share one Redis
    redis_prefix: str = Field(default="fracture", min_length=1)
    queue: str = Field(default="fracture", min_length=1, description="Celery queue name")
    lease_s: float = Field(default=30.0, gt=0, description="a running job without a heartbeat this long is requeued")
    visibility_timeout_s: float | None = Field(
        default=None,
        gt=0,
        description="broker redelivery of unacknowledged tasks; default 2 x job timeout + 60 s",
    )
    time_limit_grace_s: float = Field(
        default=30.0,
        gt=0,
        description="Celery's hard time limit comes this long after the soft one (FRACTURE_JOB_TIMEOUT_S)",
    )
    max_attempts: int = Field(default=3, ge=1, description="deliveries of one job before it fails as crashed")
    reaper_interval_s: float = Field(default=5.0, gt=0)
    redis_timeout_s: float = Field(default=2.0, gt=0, description="socket timeout of Redis calls")
    local_cache_max_bytes: int = Field(
        default=1024**3, ge=1024 * 1024, description="per-node read-through copy of store blobs"
    )

    @field_validator("s3_endpoint_url")
    @classmethod
    def _endpoint(cls, value: str | None) -> str | None:
        if value and not value.startswith(("http://", "https://")):
            raise ValueError("must start with http:// or https://")
        return value or None


def parse_store_url(url: str) -> tuple[str, str]:
    """``s3://bucket/some/prefix`` → ``("bucket", "some/prefix")`` (prefix without slashes at the ends)."""
    parsed = urlparse(url)
    if parsed.scheme != "s3" or not parsed.netloc:
        raise ValueError(f"FRACTURE_STORE_URL must look like s3://bucket/prefix (got {url!r})")
    return parsed.netloc, parsed.path.strip("/")

"""The service's settings: environment variables with the prefix ``FRACTURE_``.

Only the service reads settings; the engine takes parameters. Bad values stop the process
at start with a message naming the variable (see ``load_settings``).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, ValidationError, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

ENV_PREFIX = "FRACTURE_"
#: the smallest worker memory limit accepted (the engine's libraries map ~400 MiB at start)
MIN_WORKER_MEMORY_MB = 512
#: the default worker memory limit: the largest job the default limits allow (2M triangles into 500
#: pieces; a 2M-triangle UV sphere) peaked at 2.8 GiB of address space (2.4 GiB resident) with the
#: engine imported (0.36 GiB of it); 4 GiB leaves ~45 % for what the engine grows into (noise,
#: levels, collision shapes) and still stops a runaway job before it takes the machine down
DEFAULT_WORKER_MEMORY_MB = 4096


def _default_workers() -> int:
    return max(1, os.cpu_count() or 1)


def _split_list(value: object) -> object:
    """``a,b , c`` → ``["a", "b", "c"]``; a JSON-style list is accepted too."""
    if isinstance(value, str):
        text = value.strip()
        if text.startswith("["):
            import json

            return json.loads(text)
        return [part.strip() for part in text.split(",") if part.strip()]
    return value


class Settings(BaseSettings):
    """Every knob of the service. README lists each variable with its default."""

    model_config = SettingsConfigDict(env_prefix=ENV_PREFIX, extra="ignore", frozen=True)

    data_dir: Path = Field(default=Path("data"), description="job store, cache and uploads live here")
    workers: int = Field(default_factory=_default_workers, ge=1, le=256)
    queue_max: int = Field(default=100, ge=1, description="queued (not yet running) jobs before 429 queue-full")
    job_timeout_s: float = Field(default=300.0, gt=0, description="wall time one job may take")
    max_upload_bytes: int = Field(default=100 * 1024 * 1024, ge=1024)
    cache_max_bytes: int = Field(default=5 * 1024**3, ge=1024 * 1024)
    max_pieces: int = Field(default=500, ge=2, le=1000)
    max_triangles: int = Field(default=2_000_000, ge=12)
    max_nodes: int = Field(default=100_000, ge=1, description="glTF nodes and mesh placements per upload")
    max_pieces_total: int = Field(default=5000, ge=2, description="pieces of one job over all its levels")
    collision_seconds: float | None = Field(
        default=None, gt=0, description="seconds a job may spend on convex decomposition; default half the job timeout"
    )
    api_keys: Annotated[list[str], NoDecode] = Field(default_factory=list, repr=False)
    cors_origins: Annotated[list[str], NoDecode] = Field(default_factory=list)
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=0, le=65535)
    log_level: Literal["debug", "info", "warning", "error"] = "info"
    broker_url: str | None = None
    store_url: str | None = None
    shutdown_grace_s: float = Field(default=30.0, ge=0, description="SIGTERM: time running jobs get")
    wait_max_s: float = Field(default=60.0, ge=0, description="cap on `Prefer: wait=N`")
    worker_max_memory_mb: int = Field(
        default=DEFAULT_WORKER_MEMORY_MB,
        ge=0,
        description="address-space limit (RLIMIT_AS) of each worker process in MiB; 0: none",
    )

    @field_validator("api_keys", "cors_origins", mode="before")
    @classmethod
    def _lists(cls, value: object) -> object:
        return _split_list(value)

    @field_validator("log_level", mode="before")
    @classmethod
    def _lower(cls, value: object) -> object:
        return value.lower() if isinstance(value, str) else value

    @field_validator("api_keys")
    @classmethod
    def _keys_long_enough(cls, keys: list[str]) -> list[str]:
        for key in keys:
            if len(key) < 16:
                raise ValueError("each API key must be at least 16 characters")
        return keys

    @field_validator("cors_origins")
    @classmethod
    def _origins(cls, origins: list[str]) -> list[str]:
        for origin in origins:
            if origin != "*" and not origin.startswith(("http://", "https://")):
                raise ValueError(f"CORS origin {origin!r} must start with http:// or https:// (or be *)")
        return origins

    @field_validator("worker_max_memory_mb")
    @classmethod
    def _memory_limit(cls, mb: int) -> int:
        if 0 < mb < MIN_WORKER_MEMORY_MB:
            raise ValueError(
                f"must be 0 (no limit) or at least {MIN_WORKER_MEMORY_MB}: "
                "a worker maps about 400 MiB of address space for the engine's libraries alone"
            )
        return mb

    @model_validator(mode="after")
    def _store_needs_broker(self) -> Settings:
        if self.store_url and not self.broker_url:
            raise ValueError("FRACTURE_STORE_URL is only used with FRACTURE_BROKER_URL (scale-out mode)")
        return self

    def engine_limits(self) -> dict[str, object]:
        """The engine's ``fracture.Limits`` for every job, by field (they travel in the task)."""
        # decomposition may take half the job's time; the rest keep single hulls (noted)
        seconds = self.collision_seconds if self.collision_seconds is not None else self.job_timeout_s / 2
        return {
            "max_triangles": self.max_triangles,
            "max_nodes": self.max_nodes,
            "collision_seconds": seconds,
            "max_pieces_total": self.max_pieces_total,
        }


class SettingsError(Exception):
    """Settings could not be loaded; ``str()`` is a message fit for a terminal."""


def load_settings(**overrides: object) -> Settings:
    """Settings from the environment plus ``overrides``; a bad value raises ``SettingsError``."""
    try:
        settings = Settings(**{k: v for k, v in overrides.items() if v is not None})  # type: ignore[arg-type]
    except ValidationError as exc:
        lines = []
        for err in exc.errors(include_url=False):
            field = ".".join(str(p) for p in err["loc"])
            name = f"{ENV_PREFIX}{field.upper()}" if field else "settings"
            got = err.get("input")
            shown = "" if field == "api_keys" or isinstance(got, dict) else f" (got {got!r})"
            lines.append(f"  {name}: {err['msg']}{shown}")
        raise SettingsError("invalid configuration:\n" + "\n".join(lines)) from None
    except ValueError as exc:  # a list variable that is not valid JSON
        raise SettingsError(f"invalid configuration: {exc}") from None
    _check_data_dir(settings.data_dir)
    return settings


def _check_data_dir(path: Path) -> None:
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".write-probe"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise SettingsError(f"invalid configuration:\n  {ENV_PREFIX}DATA_DIR: {path} is not writable: {exc}") from None

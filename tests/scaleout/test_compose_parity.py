"""docker/compose.yaml and scripts/scaleout_local.py run the same commands with the same variables."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from scaleout_local import (  # conftest puts scripts/ on sys.path
    BUCKET_INIT_ARGS,
    ENTRYPOINT,
    LOCAL_ONLY_ENV,
    REDIS_ARGS,
    ROLE_ARGS,
    ROLE_ENV,
    WEED_ARGS,
    Topology,
)

yaml = pytest.importorskip("yaml")
DOCKER = Path(__file__).resolve().parents[2] / "docker"


@pytest.fixture(scope="module")
def services() -> dict:
    compose = yaml.safe_load((DOCKER / "compose.yaml").read_text())
    return compose["services"]


@pytest.mark.parametrize("role", ["api", "worker"])
def test_roles_run_the_same_command_and_variables(services: dict, role: str, tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    for name in [k for k in os.environ if k.startswith("AWS_")]:
        monkeypatch.delenv(name)  # inherited ones (a CA bundle, say) pass through; not ours to compare
    assert services[role]["command"] == ROLE_ARGS[role]
    assert set(services[role]["environment"]) == set(ROLE_ENV[role])
    env = Topology(tmp_path).env(role, "x", 1234)
    fracture_vars = {k for k in env if k.startswith(("FRACTURE_", "AWS_"))}
    assert fracture_vars == set(ROLE_ENV[role]) | (set(LOCAL_ONLY_ENV) if role == "worker" else set())


def test_the_image_runs_the_entrypoint_the_script_runs() -> None:
    dockerfile = (DOCKER / "Dockerfile").read_text()
    assert 'ENTRYPOINT ["/app/docker/entrypoint.sh"]' in dockerfile
    assert ENTRYPOINT == DOCKER / "entrypoint.sh"
    assert "USER fracture" in dockerfile and "HEALTHCHECK" in dockerfile
    assert dockerfile.count("\nFROM ") + dockerfile.startswith("FROM ") >= 2  # multi-stage


def test_redis_store_and_bucket_init_match(services: dict) -> None:
    assert services["redis"]["command"] == ["redis-server", *REDIS_ARGS]
    assert services["s3"]["command"][: len(WEED_ARGS)] == WEED_ARGS
    assert services["s3-init"]["command"] == BUCKET_INIT_ARGS
    assert set(services["s3-init"]["environment"]) <= set(ROLE_ENV["api"])


def test_worker_scales_and_state_is_persistent(services: dict) -> None:
    assert services["worker"]["deploy"]["replicas"] >= 2
    assert "--appendonly" in services["redis"]["command"]
    assert "ports" in services["api"]

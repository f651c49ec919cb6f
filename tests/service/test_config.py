"""Settings fail fast with clear messages; the ``fracture`` command serves and delegates."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from service_util import REPO

from service.config import SettingsError, load_settings


def test_defaults(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    for var in ("WORKERS", "API_KEYS", "CORS_ORIGINS", "BROKER_URL", "STORE_URL", "PORT"):
        monkeypatch.delenv(f"FRACTURE_{var}", raising=False)
    s = load_settings(data_dir=str(tmp_path))
    assert s.workers >= 1 and s.port == 8000 and s.api_keys == [] and s.broker_url is None


def test_lists_are_comma_separated(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("FRACTURE_API_KEYS", "a" * 16 + " , " + "b" * 16)
    monkeypatch.setenv("FRACTURE_CORS_ORIGINS", "https://a.example,http://localhost:5173")
    s = load_settings(data_dir=str(tmp_path))
    assert s.api_keys == ["a" * 16, "b" * 16]
    assert s.cors_origins == ["https://a.example", "http://localhost:5173"]


@pytest.mark.parametrize(
    ("var", "value", "message"),
    [
        ("FRACTURE_WORKERS", "0", "FRACTURE_WORKERS"),
        ("FRACTURE_WORKERS", "many", "FRACTURE_WORKERS"),
        ("FRACTURE_JOB_TIMEOUT_S", "-1", "FRACTURE_JOB_TIMEOUT_S"),
        ("FRACTURE_API_KEYS", "short", "at least 16 characters"),
        ("FRACTURE_CORS_ORIGINS", "app.example", "must start with http"),
        ("FRACTURE_LOG_LEVEL", "loud", "FRACTURE_LOG_LEVEL"),
        ("FRACTURE_STORE_URL", "s3://bucket/x", "only used with FRACTURE_BROKER_URL"),
        ("FRACTURE_WORKER_MAX_MEMORY_MB", "100", "FRACTURE_WORKER_MAX_MEMORY_MB: .*at least 512"),
    ],
)
def test_bad_values_fail_with_the_variable_name(
    var: str, value: str, message: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(var, value)
    with pytest.raises(SettingsError, match=message) as info:
        load_settings(data_dir=str(tmp_path))
    assert "short" not in str(info.value) or var != "FRACTURE_API_KEYS"  # keys are never echoed


def test_unwritable_data_dir(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(SettingsError, match="FRACTURE_DATA_DIR"):
        load_settings(data_dir=str(blocker / "sub"))


def run_cli(*args: str, **env: str) -> subprocess.CompletedProcess[str]:
    import os

    return subprocess.run(
        [sys.executable, "-m", "service", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, **env},
    )


def test_serve_stops_at_start_on_bad_settings(tmp_path: Path) -> None:
    proc = run_cli("serve", "--port", "0", FRACTURE_WORKERS="0", FRACTURE_DATA_DIR=str(tmp_path))
    assert proc.returncode == 2
    assert "FRACTURE_WORKERS" in proc.stderr and "Traceback" not in proc.stderr


def test_broker_url_without_the_scale_out_backend_is_refused(tmp_path: Path) -> None:
    import importlib.util

    if importlib.util.find_spec("service.scaleout.backend") is not None:
        pytest.skip("the scale-out backend exists: its own tests cover FRACTURE_BROKER_URL")
    proc = run_cli("serve", "--port", "0", FRACTURE_BROKER_URL="redis://127.0.0.1:1/0", FRACTURE_DATA_DIR=str(tmp_path))
    assert proc.returncode != 0


def test_other_verbs_go_to_the_engine_cli(tmp_path: Path) -> None:
    import trimesh

    mesh = tmp_path / "box.stl"
    trimesh.creation.box().export(mesh)
    info = run_cli("info", str(mesh))
    assert info.returncode == 0, info.stderr
    out = tmp_path / "pieces.zip"
    run = run_cli("run", str(mesh), "-n", "3", "-o", str(out))
    assert run.returncode == 0, run.stderr
    assert out.stat().st_size > 0
    assert run_cli("--help").returncode == 0 and "serve" in run_cli("--help").stdout


def test_every_setting_is_in_the_readme_with_its_default() -> None:
    from service.config import ENV_PREFIX, Settings

    readme = (REPO / "README.md").read_text()
    section = readme[readme.index("### Configuration (environment variables)") :]
    section = section[: section.index("\n## ")]
    rows = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 3 and cells[0].startswith("`FRACTURE_"):
            rows[cells[0].strip("`")] = cells[1]
    for name in Settings.model_fields:
        var = f"{ENV_PREFIX}{name.upper()}"
        assert var in rows, f"{var} is not in README's configuration table"
        assert rows[var], f"{var} has no default in README"


def test_workers_have_a_memory_limit_by_default(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A runaway job fails out-of-memory instead of exhausting the machine; 0 still turns it off."""
    from service.config import DEFAULT_WORKER_MEMORY_MB, MIN_WORKER_MEMORY_MB

    monkeypatch.delenv("FRACTURE_WORKER_MAX_MEMORY_MB", raising=False)
    assert load_settings(data_dir=str(tmp_path)).worker_max_memory_mb == DEFAULT_WORKER_MEMORY_MB
    assert DEFAULT_WORKER_MEMORY_MB >= MIN_WORKER_MEMORY_MB
    monkeypatch.setenv("FRACTURE_WORKER_MAX_MEMORY_MB", "0")
    assert load_settings(data_dir=str(tmp_path)).worker_max_memory_mb == 0
    row = next(
        line for line in (REPO / "README.md").read_text().splitlines() if "`FRACTURE_WORKER_MAX_MEMORY_MB` |" in line
    )
    assert f"`{DEFAULT_WORKER_MEMORY_MB}`" in row.split("|")[2]

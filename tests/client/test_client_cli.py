"""``fracture-client`` end to end: the installed console script against the real service."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path
from typing import Any

import pytest

pytestmark = pytest.mark.timeout(300)


def _cli() -> list[str]:
    exe = Path(sys.executable).with_name("fracture-client")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("fracture-client")
    return [found] if found else [sys.executable, "-m", "fracture_client"]


def run(service: Any, *args: str, ok: bool = True) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("FRACTURE_")}
    env["FRACTURE_URL"] = service.url
    proc = subprocess.run([*_cli(), *args], capture_output=True, text=True, env=env, timeout=240)
    if ok:
        assert proc.returncode == 0, f"exit {proc.returncode}\nstdout:\n{proc.stdout}\nstderr:\n{proc.stderr}"
    return proc


@pytest.fixture
def box_file(tmp_path: Path, box_glb: bytes) -> Path:
    path = tmp_path / "box.glb"
    path.write_bytes(box_glb)
    return path


def test_submit_wait_download_status(service: Any, box_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "out" / "box.zip"
    proc = run(service, "submit", str(box_file), "--pieces", "4", "--seed", "21", "--density", "3", "--wait",
               "-o", str(out))  # fmt: skip
    assert out.is_file() and "manifest.json" in zipfile.ZipFile(out).namelist()
    job_id = proc.stdout.split()[0]
    assert len(job_id) == 64 and "succeeded" in proc.stdout
    assert "%" in proc.stderr  # progress lines (stderr is not a terminal here)
    status = json.loads(run(service, "status", job_id, "--json").stdout)
    assert status["id"] == job_id and status["status"] == "succeeded" and status["options"]["density"] == 3.0
    again = tmp_path / "again.zip"
    run(service, "download", job_id, "-o", str(again))
    assert again.read_bytes() == out.read_bytes()
    manifest = json.loads(run(service, "manifest", job_id).stdout)
    assert len(manifest["pieces"]) >= 4
    # cancelling a finished job changes nothing
    assert json.loads(run(service, "cancel", job_id, "--json").stdout)["status"] == "succeeded"


def test_submit_json_without_wait_then_wait(service: Any, box_file: Path, tmp_path: Path) -> None:
    proc = run(service, "--json", "submit", str(box_file), "--pieces", "4", "--seed", "22", "--impact", "0,0,0",
               "--radius", "0.4", "--no-preview")  # fmt: skip
    job = json.loads(proc.stdout)
    assert job["options"]["sites"]["mode"] == "impact" and job["options"]["output"]["preview"] is False
    extract = tmp_path / "extracted"
    out = tmp_path / "w.zip"
    run(service, "wait", job["id"], "-o", str(out), "--quiet")
    assert out.is_file()
    proc = run(service, "submit", str(box_file), "--pieces", "4", "--seed", "22", "--impact", "0,0,0",
               "--radius", "0.4", "--no-preview", "--extract", str(extract))  # fmt: skip
    assert "(cached)" in proc.stdout
    assert (extract / "manifest.json").is_file() and not (extract / "preview.png").exists()


def test_errors_exit_non_zero_with_the_problem(service: Any, tmp_path: Path, open_box_glb: bytes) -> None:
    junk = tmp_path / "junk.glb"
    junk.write_bytes(os.urandom(2048))
    proc = run(service, "submit", str(junk), "--wait", "--json", ok=False)
    assert proc.returncode == 1
    problem = json.loads(proc.stdout)
    assert problem["code"] in ("unsupported-format", "unreadable-file") and "error" in proc.stderr

    open_box = tmp_path / "open.glb"
    open_box.write_bytes(open_box_glb)
    bad = run(service, "submit", str(open_box), "--pieces", "1", ok=False)
    assert bad.returncode == 1 and "invalid-options" in bad.stderr and "  pieces:" in bad.stderr

    proc = run(service, "submit", str(open_box), "--pieces", "4", "--wait", ok=False)
    assert proc.returncode == 1 and "not closed" in proc.stderr and "--repair" in proc.stderr

    missing = run(service, "status", "0" * 64, ok=False)
    assert missing.returncode == 1 and "404" in missing.stderr

    usage = run(service, "submit", str(tmp_path / "nope.glb"), ok=False)
    assert usage.returncode == 2


def test_unreachable_service_exits_4(tmp_path: Path) -> None:
    class Dead:
        url = "http://127.0.0.1:9"

    proc = run(Dead(), "status", "0" * 64, "--max-retries", "0", ok=False)
    assert proc.returncode == 4 and "connection" in proc.stderr.lower()

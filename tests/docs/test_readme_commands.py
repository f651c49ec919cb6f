"""The README's commands run as written: the quick start's curl lines, the SDK example and the
command-line examples, against a real service on a free port with its own data directory."""

from __future__ import annotations

import os
import re
import shutil
import socket
import subprocess
import sys
import time
import zipfile
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

REPO = Path(__file__).resolve().parents[2]
README = REPO / "README.md"
VENV_BIN = Path(sys.executable).parent

pytestmark = pytest.mark.timeout(300)


def _block(heading: str, language: str) -> str:
    text = README.read_text()
    start = text.index(heading)
    match = re.search(rf"```{language}\n(.*?)```", text[start:], flags=re.DOTALL)
    assert match, f"no {language} block under {heading!r}"
    return match.group(1)


def _commands(heading: str, program: str) -> list[str]:
    """The lines of the first sh block under ``heading`` that run ``program``, less their comments."""
    lines = []
    for line in _block(heading, "sh").splitlines():
        if line.startswith(f".venv/bin/{program} "):
            lines.append(line.split("  #", 1)[0].strip())
    assert lines, f"no {program} commands under {heading!r}"
    return lines


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def workdir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A directory that looks like the repository root to the commands: examples/ and .venv/bin."""
    root = tmp_path_factory.mktemp("readme")
    (root / "examples").symlink_to(REPO / "examples")
    (root / ".venv").mkdir()
    (root / ".venv" / "bin").symlink_to(VENV_BIN)
    return root


@pytest.fixture(scope="module")
def service_url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    port = _free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("FRACTURE_")}
    env.update(FRACTURE_DATA_DIR=str(tmp_path_factory.mktemp("data")), FRACTURE_WORKERS="1")
    proc = subprocess.Popen(
        [str(VENV_BIN / "fracture"), "serve", "--port", str(port)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                if httpx.get(f"{url}/readyz", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert proc.poll() is None, "fracture serve exited"
            assert time.monotonic() < deadline, "the service did not become ready"
            time.sleep(0.3)
        yield url
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()


def _run(command: str, cwd: Path, url: str) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("FRACTURE_")}
    env["FRACTURE_URL"] = url
    return subprocess.run(
        ["bash", "-c", command.replace("http://127.0.0.1:8000", url)],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
    )


@pytest.mark.skipif(shutil.which("curl") is None, reason="no curl")
def test_the_quick_start_downloads_a_zip(workdir: Path, service_url: str) -> None:
    commands = _block("Or from a second terminal", "sh")
    assert commands.count("curl ") == 2, commands
    proc = _run(commands, workdir, service_url)
    assert proc.returncode == 0, proc.stderr
    names = zipfile.ZipFile(workdir / "rock-pieces.zip").namelist()
    assert "manifest.json" in names and "scene.glb" in names and "pieces/piece_0000.glb" in names


def test_the_sdk_example_runs(workdir: Path, service_url: str) -> None:
    script = workdir / "sdk_example.py"
    script.write_text(_block("## Python SDK", "python").replace("http://127.0.0.1:8000", service_url))
    proc = subprocess.run([sys.executable, str(script)], cwd=workdir, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr
    assert re.search(r"^24 pieces, \d+ kg at 1000\.0 kg/m³$", proc.stdout, flags=re.MULTILINE), proc.stdout
    assert (workdir / "build" / "rock" / "manifest.json").is_file()


def test_the_engine_commands_run(workdir: Path, service_url: str) -> None:
    for command in _commands("## Command line", "fracture"):
        if " serve " in command:
            continue
        proc = _run(command, workdir, service_url)
        expected = 1 if command.startswith(".venv/bin/fracture info examples/open-box") else 0
        assert proc.returncode == expected, f"{command}\n{proc.stderr}"


def test_the_client_commands_run(workdir: Path, service_url: str) -> None:
    commands = _commands("The same against a service", "fracture-client")
    for command in commands:
        if " ID" in command:  # needs an id: run below with a real one
            continue
        proc = _run(command, workdir, service_url)
        assert proc.returncode == 0, f"{command}\n{proc.stderr}"
    patterns = httpx.get(f"{service_url}/v1/patterns", timeout=10).json()["patterns"]
    assert any(p["name"] == "rubble" and p["kind"] == "saved" for p in patterns)
    submitted = _run(".venv/bin/fracture-client submit examples/BoxVertexColors.glb --json -q", workdir, service_url)
    assert submitted.returncode == 0, submitted.stderr
    job_id = re.search(r'"id": "([0-9a-f]{64})"', submitted.stdout)
    assert job_id, submitted.stdout
    # the line that lists the verbs taking a job id: `status ID     # and: wait ID -o out.zip, ...`
    line = next(c for c in _block("The same against a service", "sh").splitlines() if " ID" in c)
    first, others = line.split("# and:", 1)
    commands = [first.strip(), *(f".venv/bin/fracture-client {verb.strip()}" for verb in others.split(","))]
    assert len(commands) >= 5, commands
    for command in commands:
        proc = _run(command.replace("ID", job_id.group(1)), workdir, service_url)
        assert proc.returncode == 0, f"{command}\n{proc.stderr}"

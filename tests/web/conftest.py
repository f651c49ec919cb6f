"""Browser tests of the upload page: the real service on a free local port, Debian's Chromium
driven by Playwright (its own browser download does not work here).

Skipped, with the reason, when Chromium or Playwright is missing. ``FRACTURE_TEST_BASE_URL`` points the tests at a
service that is already running instead of starting one. Screenshots go to
``$FRACTURE_TEST_ARTIFACTS/web`` (default ``artifacts/web`` in the repository root).
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from web_util import API_KEY, LIMITED_PIECES, LIMITED_TRIANGLES, LIMITED_UPLOAD_BYTES

# the service suite's process helpers (it puts tests/engine on the path the same way)
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "service"))
from service_util import free_port, spawned_children  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = Path(os.environ.get("FRACTURE_CHROMIUM", "/usr/bin/chromium"))
VENDOR = ROOT / "service" / "web" / "vendor"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    # WebGL on SwiftShader (no GPU here); newer Chromium wants this to allow it.
    "--enable-unsafe-swiftshader",
]


def _requirements() -> str | None:
    if not CHROMIUM.exists():
        return f"{CHROMIUM} is missing (apt-get install -y chromium)"
    if not (VENDOR / "three.module.js").is_file():
        return "service/web/vendor is missing: it is committed, so this checkout is incomplete"
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "the playwright Python package is not installed"
    return None


@pytest.fixture(scope="session")
def artifacts() -> Path:
    base = Path(os.environ.get("FRACTURE_TEST_ARTIFACTS") or ROOT / "artifacts")
    path = base / "web"
    path.mkdir(parents=True, exist_ok=True)
    return path


class Service:
    """``python -m service serve`` (the ``fracture serve`` command) as a subprocess."""

    def __init__(self, data_dir: Path, env: dict[str, str] | None = None) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.data_dir = data_dir
        self.log_path = data_dir / "service.log"
        full_env = {k: v for k, v in os.environ.items() if not k.startswith("FRACTURE_")}
        full_env.update({"FRACTURE_DATA_DIR": str(data_dir), "FRACTURE_WORKERS": "2", "FRACTURE_LOG_LEVEL": "warning"})
        full_env.update(env or {})
        self._log = open(self.log_path, "wb")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "service", "serve", "--host", "127.0.0.1", "--port", str(self.port)],
            cwd=ROOT,
            env=full_env,
            stdout=self._log,
            stderr=subprocess.STDOUT,
        )
        self._wait_ready()

    def log_tail(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")[-3000:]
        except OSError:
            return ""

    def _wait_ready(self, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                self.stop()
                pytest.fail(f"the service exited with {self.proc.returncode}:\n{self.log_tail()}")
            try:
                if httpx.get(f"{self.url}/healthz", timeout=2).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        self.stop()
        pytest.fail(f"the service did not answer /healthz within {timeout:.0f} s:\n{self.log_tail()}")

    def worker_pids(self) -> list[int]:
        """The service's worker processes: its children started by multiprocessing's spawn."""
        return spawned_children(self.proc.pid)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self._log.close()


@pytest.fixture(scope="session")
def service_url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    external = os.environ.get("FRACTURE_TEST_BASE_URL")
    if external:
        yield external.rstrip("/")
        return
    service = Service(tmp_path_factory.mktemp("web-service"))
    yield service.url
    service.stop()


@pytest.fixture(scope="session")
def keyed_service_url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A second service that requires ``API_KEY``."""
    service = Service(tmp_path_factory.mktemp("web-service-keyed"), {"FRACTURE_API_KEYS": API_KEY})
    yield service.url
    service.stop()


@pytest.fixture(scope="session")
def limited_service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    """A service with tiny limits, so that real uploads are too large (by bytes or by triangles)
    and the page's piece limit is the service's, not the engine's."""
    service = Service(
        tmp_path_factory.mktemp("web-service-limited"),
        {
            "FRACTURE_MAX_UPLOAD_BYTES": str(LIMITED_UPLOAD_BYTES),
            "FRACTURE_MAX_TRIANGLES": str(LIMITED_TRIANGLES),
            "FRACTURE_MAX_PIECES": str(LIMITED_PIECES),
        },
    )
    yield service
    service.stop()


@pytest.fixture(scope="session")
def busy_service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    """A service with one worker and room for one queued job (see ``paused_worker``)."""
    service = Service(tmp_path_factory.mktemp("web-service-busy"), {"FRACTURE_WORKERS": "1", "FRACTURE_QUEUE_MAX": "1"})
    yield service
    service.stop()


class PausedWorker:
    """The busy service's one worker, stopped with SIGSTOP: a job sent to it stays ``running``.

    A stuck worker stands in for a long job, so the tests do not race the engine's speed (a big
    sphere in many pieces takes seconds today, less after the next speed-up). The jobs, the queue,
    the 429 (a full queue) and the cancel are the service's own.
    """

    def __init__(self, service: Service) -> None:
        self.service = service
        self.client = httpx.Client(base_url=service.url, timeout=60)
        self.jobs: list[str] = []
        # A job that finishes proves the worker is up and waiting for the next one.
        warm = self.submit(warm_up=True, wait=60)
        assert warm.json()["status"] == "succeeded", warm.text
        (self.pid,) = service.worker_pids()
        os.kill(self.pid, signal.SIGSTOP)

    def submit(self, *, wait: float | None = None, warm_up: bool = False) -> httpx.Response:
        """A new (never cached) box job, as a raw GLB body."""
        import json

        import trimesh

        seed = time.monotonic_ns() % 2**62
        headers = {"Content-Type": "model/gltf-binary"}
        if wait is not None:
            headers["Prefer"] = f"wait={wait:g}"
        r = self.client.post(
            "/v1/fractures",
            content=trimesh.creation.box().export(file_type="glb"),
            params={"options": json.dumps({"pieces": 2, "seed": seed})},
            headers=headers,
        )
        if r.status_code in (200, 202) and not warm_up:
            self.jobs.append(r.json()["id"])
        return r

    def status(self, job_id: str) -> str:
        return str(self.client.get(f"/v1/fractures/{job_id}").json()["status"])

    def until_running(self, job_id: str, timeout: float = 10.0) -> str:
        """The job's status once it is ``running`` (or the timeout passed): the pool's dispatcher
        thread hands a job to the worker a moment after the 202."""
        deadline = time.monotonic() + timeout
        while (status := self.status(job_id)) == "queued" and time.monotonic() < deadline:
            time.sleep(0.05)
        return status

    def release(self) -> None:
        """Cancel what the test left behind, wake the worker (cancelling a running job kills it)."""
        for job_id in self.jobs:
            self.client.delete(f"/v1/fractures/{job_id}")
        with contextlib.suppress(ProcessLookupError):
            os.kill(self.pid, signal.SIGCONT)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            # one worker again: a killed one may still be listed while it exits
            if len(self.service.worker_pids()) == 1 and self.client.get("/readyz").status_code == 200:
                break
            time.sleep(0.2)
        self.client.close()


@pytest.fixture
def paused_worker(busy_service: Service) -> Iterator[PausedWorker]:
    worker = PausedWorker(busy_service)
    yield worker
    worker.release()


@pytest.fixture(scope="session")
def browser() -> Iterator[Any]:
    reason = _requirements()
    if reason:
        pytest.skip(reason)
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        yield b
        b.close()


def _is_page_error(msg: Any) -> bool:
    # HTTP errors the tests provoke on purpose are logged as "Failed to load resource".
    return bool(msg.type == "error" and "Failed to load resource" not in msg.text)


@pytest.fixture
def make_page(browser: Any) -> Iterator[Any]:
    """A factory for pages in fresh contexts; uncaught page errors fail the test."""
    contexts = []
    errors: list[str] = []

    def make(width: int = 1280, height: int = 900, **kwargs: Any) -> Any:
        context = browser.new_context(viewport={"width": width, "height": height}, accept_downloads=True, **kwargs)
        context.set_default_timeout(20_000)
        contexts.append(context)
        page = context.new_page()
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        page.on("console", lambda msg: errors.append(msg.text) if _is_page_error(msg) else None)
        return page

    yield make
    for c in contexts:
        c.close()
    assert not errors, f"errors in the page: {errors}"


@pytest.fixture
def page(make_page: Any) -> Any:
    return make_page()

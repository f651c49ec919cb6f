"""Fixtures for the SDK tests: the real service in a subprocess, and small test meshes.

Each server gets a free port on 127.0.0.1, its own ``FRACTURE_DATA_DIR`` under pytest's tmp dir
and one worker; extra ``FRACTURE_*`` settings per server (a tiny upload limit, API keys, a queue
of one). ``ServiceProcess.restart()`` stops and starts the same server (same port, same data).
"""

from __future__ import annotations

import io
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import httpx
import pytest

REPO = Path(__file__).resolve().parents[2]
# the service suite's process helpers
sys.path.insert(0, str(REPO / "tests" / "service"))
from service_util import spawned_children  # noqa: E402

KHRONOS = Path(os.environ.get("FRACTURE_KHRONOS_DIR", "/work/shared/assets/khronos"))
START_TIMEOUT = 60.0


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _serve_command(port: int) -> list[str]:
    exe = REPO / ".venv" / "bin" / "fracture"
    base = [str(exe)] if exe.exists() else [sys.executable, "-m", "service"]
    return [*base, "serve", "--host", "127.0.0.1", "--port", str(port), "--workers", "1"]


class PortTaken(RuntimeError):
    """The port was taken between choosing it and the service binding it."""


class ServiceProcess:
    """One service process; ``url`` is where it listens."""

    def __init__(self, data_dir: Path, env: dict[str, str], log_path: Path) -> None:
        self.data_dir = data_dir
        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.extra_env = env
        self.log_path = log_path
        self.proc: subprocess.Popen[bytes] | None = None

    def env(self) -> dict[str, str]:
        env = {k: v for k, v in os.environ.items() if not k.startswith("FRACTURE_")}
        env.update(
            FRACTURE_DATA_DIR=str(self.data_dir),
            FRACTURE_WORKERS="1",
            FRACTURE_LOG_LEVEL="warning",
            FRACTURE_SHUTDOWN_GRACE_S="0",
            PYTHONUNBUFFERED="1",
        )
        env.update(self.extra_env)
        return env

    def start(self) -> ServiceProcess:
        # a free port can be taken by another process before the service binds it (other suites
        # run beside this one): a new port then, a few times
        for _ in range(3):
            try:
                return self._start()
            except PortTaken:
                self.port = _free_port()
                self.url = f"http://127.0.0.1:{self.port}"
        return self._start()

    def _start(self) -> ServiceProcess:
        log = open(self.log_path, "ab")  # noqa: SIM115 - owned by the process for its lifetime
        self.proc = subprocess.Popen(
            _serve_command(self.port), cwd=REPO, env=self.env(), stdout=log, stderr=subprocess.STDOUT
        )
        log.close()
        deadline = time.monotonic() + START_TIMEOUT
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                if "address already in use" in self.log()[-600:]:
                    raise PortTaken(self.port)
                raise RuntimeError(f"service exited with {self.proc.returncode}:\n{self.log()}")
            try:
                if httpx.get(f"{self.url}/healthz", timeout=1.0).status_code == 200:
                    return self
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
        self.stop()
        raise RuntimeError(f"service did not become healthy in {START_TIMEOUT} s:\n{self.log()}")

    def stop(self, sig: int = signal.SIGTERM) -> None:
        if self.proc is None or self.proc.poll() is not None:
            return
        self.proc.send_signal(sig)
        try:
            self.proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=10)

    def restart(self, sig: int = signal.SIGTERM) -> None:
        self.stop(sig)
        self.start()

    def worker_pids(self) -> list[int]:
        assert self.proc is not None
        return spawned_children(self.proc.pid)

    def log(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")[-4000:]
        except OSError:
            return ""


ServiceFactory = Callable[..., ServiceProcess]


def _service_available() -> str | None:
    if not (REPO / "service" / "cli.py").exists() and not (REPO / ".venv" / "bin" / "fracture").exists():
        return "the service (service/cli.py) is not there yet"
    return None


@pytest.fixture(scope="session")
def service_factory(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServiceFactory]:
    """``start(**FRACTURE_settings)`` -> a running ServiceProcess; all are stopped at the end."""
    reason = _service_available()
    if reason:
        pytest.skip(reason)
    started: list[ServiceProcess] = []

    def start(**settings: str) -> ServiceProcess:
        root = tmp_path_factory.mktemp("service")
        env = {f"FRACTURE_{k.upper()}": str(v) for k, v in settings.items()}
        svc = ServiceProcess(root / "data", env, root / "service.log")
        started.append(svc)
        return svc.start()

    yield start
    for svc in started:
        svc.stop()


@pytest.fixture(scope="session")
def service(service_factory: ServiceFactory) -> ServiceProcess:
    """The default service shared by most tests (one worker, no keys, default limits)."""
    return service_factory()


@pytest.fixture(scope="session")
def box_glb() -> bytes:
    """A closed 1×1×1 box as GLB, made with trimesh."""
    trimesh = pytest.importorskip("trimesh")
    return bytes(trimesh.creation.box(extents=(1.0, 1.0, 1.0)).export(file_type="glb"))


@pytest.fixture(scope="session")
def open_box_glb() -> bytes:
    """The same box with one side (two triangles) removed: 4 boundary edges in 1 hole."""
    trimesh = pytest.importorskip("trimesh")
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    normals = box.face_normals
    keep = ~(normals[:, 2] > 0.9)
    mesh = trimesh.Trimesh(box.vertices, box.faces[keep], process=False)
    return bytes(mesh.export(file_type="glb"))


@pytest.fixture(scope="session")
def sphere_glb() -> Callable[[int], bytes]:
    """An icosphere with ``subdivisions`` as GLB (4 -> 5k triangles): a job that takes a while."""
    trimesh = pytest.importorskip("trimesh")

    def make(subdivisions: int = 4) -> bytes:
        buf = io.BytesIO()
        trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0).export(buf, file_type="glb")
        return buf.getvalue()

    return make


@pytest.fixture(scope="session")
def khronos_box() -> Path:
    path = KHRONOS / "Box.glb"
    if not path.exists():
        pytest.skip(f"{path} missing (Khronos sample assets not installed)")
    return path


@pytest.fixture(scope="session")
def khronos_duck() -> Path:
    path = KHRONOS / "Duck.glb"
    if not path.exists():
        pytest.skip(f"{path} missing (Khronos sample assets not installed)")
    return path


@pytest.fixture(scope="session")
def bad_meshes() -> dict[str, bytes]:
    """Real files with one defect each, by file name (the engine's counts in the comments)."""
    trimesh = pytest.importorskip("trimesh")
    np = pytest.importorskip("numpy")
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    nan = box.vertices.copy()
    nan[0, 0] = np.nan  # 4 vertex positions once the STL's corners are unwelded
    shared = trimesh.util.concatenate([box, box.copy().apply_translation([1.0, 1.0, 0.0])])  # 1 edge
    points = trimesh.PointCloud(np.random.default_rng(0).random((10, 3)))
    inside_out = trimesh.Trimesh(box.vertices, box.faces[:, ::-1], process=False)
    return {
        "inside_out.glb": bytes(inside_out.export(file_type="glb")),
        "nan.stl": bytes(trimesh.Trimesh(nan, box.faces, process=False).export(file_type="stl")),
        "shared_edge.stl": bytes(shared.export(file_type="stl")),
        "points.ply": bytes(points.export(file_type="ply")),
    }

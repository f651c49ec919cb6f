"""Helpers for the service tests: a real ``fracture serve`` in a subprocess on 127.0.0.1, real HTTP with httpx.

``server`` is one shared server for the session (2 workers, small limits); ``make_server``
starts extra ones with their own settings (fault injection, API keys, restarts). Test meshes
are generated in code; the engine tests' GLB writer and invariant checks are reused.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
for path in (str(REPO), str(REPO / "tests" / "engine")):
    if path not in sys.path:
        sys.path.insert(0, path)

from engine_util import glb_from_parts, glb_parts, make_glb  # noqa: E402

#: settings of the shared server (tests that need other values start their own)
SHARED_ENV = {
    "FRACTURE_WORKERS": "2",
    "FRACTURE_MAX_UPLOAD_BYTES": str(4 * 1024 * 1024),
    "FRACTURE_MAX_TRIANGLES": "50000",
    "FRACTURE_MAX_PIECES": "200",
    "FRACTURE_QUEUE_MAX": "200",
    "FRACTURE_JOB_TIMEOUT_S": "120",
}
GLB = "model/gltf-binary"


def spawned_children(parent: int) -> list[int]:
    """Pids of ``parent``'s children started by multiprocessing's spawn (a service's workers)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmdline = (entry / "cmdline").read_bytes()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == parent and b"spawn_main" in cmdline:
            pids.append(int(entry.name))
    return pids


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Server:
    """One ``python -m service serve`` process and the data directory it owns."""

    data_dir: Path
    env: dict[str, str]
    log_path: Path
    port: int = 0
    process: subprocess.Popen[bytes] | None = None
    clients: list[httpx.Client] = field(default_factory=list)
    #: what to run instead of ``python -m service serve`` (``{port}`` is filled in)
    command: list[str] | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def pid(self) -> int:
        assert self.process is not None
        return self.process.pid

    def start(self, timeout: float = 90.0) -> Server:
        self.port = free_port()
        env = {**os.environ, **self.env, "FRACTURE_DATA_DIR": str(self.data_dir), "PYTHONUNBUFFERED": "1"}
        env.pop("FRACTURE_BROKER_URL", None)
        log = open(self.log_path, "ab")  # noqa: SIM115  (the process writes it until stopped)
        argv = [sys.executable, "-m", "service", "serve", "--host", "127.0.0.1", "--port", "{port}"]
        self.process = subprocess.Popen(
            [arg.replace("{port}", str(self.port)) for arg in self.command or argv],
            cwd=REPO,
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
        log.close()
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"server exited with {self.process.returncode}:\n{self.log()[-3000:]}")
            try:
                if httpx.get(f"{self.url}/readyz", timeout=2).status_code == 200:
                    return self
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        raise RuntimeError(f"server not ready in {timeout} s:\n{self.log()[-3000:]}")

    def client(self, **kwargs: Any) -> httpx.Client:
        client = httpx.Client(base_url=self.url, timeout=60, **kwargs)
        self.clients.append(client)
        return client

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 60.0) -> int | None:
        for client in self.clients:
            client.close()
        self.clients.clear()
        if self.process is None or self.process.poll() is not None:
            return None if self.process is None else self.process.returncode
        self.process.send_signal(sig)
        try:
            return self.process.wait(timeout)
        except subprocess.TimeoutExpired:
            self.process.kill()
            return self.process.wait(10)

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def worker_pids(self) -> list[int]:
        """The server's worker processes (children running multiprocessing's spawn)."""
        return spawned_children(self.pid)

    def healthy(self) -> bool:
        return httpx.get(f"{self.url}/readyz", timeout=10).status_code == 200


# -- meshes --------------------------------------------------------------------------------


def sphere_glb(subdivisions: int = 2, radius: float = 1.0) -> bytes:
    import trimesh

    return bytes(trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius).export(file_type="glb"))


def box_glb(extent: float = 1.0) -> bytes:
    import trimesh

    return bytes(trimesh.creation.box(extents=(extent, extent, extent)).export(file_type="glb"))


_counter = iter(range(1, 1_000_000))


def unique_seed() -> int:
    """A seed no other test in this session uses: a fresh job id on the shared server."""
    return next(_counter)


def bad_inputs() -> dict[str, tuple[bytes, int, str]]:
    """name → (GLB bytes, HTTP status, problem code), one per kind of bad mesh the engine reports."""
    import trimesh

    box = trimesh.creation.box()
    V, F = np.asarray(box.vertices, dtype=np.float64), np.asarray(box.faces)
    good = make_glb(V, F)
    doc, binary = glb_parts(good)
    doc["accessors"][0]["count"] = 10**6
    overflow = glb_from_parts(doc, binary)
    nan = V.copy()
    nan[0, 0] = np.nan
    flat = V.copy()
    flat[:, 2] = 0
    sheet_v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=np.float64)
    draco = make_glb(
        V,
        F,
        prim_patch={"extensions": {"KHR_draco_mesh_compression": {"bufferView": 0, "attributes": {"POSITION": 0}}}},
        doc_patch={
            "extensionsUsed": ["KHR_draco_mesh_compression"],
            "extensionsRequired": ["KHR_draco_mesh_compression"],
        },
    )
    cyclic_doc, _ = glb_parts(good)
    cyclic_doc["nodes"][0]["children"] = [0]
    far_doc, _ = glb_parts(good)
    far_doc["nodes"][0]["matrix"] = [1e200, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]
    many_doc, _ = glb_parts(good)
    many_doc["nodes"] = [{"children": list(range(1, 10_001))}] + [{"mesh": 0}] * 10_000
    many_doc["scenes"] = [{"nodes": [0]}]
    rng = np.random.default_rng(7)
    return {
        "node-cycle": (glb_from_parts(cyclic_doc, binary), 422, "unreadable-file"),
        "coordinates-too-large": (glb_from_parts(far_doc, binary), 422, "non-finite-coordinates"),
        "instanced-too-many-triangles": (glb_from_parts(many_doc, binary), 413, "too-large"),
        "truncated": (good[:-40], 422, "unreadable-file"),
        "random-bytes": (rng.bytes(2048), 415, "unsupported-format"),
        "empty": (b"", 415, "unsupported-format"),
        "accessor-overflow": (overflow, 422, "unreadable-file"),
        "nan": (make_glb(nan, F), 422, "non-finite-coordinates"),
        "open": (make_glb(V, F[:-2]), 422, "mesh-not-closed"),
        "non-manifold": (make_glb(flat, F), 422, "mesh-not-manifold"),
        "inside-out": (make_glb(V, F[:, ::-1]), 422, "mesh-inside-out"),
        "zero-volume": (make_glb(sheet_v, np.array([[0, 1, 2], [0, 2, 1]])), 422, "zero-volume"),
        "no-mesh": (
            glb_from_parts({"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": []}]}, b""),
            422,
            "no-mesh",
        ),
        "draco": (draco, 422, "unsupported-feature"),
        "too-many-triangles": (sphere_glb(6), 413, "too-large"),
    }


# -- HTTP helpers --------------------------------------------------------------------------


def submit(
    client: httpx.Client,
    mesh: bytes,
    options: dict[str, Any] | None = None,
    *,
    wait: float | None = None,
    multipart: bool = False,
    filename: str = "mesh.glb",
) -> httpx.Response:
    import json

    headers = {"Prefer": f"wait={wait:g}"} if wait is not None else {}
    if multipart:
        return client.post(
            "/v1/fractures",
            files={"mesh": (filename, mesh, GLB)},
            data={"options": json.dumps(options or {})},
            headers=headers,
        )
    return client.post(
        "/v1/fractures",
        content=mesh,
        params={"options": json.dumps(options or {})},
        headers={"Content-Type": GLB, **headers},
    )


def wait_job(
    client: httpx.Client,
    job_id: str,
    timeout: float = 60.0,
    until: tuple[str, ...] = ("succeeded", "failed", "cancelled"),
) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    while True:
        job: dict[str, Any] = client.get(f"/v1/fractures/{job_id}").json()
        if job["status"] in until:
            return job
        if time.monotonic() > deadline:
            raise AssertionError(f"job {job_id} still {job['status']} after {timeout} s")
        time.sleep(0.05)


def metric(client: httpx.Client, name: str, **labels: str) -> float:
    """The value of one Prometheus sample (0 when absent)."""
    from prometheus_client.parser import text_string_to_metric_families

    total = 0.0
    for family in text_string_to_metric_families(client.get("/metrics").text):
        for sample in family.samples:
            if sample.name == name and all(sample.labels.get(k) == v for k, v in labels.items()):
                total += sample.value
    return total


def assert_problem(response: httpx.Response, status: int, code: str) -> dict[str, Any]:
    assert response.status_code == status, (response.status_code, response.text[:500])
    assert response.headers["content-type"].startswith("application/problem+json")
    body: dict[str, Any] = response.json()
    assert body["type"] == f"/problems/{code}", body
    assert body["code"] == code and body["status"] == status and body["title"] and body["detail"]
    return body

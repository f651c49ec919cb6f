"""Service tests: a real ``fracture serve`` in a subprocess on 127.0.0.1, real HTTP with httpx.

``server`` is one shared server for the session (2 workers, small limits); ``make_server``
starts extra ones with their own settings (fault injection, API keys, restarts). The helpers
live in ``service_util`` (a uniquely named module: every test folder has a ``conftest``, so
``from conftest import ...`` would pick whichever was imported last).
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import httpx
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from service_util import SHARED_ENV, Server  # noqa: E402


@pytest.fixture(scope="session")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    root = tmp_path_factory.mktemp("shared-server")
    srv = Server(root / "data", dict(SHARED_ENV), root / "server.log").start()
    yield srv
    srv.stop()


@pytest.fixture
def client(server: Server) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=server.url, timeout=60) as c:
        yield c


@pytest.fixture
def make_server(tmp_path: Path) -> Iterator[Callable[..., Server]]:
    started: list[Server] = []

    def make(data_dir: Path | None = None, **env: str) -> Server:
        name = f"server{len(started)}"
        srv = Server(data_dir or tmp_path / f"{name}-data", {**SHARED_ENV, **env}, tmp_path / f"{name}.log")
        started.append(srv)
        return srv.start()

    yield make
    for srv in started:
        srv.stop(timeout=30)

"""FRACTURE_WORKER_MAX_MEMORY_MB in a Celery pool process, without a cluster.

A real out-of-memory job needs a topology of its own and minutes; the embedded pool's test
(tests/service/test_faults.py) covers the MemoryError -> ``out-of-memory`` path that both share
(``service.jobs.worker.run_task``). Here: Celery's ``worker_process_init`` signal, which each
prefork pool process receives, caps that process's address space. It runs in a subprocess, as
RLIMIT_AS is for the whole process.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

SCRIPT = """
import json, resource, types
from celery import signals
from service.config import load_settings
from service.jobs import worker as embedded
from service.scaleout import worker

# no Redis or store here: the runtime is only asked for its settings
worker.runtime = lambda: types.SimpleNamespace(settings=load_settings())
signals.worker_process_init.send(sender=None)
soft, hard = resource.getrlimit(resource.RLIMIT_AS)
over = "not tried"
if embedded._memory_limit_mb:  # never touch 3 GiB for real
    try:
        bytearray(3 << 30)  # over the limit this test sets
        over = "allocated"
    except MemoryError:
        over = "MemoryError"
print(json.dumps({"soft": soft, "hard": hard, "infinity": resource.RLIM_INFINITY,
                  "module_limit": embedded._memory_limit_mb, "over": over}))
"""


def _run(tmp_path: Path, limit_mb: int) -> dict[str, int | str]:
    env = {
        **os.environ,
        "FRACTURE_BROKER_URL": "redis://127.0.0.1:1/0",  # never connected to
        "FRACTURE_STORE_URL": "s3://bucket/test",
        "FRACTURE_DATA_DIR": str(tmp_path),
        "FRACTURE_WORKER_MAX_MEMORY_MB": str(limit_mb),
    }
    out = subprocess.run([sys.executable, "-c", SCRIPT], cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_AS as on Linux")
def test_pool_process_applies_worker_max_memory(tmp_path: Path) -> None:
    got = _run(tmp_path, 2048)
    assert got["soft"] == 2048 << 20 and got["module_limit"] == 2048
    assert got["over"] == "MemoryError"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_AS as on Linux")
def test_pool_process_without_a_limit_stays_unlimited(tmp_path: Path) -> None:
    got = _run(tmp_path, 0)
    assert got["module_limit"] == 0 and got["over"] == "not tried"
    assert (got["soft"], got["hard"]) == resource.getrlimit(resource.RLIMIT_AS)  # as inherited

"""A Celery worker process loads the engine and the job layer, never the web stack.

The job layer raises its own errors (``service.jobs.errors``) and only ``service.problems``
(which imports FastAPI) turns them into HTTP answers, so importing the worker module must not
bring FastAPI or Starlette along. Checked in a fresh interpreter: this one has them loaded.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

PROBE = """
import json, sys
import {module}
web = sorted(m for m in sys.modules if m.split(".")[0] in ("fastapi", "starlette", "uvicorn"))
print(json.dumps({{"web": web, "engine": "fracture" in sys.modules}}))
"""


@pytest.mark.parametrize("module", ["service.scaleout.worker", "service.jobs.worker", "service.jobs.pool"])
def test_worker_modules_do_not_import_the_web_stack(module: str, tmp_path: Path) -> None:
    env = {
        **os.environ,
        "FRACTURE_BROKER_URL": "redis://127.0.0.1:1/0",  # never connected to at import
        "FRACTURE_STORE_URL": "s3://bucket/test",
        "FRACTURE_DATA_DIR": str(tmp_path),
    }
    out = subprocess.run(
        [sys.executable, "-c", PROBE.format(module=module)],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    loaded = json.loads(out.stdout.strip().splitlines()[-1])
    assert loaded["engine"], "the probe did not import what a worker imports"
    assert loaded["web"] == [], f"{module} pulls in the web stack: {loaded['web']}"

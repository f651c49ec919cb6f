"""The embedded backend logs a job's states in order, however fast the pool picks it up."""

from __future__ import annotations

import hashlib
import logging
from pathlib import Path

import pytest

from service.config import load_settings
from service.jobs.backend import Upload
from service.jobs.local import LocalBackend
from service.jobs.pool import Task
from service.metrics import Metrics


def test_job_queued_is_logged_before_the_pool_can_start_it(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    backend = LocalBackend(load_settings(data_dir=tmp_path / "data"), Metrics())  # not started: no workers

    # the pool's dispatcher at its fastest: it starts the job the moment it is handed over
    def submit_and_start(task: Task) -> None:
        backend.on_started(task.job_id)

    backend.pool.submit = submit_and_start  # type: ignore[method-assign]
    data = b"not a mesh; never read"
    upload = backend.blobs.new_temp()
    upload.write(data)
    upload.close()
    sha = hashlib.sha256(data).hexdigest()
    job_id = "b" * 64
    with caplog.at_level(logging.INFO, logger="fracture.jobs"):
        backend.submit(Upload(Path(upload.name), sha, len(data), "glb"), job_id, {"pieces": 2})
    states = [r.getMessage() for r in caplog.records if r.getMessage().startswith("job ")]
    assert states == ["job queued", "job running"]
    backend.store.close()

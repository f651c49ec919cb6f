"""Fault injection: a killed worker, a job over its time limit, a server killed and restarted."""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Callable

from service_util import Server, box_glb, metric, sphere_glb, submit, wait_job

HEAVY = {"pieces": 150}  # a few seconds on sphere_glb(5)


def test_a_worker_killed_mid_job_fails_only_that_job(make_server: Callable[..., Server]) -> None:
    srv = make_server(FRACTURE_WORKERS="1")
    c = srv.client()
    job_id = submit(c, sphere_glb(5), {**HEAVY, "seed": 1}).json()["id"]
    wait_job(c, job_id, until=("running",))
    (pid,) = srv.worker_pids()
    time.sleep(0.3)
    os.kill(pid, signal.SIGKILL)
    failed = wait_job(c, job_id)
    assert failed["status"] == "failed" and failed["error"]["code"] == "worker-crashed"
    assert failed["error"]["signal"] == signal.SIGKILL
    nxt = submit(c, box_glb(), {"pieces": 3}, wait=60).json()
    assert nxt["status"] == "succeeded"
    assert srv.healthy()
    assert metric(c, "fracture_worker_restarts_total", reason="worker-crashed") == 1
    (new_pid,) = srv.worker_pids()
    assert new_pid != pid
    # a crashed job is not a property of its input: submitting it again runs it again
    again = submit(c, sphere_glb(5), {**HEAVY, "seed": 1})
    assert again.status_code == 202 and again.json()["id"] == job_id
    c.delete(f"/v1/fractures/{job_id}")


def test_a_job_over_its_time_limit_fails_with_timeout(make_server: Callable[..., Server]) -> None:
    srv = make_server(FRACTURE_WORKERS="1", FRACTURE_JOB_TIMEOUT_S="0.5")
    c = srv.client()
    r = submit(c, sphere_glb(5), {**HEAVY, "seed": 2}, wait=30)
    job = r.json()
    assert r.status_code == 200 and job["status"] == "failed"
    assert job["error"]["code"] == "job-timeout" and job["error"]["timeout_s"] == 0.5
    assert submit(c, box_glb(), {"pieces": 2}, wait=30).json()["status"] == "succeeded"
    assert metric(c, "fracture_worker_restarts_total", reason="job-timeout") == 1


def test_queued_jobs_finish_after_the_server_is_killed_and_restarted(
    make_server: Callable[..., Server],
) -> None:
    srv = make_server(FRACTURE_WORKERS="1")
    c = srv.client()
    heavy = submit(c, sphere_glb(5), {**HEAVY, "seed": 3}).json()["id"]
    queued = [submit(c, box_glb(), {"pieces": 3, "seed": s}).json()["id"] for s in range(3)]
    wait_job(c, heavy, until=("running",))
    workers = srv.worker_pids()
    srv.stop(signal.SIGKILL)
    time.sleep(0.5)
    assert not any(os.path.exists(f"/proc/{pid}") and _alive(pid) for pid in workers), "orphaned workers"
    again = make_server(srv.data_dir, FRACTURE_WORKERS="1")
    c2 = again.client()
    for job_id in [heavy, *queued]:
        assert wait_job(c2, job_id, timeout=120)["status"] == "succeeded", job_id
    assert c2.get(f"/v1/fractures/{queued[0]}/result").status_code == 200


def test_sigterm_lets_the_running_job_finish(make_server: Callable[..., Server]) -> None:
    srv = make_server(FRACTURE_WORKERS="1", FRACTURE_SHUTDOWN_GRACE_S="60")
    c = srv.client()
    running = submit(c, sphere_glb(5), {**HEAVY, "seed": 4}).json()["id"]
    queued = submit(c, box_glb(), {"pieces": 3, "seed": 99}).json()["id"]
    wait_job(c, running, until=("running",))
    # uvicorn re-raises the signal once shut down gracefully
    assert srv.stop(signal.SIGTERM, timeout=90) in (0, -signal.SIGTERM)
    assert '"msg":"backend stopping","running":1' in srv.log()
    again = make_server(srv.data_dir, FRACTURE_WORKERS="1")
    c2 = again.client()
    finished = c2.get(f"/v1/fractures/{running}").json()
    assert finished["status"] == "succeeded" and finished["result"]["pieces"] == HEAVY["pieces"]
    assert wait_job(c2, queued)["status"] == "succeeded"


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False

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


def test_a_closed_stdout_ends_quietly(service: Any, box_file: Path) -> None:
    """``fracture-client status ID --json | head``: stdout is a real pipe whose reader went away
    before the output came; no BrokenPipeError traceback, the status of a process ended by SIGPIPE."""
    job_id = run(service, "submit", str(box_file), "--pieces", "4", "--seed", "23", "--wait").stdout.split()[0]
    env = {k: v for k, v in os.environ.items() if not k.startswith("FRACTURE_")}
    env["FRACTURE_URL"] = service.url
    for args in (["status", job_id, "--json"], ["manifest", job_id], ["patterns"], ["--help"]):
        read_end, write_end = os.pipe()
        os.close(read_end)
        try:
            proc = subprocess.run([*_cli(), *args], stdout=write_end, stderr=subprocess.PIPE, text=True, env=env,
                                  timeout=120)  # fmt: skip
        finally:
            os.close(write_end)
        # argparse itself swallows the error of writing --help, and ends with 0
        assert proc.stderr == "" and proc.returncode in ((0, 141) if args == ["--help"] else (141,)), (args, proc)


def test_round_2_option_flags_reach_the_job(service: Any, box_file: Path) -> None:
    proc = run(service, "--json", "submit", str(box_file), "--pieces", "3", "--seed", "24", "--density", "500",
               "--collision-mode", "none", "--no-output-preview", "--noise-amplitude", "0.02")  # fmt: skip
    options = json.loads(proc.stdout)["options"]
    assert options["density"] == 500 and options["collision"]["mode"] == "none"
    assert options["output"]["preview"] is False and options["noise"]["amplitude"] == 0.02
    assert options["min_piece_volume"] == 1e-6  # not given: the service's default


def test_patterns_lists_the_built_in_ones(service: Any) -> None:
    listed = json.loads(run(service, "patterns", "--json").stdout)
    names = {p["name"] for p in listed}
    assert {"shatter", "splinter"} <= names and all(p["sites"] > 0 for p in listed)
    plain = run(service, "patterns").stdout
    assert "shatter" in plain and "sites" in plain


def test_save_a_pattern_and_use_it_by_name(service: Any, box_file: Path, tmp_path: Path) -> None:
    pattern = tmp_path / "quarters.json"
    # the octants, a little off their exact grid (a symmetric grid of sites is another test's matter)
    octants = [(x, y, z) for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)]
    sites = [[x + 0.01 * i, y - 0.013 * i, z + 0.007 * i] for i, (x, y, z) in enumerate(octants)]
    pattern.write_text(json.dumps({"sites": sites, "description": "eight octants"}))
    saved = run(service, "save-pattern", str(pattern), "--name", "octants", "--json", ok=False)
    if saved.returncode != 0 and ("405" in saved.stderr or "404" in saved.stderr):
        pytest.skip("the service has no POST /v1/patterns yet")
    assert saved.returncode == 0, saved.stderr
    stored = json.loads(saved.stdout)
    assert len(stored["id"]) == 64 and stored["name"] == "octants" and len(stored["sites"]) == 8
    again = run(service, "save-pattern", "--sites", json.dumps(sites), "--name", "octants").stdout
    assert again.split()[0] == stored["id"]  # the same content is the same pattern
    assert json.loads(run(service, "pattern", stored["id"]).stdout)["sites"] == stored["sites"]
    assert any(p.get("id") == stored["id"] for p in json.loads(run(service, "patterns", "--json").stdout))
    job = json.loads(run(service, "--json", "submit", str(box_file), "--pattern", "octants", "--pattern-scale",
                         "0.5", "--wait").stdout)  # fmt: skip
    assert job["status"] == "succeeded" and job["options"]["sites"]["name"] == stored["id"]
    assert job["result"]["pieces"] == 8
    # --pattern-file saves and uses in one go: the same content, the same id, the same job
    again = json.loads(run(service, "--json", "submit", str(box_file), "--pattern-file", f"@{pattern}",
                           "--pattern-scale", "0.5", "--wait").stdout)  # fmt: skip
    assert again["id"] == job["id"]

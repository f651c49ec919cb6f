"""A new user's install: the wheel built from a fresh clone, installed where no node exists,
serves a page whose 3D view works (issue 10). One slow test: clone, build, install, serve, fracture.

The wheel is installed with ``--no-deps`` into a new virtual environment; its dependencies
(numpy, manifold3d, FastAPI, …) come from the suite's own environment through a ``.pth`` line
added after the install, so the test needs no package index. Nothing of the checkout is
importable there: ``service`` and ``fracture`` are the wheel's, and the clone is deleted before
the service starts.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import sysconfig
import tarfile
import time
import zipfile
from pathlib import Path
from typing import Any

import httpx
import pytest
from service_util import free_port
from test_vendor import sri
from web_util import canvas_stats, sphere_glb

pytestmark = [pytest.mark.browser, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
VENDOR = "service/web/vendor"
JOB_TIMEOUT_MS = 240_000


def run(*args: str | Path, cwd: Path | None = None, env: dict[str, str] | None = None) -> str:
    out = subprocess.run([str(a) for a in args], cwd=cwd, env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, f"{args} failed:\n{out.stdout[-3000:]}\n{out.stderr[-3000:]}"
    return out.stdout


def expect(*args: Any, **kwargs: Any) -> Any:
    from playwright.sync_api import expect as _expect

    return _expect(*args, **kwargs)


def build(clone: Path, dist: Path) -> tuple[Path, Path]:
    """(sdist, wheel) of the clone, built without build isolation (no index needed)."""
    dist.mkdir()
    sdist = run(
        sys.executable,
        "-c",
        "import sys; from setuptools import build_meta as b; print(b.build_sdist(sys.argv[1]))",
        dist,
        cwd=clone,
    )
    run(
        sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "--no-index", "-w", dist, clone
    )
    (wheel,) = dist.glob("*.whl")
    return dist / sdist.strip().splitlines()[-1], wheel


def check_archives(sdist: Path, wheel: Path, manifest: dict[str, Any]) -> None:
    """Both hold the page's third-party modules with their licences; the wheel no npm tooling."""
    with zipfile.ZipFile(wheel) as zf:
        names = set(zf.namelist())
        for dest, entry in manifest["files"].items():
            assert sri(zf.read(f"{VENDOR}/{dest}")) == entry["sha512"], f"the wheel's {dest}"
        licences = {n.rsplit("/", 1)[-1] for n in names if ".dist-info/licenses/" in n}
    assert {"THREE-LICENSE", "FFLATE-LICENSE"} <= licences, licences
    assert not [n for n in names if "node_modules" in n or n.endswith(("package.json", "install.sh"))]
    with tarfile.open(sdist) as tar:
        top = tar.getnames()[0].split("/")[0]
        in_sdist = {n.removeprefix(f"{top}/") for n in tar.getnames()}
    expected = {f"{VENDOR}/{d}" for d in manifest["files"]} | {f"{VENDOR}/MANIFEST.json"}
    assert expected <= in_sdist, expected - in_sdist
    # what refreshes and checks the copies travels in the sdist
    assert {"service/web/package-lock.json", "service/web/install.sh"} <= in_sdist


def make_env(tmp: Path, wheel: Path) -> tuple[Path, dict[str, str]]:
    """A new virtual environment holding the wheel; PATH is its bin/ alone (no node)."""
    venv = tmp / "venv"
    run(sys.executable, "-m", "venv", "--without-pip", venv)
    python = venv / "bin" / "python"
    run(sys.executable, "-m", "pip", "--python", python, "install", "-q", "--no-deps", "--no-index", wheel)
    # after the install, so that pip sees a clean environment: the suite's packages, not its
    # editable checkout (a .pth line adds the directory without running the .pth files inside it)
    site = Path(run(python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])").strip())
    (site / "suite_dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    env = {"PATH": str(venv / "bin"), "HOME": str(tmp), "LANG": "C.UTF-8"}
    assert shutil.which("node", path=env["PATH"]) is None
    where = run(
        python, "-c", "import fracture, service; print(service.__file__); print(fracture.__file__)", cwd=tmp, env=env
    )
    for line in where.split():
        assert Path(line).is_relative_to(venv), f"imported from outside the new environment: {line}"
    return venv, env


def test_wheel_from_a_clean_clone_serves_a_working_page(make_page: Any, tmp_path: Path, artifacts: Path) -> None:
    import json

    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    clone = tmp_path / "clone"
    run("git", "clone", "--quiet", "--no-hardlinks", ROOT, clone)
    manifest = json.loads((clone / VENDOR / "MANIFEST.json").read_text())
    sdist, wheel = build(clone, tmp_path / "dist")
    check_archives(sdist, wheel, manifest)
    venv, env = make_env(tmp_path, wheel)
    shutil.rmtree(clone)

    port = free_port()
    data = tmp_path / "data"
    log = open(tmp_path / "serve.log", "wb")  # noqa: SIM115 - closed below
    proc = subprocess.Popen(
        [venv / "bin" / "fracture", "serve", "--host", "127.0.0.1", "--port", str(port)],
        cwd=tmp_path,
        env={**env, "FRACTURE_DATA_DIR": str(data), "FRACTURE_WORKERS": "1", "FRACTURE_LOG_LEVEL": "warning"},
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 90
        while True:
            assert proc.poll() is None, (tmp_path / "serve.log").read_text()[-3000:]
            try:
                if httpx.get(f"{url}/healthz", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert time.monotonic() < deadline, "fracture serve did not start"
            time.sleep(0.3)
        vendored = httpx.get(f"{url}/static/vendor/three.module.js")
        assert vendored.status_code == 200 and sri(vendored.content) == manifest["files"]["three.module.js"]["sha512"]

        page = make_page()
        page.goto(url + "/")
        expect(page.locator("body")).to_have_attribute("data-three", "loaded")
        expect(page.locator("#boot-error")).to_be_hidden()
        page.set_input_files("#file", str(sphere_glb(tmp_path / "sphere.glb", 2)))
        expect(page.locator("body")).to_have_attribute("data-preview", "shown")
        expect(page.locator("#info-triangles")).to_have_text("320")
        page.get_by_label("Pieces", exact=True).fill("4")
        page.get_by_role("button", name="Fracture").click()
        expect(page.locator("body")).to_have_attribute("data-state", "succeeded", timeout=JOB_TIMEOUT_MS)
        expect(page.locator("body")).to_have_attribute("data-scene", "shown")
        expect(page.locator("#pieces-table tbody tr")).to_have_count(4)
        page.wait_for_timeout(300)
        page.screenshot(path=str(artifacts / "wheel-install-result.png"))
        coverage, _ = canvas_stats(page.locator("#view").screenshot())
        assert 0.02 < coverage < 0.98, f"the 3D view is blank ({coverage:.1%} drawn)"
    finally:
        proc.terminate()
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
        log.close()

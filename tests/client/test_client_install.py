"""``pip install ./client`` into a fresh virtual environment pulls in no geometry packages."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
GEOMETRY = {"numpy", "scipy", "trimesh", "manifold3d", "fast-simplification", "pillow", "fracture-service"}


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_client_installs_alone_without_geometry_packages(tmp_path: Path) -> None:
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    subprocess.run(
        [str(py), "-m", "pip", "install", "--quiet", str(REPO / "client")],
        check=True,
        timeout=480,
        cwd=tmp_path,
        capture_output=True,
    )
    listed = subprocess.run(
        [str(py), "-m", "pip", "list", "--format", "json"], check=True, capture_output=True, text=True, cwd=tmp_path
    )
    names = {p["name"].lower().replace("_", "-") for p in json.loads(listed.stdout)}
    assert "fracture-client" in names and "httpx" in names
    assert not names & GEOMETRY, f"geometry packages installed: {sorted(names & GEOMETRY)}"
    # importing the SDK (and its CLI) loads neither the engine nor numpy
    code = (
        "import sys, fracture_client, fracture_client.cli; "
        "bad = [m for m in ('numpy', 'trimesh', 'fracture', 'service', 'manifold3d') if m in sys.modules]; "
        "assert not bad, bad; import importlib.resources as r; "
        "assert r.files('fracture_client').joinpath('py.typed').is_file(); print(fracture_client.__version__)"
    )
    out = subprocess.run([str(py), "-c", code], check=True, capture_output=True, text=True, cwd=tmp_path)
    assert out.stdout.strip()
    cli = subprocess.run(
        [str(venv / "bin" / "fracture-client"), "--version"], check=True, capture_output=True, text=True
    )
    assert "fracture-client" in cli.stdout
    # without the [trimesh] extra, pieces_as_trimesh says what to install
    code = (
        "import io, json, zipfile; from fracture_client import FractureResult, MissingDependencyError\n"
        "buf = io.BytesIO(); z = zipfile.ZipFile(buf, 'w'); z.writestr('manifest.json', json.dumps({'pieces': []}))\n"
        "z.close()\n"
        "try:\n    FractureResult(buf).pieces_as_trimesh()\nexcept MissingDependencyError as e:\n    print(e)\n"
    )
    out = subprocess.run([str(py), "-c", code], check=True, capture_output=True, text=True, cwd=tmp_path)
    assert "fracture-client[trimesh]" in out.stdout

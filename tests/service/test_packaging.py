"""What a non-editable install ships of ``service/web``: the page and its vendored modules, no tooling."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

from service_util import REPO


def test_package_data_ships_the_page_and_vendor_but_not_node_modules(tmp_path: Path) -> None:
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / name, src / name)
    for package in ("fracture", "service"):
        shutil.copytree(REPO / package, src / package, ignore=shutil.ignore_patterns("__pycache__"))
    web = src / "service" / "web"
    # what `make web-vendor` leaves behind, whether or not it ran in this checkout
    (web / "node_modules" / "three" / "build").mkdir(parents=True, exist_ok=True)
    (web / "node_modules" / "three" / "build" / "three.module.js").write_text("// npm's copy\n")
    (web / "vendor" / "addons" / "controls").mkdir(parents=True, exist_ok=True)
    (web / "vendor" / "three.module.js").write_text("// vendored\n")
    (web / "vendor" / "addons" / "controls" / "OrbitControls.js").write_text("// vendored\n")
    for name in ("package.json", "install.sh"):
        (web / name).touch()
    # build_py is the step of building a wheel that collects packages and package data
    lib = tmp_path / "lib"
    subprocess.run(
        [sys.executable, "-c", "import setuptools; setuptools.setup()", "-q", "build_py", "--build-lib", str(lib)],
        cwd=src,
        check=True,
        capture_output=True,
    )
    shipped = {p.relative_to(lib / "service" / "web").as_posix() for p in (lib / "service" / "web").rglob("*")}
    assert {"index.html", "app.js", "style.css", "vendor/three.module.js"} <= shipped
    assert "vendor/addons/controls/OrbitControls.js" in shipped
    assert not [p for p in shipped if p.startswith("node_modules")]
    assert not {"package.json", "package-lock.json", "install.sh", ".gitignore"} & shipped

"""The README's build-script example runs as written against the real service."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import zipfile
from pathlib import Path
from typing import Any

import pytest

pytestmark = pytest.mark.timeout(300)

README = Path(__file__).resolve().parents[2] / "README.md"


def readme_block(heading: str) -> str:
    """The first ```python block after ``heading`` in README.md."""
    text = README.read_text()
    start = text.index(heading)
    match = re.search(r"```python\n(.*?)```", text[start:], flags=re.DOTALL)
    assert match, f"no python block under {heading!r}"
    return match.group(1)


def test_the_build_script_example_runs(service: Any, tmp_path: Path) -> None:
    trimesh = pytest.importorskip("trimesh")
    script = tmp_path / "build_destructibles.py"
    script.write_text(readme_block("### A build script"))
    props = tmp_path / "assets" / "props"
    props.mkdir(parents=True)
    names = re.findall(r'"(\w+\.glb)": dict\(', script.read_text())
    assert len(names) >= 2, "the example's RECIPES changed shape"
    for name in names:  # closed boxes tall enough for the wall's impact point at y = 1.2
        trimesh.creation.box(extents=(1.0, 2.6, 0.4)).export(props / name)
    env = {k: v for k, v in os.environ.items() if not k.startswith("FRACTURE_")}
    env["FRACTURE_URL"] = service.url

    def build() -> subprocess.CompletedProcess[str]:
        proc = subprocess.run([sys.executable, str(script)], cwd=tmp_path, env=env, capture_output=True,
                              text=True, timeout=240)  # fmt: skip
        assert proc.returncode == 0, f"stdout:\n{proc.stdout}\nstderr:\n{proc.stderr}"
        return proc

    first = build()
    out = tmp_path / "build" / "destructibles"
    for name in names:
        stem = Path(name).stem
        assert "manifest.json" in zipfile.ZipFile(out / f"{stem}.zip").namelist()
        assert (out / stem / "manifest.json").is_file() and list((out / stem / "pieces").glob("*.glb"))
    assert "piece 0: mass=" in first.stdout and "(cached)" not in first.stderr
    # a rebuild with the same inputs is served from the cache
    assert build().stderr.count("(cached)") == len(names)

"""Output: byte-identical zips across processes, the Khronos glTF Validator on every GLB
produced, zip layout and texture sharing, and the CLI."""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from engine_util import REPO, VALIDATOR, VALIDATOR_MODULES, generated, khronos, make_glb, read_glb, unzip_result

import fracture
from fracture.errors import FractureError

SCRIPT = (
    "import hashlib, json, sys; import fracture; "
    "src = sys.argv[1]; opts = json.loads(sys.argv[2]); "
    "r = fracture.fracture(src, opts); print(hashlib.sha256(r.zip_bytes()).hexdigest())"
)


def _env(hashseed: str) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env["PYTHONHASHSEED"] = hashseed  # set iteration order must not leak into the bytes
    return env


def _digest_in_subprocess(path: Path, options: dict, hashseed: str) -> str:
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(path), json.dumps(options)],
        cwd=REPO,
        env=_env(hashseed),
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    return out.stdout.strip()


def _source(name: str, tmp_path: Path) -> Path:
    if name in ("cube", "sphere", "tree"):
        path = tmp_path / f"{name}.glb"
        path.write_bytes(generated(name).glb)
        return path
    return khronos(name)


@pytest.mark.timeout(300)
@pytest.mark.parametrize(
    "name, options",
    [
        ("sphere", {"pieces": 8, "seed": 3}),
        ("tree", {"pieces": 6, "seed": 1, "sites": {"mode": "impact", "point": [0, 0, 0.5], "radius": 0.4}}),
        ("BoxTextured", {"pieces": 5, "seed": 2}),
        ("Duck", {"pieces": 6, "seed": 4, "interior": {"uv_scale": 2.0}}),
    ],
)
def test_same_bytes_across_processes(name: str, options: dict, tmp_path: Path) -> None:
    path = _source(name, tmp_path)
    a = _digest_in_subprocess(path, options, "1")
    b = _digest_in_subprocess(path, options, "2")
    assert len(a) == 64 and a == b
    # and the same again in this process
    assert hashlib.sha256(fracture.fracture(path, options).zip_bytes()).hexdigest() == a


def test_zip_is_deterministic_and_well_formed() -> None:
    result = fracture.fracture(generated("cube").glb, {"pieces": 4, "seed": 1})
    data = result.zip_bytes()
    assert data == result.zip_bytes()
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        names = zf.namelist()
        assert names == sorted(names)
        assert zf.testzip() is None
        for info in zf.infolist():
            assert info.date_time == (1980, 1, 1, 0, 0, 0)
    assert {"manifest.json", "scene.glb", "preview.png"} <= set(names)
    assert sum(n.startswith("pieces/piece_") for n in names) == result.manifest["totals"]["pieces"]


def test_job_leaves_the_garbage_collector_as_it_found_it() -> None:
    """A job pauses the cyclic collector (pipeline._collector_paused) and gives it back as it
    was, on success and on failure alike."""
    import gc

    glb = generated("cube").glb
    assert gc.isenabled()
    during: list[bool] = []
    fracture.fracture(
        glb,
        {"pieces": 3, "seed": 1, "output": {"scene": False, "preview": False}},
        progress=lambda stage, fraction: during.append(gc.isenabled()),
    )
    assert during and not any(during)  # paused while the stages ran
    assert gc.isenabled()
    with pytest.raises(FractureError):
        fracture.fracture(b"not a mesh", {"pieces": 3})
    assert gc.isenabled()
    gc.disable()
    try:
        fracture.fracture(glb, {"pieces": 3, "seed": 1, "output": {"scene": False, "preview": False}})
        assert not gc.isenabled()
    finally:
        gc.enable()


def test_zip_writer_writes_zipfiles_bytes() -> None:
    """The zip written record by record is the one zipfile writes (stored and deflated entries,
    an empty one, a non-ASCII name), and reads back with every entry intact."""
    from fracture.export import _zip_by_zipfile, zip_files

    rng = np.random.default_rng(5)
    files = {
        "manifest.json": json.dumps({"pieces": list(range(400))}).encode(),
        "pieces/piece_0000.glb": rng.bytes(70_001),
        "pieces/texture_0000.png": rng.bytes(13),
        "pieces/t\u00e9xture.jpg": b"",
        "notes.txt": b"",
        "scene.glb": rng.bytes(4),
    }
    data = zip_files(files)
    assert data == _zip_by_zipfile(files)
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        assert zf.testzip() is None
        assert {n: zf.read(n) for n in zf.namelist()} == files
        assert zf.getinfo("manifest.json").compress_type == zipfile.ZIP_DEFLATED
        assert zf.getinfo("pieces/piece_0000.glb").compress_type == zipfile.ZIP_STORED


def test_textures_stored_once(tmp_path: Path) -> None:
    result = fracture.fracture(khronos("BoxTextured"), {"pieces": 6, "seed": 1})
    unz = unzip_result(result.zip_bytes())
    textures = [n for n in unz.files if n.startswith("pieces/texture_")]
    assert len(textures) == 1
    for p in unz.manifest["pieces"]:
        doc = read_glb(unz.files[p["file"]]).doc
        assert all("uri" in img and "bufferView" not in img for img in doc.get("images", []))
        assert [img["uri"] for img in doc["images"]] == [textures[0].split("/")[-1]]
    # the scene embeds it once
    scene = read_glb(unz.files["scene.glb"]).doc
    assert len(scene["images"]) == 1 and "bufferView" in scene["images"][0]
    assert len(unz.files["scene.glb"]) < sum(len(unz.files[t]) for t in textures) + 200_000


def test_scene_holds_every_piece_in_place() -> None:
    result = fracture.fracture(generated("sphere").glb, {"pieces": 6, "seed": 2})
    unz = unzip_result(result.zip_bytes())
    scene = read_glb(unz.files["scene.glb"])
    # the scene's roots (collision-shape nodes have meshes too, but are in no scene)
    nodes = [scene.doc["nodes"][i] for i in scene.doc["scenes"][0]["nodes"] if "mesh" in scene.doc["nodes"][i]]
    assert len(nodes) == len(unz.pieces)
    scene_pos = np.vstack([p.positions for p in scene.prims])
    piece_pos = np.vstack([p.positions for piece in unz.pieces for p in piece.prims])
    assert scene_pos.shape == piece_pos.shape
    assert np.allclose(np.sort(scene_pos, axis=0), np.sort(piece_pos, axis=0), atol=1e-5)


# --------------------------------------------------------------------------------------
# Khronos glTF Validator
# --------------------------------------------------------------------------------------


def _validate(folder: Path) -> list[dict]:
    if shutil.which("node") is None or not VALIDATOR_MODULES.is_dir():
        pytest.skip("node or tests/tools/node_modules/gltf-validator missing (make node-tools)")
    files = sorted(str(p) for p in folder.rglob("*.glb"))
    assert files
    proc = subprocess.run(["node", str(VALIDATOR), *files], capture_output=True, text=True, timeout=300)
    reports = [json.loads(line) for line in proc.stdout.splitlines() if line.strip()]
    assert len(reports) == len(files), proc.stderr
    return reports


def _extract(data: bytes, folder: Path) -> Path:
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        zf.extractall(folder)
    return folder


@pytest.mark.timeout(300)
@pytest.mark.parametrize(
    "name, options",
    [
        ("cube", {"pieces": 6, "seed": 1}),
        ("sphere", {"pieces": 6, "seed": 1, "gap": 0.02}),
        ("Duck", {"pieces": 6, "seed": 1}),
        ("BoxTextured", {"pieces": 4, "seed": 1}),
        ("BoxVertexColors", {"pieces": 4, "seed": 1}),
        ("CesiumMilkTruck", {"pieces": 6, "seed": 1, "repair": True}),
        ("Fox", {"pieces": 4, "seed": 1, "simplify": {"ratio": 0.5}}),
    ],
)
def test_every_glb_passes_the_khronos_validator(name: str, options: dict, tmp_path: Path) -> None:
    source = generated(name).glb if name in ("cube", "sphere") else khronos(name)
    result = fracture.fracture(source, options)
    folder = _extract(result.zip_bytes(), tmp_path / "out")
    reports = _validate(folder)
    bad = [r for r in reports if r["errors"]]
    assert not bad, json.dumps(bad[:3], indent=1)
    assert any(r["file"].endswith("scene.glb") for r in reports)


def test_validator_sees_errors(tmp_path: Path) -> None:
    """The validator wrapper really reports errors (so a pass above means something)."""
    m = generated("cube")
    bad = make_glb(m.positions, m.faces, doc_patch={"asset": {}})  # asset.version is required
    (tmp_path / "bad.glb").write_bytes(bad)
    (reports,) = _validate(tmp_path)
    assert reports["errors"] > 0


# --------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "fracture.cli", *args],
        cwd=cwd,
        env=_env("0"),
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_cli_run(tmp_path: Path) -> None:
    src = tmp_path / "sphere.glb"
    src.write_bytes(generated("sphere").glb)
    out = tmp_path / "out.zip"
    proc = _cli("run", str(src), "-n", "4", "--seed", "1", "-o", str(out), "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["pieces"] >= 4 and summary["output"] == str(out)
    unz = unzip_result(out.read_bytes())
    assert unz.manifest["totals"]["pieces"] == summary["pieces"]
    assert unz.manifest["options"]["seed"] == 1
    # the same bytes as the library gives
    assert out.read_bytes() == fracture.fracture(generated("sphere").glb, {"pieces": 4, "seed": 1}).zip_bytes()


def test_cli_info_open_mesh(tmp_path: Path) -> None:
    m = generated("cube")
    src = tmp_path / "open.glb"
    src.write_bytes(make_glb(m.positions, m.faces[:-2]))
    proc = _cli("info", str(src), cwd=tmp_path)
    assert proc.returncode != 0
    assert "not closed" in proc.stdout and "4 boundary edges" in proc.stdout
    proc = _cli("info", str(src), "--json", cwd=tmp_path)
    assert proc.returncode != 0
    report = json.loads(proc.stdout)
    assert report["fracturable"] is False and report["problem"]["code"] == "mesh-not-closed"


def test_cli_info_closed_mesh(tmp_path: Path) -> None:
    src = tmp_path / "cube.glb"
    src.write_bytes(generated("cube").glb)
    proc = _cli("info", str(src), cwd=tmp_path)
    assert proc.returncode == 0 and "fracturable" in proc.stdout


@pytest.mark.parametrize(
    "content, args, words",
    [
        (b"\x00\x01garbage" * 100, (), "unrecognised"),
        (None, (), "not closed"),
        (None, ("--options", '{"pieces": 1}'), "pieces"),
        (b"glTF\x02\x00\x00\x00\xff\xff\x00\x00", (), "truncated"),
    ],
    ids=["random", "open", "bad-options", "truncated"],
)
def test_cli_bad_input(content: bytes | None, args: tuple[str, ...], words: str, tmp_path: Path) -> None:
    m = generated("cube")
    src = tmp_path / "in.glb"
    src.write_bytes(content if content is not None else make_glb(m.positions, m.faces[:-2]))
    out = tmp_path / "out.zip"
    proc = _cli("run", str(src), "-n", "4", "-o", str(out), *args, cwd=tmp_path)
    assert proc.returncode != 0
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr  # one line, no traceback
    assert words in lines[0].lower()
    assert not out.exists()


def test_cli_missing_file(tmp_path: Path) -> None:
    proc = _cli("run", str(tmp_path / "nope.glb"), "-o", str(tmp_path / "o.zip"), cwd=tmp_path)
    assert proc.returncode != 0
    assert len([ln for ln in proc.stderr.splitlines() if ln.strip()]) == 1


def test_progress_stages_in_contract_order() -> None:
    """docs/contract.md: load, validate, sites, cells, cut, interior, cleanup, metadata, export."""
    seen: list[tuple[str, float]] = []
    fracture.fracture(
        generated("cube").glb,
        {"pieces": 6, "min_piece_volume": 0.01, "output": {"preview": False}},
        progress=lambda stage, f: seen.append((stage, f)),
    )
    stages = [s for s, _ in seen]
    assert set(stages) == set(fracture.STAGES)
    order = [fracture.STAGES.index(s) for s in stages]
    assert order == sorted(order), stages
    assert stages[0] == "load" and stages[-1] == "export"
    assert all(0.0 <= f <= 1.0 for _, f in seen)

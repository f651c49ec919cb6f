"""Self-contained piece GLBs: ``result.piece_glb(i, self_contained=True)`` embeds the textures a
shared-texture result keeps beside the pieces; the Khronos glTF Validator passes it alone, and its
images are the zip's texture files. ``fracture_client._glb`` is also checked on hand-made GLBs."""

from __future__ import annotations

import io
import json
import shutil
import struct
import subprocess
from pathlib import Path
from typing import Any

import pytest
from fracture_client import FractureResult
from fracture_client._glb import GLBError, embed_resources, external_uris, read_glb, write_glb

REPO = Path(__file__).resolve().parents[2]
VALIDATOR = REPO / "tests" / "tools" / "validate_gltf.mjs"
VALIDATOR_MODULES = REPO / "tests" / "tools" / "node_modules" / "gltf-validator"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def validate(files: list[Path]) -> list[dict[str, Any]]:
    """One report per file from the Khronos glTF Validator (external URIs resolve beside each)."""
    if shutil.which("node") is None or not VALIDATOR_MODULES.is_dir():
        pytest.skip("node or tests/tools/node_modules/gltf-validator missing (make node-tools)")
    proc = subprocess.run(["node", str(VALIDATOR), *map(str, files)], capture_output=True, text=True, timeout=300)
    reports = [json.loads(line) for line in proc.stdout.splitlines() if line.strip()]
    assert len(reports) == len(files), proc.stderr
    return reports


def textured_box_glb() -> bytes:
    """A closed box with UVs and a 16×16 PNG base colour texture (made with trimesh)."""
    trimesh = pytest.importorskip("trimesh")
    np = pytest.importorskip("numpy")
    image = pytest.importorskip("PIL.Image")
    box = trimesh.creation.box()
    texels = (np.random.default_rng(0).random((16, 16, 3)) * 255).astype("uint8")
    box.visual = trimesh.visual.TextureVisuals(uv=box.vertices[:, :2] + 0.5, image=image.fromarray(texels))
    return bytes(box.export(file_type="glb"))


@pytest.fixture(scope="module")
def textured_result() -> FractureResult:
    fracture = pytest.importorskip("fracture")
    zipped = fracture.fracture(textured_box_glb(), {"pieces": 3, "seed": 1, "output": {"preview": False}}).zip_bytes()
    return FractureResult(io.BytesIO(zipped))


def test_a_self_contained_piece_validates_alone_and_has_its_images(textured_result: FractureResult,
                                                                    tmp_path: Path) -> None:  # fmt: skip
    textures = [n for n in textured_result.names() if n.startswith("pieces/") and n.endswith(".png")]
    assert textures, "the shared-texture result keeps its textures beside the pieces"
    alone, plain = [], []
    for i in range(len(textured_result)):
        assert external_uris(textured_result.piece_glb(i)), "a shared-texture piece references its texture"
        data = textured_result.piece_glb(i, self_contained=True)
        assert external_uris(data) == []
        doc, binary = read_glb(data)
        assert doc["images"] and all("uri" not in img and img["mimeType"] == "image/png" for img in doc["images"])
        for img in doc["images"]:
            view = doc["bufferViews"][img["bufferView"]]
            embedded = binary[view["byteOffset"] : view["byteOffset"] + view["byteLength"]]
            assert embedded.startswith(PNG_MAGIC) and embedded in {textured_result.read(t) for t in textures}
        (tmp_path / f"alone_{i}.glb").write_bytes(data)
        (tmp_path / f"plain_{i}.glb").write_bytes(textured_result.piece_glb(i))
        alone.append(tmp_path / f"alone_{i}.glb")
        plain.append(tmp_path / f"plain_{i}.glb")
    reports = validate(alone + plain)  # no texture files in tmp_path: each GLB is on its own
    for report in reports[: len(alone)]:
        assert report["errors"] == 0 and report["warnings"] == 0, report
    # the same piece without embedding does not load alone (so the check above can fail)
    for report in reports[len(alone) :]:
        assert report["errors"] > 0 and report["messages"][0]["code"] == "IO_ERROR", report


def test_a_piece_that_references_nothing_comes_back_unchanged() -> None:
    fracture = pytest.importorskip("fracture")
    trimesh = pytest.importorskip("trimesh")
    plain = bytes(trimesh.creation.box().export(file_type="glb"))
    result = FractureResult(io.BytesIO(fracture.fracture(plain, {"pieces": 2, "seed": 1}).zip_bytes()))
    assert result.piece_glb(0, self_contained=True) == result.piece_glb(0)


def test_an_embedded_texture_result_is_already_self_contained() -> None:
    fracture = pytest.importorskip("fracture")
    options = {"pieces": 3, "seed": 1, "output": {"preview": False, "textures": "embedded"}}
    result = FractureResult(io.BytesIO(fracture.fracture(textured_box_glb(), options).zip_bytes()))
    if external_uris(result.piece_glb(0)):
        pytest.skip("the engine does not embed piece textures yet (output.textures = 'embedded', issue 11)")
    assert result.piece_glb(0, self_contained=True) == result.piece_glb(0)


# ---------------------------------------------------------------- the rewrite on hand-made GLBs


def _glb(doc: dict[str, Any], binary: bytes = b"") -> bytes:
    return write_glb(doc, binary)


def test_external_buffers_move_into_the_bin_chunk_and_views_follow() -> None:
    chunk = struct.pack("<3f", 1, 2, 3)
    outside = struct.pack("<3f", 4, 5, 6)
    doc = {
        "asset": {"version": "2.0"},
        "buffers": [{"byteLength": 12}, {"byteLength": 12, "uri": "extra%20data.bin"}],
        "bufferViews": [{"buffer": 0, "byteLength": 12}, {"buffer": 1, "byteOffset": 0, "byteLength": 12}],
        "images": [{"uri": "data:image/png;base64,AAAA"}],
    }
    out = embed_resources(_glb(doc, chunk), {"extra data.bin": outside}.__getitem__)
    new, binary = read_glb(out)
    assert len(new["buffers"]) == 1 and "uri" not in new["buffers"][0]
    first, second = new["bufferViews"]
    assert new["buffers"][0]["byteLength"] == second["byteOffset"] + 12 <= len(binary)
    assert first["buffer"] == second["buffer"] == 0
    assert binary[: first["byteLength"]] == chunk
    assert binary[second["byteOffset"] : second["byteOffset"] + 12] == outside and second["byteOffset"] % 4 == 0
    assert new["images"] == doc["images"]  # a data: URI is already inside
    assert len(out) % 4 == 0 and struct.unpack_from("<I", out, 8)[0] == len(out)


def test_a_glb_without_a_bin_chunk_gets_one_for_its_image() -> None:
    jpeg = b"\xff\xd8\xff\xe0" + b"\0" * 13
    doc = {"asset": {"version": "2.0"}, "images": [{"uri": "t.jpg"}], "textures": [{"source": 0}]}
    new, binary = read_glb(embed_resources(_glb(doc), {"t.jpg": jpeg}.__getitem__))
    assert new["buffers"] == [{"byteLength": 17}]
    view = new["bufferViews"][new["images"][0]["bufferView"]]
    assert view == {"buffer": 0, "byteOffset": 0, "byteLength": 17}
    assert new["images"][0]["mimeType"] == "image/jpeg" and binary[:17] == jpeg


def test_what_cannot_be_rewritten_is_a_glb_error() -> None:
    with pytest.raises(GLBError, match="magic"):
        embed_resources(b"not a glb at all....", lambda uri: b"")
    whole = _glb({"asset": {"version": "2.0"}, "images": [{"uri": "x.bin"}]})
    with pytest.raises(GLBError, match="truncated"):
        embed_resources(whole[:-4], lambda uri: b"")  # the header's length runs past the end
    with pytest.raises(GLBError, match="image type"):
        embed_resources(whole, lambda uri: b"plain bytes")
    missing = FractureResult(_zip_with({"pieces/piece_0000.glb": _glb({"asset": {"version": "2.0"},
                                                                       "images": [{"uri": "gone.png"}]})}))  # fmt: skip
    from fracture_client import APIResponseValidationError

    with pytest.raises(APIResponseValidationError, match="gone.png"):
        missing.piece_glb(0, self_contained=True)
    outside = FractureResult(_zip_with({"pieces/piece_0000.glb": _glb({"asset": {"version": "2.0"},
                                                                       "images": [{"uri": "../x.png"}]})}))  # fmt: skip
    with pytest.raises(APIResponseValidationError, match="outside"):
        outside.piece_glb(0, self_contained=True)


def _zip_with(files: dict[str, bytes]) -> io.BytesIO:
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("manifest.json", json.dumps({"pieces": [{"id": 0, "file": "pieces/piece_0000.glb"}]}))
        for name, data in files.items():
            z.writestr(name, data)
    return buf

"""Input formats: GLB, .gltf with embedded buffers, a .zip holding .gltf + .bin + textures,
OBJ, STL, PLY; node transforms and instancing."""

from __future__ import annotations

import base64
import io
import json
import zipfile

import numpy as np
import pytest
import trimesh
from engine_util import FAST_OUTPUT, generated, glb_from_parts, glb_parts, khronos

import fracture


def _volume_ok(source: object, expect: float, **options: object) -> dict:
    result = fracture.fracture(source, {"pieces": 3, "seed": 1, "output": FAST_OUTPUT, **options})
    m = result.manifest
    assert abs(m["input"]["volume"] - expect) <= 1e-6 * expect
    assert abs(m["totals"]["volume"] - expect) <= 1e-6 * expect
    return m


@pytest.mark.parametrize("fmt", ["stl", "obj", "ply"])
def test_trimesh_formats(fmt: str) -> None:
    data = trimesh.creation.box(extents=(2.0, 2.0, 2.0)).export(file_type=fmt)
    data = data.encode() if isinstance(data, str) else data
    m = _volume_ok(data, 8.0)
    assert m["input"]["format"] == fmt


def test_gltf_with_embedded_buffer() -> None:
    doc, binary = glb_parts(generated("cube").glb)
    doc["buffers"] = [
        {"byteLength": len(binary), "uri": "data:application/octet-stream;base64," + base64.b64encode(binary).decode()}
    ]
    m = _volume_ok(json.dumps(doc).encode(), 8.0)
    assert m["input"]["format"] == "gltf"


def test_gltf_with_missing_sidecar_bytes_is_a_clear_error() -> None:
    doc, binary = glb_parts(generated("cube").glb)
    doc["buffers"] = [{"byteLength": len(binary), "uri": "cube.bin"}]
    with pytest.raises(fracture.errors.UnreadableFileError) as info:
        fracture.fracture(json.dumps(doc).encode(), {"pieces": 2})
    assert "external file" in info.value.message


def test_zip_with_gltf_bin_and_textures() -> None:
    folder = khronos("Cube").parent
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for p in sorted(folder.iterdir()):
            zf.write(p, f"model/{p.name}")
    ref = fracture.fracture(folder / "Cube.gltf", {"pieces": 3, "seed": 1, "output": FAST_OUTPUT})
    m = _volume_ok(buf.getvalue(), ref.manifest["input"]["volume"])
    assert m["input"]["format"] == "zip" and m["input"]["has_uvs"]
    assert any(n.startswith("pieces/texture_") for n in fracture.fracture(buf.getvalue(), {"pieces": 2}).files)


@pytest.mark.parametrize("member", [".gltf", ".bin"])
def test_zip_with_a_broken_deflate_stream_names_the_member(member: str) -> None:
    """A reserved block type as the first deflate bits: zlib.error, which escaped as a crash."""
    doc, binary = glb_parts(generated("cube").glb)
    doc["buffers"] = [{"byteLength": len(binary), "uri": "cube.bin"}]
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("cube.gltf", json.dumps(doc))
        zf.writestr("cube.bin", binary)
    data = bytearray(buf.getvalue())
    info = zipfile.ZipFile(io.BytesIO(bytes(data))).getinfo(f"cube{member}")
    name_len, extra_len = (
        int.from_bytes(data[info.header_offset + 26 : info.header_offset + 28], "little"),
        int.from_bytes(data[info.header_offset + 28 : info.header_offset + 30], "little"),
    )
    data[info.header_offset + 30 + name_len + extra_len] = 0xFF  # BTYPE = 11, reserved
    with pytest.raises(fracture.errors.UnreadableFileError) as exc:
        fracture.fracture(bytes(data), {"pieces": 2})
    assert f"cube{member}" in exc.value.message and "damaged" in exc.value.message


def test_node_transform_applied() -> None:
    doc, binary = glb_parts(generated("cube").glb)
    doc["nodes"][0]["scale"] = [2.0, 1.0, 0.5]
    doc["nodes"][0]["translation"] = [10.0, 0.0, 0.0]
    m = _volume_ok(glb_from_parts(doc, binary), 8.0)
    lo, hi = np.asarray(m["input"]["bounds"])
    assert np.allclose(lo, [8, -1, -0.5]) and np.allclose(hi, [12, 1, 0.5])


def test_negative_scale_keeps_the_solid_right_way_out() -> None:
    doc, binary = glb_parts(generated("cube").glb)
    doc["nodes"][0]["scale"] = [-1.0, 1.0, 1.0]
    _volume_ok(glb_from_parts(doc, binary), 8.0)


def test_instances_are_kept() -> None:
    path = khronos("SimpleInstancing")
    report = fracture.inspect(path)
    doc, _ = glb_parts(path.read_bytes())
    assert report["instances"] > 1
    # every instance's triangles are there, not just the first mesh's
    assert report["triangles"] % report["instances"] == 0
    assert report["triangles"] > len(doc["meshes"]) * 12


@pytest.mark.parametrize(
    "coordinate",
    ["1e200", "inf", "1e-320"],  # past float range once multiplied, infinite, subnormal
)
def test_an_obj_without_normals_loads_quietly(coordinate: str) -> None:
    """``fracture info`` printed numpy's RuntimeWarnings: the loader asked trimesh for normals the
    OBJ does not have, which it computes from the faces (overflowing on such coordinates)."""
    import contextlib
    import warnings

    obj = f"v 0 0 0\nv {coordinate} 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 2 3 4\nf 3 1 4\n".encode()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        asset = fracture.io.load(obj)
        assert asset.primitives[0].normals is None
        with contextlib.suppress(fracture.errors.NonFiniteError):  # refused, quietly
            fracture.inspect(obj)


def test_an_obj_keeps_the_normals_it_has() -> None:
    obj = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2//1 3//1\n"
    normals = fracture.io.load(obj).primitives[0].normals
    assert normals is not None and np.allclose(normals, [[0, 0, 1]] * 3)

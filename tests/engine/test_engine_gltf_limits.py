"""glTF files that are small but place meshes very many times: refused from their JSON before the
work (nodes, GPU instances), and the placements that are allowed read each mesh once."""

from __future__ import annotations

import json
import time
from typing import Any

import numpy as np
import pytest
from engine_util import glb_from_parts, glb_parts, make_glb

import fracture
from fracture.errors import TooLargeError
from fracture.io import gltf, load
from fracture.validate import Limits

TRIANGLE = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def _one_triangle(**patch: Any) -> tuple[dict[str, Any], bytes]:
    doc, binary = glb_parts(make_glb(TRIANGLE, np.array([[0, 1, 2]])))
    doc.update(patch)
    return doc, binary


def test_a_small_file_of_700000_one_triangle_nodes_is_refused_before_its_json_is_parsed(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The file that kept a worker in ``load`` for 66 s at 1 GB (14.6 MB, 700,000 nodes)."""
    n = 700_000
    doc, binary = _one_triangle(nodes=[{"mesh": 0}] * n, scenes=[{"nodes": list(range(n))}])
    data = glb_from_parts(doc, binary)
    assert len(data) < 20_000_000

    def no_parsing(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("the JSON was parsed")

    monkeypatch.setattr(gltf.json, "loads", no_parsing)
    started = time.perf_counter()
    with pytest.raises(TooLargeError) as caught:
        fracture.fracture(data, {"pieces": 4})
    elapsed = time.perf_counter() - started
    assert caught.value.code == "too-large"
    assert caught.value.details == {"nodes": n, "limit": Limits().max_nodes}
    assert "700000 nodes" in caught.value.message
    assert elapsed < 5.0, elapsed  # counted in the bytes (~0.1 s); parsing alone took seconds


def test_gpu_instances_count_against_the_node_limit() -> None:
    doc, binary = _one_triangle()
    count = 60_000
    translations = np.zeros((count, 3), dtype="<f4")
    view = {"buffer": 0, "byteOffset": len(binary), "byteLength": translations.nbytes}
    doc["bufferViews"].append(view)
    doc["accessors"].append(
        {"bufferView": len(doc["bufferViews"]) - 1, "componentType": 5126, "count": count, "type": "VEC3"}
    )
    binary += translations.tobytes()
    doc["buffers"][0]["byteLength"] = len(binary)
    instanced = {
        "mesh": 0,
        "extensions": {"EXT_mesh_gpu_instancing": {"attributes": {"TRANSLATION": len(doc["accessors"]) - 1}}},
    }
    doc["nodes"] = [instanced, dict(instanced)]
    doc["scenes"] = [{"nodes": [0, 1]}]
    doc["extensionsUsed"] = ["EXT_mesh_gpu_instancing"]
    with pytest.raises(TooLargeError) as caught:
        load(glb_from_parts(doc, binary), max_nodes=100_000)
    assert caught.value.details == {"instances": 2 * count, "limit": 100_000}


def test_the_limit_is_the_callers() -> None:
    doc, binary = _one_triangle(
        nodes=[{"mesh": 0, "translation": [2.0 * i, 0.0, 0.0]} for i in range(50)], scenes=[{"nodes": list(range(50))}]
    )
    data = glb_from_parts(doc, binary)
    with pytest.raises(TooLargeError):
        fracture.fracture(data, {"pieces": 2}, limits=Limits(max_nodes=49))
    assert load(data, max_nodes=50).instances == 50


def test_every_placement_of_a_mesh_read_once_is_the_node_transform_of_it() -> None:
    """Nodes with random translations, rotations and scales (some mirroring) placing two meshes: each
    primitive is the mesh under its node's matrix, wound so that it still faces out."""
    rng = np.random.default_rng(5)
    doc, binary = _one_triangle()
    doc["meshes"].append(json.loads(json.dumps(doc["meshes"][0])))
    nodes, matrices = [], []
    for i in range(40):
        t = rng.normal(size=3)
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        s = rng.uniform(0.5, 2.0, 3) * rng.choice([-1.0, 1.0], 3)
        nodes.append({"mesh": i % 2, "translation": t.tolist(), "rotation": q.tolist(), "scale": s.tolist()})
        matrices.append(gltf.trs_matrix(t, q, s))
    doc["nodes"] = nodes
    doc["scenes"] = [{"nodes": list(range(len(nodes)))}]
    asset = load(glb_from_parts(doc, binary))
    assert asset.instances == len(nodes) == len(asset.primitives)
    stored = TRIANGLE.astype(np.float32).astype(np.float64)
    for prim, m in zip(asset.primitives, matrices, strict=True):
        expected = stored @ m[:3, :3].T + m[:3, 3]
        assert np.allclose(prim.positions, expected, atol=1e-12)
        flipped = np.linalg.det(m[:3, :3]) < 0
        assert prim.faces.tolist() == ([[2, 1, 0]] if flipped else [[0, 1, 2]])
        assert prim.normals is None or np.allclose(np.linalg.norm(prim.normals, axis=1), 1.0)


def test_gpu_instances_placed_in_one_batch_match_their_matrices() -> None:
    rng = np.random.default_rng(2)
    t, r, s = rng.normal(size=(7, 3)), rng.normal(size=(7, 4)), rng.uniform(0.2, 3.0, (7, 3))
    batch = gltf.trs_matrices(t, r, s)
    for k in range(7):
        assert np.array_equal(batch[k], gltf.trs_matrix(t[k], r[k], s[k]))

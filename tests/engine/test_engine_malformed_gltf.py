"""Malformed glTF documents: a typed error that names the field, or — where only the look of the
pieces is at stake (materials, textures, optional vertex attributes) — a fracture without the broken
part and a note saying what was left out. Never a bare ``IndexError``, never a hang, never a file
that asks for gigabytes.

The cases came from mutating the JSON of real and generated assets at random (the property test
at the end does the same), which found crashes in export and in the cut that every one of these
cases reproduced before the reader checked them.
"""

from __future__ import annotations

import copy
import io
import json
import time
from typing import Any

import numpy as np
import pytest
import trimesh
from engine_checks import check_closed_pieces
from engine_util import FAST_OUTPUT, glb_from_parts, glb_parts, unzip_result
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

import fracture
from fracture import errors as E

pytestmark = pytest.mark.timeout(120)

OPTIONS = {"pieces": 4, "seed": 3, "output": FAST_OUTPUT}


def textured_box() -> tuple[dict[str, Any], bytes]:
    """A box with normals, UVs, a material, a texture and a sampler: every part a mutation can break."""
    box = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    uv = np.random.default_rng(0).uniform(0, 1, (len(box.vertices), 2))
    box.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.new("RGB", (8, 8), (20, 200, 30)))
    doc, binary = glb_parts(bytes(box.export(file_type="glb", include_normals=True)))
    doc["samplers"] = [{"magFilter": 9729, "minFilter": 9987, "wrapS": 10497, "wrapT": 10497}]
    doc["textures"][0]["sampler"] = 0
    assert doc.get("materials") and "NORMAL" in doc["meshes"][0]["primitives"][0]["attributes"]
    return doc, binary


BOX = textured_box()


def box_doc() -> dict[str, Any]:
    return copy.deepcopy(BOX[0])


def prim(doc: dict[str, Any]) -> dict[str, Any]:
    p: dict[str, Any] = doc["meshes"][0]["primitives"][0]
    return p


def accessor_of(doc: dict[str, Any], attribute: str) -> dict[str, Any]:
    a: dict[str, Any] = doc["accessors"][prim(doc)["attributes"][attribute]]
    return a


def rejected(doc: dict[str, Any], cls: type[E.FractureError], *words: str, **limits: int) -> E.FractureError:
    with pytest.raises(E.FractureError) as info:
        fracture.fracture(glb_from_parts(doc, BOX[1]), OPTIONS, limits=fracture.Limits(**limits))
    exc = info.value
    assert type(exc) is cls, (type(exc).__name__, exc.message)
    for w in words:
        assert w.lower() in exc.message.lower(), (w, exc.message)
    return exc


def fractured(doc: dict[str, Any], *note_words: str) -> fracture.FractureResult:
    """Fractures into closed pieces, and one manifest note holds every one of ``note_words``."""
    result = fracture.fracture(glb_from_parts(doc, BOX[1]), OPTIONS)
    notes = result.manifest["notes"]
    assert any(all(w.lower() in n.lower() for w in note_words) for n in notes), (note_words, notes)
    check_closed_pieces(unzip_result(result.zip_bytes()))
    return result


def piece_document(result: fracture.FractureResult) -> dict[str, Any]:
    name = next(n for n in result.files if n.startswith("pieces/") and n.endswith(".glb"))
    doc, _ = glb_parts(result.files[name])
    return doc


# -- references that point nowhere, and values that are not what the field holds -----------------


def _negative_position(doc: dict[str, Any]) -> None:
    prim(doc)["attributes"]["POSITION"] = -1


def _negative_stride(doc: dict[str, Any]) -> None:
    doc["bufferViews"][accessor_of(doc, "POSITION")["bufferView"]]["byteStride"] = -12


def _missing_mesh(doc: dict[str, Any]) -> None:
    doc["nodes"][0]["mesh"] = 7


def _unknown_type(doc: dict[str, Any]) -> None:
    accessor_of(doc, "POSITION")["type"] = "VEC5"


def _flat_positions(doc: dict[str, Any]) -> None:
    accessor_of(doc, "POSITION")["type"] = "VEC2"


def _huge_unbacked(doc: dict[str, Any]) -> None:
    acc = accessor_of(doc, "POSITION")
    del acc["bufferView"]
    acc["count"] = 10**9


def _fractional_count(doc: dict[str, Any]) -> None:
    accessor_of(doc, "POSITION")["count"] = 2.5


def _scene_missing(doc: dict[str, Any]) -> None:
    doc["scene"] = 3


@pytest.mark.parametrize(
    ("mutate", "words"),
    [
        (_negative_position, ("POSITION", "-1")),
        (_negative_stride, ("byteStride", "-12")),
        (_missing_mesh, ("meshes[7]", "1 meshes")),
        (_unknown_type, ("VEC5",)),
        (_flat_positions, ("POSITION", "2 components")),
        (_huge_unbacked, ("no bufferView", "1000000000")),
        (_fractional_count, ("count", "2.5")),
        (_scene_missing, ("scenes[3]",)),
    ],
    ids=lambda v: v.__name__.strip("_") if callable(v) else None,
)
def test_a_broken_reference_names_the_field(mutate: Any, words: tuple[str, ...]) -> None:
    doc = box_doc()
    mutate(doc)
    rejected(doc, E.UnreadableFileError, *words)


def test_a_node_reached_twice_is_refused_at_once() -> None:
    """Every node lists the next one twice: walked as a tree that is 2^40 visits. glTF nodes form
    disjoint trees, so the second visit is the error."""
    doc = box_doc()
    doc["nodes"] = [{"children": [i + 1, i + 1]} for i in range(40)] + [{"mesh": 0}]
    doc["scenes"] = [{"nodes": [0]}]
    started = time.monotonic()
    rejected(doc, E.UnreadableFileError, "node 40", "twice")
    assert time.monotonic() - started < 5


def test_a_node_that_is_its_own_child_is_refused() -> None:
    doc = box_doc()
    doc["nodes"][0]["children"] = [0]
    rejected(doc, E.UnreadableFileError, "node 0", "twice")


def test_coordinates_too_large_to_cut() -> None:
    """Finite, but their cubes (volumes) overflow float64: 1e308 came from a node's matrix."""
    doc = box_doc()
    doc["nodes"][0]["matrix"] = [1e200, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]
    exc = rejected(doc, E.NonFiniteError, "beyond", "rescale")
    assert exc.details["count"] > 0 and exc.details["limit"] == 1e15


def test_many_instances_are_counted_before_any_is_read() -> None:
    """4,000 nodes place the 12-triangle box: 48,000 triangles from 200 KB of JSON. The limit is
    applied to that count, from the JSON, before 4,000 copies are built."""
    doc = box_doc()
    doc["nodes"] = [{"children": list(range(1, 4001))}] + [{"mesh": 0, "translation": [i, 0, 0]} for i in range(4000)]
    doc["scenes"] = [{"nodes": [0]}]
    exc = rejected(doc, E.TooLargeError, "48000 triangles", "10000", max_triangles=10_000)
    assert exc.details == {"triangles": 48_000, "limit": 10_000}


def test_gpu_instancing_counts_every_instance() -> None:
    doc, binary = BOX
    doc = copy.deepcopy(doc)
    translations = np.arange(3 * 1000, dtype="<f4").reshape(1000, 3) * 3
    pad = b"\0" * (-len(binary) % 4)
    offset = len(binary) + len(pad)
    data = binary + pad + translations.tobytes()
    doc["buffers"][0]["byteLength"] = len(data)
    doc["bufferViews"].append({"buffer": 0, "byteOffset": offset, "byteLength": translations.nbytes})
    doc["accessors"].append(
        {"bufferView": len(doc["bufferViews"]) - 1, "componentType": 5126, "count": 1000, "type": "VEC3"}
    )
    doc["nodes"][0]["extensions"] = {
        "EXT_mesh_gpu_instancing": {"attributes": {"TRANSLATION": len(doc["accessors"]) - 1}}
    }
    with pytest.raises(E.TooLargeError, match="12000 triangles"):
        fracture.fracture(glb_from_parts(doc, data), OPTIONS, limits=fracture.Limits(max_triangles=5000))


# -- what only changes the look: fractured without it, with a note ----------------------------------


def test_a_sampler_that_is_not_an_object_is_left_out() -> None:
    doc = box_doc()
    doc["samplers"][0] = "linear"
    result = fractured(doc, "samplers[0]", "texture is left out")
    assert "samplers" not in piece_document(result)


def test_sampler_fields_that_are_not_numbers_are_dropped() -> None:
    doc = box_doc()
    doc["samplers"][0] = {"magFilter": "nearest", "wrapS": 33071, "extras": {"a": 1}}
    result = fracture.fracture(glb_from_parts(doc, BOX[1]), OPTIONS)
    assert piece_document(result)["samplers"] == [{"wrapS": 33071}]


def test_a_material_index_past_the_materials_uses_the_default() -> None:
    doc = box_doc()
    prim(doc)["material"] = 9
    result = fractured(doc, "materials[9]", "default material")
    assert "textures" not in piece_document(result)  # the box's own textured material is not used


@pytest.mark.parametrize("value", [[1, 2], [1, "x", 1, 1], "red", [float("nan"), 1, 1, 1], 7])
def test_a_bad_base_colour_falls_back_to_white(value: Any) -> None:
    doc = box_doc()
    doc["materials"][0].setdefault("pbrMetallicRoughness", {})["baseColorFactor"] = value
    result = fractured(doc, "baseColorFactor", "not 4 finite numbers")
    colours = [
        m["pbrMetallicRoughness"].get("baseColorFactor", [1, 1, 1, 1]) for m in piece_document(result)["materials"]
    ]
    assert [1.0, 1.0, 1.0, 1.0] in colours, colours


def test_normals_shorter_than_the_positions_are_recomputed() -> None:
    doc = box_doc()
    accessor_of(doc, "NORMAL")["count"] = 3
    result = fractured(doc, "NORMAL dropped", "3 values")
    assert any(
        "NORMAL" in a["attributes"] for p in [piece_document(result)] for m in p["meshes"] for a in m["primitives"]
    )


def test_uvs_of_the_wrong_width_are_left_out() -> None:
    doc = box_doc()
    accessor_of(doc, "TEXCOORD_0")["type"] = "SCALAR"  # as many values, one component each
    fractured(doc, "TEXCOORD_0 dropped", "1 components")


def test_non_finite_uvs_are_left_out() -> None:
    doc, binary = BOX
    doc = copy.deepcopy(doc)
    acc = accessor_of(doc, "TEXCOORD_0")
    view = doc["bufferViews"][acc["bufferView"]]
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    data = bytearray(binary)
    data[start : start + 4] = np.array([np.nan], dtype="<f4").tobytes()
    result = fracture.fracture(glb_from_parts(doc, bytes(data)), OPTIONS)
    assert any("TEXCOORD_0 dropped" in n and "NaN" in n for n in result.manifest["notes"]), result.manifest["notes"]


# -- random mutations -------------------------------------------------------------------------------

_VALUES = st.sampled_from(
    [
        -1,
        0,
        1,
        2,
        3,
        7,
        2**31,
        10**12,
        -(10**9),
        1.5,
        1e308,
        float("nan"),
        "x",
        "",
        None,
        [],
        {},
        [0],
        [1, 2],
        [0.0] * 16,
        True,
        5121,
        5123,
        5126,
        "VEC3",
        "SCALAR",
        "MAT4",
        "data:,",
        "image/png",
    ]  # fmt: skip
)


def _paths(node: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = [prefix] if prefix else []
    if isinstance(node, dict):
        for k, v in node.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += _paths(v, (*prefix, i))
    return out


# every field the reader looks at (not names, extras, or accessor bounds, which it ignores)
PATHS = [p for p in _paths(BOX[0]) if not {"min", "max", "extras", "name", "generator"} & set(p)]


@settings(max_examples=300, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.sampled_from(PATHS), _VALUES, st.booleans()), min_size=1, max_size=3))
def test_any_json_mutation_gives_a_fracture_or_a_typed_error(edits: list[tuple[tuple[Any, ...], Any, bool]]) -> None:
    doc = box_doc()
    for path, value, delete in edits:
        parent: Any = doc
        try:
            for key in path[:-1]:
                parent = parent[key]
            if delete and isinstance(parent, dict):
                parent.pop(path[-1], None)
            else:
                parent[path[-1]] = copy.deepcopy(value)
        except (KeyError, IndexError, TypeError):
            continue  # an earlier edit removed the path
    data = glb_from_parts(json.loads(json.dumps(doc)), BOX[1])
    try:
        result = fracture.fracture(data, OPTIONS)
    except E.FractureError as exc:
        assert isinstance(exc, E.InputError), (type(exc).__name__, exc.message)
        assert exc.message
        return
    check_closed_pieces(unzip_result(result.zip_bytes()))
    for name, blob in result.files.items():
        if name.endswith(".glb"):
            trimesh.load(io.BytesIO(blob), file_type="glb")  # every piece file is readable glTF

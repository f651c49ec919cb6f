"""Bad inputs: each gives its own typed error with a message naming the problem; never a
crash or a hang."""

from __future__ import annotations

import json

import numpy as np
import pytest
from engine_checks import check_closed_pieces, check_pieces_disjoint
from engine_util import (
    FAST_OUTPUT,
    c_cup_with_post,
    cup_with_post,
    generated,
    glb_from_parts,
    glb_parts,
    khronos,
    make_glb,
    unzip_result,
)

import fracture
from fracture import errors as E

pytestmark = pytest.mark.timeout(60)


def fails(
    source: object, cls: type[E.FractureError], *words: str, limits: fracture.Limits | None = None, **options: object
) -> E.FractureError:
    """Fracturing ``source`` raises exactly ``cls``, whose message holds every one of ``words``."""
    with pytest.raises(E.FractureError) as info:
        fracture.fracture(source, {"pieces": 4, "output": FAST_OUTPUT, **options}, limits=limits)
    exc = info.value
    assert type(exc) is cls, (type(exc).__name__, exc.message)
    assert isinstance(exc, E.InputError)
    assert exc.code == cls.code and exc.code != E.InputError.code
    assert exc.message and str(exc) == exc.message
    for w in words:
        assert w.lower() in exc.message.lower(), (w, exc.message)
    json.dumps(exc.to_dict())  # details are JSON-ready
    return exc


def cube():
    return generated("cube")


def test_truncated_generated_glb() -> None:
    data = cube().glb
    exc = fails(data[: len(data) // 2], E.UnreadableFileError, "truncated")
    assert exc.details["declared"] == len(data)


def test_truncated_duck() -> None:
    data = khronos("Duck").read_bytes()
    fails(data[: len(data) // 2], E.UnreadableFileError, "truncated")


def test_truncated_header() -> None:
    fails(cube().glb[:10], E.UnreadableFileError, "truncated")


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_bytes(seed: int) -> None:
    data = np.random.default_rng(seed).bytes(4096)
    fails(data, E.UnsupportedFormatError, "unrecognised")


def test_empty_bytes() -> None:
    fails(b"", E.UnsupportedFormatError)


@pytest.mark.parametrize("accessor", [0, 1])  # 0 = POSITION, 1 = indices
def test_accessor_larger_than_buffer(accessor: int) -> None:
    doc, binary = glb_parts(cube().glb)
    doc["accessors"][accessor]["count"] = 10**8
    exc = fails(glb_from_parts(doc, binary), E.UnreadableFileError, f"accessor {accessor}")
    assert exc.details["declared_bytes"] > exc.details["available_bytes"]


def test_buffer_view_past_buffer() -> None:
    doc, binary = glb_parts(cube().glb)
    doc["bufferViews"][0]["byteOffset"] = 10**6
    fails(glb_from_parts(doc, binary), E.UnreadableFileError, "bufferView 0")


def test_index_out_of_range() -> None:
    m = cube()
    faces = m.faces.copy()
    faces[3, 1] = 999
    fails(make_glb(m.positions, faces), E.UnreadableFileError, "index")


def test_inconsistent_json() -> None:
    doc, binary = glb_parts(cube().glb)
    doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"] = 42
    fails(glb_from_parts(doc, binary), E.UnreadableFileError)


def test_bad_json() -> None:
    fails(b'{"asset": {"version": "2.0"', E.UnreadableFileError, "json")


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")  # numpy on inf × 0
@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("repair", [False, True])
def test_non_finite_coordinates(value: float, repair: bool) -> None:
    m = cube()
    v = m.positions.copy()
    v[0, 0] = value
    v[5, 2] = value
    exc = fails(make_glb(v, m.faces), E.NonFiniteError, "nan", repair=repair)
    assert exc.details["count"] == 2


def test_open_mesh_without_repair() -> None:
    m = cube()
    exc = fails(make_glb(m.positions, m.faces[:-2]), E.NotClosedError, "not closed", "4 boundary edges", "1 hole")
    assert exc.details["boundary_edges"] == 4
    assert exc.details["holes"] == 1


def test_open_mesh_two_holes() -> None:
    m = cube()
    # drop two triangles of two opposite faces (trimesh's box lists its faces per side)
    normals = np.cross(*(m.positions[m.faces][:, k] - m.positions[m.faces][:, 0] for k in (1, 2)))
    drop = [int(np.flatnonzero(normals[:, 0] > 0)[0]), int(np.flatnonzero(normals[:, 0] < 0)[0])]
    faces = np.delete(m.faces, drop, axis=0)
    exc = fails(make_glb(m.positions, faces), E.NotClosedError, "6 boundary edges", "2 holes")
    assert (exc.details["boundary_edges"], exc.details["holes"]) == (6, 2)


def test_repair_closes_box_with_missing_face() -> None:
    m = cube()
    normals = np.cross(*(m.positions[m.faces][:, k] - m.positions[m.faces][:, 0] for k in (1, 2)))
    top = np.flatnonzero(normals[:, 2] > 0)
    assert len(top) == 2
    data = make_glb(m.positions, np.delete(m.faces, top, axis=0))
    fails(data, E.NotClosedError, "not closed")
    result = fracture.fracture(data, {"pieces": 5, "seed": 3, "repair": True, "output": FAST_OUTPUT})
    unz = unzip_result(result.zip_bytes())
    check_closed_pieces(unz)
    assert abs(result.manifest["input"]["volume"] - 8.0) < 1e-9
    assert abs(result.manifest["totals"]["volume"] - 8.0) < 1e-8
    assert any("repair" in n for n in result.manifest["notes"])


def test_zero_volume_double_sided_quad() -> None:
    # front and back of one quad, split along different diagonals: closed, oriented, flat
    q = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=float)
    faces = np.array([[0, 1, 2], [0, 2, 3], [1, 0, 3], [1, 3, 2]])
    fails(make_glb(q, faces), E.ZeroVolumeError, "no volume")


def test_zero_volume_degenerate_closed_mesh() -> None:
    # a closed, consistently wound tetrahedron squashed into a plane
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.3, 0.3, 0]], dtype=float)
    faces = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [2, 0, 3]])
    fails(make_glb(v, faces), E.ZeroVolumeError, "no volume")


def test_zero_volume_with_repair_says_flat() -> None:
    """A flat input with repair on is a zero-volume error, not "not closed: 0 boundary edges"."""
    q = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=float)
    fails(make_glb(q, np.array([[0, 1, 2], [0, 2, 3]])), E.ZeroVolumeError, "no volume", repair=True)


def test_non_manifold() -> None:
    m = cube()
    v = np.vstack([m.positions, m.positions + [2.0, 0.0, 0.0]])  # two cubes sharing a face
    exc = fails(make_glb(v, np.vstack([m.faces, m.faces + 8])), E.NonManifoldError, "not manifold")
    assert exc.details["nonmanifold_edges"] > 0


def test_no_mesh_glb() -> None:
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"name": "empty"}]}
    fails(glb_from_parts(doc, b""), E.NoMeshError, "no triangle")


def test_no_mesh_gltf_json() -> None:
    fails(json.dumps({"asset": {"version": "2.0"}}).encode(), E.NoMeshError)


def test_points_only_is_no_mesh() -> None:
    m = cube()
    fails(make_glb(m.positions, m.faces, prim_patch={"mode": 0}), E.NoMeshError)


DRACO = "KHR_draco_mesh_compression"


def test_draco_required() -> None:
    m = cube()
    data = make_glb(
        m.positions,
        m.faces,
        doc_patch={"extensionsUsed": [DRACO], "extensionsRequired": [DRACO]},
        prim_patch={"extensions": {DRACO: {"bufferView": 0, "attributes": {"POSITION": 0}}}},
    )
    exc = fails(data, E.UnsupportedFeatureError, "draco")
    assert exc.details["extension"] == DRACO


def test_draco_primitive_only() -> None:
    m = cube()
    data = make_glb(m.positions, m.faces, prim_patch={"extensions": {DRACO: {"bufferView": 0, "attributes": {}}}})
    fails(data, E.UnsupportedFeatureError, "draco")


def test_meshopt_required() -> None:
    m = cube()
    data = make_glb(m.positions, m.faces, doc_patch={"extensionsRequired": ["EXT_meshopt_compression"]})
    fails(data, E.UnsupportedFeatureError, "meshopt")


def test_gltf_version_1() -> None:
    m = cube()
    fails(make_glb(m.positions, m.faces, doc_patch={"asset": {"version": "1.0"}}), E.UnsupportedFeatureError, "version")


def test_too_many_triangles() -> None:
    exc = fails(cube().glb, E.TooLargeError, "12 triangles", "10", limits=fracture.Limits(max_triangles=10))
    assert (exc.details["triangles"], exc.details["limit"]) == (12, 10)


def test_inside_out() -> None:
    m = cube()
    data = make_glb(m.positions, m.faces[:, ::-1])
    exc = fails(data, E.InsideOutError, "inside out")
    assert exc.details["volume"] < 0
    # repair turns it the right way out
    result = fracture.fracture(data, {"pieces": 3, "repair": True, "output": FAST_OUTPUT})
    assert abs(result.manifest["totals"]["volume"] - 8.0) < 1e-8


def test_repair_rejects_a_fill_that_crosses_the_mesh() -> None:
    v, f = cup_with_post()
    data = make_glb(v, f)
    fails(data, E.NotClosedError, "4 boundary edges", "1 hole")
    exc = fails(
        data,
        E.SelfIntersectingError,
        "repair could not make a solid",
        "1 of 1 filled hole crosses",
        "no flat fill avoids it",
        repair=True,
    )
    assert exc.code == "mesh-self-intersecting"
    d = exc.details
    assert (d["crossing_holes"], d["filled_holes"], d["bodies"]) == (1, 1, 1)
    assert d["volume_share"] == 1.0
    # the 4 fill triangles against the post's 8 wall triangles: each wall pokes through the fill once or twice
    assert 4 <= d["intersecting_pairs"] <= 32
    assert f"{d['intersecting_pairs']} intersecting triangle pairs" in exc.message


def test_repair_leaves_out_a_small_body_whose_fill_crosses_it() -> None:
    """A body of at most 5 % of the volume whose fill would cross it is dropped (noted); the rest is exact."""
    v, f = cup_with_post(scale=0.1)
    box = cube()
    positions = np.vstack([v, box.positions * 2.0 + [4.0, 0.0, 0.0]])
    faces = np.vstack([f, box.faces + len(v)])
    result = fracture.fracture(make_glb(positions, faces), {"pieces": 4, "repair": True, "output": FAST_OUTPUT})
    assert any("whose filled holes would cross their own surface" in n for n in result.manifest["notes"])
    volume = result.manifest["input"]["volume"]
    assert abs(volume - box.volume * 8.0) < 1e-6
    assert abs(result.manifest["totals"]["volume"] - volume) <= 1e-9 * volume
    check_closed_pieces(unzip_result(result.zip_bytes()))


def test_repair_fills_a_rim_in_its_plane_when_the_fan_would_cross() -> None:
    v, f = c_cup_with_post()
    result = fracture.fracture(make_glb(v, f), {"pieces": 5, "seed": 2, "repair": True, "output": FAST_OUTPUT})
    assert any("filled in their rim's plane" in n for n in result.manifest["notes"]), result.manifest["notes"]
    assert abs(result.manifest["input"]["volume"] - 12.0) < 1e-9
    assert abs(result.manifest["totals"]["volume"] - 12.0) < 1e-9
    unz = unzip_result(result.zip_bytes())
    check_closed_pieces(unz)
    assert check_pieces_disjoint(unz, np.random.default_rng(0), count=500) > 0


def test_inconsistent_winding() -> None:
    m = cube()
    faces = m.faces.copy()
    faces[0] = faces[0][::-1]
    fails(make_glb(m.positions, faces), E.InsideOutError, "winding")


@pytest.mark.parametrize(
    "data",
    [b"v 1 2\nf 1 2 3\n", b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\n", b"PK\x03\x04garbage"],
    ids=["obj", "ply", "zip"],
)
def test_broken_other_formats(data: bytes) -> None:
    with pytest.raises(E.InputError) as info:
        fracture.fracture(data, {"pieces": 2})
    assert info.value.message


@pytest.mark.parametrize("index", [999, -5])
def test_a_ply_face_past_its_vertices_names_the_vertex(index: int) -> None:
    """trimesh (process=False) passes the indices through: this was an IndexError in validation."""
    import trimesh

    text = trimesh.creation.icosphere(1).export(file_type="ply", encoding="ascii").decode()
    head, _, body = text.partition("end_header\n")
    lines = body.splitlines()
    lines[42] = f"3 0 1 {index}"  # the 42 vertices come first, then the faces
    exc = fails((head + "end_header\n" + "\n".join(lines) + "\n").encode(), E.UnreadableFileError, f"vertex {index}")
    assert exc.details == {"vertex": index, "vertices": 42}


def test_obj_vertices_without_three_coordinates() -> None:
    obj = b"v 0 0\nv 1 0\nv 0 1\nv 1 1\nf 1 2 3\nf 2 4 3\nf 1 3 2\nf 2 3 4\n"
    fails(obj, E.UnreadableFileError, "3 coordinates")


def test_inspect_reports_open_mesh_without_raising() -> None:
    m = cube()
    report = fracture.inspect(make_glb(m.positions, m.faces[:-2]))
    assert report["fracturable"] is False
    assert report["problem"]["code"] == "mesh-not-closed"
    assert report["topology"]["boundary_edges"] == 4


@pytest.mark.parametrize("repair", [False, True])
def test_a_closed_body_enclosing_no_volume_is_left_out(repair: bool) -> None:
    """A second instance scaled to a point: the kernel refuses such a body (EngineError,
    "NonFiniteVertex", before); the rest is cut and a note says what was left out."""
    doc, binary = glb_parts(cube().glb)
    doc["nodes"] = [{"children": [1, 2]}, {"mesh": 0}, {"mesh": 0, "scale": [0, 0, 0], "translation": [0.5, 0.5, 0.5]}]
    doc["scenes"] = [{"nodes": [0]}]
    options = {"pieces": 4, "seed": 2, "repair": repair, "output": FAST_OUTPUT}
    result = fracture.fracture(glb_from_parts(doc, binary), options)
    m = result.manifest
    assert any("left out 1 closed body enclosing no volume" in n for n in m["notes"]), m["notes"]
    assert abs(m["totals"]["volume"] - 8.0) < 1e-9
    check_closed_pieces(unzip_result(result.zip_bytes()))

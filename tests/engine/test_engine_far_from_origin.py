"""Meshes far from the world origin (world-space exports, map tiles) fracture as they would at it.

Before the engine worked about a local origin, a unit sphere 1e6 from the origin came out as
pieces 141 times its volume, a box at 1e9 as one piece of 4e-5 of it, and a sphere at 1e12 was
called inside out: signed volumes, Qhull and the kernel all lose the digits a small mesh needs
when its coordinates are large.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import trimesh
from engine_checks import check_closed_pieces
from engine_util import FAST_OUTPUT, Unzipped, glb_from_parts, glb_parts, read_glb, unzip_result
from hypothesis import given, settings
from hypothesis import strategies as st

import fracture

pytestmark = pytest.mark.timeout(300)

SPHERE = trimesh.creation.icosphere(subdivisions=2)
#: fixed world-space sites for the sphere at the origin (inside it, none on a symmetry plane)
SITES = np.random.default_rng(4).uniform(-0.55, 0.55, (9, 3))


def _fracture(mesh: trimesh.Trimesh, sites: np.ndarray) -> fracture.FractureResult:
    options = {"sites": {"mode": "explicit", "points": sites.tolist()}, "output": FAST_OUTPUT}
    return fracture.fracture(mesh, options)


def closed_about_their_offsets(result: fracture.FractureResult) -> None:
    """``check_closed_pieces`` on the pieces as stored (float32 about their offsets): placed at a
    1e12 offset in float64, the test's own volume sums would lose the digits being checked."""
    unz = unzip_result(result.zip_bytes())
    manifest = copy.deepcopy(unz.manifest)
    for p in manifest["pieces"]:
        p["bounds"] = (np.asarray(p["bounds"]) - np.asarray(p["offset"])).tolist()
    local = [read_glb(unz.files[p["file"]], np.zeros(3)) for p in manifest["pieces"]]
    check_closed_pieces(Unzipped(unz.files, manifest, local))


@settings(max_examples=12, deadline=None, derandomize=True)
@given(
    exponent=st.integers(min_value=2, max_value=12),
    direction=st.tuples(*[st.floats(-1, 1, allow_nan=False)] * 3).filter(lambda d: np.linalg.norm(d) > 0.1),
)
def test_a_translated_mesh_gives_the_translated_pieces(exponent: int, direction: tuple[float, float, float]) -> None:
    """The same sites moved with the mesh: the same pieces, moved, to 1e-12 of their volumes, and
    every piece closed. The reference is the moved mesh moved back (exact in float64), so that
    the rounding of moving the input itself (1e-4 at 1e12) is in both."""
    offset = np.asarray(direction) / np.linalg.norm(direction) * 10.0**exponent
    vertices, sites = np.asarray(SPHERE.vertices) + offset, SITES + offset
    moved = trimesh.Trimesh(vertices, SPHERE.faces, process=False)
    back = trimesh.Trimesh(vertices - offset, SPHERE.faces, process=False)
    result, reference = _fracture(moved, sites), _fracture(back, sites - offset)
    m, ref = result.manifest, reference.manifest
    assert m["totals"]["pieces"] == ref["totals"]["pieces"] == len(SITES)
    assert abs(m["totals"]["volume_relative_error"]) < 1e-12, m["totals"]
    tol = 1e-12 * SPHERE.volume
    for got, want in zip(m["pieces"], ref["pieces"], strict=True):
        assert got["cell"] == want["cell"]
        assert abs(got["volume"] - want["volume"]) <= tol, (got["volume"], want["volume"])
        # the manifest is in world units: centroids and sites moved by the offset (to a few ulps of it)
        ulps = 8 * np.spacing(10.0**exponent) + 1e-12
        assert np.allclose(np.subtract(got["centroid"], offset), want["centroid"], rtol=0, atol=ulps)
        assert np.allclose(got["site"], np.add(want["site"], offset), rtol=0, atol=ulps)
    closed_about_their_offsets(result)


def test_a_box_a_billion_units_away_in_a_gltf() -> None:
    """float32 positions, moved by a node's matrix: eight pieces of the unit box, not one sliver."""
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    doc, binary = glb_parts(bytes(box.export(file_type="glb")))
    doc = copy.deepcopy(doc)
    doc["nodes"][0]["matrix"] = [1, 0, 0, 0, 0, 0, -1, 0, 0, 1, 0, 0, 0, 0, -1e9, 1]
    result = fracture.fracture(glb_from_parts(doc, binary), {"pieces": 8, "seed": 1, "output": FAST_OUTPUT})
    m = result.manifest
    assert m["totals"]["pieces"] == 8
    assert abs(m["totals"]["volume"] - 1.0) < 1e-9 and abs(m["totals"]["volume_relative_error"]) < 1e-9
    lo, hi = np.asarray(m["input"]["bounds"])
    assert np.allclose(lo, [-0.5, -0.5, -1e9 - 0.5]) and np.allclose(hi, [0.5, 0.5, -1e9 + 0.5])
    for piece in m["pieces"]:
        assert lo[2] - 1e-6 <= piece["centroid"][2] <= hi[2] + 1e-6
    unz = unzip_result(result.zip_bytes())
    check_closed_pieces(unz)
    # pieces read back at their offsets lie in the world-space box
    for piece in unz.pieces:
        pos, _ = piece.soup()
        assert (pos.min(axis=0) >= lo - 1e-3).all() and (pos.max(axis=0) <= hi + 1e-3).all()


def test_the_scene_places_pieces_in_world_space() -> None:
    moved = SPHERE.copy()
    moved.apply_translation([0.0, 5e7, 0.0])
    result = fracture.fracture(moved, {"pieces": 6, "seed": 2, "output": {"scene": True, "preview": False}})
    doc, _ = glb_parts(result.files["scene.glb"])
    translations = np.asarray([n["translation"] for n in doc["nodes"] if "translation" in n])
    assert len(translations) == 6
    centroids = np.asarray([p["offset"] for p in result.manifest["pieces"]])
    assert np.allclose(np.sort(translations, axis=0), np.sort(centroids, axis=0))
    assert np.all(np.abs(translations[:, 1] - 5e7) < 2)

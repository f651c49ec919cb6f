"""Slivers: edges too short for float32 (a cut grazing a vertex, the seams of a union of overlapping
bodies) are collapsed before export, so the pieces stay closed in the GLBs, not only in float64."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from engine_checks import check_closed_pieces
from engine_util import run

from fracture.cleanup import SLIVER_EDGE, collapse_slivers
from fracture.model import Piece

pytestmark = pytest.mark.timeout(60)


def _sliver_cube(eps: float = 3e-9) -> trimesh.Trimesh:
    """The unit cube with a vertex ``eps`` from a corner on one of its edges (both faces split there).

    A closed, valid solid in float64 (and beyond the input weld's 1e-9 of the extent); float32 about
    any piece's centroid puts the new vertex on the corner.
    """
    box = trimesh.creation.box(bounds=[[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    v = np.asarray(box.vertices, dtype=np.float64)
    a = int(np.flatnonzero(np.all(v == 0.0, axis=1))[0])
    b = int(np.flatnonzero(np.all(v == [1.0, 0.0, 0.0], axis=1))[0])
    n = len(v)
    faces: list[list[int]] = []
    for tri in np.asarray(box.faces).tolist():
        if a in tri and b in tri:
            i, j = tri.index(a), tri.index(b)
            if (i + 1) % 3 == j:  # the face runs a → b
                c = tri[(j + 1) % 3]
                faces += [[a, n, c], [n, b, c]]
            else:  # b → a
                c = tri[(i + 1) % 3]
                faces += [[b, n, c], [n, a, c]]
        else:
            faces.append(tri)
    return trimesh.Trimesh(np.vstack([v, [eps, 0.0, 0.0]]), np.array(faces), process=False)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_pieces_with_a_sliver_stay_closed_in_float32(seed: int) -> None:
    # without the collapse 1-3 pieces of each of these runs had 2-4 faces folded onto their neighbours
    result, unz = run(_sliver_cube(), pieces=4, seed=seed, output={"scene": False, "preview": False})
    check_closed_pieces(unz)
    assert abs(result.manifest["totals"]["volume"] - 1.0) < 1e-9
    assert any("sliver faces" in n for n in result.manifest["notes"]), result.manifest["notes"]


def _piece(positions: np.ndarray, faces: np.ndarray) -> Piece:
    m = len(faces)
    return Piece(
        cell=0,
        positions=positions,
        faces=faces,
        normals=np.zeros_like(positions),
        uvs=np.zeros((len(positions), 2)),
        colors=np.ones((len(positions), 4)),
        face_material=np.zeros(m, dtype=np.int64),
        face_neighbour=np.full(m, -3, dtype=np.int64),
        face_normal=np.zeros((m, 3)),
        volume=float(trimesh.Trimesh(positions, faces, process=False).volume),
    )


def test_collapse_keeps_a_closed_piece_closed() -> None:
    mesh = _sliver_cube()
    piece = _piece(np.asarray(mesh.vertices), np.asarray(mesh.faces))
    assert collapse_slivers([piece]) == 2
    assert len(piece.faces) == 12 and len(piece.face_material) == len(piece.face_neighbour) == 12
    tm = trimesh.Trimesh(piece.positions, piece.faces)
    assert tm.is_watertight and tm.is_winding_consistent
    assert abs(piece.volume - 1.0) < 1e-12


def test_pieces_without_short_edges_are_untouched() -> None:
    box = trimesh.creation.box(bounds=[[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    piece = _piece(np.asarray(box.vertices, dtype=np.float64), np.asarray(box.faces))
    before = piece.positions.copy(), piece.faces.copy()
    # an edge just over the limit is not short
    assert collapse_slivers([piece, _piece(*_sliver_pair(1.5 * SLIVER_EDGE))]) == 0
    assert np.array_equal(piece.positions, before[0]) and np.array_equal(piece.faces, before[1])


def _sliver_pair(eps: float) -> tuple[np.ndarray, np.ndarray]:
    mesh = _sliver_cube(eps)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)

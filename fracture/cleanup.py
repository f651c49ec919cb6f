"""Clean-up: merge small islands into the neighbour they touch; optional simplification."""

from __future__ import annotations

import fast_simplification
import manifold3d as m3d
import numpy as np
from scipy.spatial import cKDTree

from .cells import Cell
from .cut import INTERIOR, Piece, read_piece
from .errors import EngineError
from .metadata import contact_graph
from .tolerances import TOL
from .validate import topology, weld_by_position


def _to_manifold(piece: Piece, material_ids: dict[int, int], interior_id: int) -> m3d.Manifold:
    order = np.argsort(piece.face_material, kind="stable")
    faces = piece.faces[order]
    mats = piece.face_material[order]
    change = np.flatnonzero(np.diff(mats)) + 1
    starts = np.concatenate([[0], change, [len(faces)]])
    ids = [interior_id if mats[s] == INTERIOR else material_ids[int(mats[s])] for s in starts[:-1]]
    weld = weld_by_position(piece.positions)
    merge_from = np.flatnonzero(weld != np.arange(len(weld)))
    props = np.hstack([piece.positions[weld], piece.normals, piece.uvs, piece.colors])
    mesh = m3d.Mesh64(
        vert_properties=np.ascontiguousarray(props, dtype=np.float64),
        tri_verts=np.ascontiguousarray(faces, dtype=np.uint64),
        merge_from_vert=np.ascontiguousarray(merge_from, dtype=np.uint64),
        merge_to_vert=np.ascontiguousarray(weld[merge_from], dtype=np.uint64),
        run_index=np.ascontiguousarray(starts * 3, dtype=np.uint64),
        run_original_id=np.asarray(ids, dtype=np.uint32),
    )
    out = m3d.Manifold(mesh)
    if out.status() != m3d.Error.NoError:
        raise EngineError(f"piece of cell {piece.cell} is not a manifold: {out.status().name}")
    return out


def merge_small(
    pieces: list[Piece], cells: dict[int, Cell], run_material: dict[int, int], threshold: float
) -> list[Piece]:
    """Merge every piece under ``threshold`` volume into the neighbour it shares most area with.

    Volume is conserved: a merge is the exact union of two pieces that touch
    along a crack. A small piece that touches nothing (a separate body) stays.
    """
    if threshold <= 0:
        return pieces
    material_ids = {m: oid for oid, m in run_material.items()}
    interior_id = m3d.Manifold.reserve_ids(1)
    pieces = list(pieces)
    total = sum(p.volume for p in pieces)
    members: list[list[int]] = [[p.cell] for p in pieces]
    while True:
        graph = contact_graph(pieces)
        small = sorted((p.volume, k) for k, p in enumerate(pieces) if p.volume < threshold)
        target = None
        for _, k in small:
            best = max(
                ((area, b if a == k else a) for (a, b), area in graph.items() if k in (a, b)),
                default=None,
            )
            if best is not None:
                target = (k, best[1])
                break
        if target is None:
            return pieces
        k, into = target
        union = _to_manifold(pieces[into], material_ids, interior_id) + _to_manifold(
            pieces[k], material_ids, interior_id
        )
        group = members[into] + members[k]
        # near-coincident crack faces can leave zero-volume slivers next to the union: drop that dust
        solids = [c for c in union.decompose() if c.volume() > TOL.dust_volume * total]
        if len(solids) != 1:
            raise EngineError("merging a small piece did not give one solid")
        union = solids[0]
        merged = read_piece(union, pieces[into].cell, [cells[c] for c in group], run_material)
        if merged is None:
            raise EngineError("merging a small piece did not give one solid")
        merged.volume = float(union.volume())
        pieces[into] = merged
        members[into] = group
        del pieces[k]
        del members[k]


def simplify(piece: Piece, ratio: float) -> tuple[Piece, bool]:
    """Simplify the exterior of a piece, keeping its cut faces and their boundary exactly.

    Exterior attributes of the new vertices come from the nearest original
    exterior vertex. Returns (piece, True), or the piece unchanged and False
    when the result would not be closed.
    """
    ext = np.flatnonzero(piece.face_material != INTERIOR)
    if ratio >= 1 or len(ext) < 16:
        return piece, False
    weld = weld_by_position(piece.positions)
    ext_faces = weld[piece.faces[ext]]
    used, local = np.unique(ext_faces, return_inverse=True)
    local = local.reshape(-1, 3)
    pts, tris = fast_simplification.simplify(
        piece.positions[used].astype(np.float64),
        local.astype(np.int64),
        target_reduction=1.0 - ratio,
        preserve_border=True,
    )
    tris = np.asarray(tris, dtype=np.int64)
    pts = np.asarray(pts, dtype=np.float64)
    if len(tris) == 0:
        return piece, False
    # material of a new face: that of the original exterior face nearest its centroid
    orig_centroids = piece.positions[piece.faces[ext]].mean(axis=1)
    _, face_near = cKDTree(orig_centroids).query(pts[tris].mean(axis=1))
    _, vert_near = cKDTree(piece.positions[piece.faces[ext]].reshape(-1, 3)).query(pts)
    corner = piece.faces[ext].reshape(-1)[vert_near]
    interior = np.flatnonzero(piece.face_material == INTERIOR)
    n_new = len(pts)
    positions = np.vstack([pts, piece.positions])
    normals = np.vstack([piece.normals[corner], piece.normals])
    uvs = np.vstack([piece.uvs[corner], piece.uvs])
    colors = np.vstack([piece.colors[corner], piece.colors])
    faces = np.vstack([tris, piece.faces[interior] + n_new])
    topo = topology(positions, weld_by_position(positions)[faces])
    if not topo.closed or topo.misoriented_edges or abs(topo.volume - piece.volume) > 0.5 * abs(piece.volume):
        return piece, False
    return (
        Piece(
            cell=piece.cell,
            positions=positions,
            faces=faces,
            normals=normals,
            uvs=uvs,
            colors=colors,
            face_material=np.concatenate([piece.face_material[ext][face_near], piece.face_material[interior]]),
            face_neighbour=np.concatenate([np.full(len(tris), -3), piece.face_neighbour[interior]]),
            face_normal=np.vstack([np.zeros((len(tris), 3)), piece.face_normal[interior]]),
            volume=topo.volume,
        ),
        True,
    )

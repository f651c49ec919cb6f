"""Per-piece metadata: mass properties, areas and the contact (support) graph."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .geometry import cross, mass_properties_many, stable_order, triangle_areas
from .model import F64, INTERIOR, Piece


@dataclass
class PieceInfo:
    id: int
    cell: int
    site: list[float]
    volume: float
    mass: float
    centroid: list[float]
    bounds: list[list[float]]
    inertia: list[list[float]]
    surface_area: float
    interior_area: float
    triangles: int
    neighbours: list[dict[str, float | int]] = field(default_factory=list)


def piece_infos(pieces: list[Piece], sites: F64, density: float) -> list[PieceInfo]:
    """What the manifest says about every piece; mass properties for all pieces in one pass."""
    props, areas = mass_properties_many([p.positions for p in pieces], [p.faces for p in pieces], density)
    counts = np.array([len(p.faces) for p in pieces], dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    interior_all = np.concatenate([p.face_material == INTERIOR for p in pieces]) if pieces else np.zeros(0, bool)
    inner = np.add.reduceat(np.where(interior_all, areas, 0.0), starts) if pieces else np.zeros(0)
    whole = np.add.reduceat(areas, starts) if pieces else np.zeros(0)
    # plain floats for the manifest, converted once for all pieces
    centroid, inertia = props.centroid.tolist(), props.inertia.tolist()
    lo, hi = props.lo.tolist(), props.hi.tolist()
    site = sites.tolist()
    outer, inner_area = (whole - inner).tolist(), inner.tolist()
    out = []
    for k, piece in enumerate(pieces):
        out.append(
            PieceInfo(
                id=k,
                cell=piece.cell,
                site=site[piece.cell],
                volume=piece.volume,
                mass=piece.volume * density,
                centroid=centroid[k],
                bounds=[lo[k], hi[k]],
                inertia=inertia[k],
                surface_area=outer[k],
                interior_area=inner_area[k],
                triangles=len(piece.faces),
            )
        )
    return out


def contact_graph(pieces: list[Piece]) -> dict[tuple[int, int], float]:
    """Shared contact area of every touching pair (p, q), p < q, by piece index, in key order.

    Two pieces touch where their cut faces lie on the same crack plane and overlap.
    When a cell has a single island facing the crack the faces coincide exactly;
    with several islands each face is assigned to the island whose faces contain
    its centroid. The area is the mean of both sides' measurements.
    """
    if not pieces:
        return {}
    n_pieces = len(pieces)
    cell = np.array([p.cell for p in pieces], dtype=np.int64)
    n_cells = int(cell.max()) + 1
    counts = np.array([len(p.faces) for p in pieces])
    face_start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    vert_start = np.concatenate([[0], np.cumsum([len(p.positions) for p in pieces])[:-1]])
    material = np.concatenate([p.face_material for p in pieces])
    neighbour = np.concatenate([p.face_neighbour for p in pieces])
    chosen = np.flatnonzero((material == INTERIOR) & (neighbour >= 0) & (neighbour < n_cells))
    owner = np.repeat(np.arange(n_pieces), counts)[chosen]
    positions = np.concatenate([p.positions for p in pieces])
    faces = np.concatenate([p.faces + v for p, v in zip(pieces, vert_start, strict=True)])[chosen]
    areas = triangle_areas(positions[faces])
    # groups: the cut faces of piece a towards cell j, with their summed area
    key = owner * n_cells + neighbour[chosen]
    order, ks = stable_order(key)
    bounds = np.concatenate([[0], np.flatnonzero(ks[1:] != ks[:-1]) + 1, [len(ks)]]) if len(ks) else np.zeros(1, int)
    g_key = ks[bounds[:-1]]
    g_piece, g_cell = g_key // n_cells, g_key % n_cells
    g_area = np.add.reduceat(areas[order], bounds[:-1]) if len(ks) else np.zeros(0)

    # across from group (a, j): the pieces b of cell j with a group towards a's cell
    def has(b: np.ndarray, c: np.ndarray) -> np.ndarray:
        want = b * n_cells + c
        at = np.minimum(np.searchsorted(g_key, want), max(len(g_key) - 1, 0))
        return (g_key[at] == want) if len(g_key) else np.zeros(len(want), dtype=bool)

    per_cell = np.bincount(cell, minlength=n_cells)
    only = np.full(n_cells, -1, dtype=np.int64)
    only[cell[per_cell[cell] == 1]] = np.flatnonzero(per_cell[cell] == 1)
    single = per_cell[g_cell] == 1
    b_single = only[g_cell]
    ok = single & has(b_single, cell[g_piece])
    pair_a, pair_b, pair_area = [g_piece[ok]], [b_single[ok]], [g_area[ok]]
    # several islands of cell j face the crack: each face goes to the island that contains it
    by_cell: dict[int, list[int]] = {}
    for k in np.flatnonzero(per_cell[cell] > 1).tolist():
        by_cell.setdefault(int(cell[k]), []).append(k)
    local = chosen - face_start[owner]
    for g in np.flatnonzero(~single).tolist():
        a, j = int(g_piece[g]), int(g_cell[g])
        candidates = [b for b in by_cell.get(j, []) if has(np.array([b]), cell[a : a + 1])[0]]
        if not candidates:
            continue
        sel = local[order[bounds[g] : bounds[g + 1]]]
        face_area = areas[order[bounds[g] : bounds[g + 1]]]
        if len(candidates) == 1:
            pair_a.append(np.array([a]))
            pair_b.append(np.array([candidates[0]]))
            pair_area.append(np.array([face_area.sum()]))
            continue
        p = pieces[a]
        centroids = p.positions[p.faces[sel]].mean(axis=1)
        found = np.full(len(sel), -1)
        for b in candidates:
            q = pieces[b]
            gb = int(np.searchsorted(g_key, b * n_cells + cell[a]))
            q_sel = local[order[bounds[gb] : bounds[gb + 1]]]
            inside = _points_in_triangles(centroids, q.positions[q.faces[q_sel]])
            found[(found < 0) & inside] = b
        for b in candidates:
            area = float(face_area[found == b].sum())
            if area > 0:
                pair_a.append(np.array([a]))
                pair_b.append(np.array([b]))
                pair_area.append(np.array([area]))
    ma = np.concatenate(pair_a).astype(np.int64)
    mb = np.concatenate(pair_b).astype(np.int64)
    marea = np.concatenate(pair_area).astype(np.float64)
    # both sides measured the contact: the area is their mean (one side alone counts as it is)
    fwd = ma * n_pieces + mb
    rev = mb * n_pieces + ma
    by_key, fwd_sorted = stable_order(fwd)
    at = np.minimum(np.searchsorted(fwd_sorted, rev), len(fwd) - 1) if len(fwd) else np.zeros(0, int)
    mirrored = by_key[at] if len(fwd) else at
    has_mirror = fwd[mirrored] == rev if len(fwd) else np.zeros(0, bool)
    other = np.where(has_mirror, marea[mirrored], marea)
    keep = (ma < mb) | ~has_mirror
    lo, hi = np.minimum(ma, mb)[keep], np.maximum(ma, mb)[keep]
    mean = 0.5 * (marea[keep] + other[keep])
    graph: dict[tuple[int, int], float] = {}
    for k in np.lexsort((hi, lo)).tolist():
        graph.setdefault((int(lo[k]), int(hi[k])), float(mean[k]))
    return graph


def _points_in_triangles(points: F64, tri: F64) -> np.ndarray:
    """Which of the coplanar ``points`` (n, 3) lie in any of the triangles (m, 3, 3)."""
    if len(tri) == 0 or len(points) == 0:
        return np.zeros(len(points), dtype=bool)
    # project along the plane normal's largest axis: coplanar shapes stay non-degenerate in 2D
    e1, e2 = tri[0, 1] - tri[0, 0], tri[0, 2] - tri[0, 0]
    normal = np.abs(cross(e1, e2))
    u, v = [(1, 2), (2, 0), (0, 1)][int(np.argmax(normal))]
    ax, ay = tri[:, 0, u], tri[:, 0, v]
    bx, by = tri[:, 1, u], tri[:, 1, v]
    cx, cy = tri[:, 2, u], tri[:, 2, v]
    out = np.zeros(len(points), dtype=bool)
    eps = 1e-12
    for s in range(0, len(points), 256):
        px, py = points[s : s + 256, u, None], points[s : s + 256, v, None]
        d1 = (bx - ax) * (py - ay) - (by - ay) * (px - ax)
        d2 = (cx - bx) * (py - by) - (cy - by) * (px - bx)
        d3 = (ax - cx) * (py - cy) - (ay - cy) * (px - cx)
        has_neg = (d1 < -eps) | (d2 < -eps) | (d3 < -eps)
        has_pos = (d1 > eps) | (d2 > eps) | (d3 > eps)
        out[s : s + 256] = (~(has_neg & has_pos)).any(axis=1)
    return out

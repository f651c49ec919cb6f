"""Per-piece metadata: mass properties, areas and the contact (support) graph."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .cut import INTERIOR, Piece
from .geometry import mass_properties_many, triangle_areas
from .model import F64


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
    out = []
    for k, (piece, mp) in enumerate(zip(pieces, props, strict=True)):
        lo, hi = piece.positions.min(axis=0), piece.positions.max(axis=0)
        out.append(
            PieceInfo(
                id=k,
                cell=piece.cell,
                site=[float(x) for x in sites[piece.cell]],
                volume=piece.volume,
                mass=piece.volume * density,
                centroid=mp.centroid.tolist(),
                bounds=[lo.tolist(), hi.tolist()],
                inertia=mp.inertia.tolist(),
                surface_area=float(whole[k] - inner[k]),
                interior_area=float(inner[k]),
                triangles=len(piece.faces),
            )
        )
    return out


def contact_graph(pieces: list[Piece]) -> dict[tuple[int, int], float]:
    """Shared contact area of every touching pair (p, q), p < q, by piece index.

    Two pieces touch where their cut faces lie on the same crack plane and overlap.
    When a cell has a single island facing the crack the faces coincide exactly;
    with several islands each face is assigned to the island whose faces contain
    its centroid. The area is the mean of both sides' measurements.
    """
    by_cell: dict[int, list[int]] = {}
    for k, p in enumerate(pieces):
        by_cell.setdefault(p.cell, []).append(k)
    # area each piece shows towards each neighbouring cell, for all pieces in one pass
    toward: list[dict[int, tuple[F64, np.ndarray]]] = [{} for _ in pieces]
    if pieces:
        counts = np.array([len(p.faces) for p in pieces])
        face_start = np.concatenate([[0], np.cumsum(counts)[:-1]])
        vert_start = np.concatenate([[0], np.cumsum([len(p.positions) for p in pieces])[:-1]])
        material = np.concatenate([p.face_material for p in pieces])
        neighbour = np.concatenate([p.face_neighbour for p in pieces])
        chosen = np.flatnonzero((material == INTERIOR) & (neighbour >= 0))
        owner = np.repeat(np.arange(len(pieces)), counts)[chosen]
        positions = np.concatenate([p.positions for p in pieces])
        faces = np.concatenate([p.faces + v for p, v in zip(pieces, vert_start, strict=True)])[chosen]
        areas = triangle_areas(positions[faces])
        nb = neighbour[chosen]
        order = np.lexsort((nb, owner))
        key_o, key_n = owner[order], nb[order]
        cuts = np.flatnonzero((key_o[1:] != key_o[:-1]) | (key_n[1:] != key_n[:-1])) + 1
        bounds = np.concatenate([[0], cuts, [len(order)]])
        local = chosen - face_start[owner]
        for g in range(len(bounds) - 1):
            sel = order[bounds[g] : bounds[g + 1]]
            if len(sel):
                toward[int(key_o[bounds[g]])][int(key_n[bounds[g]])] = (areas[sel], local[sel])
    measured: dict[tuple[int, int], float] = {}
    for a, p in enumerate(pieces):
        for j, (areas, sel) in toward[a].items():
            candidates = [b for b in by_cell.get(j, []) if p.cell in toward[b]]
            if not candidates:
                continue
            if len(candidates) == 1:
                measured[(a, candidates[0])] = float(areas.sum())
                continue
            centroids = p.positions[p.faces[sel]].mean(axis=1)
            owner = np.full(len(sel), -1)
            for b in candidates:
                q = pieces[b]
                q_sel = toward[b][p.cell][1]
                inside = _points_in_triangles(centroids, q.positions[q.faces[q_sel]])
                owner[(owner < 0) & inside] = b
            for b in candidates:
                area = float(areas[owner == b].sum())
                if area > 0:
                    measured[(a, b)] = area
    graph: dict[tuple[int, int], float] = {}
    for (a, b), area in measured.items():
        key = (min(a, b), max(a, b))
        if key in graph:
            continue
        other = measured.get((b, a), area)
        graph[key] = 0.5 * (area + other)
    return graph


def _points_in_triangles(points: F64, tri: F64) -> np.ndarray:
    """Which of the coplanar ``points`` (n, 3) lie in any of the triangles (m, 3, 3)."""
    if len(tri) == 0 or len(points) == 0:
        return np.zeros(len(points), dtype=bool)
    n = np.cross(tri[0, 1] - tri[0, 0], tri[0, 2] - tri[0, 0])
    n /= np.linalg.norm(n) or 1.0
    ref = np.array([1.0, 0, 0]) if abs(n[2]) > 0.9 else np.array([0, 0, 1.0])
    t1 = np.cross(n, ref)
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(t1, n)
    P = np.stack([points @ t1, points @ t2], axis=1)
    T = np.stack([tri @ t1, tri @ t2], axis=2)  # (m, 3, 2)
    out = np.zeros(len(points), dtype=bool)
    for s in range(0, len(P), 256):
        p = P[s : s + 256, None, :]
        a, b, c = T[None, :, 0], T[None, :, 1], T[None, :, 2]

        d1, d2, d3 = _side(a, b, p), _side(b, c, p), _side(c, a, p)
        eps = 1e-12
        has_neg = (d1 < -eps) | (d2 < -eps) | (d3 < -eps)
        has_pos = (d1 > eps) | (d2 > eps) | (d3 > eps)
        out[s : s + 256] = (~(has_neg & has_pos)).any(axis=1)
    return out


def _side(u: F64, v: F64, p: F64) -> F64:
    """Twice the signed area of (u, v, p): which side of the line u→v the point p is on."""
    return (v[..., 0] - u[..., 0]) * (p[..., 1] - u[..., 1]) - (v[..., 1] - u[..., 1]) * (p[..., 0] - u[..., 0])

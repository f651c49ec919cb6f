"""Clip: mesh ∩ convex cell by plane clipping in numpy, every cell at once.

A Voronoi cell is convex, so a piece is the mesh clipped by the cell's planes plus a cap on
each plane where the cell lies inside the mesh. This module does that without the geometry
kernel; the kernel path (``cut.py``) stays the checked fallback for any cell whose result
does not pass the checks below, and for non-convex (noisy) cells.

**Triangles.** A triangle whose corners lie strictly inside one cell (``band.vertex_cells``)
goes to that cell whole. Every other triangle is clipped (Sutherland–Hodgman) by each cell
whose box it meets, one plane at a time, but only by the planes that have a corner of it
outside: the others cannot cut it. Each polygon edge carries a label, the triangle edge it is
part of or the plane it lies on, and a new vertex is computed from what it is, not from the
polygon at hand: a point on a triangle edge from that edge's two (welded) corners in a fixed
order, so the two triangles that share the edge, and the two cells that share the plane (whose
planes are exact negations), get the very same point; a point where two planes meet inside a
triangle exists once. A point exactly on a plane belongs to the cell of the lower index, so it
is never in both.

**Caps.** The polygon edges that lie on plane j of a cell are the mesh's cross-section within
the cell's face F_j. Reversed and chained they form closed loops and paths whose ends lie on
F_j's border, on the line where plane j meets plane k. Walking F_j's border counter-clockwise
from the end of a path to the start of the next, through the face's corners between them,
closes the cap's outer loops; the corners passed are inside the mesh, the others outside, which
also decides the faces no path touches (whole caps or none) and the cells no triangle meets
(whole cells or none), through corners shared between faces and cells. Loops are triangulated
in the plane (a convex loop by a fan, any other by manifold3d's polygon triangulation).

**Checks.** Every edge of a cell's output, welded by exact position, is used once in each
direction (closed and consistently wound), and every path's ends alternate along its face's
border; a cell that fails either goes to the kernel. ``cut.py`` also checks that the volumes
sum to the input's.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from . import kernel
from .band import vertex_cells
from .cells import Cell
from .geometry import edge_key, edge_runs, exact_classes, ragged_arange, stable_order
from .interior import tangent_frame
from .model import F64, I64, INTERIOR, Piece, Surface

Bools = npt.NDArray[np.bool_]
#: a polygon edge's label: 0..2 the triangle's edges (corner e to e + 1), PLANE + j plane j of its cell
PLANE = 3


@dataclass
class _Planes:
    """The planes of every cell, flat: plane g belongs to cell ``owner[g]`` at slot g - start[cell]."""

    normals: F64  # (G, 3)
    offsets: F64  # (G,)
    neighbours: I64  # (G,) the site across, or a negative id
    owner: I64  # (G,) position in ``cells``
    start: I64  # (K + 1,)
    #: a point exactly on plane g is inside its owner (the cell of the lower index owns it)
    owns_on_plane: Bools  # (G,)

    @classmethod
    def of(cls, cells: list[Cell]) -> _Planes:
        counts = np.array([len(c.offsets) for c in cells], dtype=np.int64)
        owner = np.repeat(np.arange(len(cells)), counts)
        neighbours = np.concatenate([c.neighbours for c in cells]).astype(np.int64)
        index = np.array([c.index for c in cells], dtype=np.int64)[owner]
        return cls(
            normals=np.vstack([c.normals for c in cells]),
            offsets=np.concatenate([c.offsets for c in cells]),
            neighbours=neighbours,
            owner=owner,
            start=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
            owns_on_plane=(neighbours < 0) | (index < neighbours),
        )


def _dist(x: F64, y: F64, z: F64, n: F64, o: F64) -> F64:
    """Signed distances (positive outside) with one fixed order of operations: a plane and its
    negation give exactly negated distances, and a point gets the same distance wherever it is
    classified."""
    return ((x * n[..., 0] + y * n[..., 1]) + z * n[..., 2]) - o


def _inside(d: F64, owns: Bools) -> Bools:
    return (d < 0) | ((d == 0) & owns)


@dataclass
class Clipped:
    """What the clipper made: pieces in cell order, and the cells it leaves to the kernel."""

    pieces: list[Piece]
    rest: list[Cell]


def clip_cells(
    surface: Surface, cells: list[Cell], margin: float, inside: Callable[[F64], npt.NDArray[np.bool_]]
) -> Clipped:
    """Every island of surface ∩ cell, for the convex ``cells``; ``inside`` is a point-in-solid
    test for the rare cell that no triangle meets and no neighbour decides."""
    positions = surface.positions[surface.weld]  # welded: one position per class
    faces = surface.faces
    welded = surface.weld[faces]
    planes = _Planes.of(cells)
    label = vertex_cells(surface.positions, np.flatnonzero(surface.weld == np.arange(len(surface.weld))), cells, margin)
    corner = label[welded]
    whole = (corner[:, 0] >= 0) & (corner[:, 0] == corner[:, 1]) & (corner[:, 1] == corner[:, 2])
    whole &= (welded[:, 0] != welded[:, 1]) & (welded[:, 1] != welded[:, 2]) & (welded[:, 2] != welded[:, 0])
    band = np.flatnonzero(~whole)
    pair_tri, pair_cell = _pairs(positions, welded, band, cells)
    polys = _clip(positions, welded, pair_tri, pair_cell, planes)
    ext = _exterior(surface, positions, welded, polys, whole, corner[:, 0])
    caps, failed = _caps(ext, planes, cells, inside)
    return _assemble(surface, cells, planes, ext, caps, failed)


def _pairs(positions: F64, welded: I64, band: I64, cells: list[Cell]) -> tuple[I64, I64]:
    """(triangle, cell) for every band triangle and every cell whose box its box meets."""
    if len(band) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    tri = positions[welded[band]]
    t_lo, t_hi = tri.min(axis=1), tri.max(axis=1)
    # sorted by the box's low x: the triangles that can reach a cell start within the widest
    # triangle's width below the cell's low x and end at its high x
    order = np.argsort(t_lo[:, 0], kind="stable")
    lo_sorted = t_lo[order, 0]
    widest = float(np.max(t_hi[:, 0] - t_lo[:, 0]))
    out_t: list[I64] = []
    out_c: list[I64] = []
    for k, cell in enumerate(cells):
        c_lo, c_hi = cell.lo, cell.hi
        a, b = np.searchsorted(lo_sorted, [c_lo[0] - widest, c_hi[0]], side="left")
        b = np.searchsorted(lo_sorted, c_hi[0], side="right")
        cand = order[a:b]
        meets = np.all((t_hi[cand] >= c_lo) & (t_lo[cand] <= c_hi), axis=1)
        sel = np.sort(cand[meets])
        out_t.append(band[sel])
        out_c.append(np.full(len(sel), k, dtype=np.int64))
    return np.concatenate(out_t), np.concatenate(out_c)


@dataclass
class _Polygons:
    """Clipped polygons, one per (triangle, cell) pair that kept some area.

    coords (q, v, 3), count (q,) vertices used; per vertex slot: ``corner`` the triangle corner
    it is (0..2) or -1, ``edge`` the triangle edge it lies on (0..2) or -1, ``plane`` the plane
    that made it (a global plane index) or -1; per edge slot (from vertex i to i + 1): ``label``.
    """

    tri: I64
    cell: I64
    coords: F64
    count: I64
    corner: I64
    edge: I64
    plane: I64
    label: I64


def _clip(positions: F64, welded: I64, pair_tri: I64, pair_cell: I64, planes: _Planes) -> _Polygons:
    """Sutherland–Hodgman on every pair at once, over the planes that can cut each pair."""
    q = len(pair_tri)
    corners = positions[welded[pair_tri]]  # (q, 3, 3)
    # which planes of its cell have a corner of the triangle outside (only those can cut it)
    width = int(np.max(np.diff(planes.start))) if len(planes.start) > 1 else 0
    slot = np.arange(width)
    g = planes.start[pair_cell][:, None] + slot[None, :]  # (q, width) global plane ids
    real = slot[None, :] < np.diff(planes.start)[pair_cell][:, None]
    g = np.where(real, g, 0)
    n, o, owns = planes.normals[g], planes.offsets[g], planes.owns_on_plane[g]
    d = np.stack([_dist(corners[:, c, 0:1], corners[:, c, 1:2], corners[:, c, 2:3], n, o) for c in range(3)], axis=2)
    ins = _inside(d, owns[:, :, None]) | ~real[:, :, None]
    outside: Bools = ~ins
    dropped = np.any(np.all(outside, axis=2), axis=1)  # wholly outside one plane: nothing of it in the cell
    cutting = np.any(outside, axis=2) & ~dropped[:, None]
    keep = ~dropped
    pair_tri, pair_cell, corners, cutting, g = pair_tri[keep], pair_cell[keep], corners[keep], cutting[keep], g[keep]
    q = len(pair_tri)
    # the planes that cut each pair, in slot order, one round per plane
    n_cut = cutting.sum(axis=1)
    order = np.argsort(~cutting, axis=1, kind="stable")
    cut_planes = np.take_along_axis(g, order, axis=1)
    v = 3 + int(n_cut.max()) if q else 3
    polys = _Polygons(
        tri=pair_tri,
        cell=pair_cell,
        coords=np.zeros((q, v, 3)),
        count=np.full(q, 3, dtype=np.int64),
        corner=np.full((q, v), -1, dtype=np.int64),
        edge=np.full((q, v), -1, dtype=np.int64),
        plane=np.full((q, v), -1, dtype=np.int64),
        label=np.full((q, v), -1, dtype=np.int64),
    )
    polys.coords[:, :3] = corners
    polys.corner[:, :3] = [0, 1, 2]
    polys.label[:, :3] = [0, 1, 2]
    for r in range(int(n_cut.max()) if q else 0):
        rows = np.flatnonzero(n_cut > r)
        _clip_round(positions, welded, polys, rows, cut_planes[rows, r], planes)
    alive = polys.count >= 3
    return _Polygons(
        polys.tri[alive],
        polys.cell[alive],
        polys.coords[alive],
        polys.count[alive],
        polys.corner[alive],
        polys.edge[alive],
        polys.plane[alive],
        polys.label[alive],
    )


def _clip_round(positions: F64, welded: I64, polys: _Polygons, rows: I64, plane: I64, planes: _Planes) -> None:
    """Clip polygons ``rows`` by one plane each (``plane``, global ids), in place."""
    coords, label, nv = polys.coords[rows], polys.label[rows], polys.count[rows]
    q, v = label.shape
    slot = np.arange(v)
    valid = slot[None, :] < nv[:, None]
    n, o = planes.normals[plane], planes.offsets[plane]
    d = _dist(coords[:, :, 0], coords[:, :, 1], coords[:, :, 2], n[:, None, :], o[:, None])
    ins = _inside(d, planes.owns_on_plane[plane][:, None]) & valid
    nxt = (slot[None, :] + 1) % np.maximum(nv, 1)[:, None]
    ins_b = np.take_along_axis(ins, nxt, axis=1)
    crossing = valid & (ins != ins_b)
    per = ins.astype(np.int64) + crossing
    first = np.cumsum(per, axis=1) - per
    out_coords = np.zeros_like(coords)
    out_corner, out_edge, out_plane, out_label = (np.full_like(label, -1) for _ in range(4))
    # a vertex inside stays, with what it is and the label of its edge
    qa, ia = np.nonzero(ins)
    at = first[qa, ia]
    ra = rows[qa]
    out_coords[qa, at] = coords[qa, ia]
    out_corner[qa, at] = polys.corner[ra, ia]
    out_edge[qa, at] = polys.edge[ra, ia]
    out_plane[qa, at] = polys.plane[ra, ia]
    out_label[qa, at] = label[qa, ia]
    # an edge that crosses the plane gets a new vertex there
    qx, ix = np.nonzero(crossing)
    at = first[qx, ix] + ins[qx, ix]
    lab = label[qx, ix]
    on_edge = lab < PLANE
    x = np.empty((len(qx), 3))
    # a point on a triangle edge: from the edge's welded corners, lower id first (the same point
    # in both triangles of the edge and both cells of the plane)
    e = np.flatnonzero(on_edge)
    if len(e):
        tri = welded[polys.tri[rows[qx[e]]]]
        a = tri[np.arange(len(e)), lab[e]]
        b = tri[np.arange(len(e)), (lab[e] + 1) % 3]
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        pa, pb = positions[lo], positions[hi]
        ne, oe = n[qx[e]], o[qx[e]]
        da = _dist(pa[:, 0], pa[:, 1], pa[:, 2], ne, oe)
        db = _dist(pb[:, 0], pb[:, 1], pb[:, 2], ne, oe)
        x[e] = pa + (da / (da - db))[:, None] * (pb - pa)
    # a point where two planes meet inside the triangle: made once, from the polygon's edge
    f = np.flatnonzero(~on_edge)
    if len(f):
        a_, b_ = coords[qx[f], ix[f]], coords[qx[f], nxt[qx[f], ix[f]]]
        da, db = d[qx[f], ix[f]], d[qx[f], nxt[qx[f], ix[f]]]
        x[f] = a_ + (da / (da - db))[:, None] * (b_ - a_)
    out_coords[qx, at] = x
    out_edge[qx, at] = np.where(on_edge, lab, -1)
    out_plane[qx, at] = plane[qx]
    # leaving the half-space: the new edge runs along the plane; entering: along the old edge
    out_label[qx, at] = np.where(ins[qx, ix], PLANE + plane[qx], lab)
    polys.coords[rows], polys.corner[rows], polys.edge[rows] = out_coords, out_corner, out_edge
    polys.plane[rows], polys.label[rows], polys.count[rows] = out_plane, out_label, per.sum(axis=1)


@dataclass
class _Exterior:
    """The exterior triangles of every cell: whole ones and fans of the clipped polygons.

    cell (t,), props (vertices (u, NPROP)), faces (t, 3) into props, material (t,);
    cap edges: per plane edge of a polygon, reversed (from its end to its start), with the plane
    (global id), its ends as positions, and at each end the label of the polygon edge beyond it.
    """

    cell: I64
    props: F64
    faces: I64
    material: I64
    cap_plane: I64
    cap_from: F64
    cap_to: F64
    cap_from_label: I64  # the polygon edge after the cap edge's start (its polygon end)
    cap_to_label: I64  # the polygon edge before the cap edge's end (its polygon start)
    cells_met: Bools  # (K,) cells that got any triangle
    n_whole: int  # faces[:n_whole] are whole triangles, the rest fans of clipped polygons


def _exterior(
    surface: Surface, positions: F64, welded: I64, polys: _Polygons, whole: Bools, whole_cell: I64
) -> _Exterior:
    s = surface
    props_of = np.hstack([positions[s.weld], s.normals, s.uvs, s.colors])  # per original vertex
    n_orig = len(props_of)
    # whole triangles keep their vertices
    w = np.flatnonzero(whole)
    q, v = polys.corner.shape
    slot = np.arange(v)
    valid = slot[None, :] < polys.count[:, None]
    tri_faces = s.faces[polys.tri]  # (q, 3) original vertex ids
    # vertex ids of polygon slots: a corner is its original vertex; an edge point is shared by the
    # triangles of the edge (key: the edge's original ends and the plane); a point inside is its own
    is_corner = valid & (polys.corner >= 0)
    is_edge = valid & (polys.corner < 0) & (polys.edge >= 0)
    is_inner = valid & (polys.corner < 0) & (polys.edge < 0)
    vid = np.full((q, v), -1, dtype=np.int64)
    qc, ic = np.nonzero(is_corner)
    vid[qc, ic] = tri_faces[qc, polys.corner[qc, ic]]
    qe, ie = np.nonzero(is_edge)
    ea = tri_faces[qe, polys.edge[qe, ie]]
    eb = tri_faces[qe, (polys.edge[qe, ie] + 1) % 3]
    n_planes = int(polys.plane.max()) + 1 if len(qe) else 1
    key = (np.minimum(ea, eb) * n_orig + np.maximum(ea, eb)) * n_planes + polys.plane[qe, ie]
    uniq, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    vid[qe, ie] = n_orig + inverse.reshape(-1)
    qi, ii = np.nonzero(is_inner)
    vid[qi, ii] = n_orig + len(uniq) + np.arange(len(qi))
    # properties of the new points: barycentric in their triangle (positions exact as computed)
    new_q = np.concatenate([qe[first], qi])
    new_i = np.concatenate([ie[first], ii])
    new_props = _interpolate(props_of, tri_faces[new_q], polys.coords[new_q, new_i])
    props = np.vstack([props_of, new_props])
    # fans of the polygons
    fan_n = np.maximum(polys.count - 2, 0)
    fq = np.repeat(np.arange(q), fan_n)
    fk = ragged_arange(fan_n) + 1
    fan = np.stack([vid[fq, 0], vid[fq, fk], vid[fq, fk + 1]], axis=1)
    faces = np.vstack([s.faces[w], fan])
    cell = np.concatenate([whole_cell[w], polys.cell[fq]])
    material = np.concatenate([s.face_material[w], s.face_material[polys.tri[fq]]])
    # the edges along planes, reversed: the caps' borders
    qp, ip = np.nonzero(valid & (polys.label >= PLANE))
    nxt = (ip + 1) % polys.count[qp]
    prv = (ip - 1) % polys.count[qp]
    met = np.zeros(int(max(cell.max(initial=-1), polys.cell.max(initial=-1))) + 1, dtype=bool)
    met[cell] = True
    return _Exterior(
        cell=cell,
        props=props,
        faces=faces,
        material=material,
        cap_plane=polys.label[qp, ip] - PLANE,
        cap_from=polys.coords[qp, nxt],
        cap_to=polys.coords[qp, ip],
        cap_from_label=polys.label[qp, nxt],
        cap_to_label=polys.label[qp, prv],
        cells_met=met,
        n_whole=len(w),
    )


def _interpolate(props: F64, corners: I64, points: F64) -> F64:
    """Properties at ``points`` (k, 3) inside triangles of original vertices ``corners`` (k, 3)."""
    if len(points) == 0:
        return np.zeros((0, props.shape[1]))
    a, b, c = (props[corners[:, i], :3] for i in range(3))
    e1, e2, ep = b - a, c - a, points - a
    d11 = np.einsum("ij,ij->i", e1, e1)
    d12 = np.einsum("ij,ij->i", e1, e2)
    d22 = np.einsum("ij,ij->i", e2, e2)
    dp1 = np.einsum("ij,ij->i", ep, e1)
    dp2 = np.einsum("ij,ij->i", ep, e2)
    den = d11 * d22 - d12 * d12
    safe = np.where(den == 0, 1.0, den)
    wb = (d22 * dp1 - d12 * dp2) / safe
    wc = (d11 * dp2 - d12 * dp1) / safe
    wa = 1.0 - wb - wc
    out = wa[:, None] * props[corners[:, 0]] + wb[:, None] * props[corners[:, 1]] + wc[:, None] * props[corners[:, 2]]
    out[:, :3] = points
    n = out[:, 3:6]
    length = np.linalg.norm(n, axis=1, keepdims=True)
    out[:, 3:6] = np.divide(n, length, out=n.copy(), where=length > 0)  # as the kernel renormalises
    return out


@dataclass
class _Caps:
    """Cap triangles: cell (t,) position in ``cells``, plane (t,) global id, corners (t, 3, 3)."""

    cell: I64
    plane: I64
    tris: F64


class _CapFailed(Exception):
    """A cell whose caps cannot be trusted: the kernel cuts it."""


#: a cell corner lies on a plane of its cell within this (× the cell's size)
_ON_FACE = 1e-9


@dataclass
class _Rings:
    """Every face of every cell: its corners counter-clockwise about its outward normal.

    Face g's corners are ``corner[start[g]:start[g + 1]]`` (ids into ``points``); the ring edge
    from the r-th to the next lies on plane ``edge_plane`` (global id, -1 if none); ``u``, ``w``
    (G, 3) span each plane, counter-clockwise about its normal.
    """

    start: I64
    corner: I64
    edge_plane: I64
    u: F64
    w: F64


def _rings(cells: list[Cell], planes: _Planes) -> tuple[_Rings, F64, I64]:
    """The faces' rings, and the cells' corners as points (positions, owner cell)."""
    verts, owner_v, inc_v, inc_g = [], [], [], []
    base = 0
    for k, cell in enumerate(cells):
        v = cell.vertices
        tol = _ON_FACE * (float(np.ptp(v, axis=0).max()) or 1.0)
        on_v, on_p = np.nonzero(np.abs(v @ cell.normals.T - cell.offsets) <= tol)
        verts.append(v)
        owner_v.append(np.full(len(v), k, dtype=np.int64))
        inc_v.append(on_v + base)
        inc_g.append(on_p + planes.start[k])
        base += len(v)
    points = np.vstack(verts)
    owner = np.concatenate(owner_v)
    iv, ig = np.concatenate(inc_v), np.concatenate(inc_g)
    t1, t2 = tangent_frame(planes.normals)
    u, w = t1, -t2  # (u, w, n) right-handed: counter-clockwise about n
    n_planes = len(planes.offsets)
    count = np.bincount(ig, minlength=n_planes)
    sums = np.stack([np.bincount(ig, weights=points[iv, c], minlength=n_planes) for c in range(3)], axis=1)
    centre = sums / np.maximum(count, 1)[:, None]
    rel = points[iv] - centre[ig]
    angle = np.arctan2(np.einsum("ij,ij->i", rel, w[ig]), np.einsum("ij,ij->i", rel, u[ig]))
    order = np.lexsort((angle, ig))
    ring_g, ring_v = ig[order], iv[order]
    start = np.searchsorted(ring_g, np.arange(n_planes + 1))
    # the plane each ring edge lies on: the other plane both its corners are on
    nxt = np.arange(len(ring_v)) + 1
    last = np.flatnonzero(np.diff(np.append(ring_g, -1)) != 0)
    nxt[last] = start[ring_g[last]]
    # per ring edge (a, b) on face g: the planes of a, other than g, that b is on too (the least)
    n_pts = len(points)
    inc_order = np.lexsort((ig, iv))
    by_v, by_g = iv[inc_order], ig[inc_order]
    v_start = np.searchsorted(by_v, np.arange(n_pts + 1))
    a, b = ring_v, ring_v[nxt]
    cand_n = v_start[a + 1] - v_start[a]
    edge = np.repeat(np.arange(len(a)), cand_n)
    cand = by_g[v_start[a][edge] + ragged_arange(cand_n)]
    member = np.sort(iv.astype(np.int64) * n_planes + ig)
    want = b[edge].astype(np.int64) * n_planes + cand
    at = np.minimum(np.searchsorted(member, want), max(len(member) - 1, 0))
    ok = (member[at] == want) & (cand != ring_g[edge])
    edge_plane = np.full(len(ring_v), n_planes, dtype=np.int64)
    np.minimum.at(edge_plane, edge[ok], cand[ok])
    edge_plane[edge_plane == n_planes] = -1
    return _Rings(start.astype(np.int64), ring_v.astype(np.int64), edge_plane, u, w), points, owner


def _caps(
    ext: _Exterior, planes: _Planes, cells: list[Cell], inside: Callable[[F64], npt.NDArray[np.bool_]]
) -> tuple[_Caps, set[int]]:
    """The caps of every cell, and the cells (positions in ``cells``) whose caps failed."""
    rings, corner_pos, corner_cell = _rings(cells, planes)
    n_corner = len(corner_pos)
    # one id per distinct point of a cell: cap edge ends and cell corners (ids below n_corner)
    n_edges = len(ext.cap_plane)
    edge_cell = planes.owner[ext.cap_plane]
    pts = np.vstack([corner_pos, ext.cap_from, ext.cap_to])
    pt_cell = np.concatenate([corner_cell, edge_cell, edge_cell])
    first, inverse = exact_classes(np.column_stack([pt_cell.astype(np.float64), pts]))
    # ids: a point's first occurrence; corners keep their own index when they coincide with nothing earlier
    point_id = first[inverse]
    frm_id, to_id = point_id[n_corner : n_corner + n_edges], point_id[n_corner + n_edges :]
    ring_id = point_id[rings.corner]
    # where each path end lies along its face's border: on the ring edge of the plane it meets
    frm_pos = _border_position(rings, ext.cap_plane, ext.cap_from, ext.cap_from_label, pts)
    to_pos = _border_position(rings, ext.cap_plane, ext.cap_to, ext.cap_to_label, pts)
    failed: set[int] = set()
    status: dict[int, dict[int, bool]] = {}  # per cell: corner point id -> inside the mesh
    loops: list[tuple[int, list[int]]] = []  # (face, point ids counter-clockwise)
    crossed: set[int] = set()
    only_loops: dict[int, list[list[int]]] = {}
    edges_of = _group(ext.cap_plane)
    owners = planes.owner.tolist()
    frm_l, to_l, fp_l, tp_l = frm_id.tolist(), to_id.tolist(), frm_pos.tolist(), to_pos.tolist()
    for g, edges in edges_of.items():
        k = owners[g]
        if k in failed:
            continue
        ring = ring_id[rings.start[g] : rings.start[g + 1]].tolist()
        try:
            if len(ring) < 3:
                raise _CapFailed("a face without area")
            el = edges.tolist()
            face_loops, corner_in = _walk(
                ring, [frm_l[e] for e in el], [to_l[e] for e in el], [fp_l[e] for e in el], [tp_l[e] for e in el]
            )
        except _CapFailed:
            failed.add(k)
            continue
        if corner_in is None:
            only_loops[g] = face_loops
            continue
        seen = status.setdefault(k, {})
        for c, value in corner_in.items():
            if seen.setdefault(c, value) != value:
                failed.add(k)
        crossed.add(g)
        loops.extend((g, lp) for lp in face_loops)
    # the other faces are wholly inside or outside (but for closed loops), as their corners are
    met = np.zeros(len(cells), dtype=bool)
    met[: len(ext.cells_met)] = ext.cells_met
    decided = _decide_cells(cells, rings, ring_id, planes, status, failed, corner_pos, point_id, met, inside)
    whole_faces: list[tuple[int, list[list[int]]]] = []
    for k in range(len(cells)):
        if k in failed:
            continue
        lo, hi = int(planes.start[k]), int(planes.start[k + 1])
        seen = status.get(k, {})
        faces = [(g, ring_id[rings.start[g] : rings.start[g + 1]].tolist()) for g in range(lo, hi) if g not in crossed]
        _spread(seen, [r for _, r in faces])
        try:
            for g, ring in faces:
                face_loops = only_loops.get(g, [])
                if len(ring) < 3:
                    if face_loops:
                        raise _CapFailed("loops on a face without area")
                    continue
                votes = {seen[c] for c in ring if c in seen}
                if len(votes) > 1:
                    raise _CapFailed("a face with corners inside and outside but no path")
                face_in = votes.pop() if votes else decided.get(k)
                if face_in is None:
                    raise _CapFailed("a face that nothing decides")
                if face_in:
                    whole_faces.append((g, [ring, *face_loops]))
                else:
                    loops.extend((g, lp) for lp in face_loops)
        except _CapFailed:
            failed.add(k)
    # every face's loops together: a face with one convex loop is a fan, the others triangulated
    by_face: dict[int, list[list[int]]] = {}
    for g, lp in loops:
        by_face.setdefault(g, []).append(lp)
    for g, lps in whole_faces:
        by_face.setdefault(g, []).extend(lps)
    tris, tri_plane = _triangulate_faces(by_face, pts, rings, {owners[g] for g in by_face} & failed)
    cell_of = planes.owner[tri_plane]
    keep = ~np.isin(cell_of, sorted(failed))
    return _Caps(cell_of[keep], tri_plane[keep], tris[keep]), failed


def _border_position(rings: _Rings, plane: I64, point: F64, label: I64, pts: F64) -> F64:
    """Per cap edge end: its position along its face's border (ring edge r at fraction s is
    r + s), where it meets the plane of ``label``; NaN for an end inside the face."""
    out = np.full(len(plane), np.nan)
    meets = np.flatnonzero(label >= PLANE)
    if len(meets) == 0:
        return out
    g, other = plane[meets], label[meets] - PLANE
    # the ring edge of face g on plane ``other``
    key = g * (len(rings.u) + 1) + other
    ring_face = np.repeat(np.arange(len(rings.start) - 1), np.diff(rings.start))
    edge_key_ = ring_face * (len(rings.u) + 1) + rings.edge_plane
    order = np.argsort(edge_key_, kind="stable")
    at = np.searchsorted(edge_key_[order], key)
    found = (at < len(order)) & (edge_key_[order[np.minimum(at, len(order) - 1)]] == key)
    r = order[np.minimum(at, len(order) - 1)]
    local = r - rings.start[g]
    n = rings.start[g + 1] - rings.start[g]
    nxt = rings.start[g] + (local + 1) % np.maximum(n, 1)
    a, b = pts[rings.corner[r]], pts[rings.corner[nxt]]
    ab = b - a
    s = np.einsum("ij,ij->i", point[meets] - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
    out[meets] = np.where(found, local + np.clip(s, 0.0, 1.0), np.nan)
    out[meets[~found]] = -1.0  # on a plane with no edge on this face: cannot be placed
    return out


def _walk(
    ring: list[int], frm: list[int], to: list[int], frm_pos: list[float], to_pos: list[float]
) -> tuple[list[list[int]], dict[int, bool] | None]:
    """The cap's loops on one face (point ids, counter-clockwise about its normal) from its cap
    edges, and whether each corner of the face is inside the mesh (None when no path reaches the
    border: the loops are then islands or holes, as the face turns out to be outside or inside)."""
    succ: dict[int, int] = {}
    has_in: set[int] = set()
    pos: dict[int, float] = {}
    for a, b, pa, pb in zip(frm, to, frm_pos, to_pos, strict=True):
        if a == b:
            continue  # a cut through a vertex: no length
        if a in succ or b in has_in:
            raise _CapFailed("two cap edges leave or reach one point")
        succ[a] = b
        has_in.add(b)
        if pa == pa:  # not NaN
            pos[a] = pa
        if pb == pb:
            pos[b] = pb
    starts = [a for a in succ if a not in has_in]
    ends = {b for b in has_in if b not in succ}
    n = len(ring)
    marks = []
    for key, kind in [(a, 1) for a in starts] + [(b, 0) for b in ends]:
        p = pos.get(key, -1.0)
        if p < 0:
            raise _CapFailed("a path ends off the face's border")
        marks.append((p, kind, key))
    marks.sort()
    loops: list[list[int]] = []
    corner_in: dict[int, bool] = dict.fromkeys(ring, False)
    if marks:
        kinds = [m[1] for m in marks]
        if 0 not in kinds:
            raise _CapFailed("paths without ends")
        f = kinds.index(0)
        rolled = marks[f:] + marks[:f]
        if any(m[1] != i % 2 for i, m in enumerate(rolled)):
            raise _CapFailed("path ends do not alternate along the face's border")
        next_start = {
            rolled[i][2]: (rolled[i][0], rolled[i + 1][2], rolled[i + 1][0]) for i in range(0, len(rolled), 2)
        }
        done: set[int] = set()
        for e_key in next_start:
            if e_key in done:
                continue
            loop: list[int] = []
            cur = e_key
            while cur not in done:
                done.add(cur)
                pos_e, s_key, pos_s = next_start[cur]
                loop.append(cur)
                # the corners passed counter-clockwise from the end to the next start are inside
                r = int(pos_e) + 1
                stop = pos_s if pos_s > pos_e else pos_s + n
                while r < stop:
                    corner = ring[r % n]
                    loop.append(corner)
                    corner_in[corner] = True
                    r += 1
                cur = s_key
                guard = 0
                while cur not in ends:
                    loop.append(cur)
                    cur = succ[cur]
                    guard += 1
                    if guard > len(succ):
                        raise _CapFailed("a path does not end")
            loops.append(_no_repeats(loop))
    # closed loops of the cross-section (no end on the border)
    on_path = set(ends)
    for a in starts:
        cur = a
        while cur in succ and cur not in on_path:
            on_path.add(cur)
            cur = succ[cur]
    for a in succ:
        if a in on_path:
            continue
        loop = []
        cur = a
        while True:
            on_path.add(cur)
            loop.append(cur)
            cur = succ.get(cur, -1)
            if cur == a:
                break
            if cur < 0 or cur in on_path:
                raise _CapFailed("a cross-section loop does not close")
        loops.append(_no_repeats(loop))
    return [lp for lp in loops if len(lp) >= 3], (corner_in if marks else None)


def _no_repeats(loop: list[int]) -> list[int]:
    """The loop without repeated consecutive points (a path end at a corner)."""
    out = [p for i, p in enumerate(loop) if p != loop[i - 1]] if len(loop) > 1 else loop
    return out


def _spread(status: dict[int, bool], rings: list[list[int]]) -> None:
    """Give the corners of faces the mesh does not cross the status of any corner they share:
    such a face is wholly inside or outside. (A crossed face's corners all have one already.)"""
    changed = bool(status)
    while changed:
        changed = False
        for ring in rings:
            known = [status[c] for c in ring if c in status]
            if known and len(known) < len(ring):
                for c in ring:
                    status.setdefault(c, known[0])
                changed = True


def _group(values: I64) -> dict[int, I64]:
    """Indices of each distinct value, by value."""
    if len(values) == 0:
        return {}
    order, sorted_values = stable_order(values)
    cuts = np.flatnonzero(np.diff(sorted_values)) + 1
    return {int(sorted_values[a]): order[a:b] for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(order)], strict=True)}


def _decide_cells(
    cells: list[Cell],
    rings: _Rings,
    ring_id: I64,
    planes: _Planes,
    status: dict[int, dict[int, bool]],
    failed: set[int],
    corner_pos: F64,
    point_id: I64,
    met: Bools,
    inside: Callable[[F64], npt.NDArray[np.bool_]],
) -> dict[int, bool]:
    """Inside the mesh or not, for the cells that no crossed face decides: by a corner they share
    with a decided cell (Voronoi cells share their corners exactly), else by the site."""
    # corners across cells are one point when their positions are (ids are per cell)
    _, pos_class = exact_classes(corner_pos)
    corner_of_id = {int(i): int(c) for c, i in enumerate(point_id[: len(corner_pos)].tolist())}
    known: dict[int, bool] = {}
    for k, st in status.items():
        if k not in failed:
            for pid, value in st.items():
                if pid in corner_of_id:
                    known[int(pos_class[corner_of_id[pid]])] = value
    owner_ranges = [(int(planes.start[k]), int(planes.start[k + 1])) for k in range(len(cells))]
    out: dict[int, bool] = {}
    todo = [k for k in range(len(cells)) if k not in status and k not in failed]
    classes: dict[int, set[int]] = {}
    for k in todo:
        lo, hi = owner_ranges[k]
        ids = set(ring_id[rings.start[lo] : rings.start[hi]].tolist())
        classes[k] = {int(pos_class[corner_of_id[i]]) for i in ids if i in corner_of_id}
    while todo:
        rest = []
        for k in todo:
            votes = {known[c] for c in classes[k] if c in known}
            if len(votes) == 1:
                out[k] = votes.pop()
                known.update(dict.fromkeys(classes[k], out[k]))
            else:
                rest.append(k)
        if len(rest) == len(todo):
            break
        todo = rest
    if todo:
        # a cell with no triangle is wholly inside or outside, as its site is; one whose triangles
        # reach none of its faces (a body within it) has its border wholly inside or outside
        probe = np.array([cells[k].vertices[0] if met[k] else cells[k].site for k in todo])
        for k, value in zip(todo, inside(probe), strict=True):
            out[k] = bool(value)
    return out


def _triangulate_faces(by_face: dict[int, list[list[int]]], pts: F64, rings: _Rings, skip: set[int]) -> tuple[F64, I64]:
    """Triangles (t, 3, 3) and their face of every face's loops, counter-clockwise about its normal:
    one convex loop as a fan, anything else by the kernel's polygon triangulation."""
    fans: list[tuple[int, list[int]]] = []
    others: list[tuple[int, list[list[int]]]] = []
    for g, lps in by_face.items():
        if len(lps) == 1:
            fans.append((g, lps[0]))
        else:
            others.append((g, lps))
    out_t: list[F64] = []
    out_g: list[I64] = []
    if fans:
        ids = np.concatenate([np.asarray(lp, dtype=np.int64) for _, lp in fans])
        n = np.array([len(lp) for _, lp in fans], dtype=np.int64)
        face_g = np.repeat(np.array([f for f, _ in fans], dtype=np.int64), n)
        start = np.cumsum(n) - n
        local = ragged_arange(n)
        nxt = start.repeat(n) + (local + 1) % n.repeat(n)
        nxt2 = start.repeat(n) + (local + 2) % n.repeat(n)
        p = pts[ids]
        xy = np.stack([np.einsum("ij,ij->i", p, rings.u[face_g]), np.einsum("ij,ij->i", p, rings.w[face_g])], axis=1)
        e1, e2 = xy[nxt] - xy, xy[nxt2] - xy[nxt]
        turn = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
        convex = np.minimum.reduceat(turn, start) > 0
        for f in np.flatnonzero(~convex).tolist():
            others.append((fans[f][0], [fans[f][1]]))
        cv = np.flatnonzero(convex)
        tri_n = n[cv] - 2
        owner = np.repeat(cv, tri_n)
        k = ragged_arange(tri_n) + 1
        base = start[owner]
        tri = np.stack([ids[base], ids[base + k], ids[base + k + 1]], axis=1)
        out_t.append(pts[tri])
        out_g.append(face_g[base])
    for g_, lps in others:
        loops = [np.asarray(lp, dtype=np.int64) for lp in lps]
        flat = [np.stack([pts[lp] @ rings.u[g_], pts[lp] @ rings.w[g_]], axis=1) for lp in loops]
        tri = kernel.triangulate(flat)
        every = np.concatenate(loops)
        out_t.append(pts[every[tri]])
        out_g.append(np.full(len(tri), g_, dtype=np.int64))
    if not out_t:
        return np.zeros((0, 3, 3)), np.zeros(0, dtype=np.int64)
    return np.concatenate(out_t), np.concatenate(out_g)


def _assemble(
    surface: Surface, cells: list[Cell], planes: _Planes, ext: _Exterior, caps: _Caps, failed: set[int]
) -> Clipped:
    """Pieces from the exterior triangles and the caps of the cells that passed: islands by shared
    edges, each checked closed and consistently wound; a cell that fails goes to the kernel."""
    n_ext = len(ext.props)
    n_cap = len(caps.tris)
    props = np.vstack([ext.props, np.hstack([caps.tris.reshape(-1, 3), np.zeros((3 * n_cap, kernel.NPROP - 3))])])
    faces = np.vstack([ext.faces, n_ext + np.arange(3 * n_cap).reshape(-1, 3)])
    cell = np.concatenate([ext.cell, caps.cell])
    material = np.concatenate([ext.material, np.full(n_cap, INTERIOR, dtype=np.int64)])
    cap_plane = np.concatenate([np.full(len(ext.faces), -1, dtype=np.int64), caps.plane])
    keep = ~np.isin(cell, sorted(failed))
    faces, cell, material, cap_plane = faces[keep], cell[keep], material[keep], cap_plane[keep]
    welded = _weld(surface, props, faces, cell, int(np.count_nonzero(keep[: ext.n_whole])))
    # a cut through a vertex leaves fans with two corners at one point: no area, dropped
    ok = (welded[:, 0] != welded[:, 1]) & (welded[:, 1] != welded[:, 2]) & (welded[:, 2] != welded[:, 0])
    faces, cell, material, cap_plane, welded = faces[ok], cell[ok], material[ok], cap_plane[ok], welded[ok]
    # closed and consistently wound: every edge once in each direction, within its cell
    m = len(faces)
    start = welded.reshape(-1)
    end = welded[:, [1, 2, 0]].reshape(-1)
    n_ids = int(welded.max()) + 1 if m else 1
    order, run, first = edge_runs(edge_key(start, end, n_ids))
    count = np.diff(np.append(first, len(order)))
    forward = (start < end).astype(np.int64)[order]
    fwd = np.add.reduceat(forward, first) if len(first) else np.zeros(0, np.int64)
    bad_run = (count != 2) | (fwd != 1)
    face_of = np.repeat(np.arange(m), 3)[order]
    bad_cells = set(np.unique(cell[face_of[bad_run[run]]]).tolist())
    # islands: faces joined across their shared edges
    two = first[count == 2]
    a, b = face_of[two], face_of[two + 1]
    graph = coo_matrix((np.ones(len(a)), (a, b)), shape=(m, m))
    _, island = connected_components(graph, directed=False)
    # pieces: (cell, island) groups, cell order, then by island's first face
    key = cell * m + island
    by_key, keys_sorted = stable_order(key)
    cuts = np.flatnonzero(np.diff(keys_sorted)) + 1
    groups = np.split(by_key, cuts) if m else []
    x, y, z = props[:, 0], props[:, 1], props[:, 2]
    fa, fb, fc = faces[:, 0], faces[:, 1], faces[:, 2]
    det = x[fa] * (y[fb] * z[fc] - z[fb] * y[fc]) + y[fa] * (z[fb] * x[fc] - x[fb] * z[fc])
    det += z[fa] * (x[fb] * y[fc] - y[fb] * x[fc])
    # each group's vertices, numbered in order of their original index (one sort for all groups)
    group_of = np.empty(m, dtype=np.int64)
    for gi, sel in enumerate(groups):
        group_of[sel] = gi
    corner_group = np.repeat(group_of, 3)
    n_props = len(props)
    uniq, local_all = np.unique(corner_group * n_props + faces.reshape(-1), return_inverse=True)
    u_group = uniq // n_props
    u_start = np.searchsorted(u_group, np.arange(len(groups) + 1))
    local_all = (local_all.reshape(-1) - u_start[corner_group]).reshape(-1, 3)
    volumes = [float(det[sel].sum()) / 6.0 for sel in groups]
    pieces: list[Piece] = []
    for gi, sel in enumerate(groups):
        k = int(cell[sel[0]])
        if k in bad_cells:
            continue
        if volumes[gi] <= 0:
            bad_cells.add(k)  # an island facing in (a cavity cut off alone): the kernel decides
            continue
        used = uniq[u_start[gi] : u_start[gi + 1]] - gi * n_props
        plane = cap_plane[sel]
        is_cap = plane >= 0
        pieces.append(
            Piece(
                cell=cells[k].index,
                positions=np.ascontiguousarray(props[used, :3]),
                faces=local_all[sel],
                normals=props[used, 3:6],
                uvs=props[used, 6:8],
                colors=props[used, 8:12],
                face_material=material[sel],
                face_neighbour=np.where(is_cap, planes.neighbours[np.maximum(plane, 0)], -3),
                face_normal=np.where(is_cap[:, None], planes.normals[np.maximum(plane, 0)], 0.0),
                volume=volumes[gi],
            )
        )
    failed |= bad_cells
    pieces = [p for p in pieces if p.cell not in {cells[k].index for k in failed}]
    return Clipped(pieces, [cells[k] for k in sorted(failed)])


def _weld(surface: Surface, props: F64, faces: I64, cell: I64, n_whole: int) -> I64:
    """Per corner, an id equal for corners of one cell at bit-equal positions.

    Original vertices are welded already (``surface.weld``: equal positions, equal ids); the
    new points (on edges, inside triangles, of caps) are matched by their exact bits among
    themselves and with the corners of the clipped polygons (a cut through a vertex, a cap
    corner on a polygon's corner). The whole triangles (the first ``n_whole`` faces) lie strictly
    inside their cells, away from every new point.
    """
    n_orig = len(surface.weld)
    corner = faces.reshape(-1)
    corner_cell = np.repeat(cell, 3)
    ids = np.where(corner < n_orig, surface.weld[np.minimum(corner, n_orig - 1)], -1)
    new = np.flatnonzero(corner >= n_orig)
    if len(new):
        near = np.flatnonzero(corner[3 * n_whole :] < n_orig) + 3 * n_whole
        both = np.concatenate([near, new])
        rows = np.column_stack([corner_cell[both].astype(np.float64), props[corner[both], :3]])
        first, inverse = exact_classes(rows)
        has_orig = np.zeros(len(first), dtype=bool)
        has_orig[inverse[: len(near)]] = True
        orig_of_class = np.full(len(first), -1, dtype=np.int64)
        orig_of_class[inverse[: len(near)]] = ids[near]
        fresh = n_orig + np.arange(len(first))
        of_new = inverse[len(near) :]
        ids[new] = np.where(has_orig[of_new], orig_of_class[of_new], fresh[of_new])
    return (corner_cell * (n_orig + len(corner) + 1) + ids).reshape(-1, 3)

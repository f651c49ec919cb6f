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

from . import kernel
from .band import vertex_cells
from .cells import Cell
from .geometry import connected_labels, edge_key, exact_classes, exact_classes_of_columns, ragged_arange, stable_order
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
    return _assemble(surface, cells, planes, ext, caps, failed, label)


#: candidate (triangle, cell) pairs box-tested at once
_PAIR_BLOCK = 1 << 21


def _pairs(positions: F64, welded: I64, band: I64, cells: list[Cell]) -> tuple[I64, I64]:
    """(triangle, cell) for every band triangle and every cell whose box its box meets."""
    if len(band) == 0 or not cells:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    corners = [np.take(positions, welded[band, c], axis=0) for c in range(3)]
    # the boxes a coordinate at a time (the same bounds: min and max are exact)
    t_lo = [np.minimum(np.minimum(corners[0][:, k], corners[1][:, k]), corners[2][:, k]) for k in range(3)]
    t_hi = [np.maximum(np.maximum(corners[0][:, k], corners[1][:, k]), corners[2][:, k]) for k in range(3)]
    c_lo = np.array([c.lo for c in cells])
    c_hi = np.array([c.hi for c in cells])
    # sorted by the box's low x, the triangles that can reach a cell start within the widest
    # triangle's width below the cell's low x and end at its high x
    order = np.argsort(t_lo[0], kind="stable")
    lo_sorted = t_lo[0][order]
    widest = float(np.max(t_hi[0] - t_lo[0]))
    first = np.searchsorted(lo_sorted, c_lo[:, 0] - widest, side="left")
    last = np.searchsorted(lo_sorted, c_hi[:, 0], side="right")  # so each candidate's low x <= the cell's high x
    count = np.maximum(last - first, 0)
    # the other bounds in the same order: a cell's candidates are a run of them
    lo_y, lo_z, hi_x, hi_y, hi_z = (b[order] for b in (t_lo[1], t_lo[2], t_hi[0], t_hi[1], t_hi[2]))
    out_t: list[I64] = []
    out_c: list[I64] = []
    block_start = 0
    ends = np.cumsum(count)
    while block_start < len(cells):
        # cells in blocks of about _PAIR_BLOCK candidates, so memory stays bounded
        base = ends[block_start - 1] if block_start else 0
        block_end = max(int(np.searchsorted(ends, base + _PAIR_BLOCK, side="right")), block_start + 1)
        ks = np.arange(block_start, block_end)
        cell_of = np.repeat(ks, count[ks])
        cand = np.repeat(first[ks], count[ks]) + ragged_arange(count[ks])
        # the box test an axis at a time, on the candidates still in (the same pairs pass)
        for lo_b, hi_b, k in ((lo_y, hi_y, 1), (lo_z, hi_z, 2)):
            meets = (hi_b[cand] >= c_lo[cell_of, k]) & (lo_b[cand] <= c_hi[cell_of, k])
            cand, cell_of = cand[meets], cell_of[meets]
        meets = hi_x[cand] >= c_lo[cell_of, 0]
        out_t.append(order[cand[meets]])
        out_c.append(cell_of[meets])
        block_start = block_end
    pair_t, pair_c = np.concatenate(out_t), np.concatenate(out_c)
    # in (cell, triangle) order: the same pairs in the same order whatever the sort did
    by = np.lexsort((pair_t, pair_c))
    return band[pair_t[by]], pair_c[by]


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
    corners = np.take(positions, welded[pair_tri], axis=0)  # (q, 3, 3)
    # which planes of its cell have a corner of the triangle outside (only those can cut it): every
    # (pair, plane of its cell) flat, in slot order (long loops, no padding to the most planes)
    per = np.diff(planes.start)[pair_cell]
    # reduceat over runs of planes: every cell has some (a convex cell has four at least), or an
    # empty run would read its neighbour's first element
    assert not len(per) or int(per.min()) > 0, "a cell without planes"
    first = np.cumsum(per) - per
    pair_of = np.repeat(np.arange(q), per)
    g = np.repeat(planes.start[pair_cell], per) + ragged_arange(per)
    nx, ny, nz = (planes.normals[:, k][g] for k in range(3))
    o, owns = planes.offsets[g], planes.owns_on_plane[g]
    # each corner against each plane, the corners one at a time
    ins0, ins1, ins2 = (
        _inside(
            (
                (np.repeat(corners[:, c, 0], per) * nx + np.repeat(corners[:, c, 1], per) * ny)
                + np.repeat(corners[:, c, 2], per) * nz
            )
            - o,
            owns,
        )
        for c in range(3)
    )
    # wholly outside one plane: nothing of it in the cell
    dropped = np.logical_or.reduceat(~(ins0 | ins1 | ins2), first) if q else np.zeros(0, dtype=bool)
    cutting = ~(ins0 & ins1 & ins2) & ~dropped[pair_of]
    keep = ~dropped
    pair_tri, pair_cell, corners = pair_tri[keep], pair_cell[keep], corners[keep]
    # the planes that cut each pair, in slot order, one round per plane (the flat order is each
    # pair's slots in order: the r-th of a pair is its r-th cutting plane)
    n_cut = np.add.reduceat(cutting, first)[keep] if q else np.zeros(0, dtype=np.int64)
    q = len(pair_tri)
    cq = np.repeat(np.arange(q), n_cut)
    cut_planes = np.zeros((q, int(n_cut.max()) if q else 0), dtype=g.dtype)
    cut_planes[cq, ragged_arange(n_cut)] = g[cutting]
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
        corner = 3 * polys.tri[rows[qx[e]]]  # the triangle's corners in the flat ``welded``
        a = welded.reshape(-1)[corner + lab[e]]
        b = welded.reshape(-1)[corner + (lab[e] + 1) % 3]
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        pa, pb = np.take(positions, lo, axis=0), np.take(positions, hi, axis=0)
        ne, oe = np.take(n, qx[e], axis=0), o[qx[e]]
        da = _dist(pa[:, 0], pa[:, 1], pa[:, 2], ne, oe)
        db = _dist(pb[:, 0], pb[:, 1], pb[:, 2], ne, oe)
        x[e] = _between(pa, pb, da / (da - db))
    # a point where two planes meet inside the triangle: made once, from the polygon's edge
    f = np.flatnonzero(~on_edge)
    if len(f):
        a_, b_ = coords[qx[f], ix[f]], coords[qx[f], nxt[qx[f], ix[f]]]
        da, db = d[qx[f], ix[f]], d[qx[f], nxt[qx[f], ix[f]]]
        x[f] = _between(a_, b_, da / (da - db))
    out_coords[qx, at] = x
    out_edge[qx, at] = np.where(on_edge, lab, -1)
    out_plane[qx, at] = plane[qx]
    # leaving the half-space: the new edge runs along the plane; entering: along the old edge
    out_label[qx, at] = np.where(ins[qx, ix], PLANE + plane[qx], lab)
    polys.coords[rows], polys.corner[rows], polys.edge[rows] = out_coords, out_corner, out_edge
    polys.plane[rows], polys.label[rows], polys.count[rows] = out_plane, out_label, per.sum(axis=1)


def _between(a: F64, b: F64, t: F64) -> F64:
    """``a + t[:, None] * (b - a)`` for points (k, 3), a coordinate at a time (the same values;
    numpy's loops over rows of three cost several times more)."""
    out = np.empty_like(a)
    for k in range(3):
        out[:, k] = a[:, k] + t * (b[:, k] - a[:, k])
    return out


@dataclass
class _Exterior:
    """The exterior triangles of every cell: whole ones and fans of the clipped polygons.

    cell (t,), faces (t, 3) into the vertices (the original ones, then the new points), material
    (t,); ``orig_positions`` (n, 3) the original vertices' welded positions, ``new_props`` (u,
    NPROP) the new points' properties (the original vertices' are the surface's, looked up where
    needed rather than copied into one table);
    cap edges: per plane edge of a polygon, reversed (from its end to its start), with the plane
    (global id), its ends as positions, and at each end the label of the polygon edge beyond it.
    """

    cell: I64
    orig_positions: F64
    new_props: F64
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
    orig_positions = positions[s.weld]  # per original vertex
    n_orig = len(orig_positions)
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
    new_props = _interpolate(s, orig_positions, tri_faces[new_q], polys.coords[new_q, new_i])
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
        orig_positions=orig_positions,
        new_props=new_props,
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


def _interpolate(s: Surface, orig_positions: F64, corners: I64, points: F64) -> F64:
    """Properties at ``points`` (k, 3) inside triangles of original vertices ``corners`` (k, 3)."""
    if len(points) == 0:
        return np.zeros((0, kernel.NPROP))
    a, b, c = (np.take(orig_positions, corners[:, i], axis=0) for i in range(3))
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
    # the attributes blended a column at a time, gathered from the surface's own arrays (the same
    # values as rows of all properties; no (k, NPROP) tables of the corners)
    out = np.empty((len(points), kernel.NPROP))
    out[:, :3] = points
    columns = [(s.normals, k) for k in range(3)] + [(s.uvs, k) for k in range(2)] + [(s.colors, k) for k in range(4)]
    for j, (attr, k) in enumerate(columns, start=3):
        values = attr[:, k]
        out[:, j] = wa * values[corners[:, 0]] + wb * values[corners[:, 1]] + wc * values[corners[:, 2]]
    n = out[:, 3:6]
    length = np.linalg.norm(n, axis=1, keepdims=True)
    out[:, 3:6] = np.divide(n, length, out=n.copy(), where=length > 0)  # as the kernel renormalises
    return out


@dataclass
class _Caps:
    """Cap triangles: cell (t,) position in ``cells``, plane (t,) global id, corners (t, 3, 3), and
    each corner's point of the caps (t, 3): corners of one cell at one point share it (-1: a fan's
    centre, of its own)."""

    cell: I64
    plane: I64
    tris: F64
    points: I64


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
    points = np.vstack([c.vertices for c in cells])
    n_corners = np.array([len(c.vertices) for c in cells], dtype=np.int64)
    owner = np.repeat(np.arange(len(cells)), n_corners)
    # each cell's largest extent (np.ptp's floats: the max less the min of each axis), all at once
    first = np.cumsum(n_corners) - n_corners
    extent = np.maximum.reduceat(points, first, axis=0) - np.minimum.reduceat(points, first, axis=0)
    size = extent.max(axis=1)
    size[size == 0] = 1.0
    # every corner against every plane of its own cell
    per = np.diff(planes.start)[owner]
    iv_all = np.repeat(np.arange(len(points)), per)
    ig_all = planes.start[owner][iv_all] + ragged_arange(per)
    dist = np.abs(np.einsum("ij,ij->i", points[iv_all], planes.normals[ig_all]) - planes.offsets[ig_all])
    on = dist <= _ON_FACE * size[owner[iv_all]]
    iv, ig = iv_all[on], ig_all[on]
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
    """The caps of every cell, and the cells (positions in ``cells``) whose caps failed.

    All of it vectorised: a node is a (face, point) pair; the cap edges, and the border edges
    that close each path's end to the next path's start through the corners between, give every
    node one successor, so the caps' loops are the cycles of that map, ordered by pointer jumping.
    """
    rings, corner_pos, corner_cell = _rings(cells, planes)
    n_corner = len(corner_pos)
    n_edges = len(ext.cap_plane)
    n_planes = len(planes.offsets)
    n_cells = len(cells)
    failed = np.zeros(n_cells, dtype=bool)
    # one id per distinct point of a cell: cell corners (their own index) and cap edge ends
    edge_cell = planes.owner[ext.cap_plane]
    pts = np.vstack([corner_pos, ext.cap_from, ext.cap_to])
    first, inverse = exact_classes(np.column_stack([np.concatenate([corner_cell, edge_cell, edge_cell]), pts]))
    point_id = first[inverse]
    frm, to = point_id[n_corner : n_corner + n_edges], point_id[n_corner + n_edges :]
    n_pts = len(pts)
    g_e = ext.cap_plane
    live = frm != to  # a cut through a vertex: no length
    g_e, frm, to = g_e[live], frm[live], to[live]
    frm_pos = _border_position(rings, ext.cap_plane, ext.cap_from, ext.cap_from_label, pts)[live]
    to_pos = _border_position(rings, ext.cap_plane, ext.cap_to, ext.cap_to_label, pts)[live]
    # nodes: (face, point); every node at most one edge out and one in
    node_from, node_to = g_e * n_pts + frm, g_e * n_pts + to
    out_deg = _Counts(node_from)
    in_deg = _Counts(node_to)
    bad = np.concatenate([node_from[out_deg.of(node_from) > 1], node_to[in_deg.of(node_to) > 1]])
    failed[planes.owner[bad // n_pts]] = True
    # path ends: a start has no edge in, an end no edge out; each lies on its face's border
    is_start = in_deg.of(node_from) == 0
    is_end = out_deg.of(node_to) == 0
    mark_node = np.concatenate([node_from[is_start], node_to[is_end]])
    mark_pos = np.concatenate([frm_pos[is_start], to_pos[is_end]])
    mark_kind = np.concatenate([np.ones(int(is_start.sum()), np.int64), np.zeros(int(is_end.sum()), np.int64)])
    mark_g = mark_node // n_pts
    off_border = ~(mark_pos >= 0)  # NaN or -1: an end inside the face or on no edge of it
    failed[planes.owner[mark_g[off_border]]] = True
    order = np.lexsort((mark_kind, mark_pos, mark_g))
    mark_node, mark_pos, mark_kind, mark_g = mark_node[order], mark_pos[order], mark_kind[order], mark_g[order]
    m_start = np.flatnonzero(np.r_[True, mark_g[1:] != mark_g[:-1]]) if len(mark_g) else np.zeros(0, np.int64)
    m_count = np.diff(np.r_[m_start, len(mark_g)])
    m_face = mark_g[m_start]
    # along each face's border the ends and starts alternate; an end pairs with the next start
    local = ragged_arange(m_count)
    first_kind = np.repeat(mark_kind[m_start], m_count)
    alternate = mark_kind == (first_kind + local) % 2
    odd = np.repeat(m_count % 2 == 1, m_count)
    failed[planes.owner[mark_g[~alternate | odd]]] = True
    # the marks of the cells that passed, grouped by face again
    ok = ~failed[planes.owner[mark_g]]
    mark_node, mark_pos, mark_kind, mark_g = mark_node[ok], mark_pos[ok], mark_kind[ok], mark_g[ok]
    m_start = np.flatnonzero(np.r_[True, mark_g[1:] != mark_g[:-1]]) if len(mark_g) else np.zeros(0, np.int64)
    m_count = np.diff(np.r_[m_start, len(mark_g)])
    ends = np.flatnonzero(mark_kind == 0)
    group = np.repeat(np.arange(len(m_start)), m_count)
    nxt = ends + 1
    wrap = nxt >= (m_start[group[ends]] + m_count[group[ends]])
    nxt[wrap] = m_start[group[ends[wrap]]]
    # the corners between an end and the next start (counter-clockwise) are inside the mesh
    g_pair = mark_g[ends]
    ring_n = (rings.start[g_pair + 1] - rings.start[g_pair]).astype(np.int64)
    pe, ps = mark_pos[ends], mark_pos[nxt]
    first_r = np.floor(pe).astype(np.int64) + 1
    stop = np.where(ps > pe, ps, ps + ring_n)
    n_between = np.maximum(np.ceil(stop).astype(np.int64) - first_r, 0)
    pair_of = np.repeat(np.arange(len(ends)), n_between)
    r = (first_r[pair_of] + ragged_arange(n_between)) % np.maximum(ring_n[pair_of], 1)
    corner_node_pt = point_id[rings.corner[rings.start[g_pair[pair_of]] + r]]
    corner_node = g_pair[pair_of] * n_pts + corner_node_pt
    # border edges: end -> corner -> ... -> corner -> start
    e_nodes, s_nodes = mark_node[ends], mark_node[nxt]
    first_corner = np.cumsum(n_between) - n_between
    with_corners = n_between > 0
    first_target = s_nodes.copy()
    first_target[with_corners] = corner_node[first_corner[with_corners]]
    corner_next = np.roll(corner_node, -1)
    corner_next[(first_corner + n_between - 1)[with_corners]] = s_nodes[with_corners]
    border_from = np.concatenate([e_nodes, corner_node])
    border_to = np.concatenate([first_target, corner_next])
    # inside-ness of the crossed faces' corners: in where a border edge passes, out elsewhere
    crossed_face = np.zeros(n_planes, dtype=bool)
    crossed_face[m_face] = True
    status = _corner_status(rings, point_id, corner_cell, crossed_face, corner_node_pt, g_pair[pair_of], planes, failed)
    # the loops: cycles of node -> successor over cap edges and border edges
    src = np.concatenate([node_from, border_from])
    dst = np.concatenate([node_to, border_to])
    keep = ~failed[planes.owner[src // n_pts]]
    src, dst = src[keep], dst[keep]
    loop_nodes, loop_start = _cycles(src, dst, failed, planes, n_pts)
    loop_g = loop_nodes[loop_start] // n_pts if len(loop_start) else np.zeros(0, np.int64)
    # faces no path crosses: wholly inside or outside, as their corners (or their cell) are
    face_in = _uncrossed_faces(
        cells, rings, point_id, corner_cell, corner_pos, crossed_face, status, planes, failed, ext, inside
    )
    tris, tri_plane, tri_points = _triangulate_loops(
        loop_nodes, loop_start, loop_g, face_in, rings, point_id, pts, n_pts, crossed_face
    )
    cell_of = planes.owner[tri_plane]
    keep = ~failed[cell_of]
    caps = _Caps(cell_of[keep], tri_plane[keep], tris[keep], tri_points[keep])
    return caps, set(np.flatnonzero(failed).tolist())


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


class _Counts:
    """Occurrences of each value of an int64 array, looked up by value (a sorted table)."""

    def __init__(self, values: I64) -> None:
        self.values, self.counts = np.unique(values, return_counts=True)

    def of(self, keys: I64) -> I64:
        at = np.minimum(np.searchsorted(self.values, keys), max(len(self.values) - 1, 0))
        found = (self.values[at] == keys) if len(self.values) else np.zeros(len(keys), dtype=bool)
        return np.where(found, self.counts[at] if len(self.values) else 0, 0)


def _corner_status(
    rings: _Rings,
    point_id: I64,
    corner_cell: I64,
    crossed_face: Bools,
    inside_pts: I64,
    inside_faces: I64,
    planes: _Planes,
    failed: Bools,
) -> I64:
    """Per cell corner (its point index): 1 inside the mesh, 0 outside, -1 not known yet; a
    corner that one crossed face of its cell has inside and another outside fails the cell."""
    n = len(corner_cell)
    ring_face = np.repeat(np.arange(len(rings.start) - 1), np.diff(rings.start))
    on_crossed = crossed_face[ring_face]
    pid = point_id[rings.corner]
    votes_out = np.zeros(len(point_id), dtype=np.int64)
    votes_in = np.zeros(len(point_id), dtype=np.int64)
    np.add.at(votes_out, pid[on_crossed], 1)
    # a corner passed by a border edge is inside (its own face's vote for "out" is taken back)
    passed_key = np.unique(inside_faces * len(point_id) + inside_pts)
    np.add.at(votes_in, passed_key % len(point_id), 1)
    votes_out_net = votes_out.copy()
    np.subtract.at(votes_out_net, passed_key % len(point_id), 1)
    status = np.full(len(point_id), -1, dtype=np.int64)
    status[votes_out_net > 0] = 0
    status[votes_in > 0] = 1
    both = (votes_in > 0) & (votes_out_net > 0)
    failed[corner_cell[np.flatnonzero(both[:n])]] = True
    return status


def _cycles(src: I64, dst: I64, failed: Bools, planes: _Planes, n_pts: int) -> tuple[I64, I64]:
    """The cycles of the map src -> dst (every node once in each): their nodes in order, and where
    each cycle starts; a node without a successor fails its cell."""
    if len(src) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    nodes, local_src = np.unique(src, return_inverse=True)
    at = np.searchsorted(nodes, dst)
    ok = (at < len(nodes)) & (nodes[np.minimum(at, len(nodes) - 1)] == dst) if len(nodes) else np.zeros(0, bool)
    if not ok.all():
        failed[planes.owner[src[~ok] // n_pts]] = True
        keep_nodes = ~np.isin(planes.owner[nodes // n_pts], np.flatnonzero(failed))
        keep_edges = keep_nodes[local_src]
        return _cycles(src[keep_edges], dst[keep_edges], failed, planes, n_pts)
    succ = np.empty(len(nodes), dtype=np.int64)
    succ[local_src] = at
    # each node's cycle: the least node of it, by pointer jumping
    label = np.arange(len(nodes))
    jump = succ.copy()
    for _ in range(max(1, int(np.ceil(np.log2(max(len(nodes), 2)))) + 1)):
        label = np.minimum(label, label[jump])
        jump = jump[jump]
    # each node's distance from its cycle's least node, by jumping on the cycle cut there
    head = label == np.arange(len(nodes))
    stop = succ.copy()
    last = np.flatnonzero(head[succ])  # the node before the head ends its cycle's list
    stop[last] = last
    dist = np.where(head[succ], 0, 1).astype(np.int64)
    for _ in range(max(1, int(np.ceil(np.log2(max(len(nodes), 2)))) + 1)):
        dist = dist + dist[stop]
        stop = stop[stop]
    # order: by cycle, the head first (the farthest from the cycle's end), then along the successors
    order = np.lexsort((-dist, label))
    starts = np.flatnonzero(np.r_[True, label[order][1:] != label[order][:-1]])
    return nodes[order], starts


def _uncrossed_faces(
    cells: list[Cell],
    rings: _Rings,
    point_id: I64,
    corner_cell: I64,
    corner_pos: F64,
    crossed_face: Bools,
    status: I64,
    planes: _Planes,
    failed: Bools,
    ext: _Exterior,
    inside: Callable[[F64], npt.NDArray[np.bool_]],
) -> Bools:
    """Per face: whether it is wholly inside the mesh (for faces no path crosses).

    Such a face has all its corners on one side: known corners spread to the faces that share
    them within a cell; cells still unknown take the status of a corner they share with a known
    cell (Voronoi cells share corners exactly), else of their site (a cell no triangle meets) or
    of a corner (a cell holding a body that reaches none of its faces), by ray parity."""
    n_faces = len(rings.start) - 1
    ring_face = np.repeat(np.arange(n_faces), np.diff(rings.start))
    pid = point_id[rings.corner]
    st = status.copy()
    # spread within cells over uncrossed faces, until nothing changes
    open_ring = ~crossed_face[ring_face]
    for _ in range(64):
        face_known = np.full(n_faces, -1, dtype=np.int64)
        sel = open_ring & (st[pid] >= 0)
        face_known[ring_face[sel]] = st[pid[sel]]
        spread = open_ring & (face_known[ring_face] >= 0) & (st[pid] < 0)
        if not spread.any():
            break
        st[pid[spread]] = face_known[ring_face[spread]]
    # conflicts on an uncrossed face: corners inside and outside with no path between them
    lo = np.full(n_faces, 2, dtype=np.int64)
    hi = np.full(n_faces, -1, dtype=np.int64)
    known = open_ring & (st[pid] >= 0)
    np.minimum.at(lo, ring_face[known], st[pid[known]])
    np.maximum.at(hi, ring_face[known], st[pid[known]])
    conflict = (lo == 0) & (hi == 1)
    failed[planes.owner[np.flatnonzero(conflict)]] = True
    # cells with no known corner at all
    cell_known = np.zeros(len(cells), dtype=bool)
    has = st[: len(corner_cell)] >= 0
    cell_known[corner_cell[has]] = True
    todo = np.flatnonzero(~cell_known & ~failed)
    if len(todo):
        _, pos_class = exact_classes(corner_pos)
        class_status = np.full(int(pos_class.max()) + 1, -1, dtype=np.int64)
        kn = np.flatnonzero(st[: len(corner_cell)] >= 0)
        class_status[pos_class[kn]] = st[kn]
        cell_corners = {int(k): np.flatnonzero(corner_cell == k) for k in todo}
        pending = [int(k) for k in todo]
        while pending:
            rest = []
            for k in pending:
                votes = set(class_status[pos_class[cell_corners[k]]].tolist()) - {-1}
                if len(votes) == 1:
                    value = votes.pop()
                    st[cell_corners[k]] = value
                    class_status[pos_class[cell_corners[k]]] = value
                else:
                    rest.append(k)
            if len(rest) == len(pending):
                break
            pending = rest
        if pending:
            met = np.zeros(len(cells), dtype=bool)
            met[: len(ext.cells_met)] = ext.cells_met
            probe = np.array([cells[k].vertices[0] if met[k] else cells[k].site for k in pending])
            for k, value in zip(pending, inside(probe), strict=True):
                st[cell_corners[k]] = int(bool(value))
    face_in = np.zeros(n_faces, dtype=bool)
    sel = open_ring & (st[pid] == 1)
    face_in[ring_face[sel]] = True
    return face_in


def _triangulate_loops(
    loop_nodes: I64,
    loop_start: I64,
    loop_g: I64,
    face_in: Bools,
    rings: _Rings,
    point_id: I64,
    pts: F64,
    n_pts: int,
    crossed_face: Bools,
) -> tuple[F64, I64, I64]:
    """Triangles (t, 3, 3), their face and their corners' points (t, 3, ids into ``pts``; -1 a
    fan's centre): per face its loops, and the whole ring of a face inside the mesh that no path
    crosses; a face of one loop that is convex is a fan (about its centroid where it has straight
    runs), any other by the kernel's polygon triangulation."""
    loop_n = np.diff(np.r_[loop_start, len(loop_nodes)])
    loop_pts = loop_nodes % n_pts
    # whole faces as loops of their ring (holes: the closed loops already on them)
    whole = np.flatnonzero(face_in & ~crossed_face)
    ring_n = (rings.start[whole + 1] - rings.start[whole]).astype(np.int64)
    ring_idx = rings.start[whole].repeat(ring_n) + ragged_arange(ring_n)
    all_pts = np.concatenate([loop_pts, point_id[rings.corner[ring_idx]]])
    all_n = np.concatenate([loop_n, ring_n])
    all_g = np.concatenate([loop_g, whole])
    all_start = np.cumsum(all_n) - all_n
    # faces of a single loop
    by_g = np.argsort(all_g, kind="stable")
    per_face = np.bincount(all_g, minlength=len(rings.start) - 1)
    single = per_face[all_g] == 1
    # 2D coordinates and the turn at every vertex
    g_v = np.repeat(all_g, all_n)
    p = pts[all_pts]
    xy = np.stack([np.einsum("ij,ij->i", p, rings.u[g_v]), np.einsum("ij,ij->i", p, rings.w[g_v])], axis=1)
    local = ragged_arange(all_n)
    base = np.repeat(all_start, all_n)
    n_rep = np.repeat(all_n, all_n)
    i1, i2 = base + (local + 1) % n_rep, base + (local + 2) % n_rep
    e1, e2 = xy[i1] - xy, xy[i2] - xy[i1]
    turn = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    scale = np.maximum(np.abs(e1).max(axis=1), np.abs(e2).max(axis=1)) ** 2
    straight = np.abs(turn) <= 1e-12 * scale
    convex = np.minimum.reduceat(np.where(straight, 1.0, turn), all_start) > 0 if len(all_start) else np.zeros(0, bool)
    has_straight = np.maximum.reduceat(straight, all_start) if len(all_start) else np.zeros(0, bool)
    out_t: list[F64] = []
    out_g: list[I64] = []
    out_p: list[I64] = []
    plain = np.flatnonzero(single & convex & ~has_straight)
    if len(plain):
        tri_n = all_n[plain] - 2
        owner = np.repeat(plain, tri_n)
        k = ragged_arange(tri_n) + 1
        b0 = all_start[owner]
        tri = np.stack([all_pts[b0], all_pts[b0 + k], all_pts[b0 + k + 1]], axis=1)
        out_t.append(pts[tri])
        out_g.append(all_g[owner])
        out_p.append(tri)
    centred = np.flatnonzero(single & convex & has_straight)
    if len(centred):
        # straight runs (a cut along a flat side) would give a fan triangles of no area
        centre = (np.add.reduceat(p, all_start, axis=0)[centred]) / all_n[centred][:, None]
        tri_n = all_n[centred]
        owner = np.repeat(centred, tri_n)
        k = ragged_arange(tri_n)
        b0 = all_start[owner]
        a_pt, b_pt = all_pts[b0 + k], all_pts[b0 + (k + 1) % all_n[owner]]
        out_t.append(np.stack([np.repeat(centre, tri_n, axis=0), pts[a_pt], pts[b_pt]], axis=1))
        out_g.append(all_g[owner])
        out_p.append(np.stack([np.full(len(a_pt), -1, dtype=np.int64), a_pt, b_pt], axis=1))
    # everything else, face by face, by the kernel: each face's loops are a run of ``by_g`` (split
    # once, not searched per face), and their triangles' corners gathered once for all faces
    rest = np.flatnonzero(~(single & convex))
    faces_rest = np.unique(all_g[rest])
    if len(faces_rest):
        sorted_g = all_g[by_g]
        bounds = np.searchsorted(sorted_g, np.stack([faces_rest, faces_rest + 1], axis=1)).tolist()
        u, w = rings.u[faces_rest], rings.w[faces_rest]
        starts, ns = all_start.tolist(), all_n.tolist()
        corner_ids: list[I64] = []
        counts: list[int] = []
        for j, (a, b) in enumerate(bounds):
            polys = [all_pts[starts[i] : starts[i] + ns[i]] for i in by_g[a:b].tolist()]
            flat = [np.stack([pts[lp] @ u[j], pts[lp] @ w[j]], axis=1) for lp in polys]
            tri = kernel.triangulate(flat)
            corner_ids.append((polys[0] if len(polys) == 1 else np.concatenate(polys))[tri])
            counts.append(len(tri))
        out_t.append(pts[np.concatenate(corner_ids)])
        out_g.append(np.repeat(faces_rest, counts))
        out_p.append(np.concatenate(corner_ids))
    if not out_t:
        return np.zeros((0, 3, 3)), np.zeros(0, dtype=np.int64), np.zeros((0, 3), dtype=np.int64)
    return np.concatenate(out_t), np.concatenate(out_g), np.concatenate(out_p)


def _assemble(
    surface: Surface,
    cells: list[Cell],
    planes: _Planes,
    ext: _Exterior,
    caps: _Caps,
    failed: set[int],
    label: I64,
) -> Clipped:
    """Pieces from the exterior triangles and the caps of the cells that passed: islands by shared
    edges, each checked closed and consistently wound; a cell that fails goes to the kernel.
    ``label``: ``vertex_cells``' cell of each original vertex, or -1."""
    s = surface
    n_orig = len(s.weld)
    n_ext = n_orig + len(ext.new_props)
    n_cap = len(caps.tris)
    faces = np.vstack([ext.faces, n_ext + np.arange(3 * n_cap).reshape(-1, 3)])
    cell = np.concatenate([ext.cell, caps.cell])
    material = np.concatenate([ext.material, np.full(n_cap, INTERIOR, dtype=np.int64)])
    cap_plane = np.concatenate([np.full(len(ext.faces), -1, dtype=np.int64), caps.plane])
    n_whole = ext.n_whole
    if failed:
        keep = ~np.isin(cell, sorted(failed))
        faces, cell, material, cap_plane = faces[keep], cell[keep], material[keep], cap_plane[keep]
        n_whole = int(np.count_nonzero(keep[:n_whole]))
    # every vertex's attributes, one table each: the original vertices, the new points, the caps'
    cap_points = caps.tris.reshape(-1, 3)
    pos = np.concatenate([ext.orig_positions, ext.new_props[:, :3], cap_points])
    # the coordinates as columns too: gathers of single values are far cheaper than of rows
    columns = (np.ascontiguousarray(pos[:, 0]), np.ascontiguousarray(pos[:, 1]), np.ascontiguousarray(pos[:, 2]))
    # a cap corner's row of properties is that of the first corner at its point (the same bits)
    same = np.concatenate([np.arange(n_ext), _cap_corners_alike(caps.points.reshape(-1), n_ext)])
    welded = _weld(s, columns, faces, cell, n_whole, label, same)
    # a cut through a vertex leaves fans with two corners at one point: no area, dropped (whole
    # triangles have three distinct corners: they are whole only so)
    band = welded[n_whole:]
    ok = (band[:, 0] != band[:, 1]) & (band[:, 1] != band[:, 2]) & (band[:, 2] != band[:, 0])
    if not ok.all():
        ok = np.concatenate([np.ones(n_whole, dtype=bool), ok])
        faces, cell, material, cap_plane, welded = faces[ok], cell[ok], material[ok], cap_plane[ok], welded[ok]
    m = len(faces)
    if m == 0:
        return Clipped([], [cells[k] for k in sorted(failed)])
    bad_cells, island = _closed_islands(welded, cell)
    # pieces: (cell, island) groups, cell order, then by island's first face
    by_key, keys_sorted = stable_order(cell * m + island)
    cuts = np.flatnonzero(np.diff(keys_sorted)) + 1
    n_groups = len(cuts) + 1
    face_start = np.r_[0, cuts, m].tolist()
    piece_corners = np.take(faces, by_key, axis=0)
    volumes = (np.add.reduceat(_det(columns, piece_corners), np.r_[0, cuts]) / 6.0).tolist()
    vertices, vert_start, piece_faces = _number_vertices(piece_corners, np.diff(face_start), n_ext + 3 * n_cap)
    # every group's arrays made at once, in group order (vertices by group, faces by ``by_key``):
    # a piece is a run of rows of each, a slice rather than a gather
    positions = np.take(pos, vertices, axis=0)
    zeros = np.zeros((3 * n_cap, 3))
    new = ext.new_props
    normals = np.take(np.concatenate([s.normals, new[:, 3:6], zeros]), vertices, axis=0)
    uvs = np.take(np.concatenate([s.uvs, new[:, 6:8], zeros[:, :2]]), vertices, axis=0)
    colors = np.take(np.concatenate([s.colors, new[:, 8:12], np.zeros((3 * n_cap, 4))]), vertices, axis=0)
    plane = cap_plane[by_key]
    cap_at = np.flatnonzero(plane >= 0)
    piece_material = material[by_key]
    neighbour = np.full(m, -3, dtype=np.int64)
    neighbour[cap_at] = planes.neighbours[plane[cap_at]]
    normal = np.zeros((m, 3))
    normal[cap_at] = planes.normals[plane[cap_at]]
    group_cell = cell[by_key[face_start[:-1]]].tolist()
    vert_bounds = vert_start.tolist()
    pieces: list[Piece] = []
    for gi in range(n_groups):
        k = group_cell[gi]
        if k in bad_cells:
            continue
        if volumes[gi] <= 0:
            bad_cells.add(k)  # an island facing in (a cavity cut off alone): the kernel decides
            continue
        a, b = face_start[gi], face_start[gi + 1]
        va, vb = vert_bounds[gi], vert_bounds[gi + 1]
        pieces.append(
            Piece(
                cell=cells[k].index,
                positions=positions[va:vb],
                faces=piece_faces[a:b],
                normals=normals[va:vb],
                uvs=uvs[va:vb],
                colors=colors[va:vb],
                face_material=piece_material[a:b],
                face_neighbour=neighbour[a:b],
                face_normal=normal[a:b],
                volume=volumes[gi],
            )
        )
    failed |= bad_cells
    gone = {cells[k].index for k in failed}
    pieces = [p for p in pieces if p.cell not in gone]
    return Clipped(pieces, [cells[k] for k in sorted(failed)])


def _closed_islands(welded: I64, cell: I64) -> tuple[set[int], I64]:
    """The cells whose faces are not closed and consistently wound (every edge once in each
    direction), and each face's island: the least face joined to it across shared edges.

    ``welded`` ids tell a cell's corners apart and are never shared between cells (``_weld``), so
    an edge is its two ids: one sort of (edge, direction) keys finds each edge's uses."""
    m = len(welded)
    start = welded.reshape(-1)
    end = welded[:, [1, 2, 0]].reshape(-1)
    n_ids = int(welded.max()) + 1
    # the common case first: the edges run one way (from the lower id) are, sorted, the very edges
    # run the other way, each once; then every edge is used once in each direction
    forward = start < end
    ahead, back = np.flatnonzero(forward), np.flatnonzero(~forward)
    if len(ahead) == len(back):
        by_a, keys_a = stable_order(start[ahead] * n_ids + end[ahead], consume=True)
        by_b, keys_b = stable_order(end[back] * n_ids + start[back], consume=True)
        if np.array_equal(keys_a, keys_b) and bool(np.all(keys_a[1:] != keys_a[:-1])):
            return set(), connected_labels(m, ahead[by_a] // 3, back[by_b] // 3)
    key = edge_key(start, end, n_ids) * 2 + (start > end)
    order, ks = stable_order(key, consume=True)
    # runs of one edge (the key less its direction bit)
    edge = ks >> 1
    new_run = np.empty(len(ks), dtype=bool)
    new_run[0] = True
    np.not_equal(edge[1:], edge[:-1], out=new_run[1:])
    first = np.flatnonzero(new_run)
    count = np.diff(np.append(first, len(ks)))
    two = first[count == 2]
    # a run of two is closed and wound one way when its uses run opposite ways
    one_way = two[ks[two] == ks[two + 1]]
    bad_first = np.concatenate([first[count != 2], one_way])
    bad_n = np.concatenate([count[count != 2], np.full(len(one_way), 2)])
    bad_uses = order[np.repeat(bad_first, bad_n) + ragged_arange(bad_n)]
    bad_cells = set(np.unique(cell[bad_uses // 3]).tolist())
    # islands: faces joined across their shared edges (half edge 3 f + k is of face f)
    island = connected_labels(m, order[two] // 3, order[two + 1] // 3)
    return bad_cells, island


def _det(columns: tuple[F64, F64, F64], corners: I64) -> F64:
    """Per triangle (ids into the coordinate ``columns``), six times its signed volume against the
    origin."""
    x, y, z = columns
    fa, fb, fc = corners[:, 0], corners[:, 1], corners[:, 2]
    det = x[fa] * (y[fb] * z[fc] - z[fb] * y[fc]) + y[fa] * (z[fb] * x[fc] - x[fb] * z[fc])
    det += z[fa] * (x[fb] * y[fc] - y[fb] * x[fc])
    return det


def _number_vertices(corners: I64, group_n: I64, n_ids: int) -> tuple[I64, I64, I64]:
    """Each group's vertices, numbered in order of their id: (the ids, group by group; where each
    group's start; the corners as the group's own numbers). ``corners`` (t, 3), below ``n_ids``,
    are the faces of the groups in turn, ``group_n`` faces each.

    Most ids are used by one group only: then a mark per id, and a sort of the distinct ids by
    group, do it; the one sort of all corners (group, id) is left for the rest."""
    n_groups = len(group_n)
    flat = corners.reshape(-1)
    corner_group = np.repeat(np.arange(n_groups), 3 * group_n)
    group_of = np.full(n_ids, -1, dtype=np.int64)
    group_of[flat] = corner_group
    if np.array_equal(group_of[flat], corner_group):
        used = np.flatnonzero(group_of >= 0)
        by_group, used_group = stable_order(group_of[used])
        vertices = used[by_group]
        vert_start = np.searchsorted(used_group, np.arange(n_groups + 1))
        local = np.empty(n_ids, dtype=np.int64)
        local[vertices] = np.arange(len(vertices)) - vert_start[used_group]
        return vertices, vert_start, local[corners]
    uniq, place = np.unique(corner_group * n_ids + flat, return_inverse=True)
    u_group = uniq // n_ids
    vert_start = np.searchsorted(u_group, np.arange(n_groups + 1))
    local = (place.reshape(-1) - vert_start[corner_group]).reshape(-1, 3)
    return uniq - u_group * n_ids, vert_start, local


def _cap_corners_alike(points: I64, n_ext: int) -> I64:
    """Per cap corner (``points``: its point of the caps, or -1), the vertex id of a cap corner at
    the same point (itself for a fan's centre); the caps' vertices are ``n_ext`` on."""
    own = n_ext + np.arange(len(points))
    at = np.flatnonzero(points >= 0)
    if len(at) == 0:
        return own
    mark = np.empty(int(points.max()) + 1, dtype=np.int64)
    mark[points[at]] = own[at]
    own[at] = mark[points[at]]
    return own


def _weld(
    surface: Surface, pos: tuple[F64, F64, F64], faces: I64, cell: I64, n_whole: int, label: I64, same: I64
) -> I64:
    """Per corner, an id equal for corners of one cell at bit-equal positions, and never shared
    between cells.

    Original vertices are welded already (``surface.weld``: equal positions, equal ids); the
    new points (on edges, inside triangles, of caps) are matched by their exact bits among
    themselves and with the corners of the clipped polygons (a cut through a vertex, a cap
    corner on a polygon's corner). The whole triangles (the first ``n_whole`` faces) lie strictly
    inside their cells, away from every new point, and their corners are of their cell only
    (``label``). An original vertex that two cells use (it can only be a corner of the band) is
    told apart by its cell, all ids then renumbered. ``same``: per vertex, a vertex of the same
    cell and bits (the corners at one of them are matched once).
    """
    n_orig = len(surface.weld)
    band = faces[n_whole:].reshape(-1)
    band_cell = np.repeat(cell[n_whole:], 3)
    band_ids = surface.weld[np.minimum(band, n_orig - 1)]
    near = np.flatnonzero(band < n_orig)
    new = np.flatnonzero(band >= n_orig)
    if len(new):
        # one row for the new corners at one vertex, or at vertices ``same`` says are alike
        alike = same[band[new]]
        slot = np.empty(len(same), dtype=np.int64)
        slot[alike] = np.arange(len(new))
        lead = slot[alike]  # the corner that stands for each
        leaders = np.flatnonzero(lead == np.arange(len(new)))
        both = np.concatenate([near, new[leaders]])
        at = band[both]
        first, inverse = exact_classes_of_columns([band_cell[both], *(c[at] for c in pos)])
        has_orig = np.zeros(len(first), dtype=bool)
        has_orig[inverse[: len(near)]] = True
        orig_of_class = np.full(len(first), -1, dtype=np.int64)
        orig_of_class[inverse[: len(near)]] = band_ids[near]
        fresh = n_orig + np.arange(len(first))
        class_of = np.empty(len(new), dtype=np.int64)
        class_of[leaders] = inverse[len(near) :]
        of_new = class_of[lead]
        band_ids[new] = np.where(has_orig[of_new], orig_of_class[of_new], fresh[of_new])
    ids = np.empty_like(faces)
    ids[:n_whole] = surface.weld[faces[:n_whole]]
    ids[n_whole:] = band_ids.reshape(-1, 3)
    # an original vertex of the band used by another cell than its label's, or by two cells
    orig = band_ids < n_orig
    used, used_cell = band_ids[orig], band_cell[orig]
    owner = label.copy()
    free = owner[used] < 0
    owner[used[free]] = used_cell[free]
    if np.array_equal(owner[used], used_cell):
        return ids
    n_ids = int(ids.max()) + 1
    return np.unique(np.repeat(cell, 3) * n_ids + ids.reshape(-1), return_inverse=True)[1].reshape(-1, 3)

"""Per-piece metadata: mass properties and their principal axes, areas, the contact (support) graph
with each bond's area, normal and centroid, and what the manifest says about them."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from .collision import Collider
from .geometry import cross, mass_properties_many, stable_order
from .model import F64, I64, INTERIOR, Piece
from .options import FractureOptions
from .physics import Principal, principal_many
from .tolerances import TOL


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
    #: the manifest's entries, world coordinates ({"id", "area", "normal", "centroid"})
    neighbours: list[dict[str, Any]] = field(default_factory=list)
    principal: Principal = Principal((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    collider: Collider | None = None
    #: (neighbour id, the bond seen from this piece) in engine coordinates, for the GLBs' joints
    bonds: list[tuple[int, Bond]] = field(default_factory=list)
    #: the chunk hierarchy (levels.py): 1 for the first fracture, the id it was cut from, its pieces' ids
    level: int = 1
    parent: int | None = None
    children: list[int] = field(default_factory=list)

    def physics(self) -> dict[str, Any]:
        """The manifest's physics fields of this piece (beside its mass and inertia tensor)."""
        return {
            "principal_moments": list(self.principal.moments),
            "principal_axes": list(self.principal.orientation),
            "collision": self.collider.summary() if self.collider is not None else None,
        }


def manifest_physics(options: FractureOptions) -> dict[str, Any]:
    """The manifest's top-level physics fields: units, the density used, the colliders' tolerance."""
    return {
        "units": {"length": "m", "mass": "kg"},
        "density": options.density,
        # each piece vertex lies at most this × the piece's largest extent outside its collider(s)
        "collision": {"tolerance": TOL.collider} if options.collision.mode != "none" else None,
    }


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
    axes = principal_many(props.inertia)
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
                principal=axes[k],
            )
        )
    return out


class Bond(NamedTuple):
    """The contact of two touching pieces ``a < b``, as Blast's bonds have it. (A named tuple:
    a job makes two per touching pair, and a frozen dataclass costs several times more to make.)"""

    area: float
    #: unit, area-weighted mean of both sides' crack-face normals, pointing from ``a`` to ``b``
    normal: tuple[float, float, float]
    #: the contact's area centroid; where that falls off a non-convex contact, the point of the
    #: contact nearest to it (so that it always lies on both pieces' crack faces)
    centroid: tuple[float, float, float]

    def reversed(self) -> Bond:
        """The same bond seen from ``b``."""
        return Bond(self.area, (-self.normal[0], -self.normal[1], -self.normal[2]), self.centroid)


def contact_graph(pieces: list[Piece]) -> dict[tuple[int, int], float]:
    """Shared contact area of every touching pair (p, q), p < q, by piece index, in key order.

    Two pieces touch where their cut faces lie on the same crack plane and overlap.
    When a cell has a single island facing the crack the faces coincide exactly;
    with several islands each face is assigned to the island whose faces contain
    its centroid. The area is the mean of both sides' measurements.
    """
    contacts = _contacts(pieces)
    return {key: float(contacts.area[k]) for key, k in contacts.index.items()}


def bonds(pieces: list[Piece], extent: float = 1.0) -> dict[tuple[int, int], Bond]:
    """Every touching pair's bond (area as ``contact_graph``, normal, centroid), in key order.

    ``extent``: the mesh's size; a centroid farther than ``TOL.on_plane × extent`` from the contact's
    faces is moved onto them."""
    table = _bond_table(pieces, extent)
    return {
        (a, b): Bond(area, (n[0], n[1], n[2]), (c[0], c[1], c[2]))
        for a, b, area, n, c in zip(*table.lists(), strict=True)
    }


@dataclass
class _BondTable:
    """Every bond as arrays, in key order (``lo < hi``)."""

    lo: I64
    hi: I64
    area: F64
    normal: F64  # (p, 3) from lo to hi
    centroid: F64  # (p, 3)

    def lists(self) -> tuple[list[int], list[int], list[float], list[list[float]], list[list[float]]]:
        return self.lo.tolist(), self.hi.tolist(), self.area.tolist(), self.normal.tolist(), self.centroid.tolist()


def _bond_table(pieces: list[Piece], extent: float) -> _BondTable:
    c = _contacts(pieces)
    if not len(c.lo):
        return _BondTable(c.lo, c.hi, c.area, np.zeros((0, 3)), np.zeros((0, 3)))
    pair_area = np.bincount(c.face_pair, weights=c.face_area, minlength=len(c.area))
    centroid = _sums(c.face_pair, c.face_area[:, None] * c.face_centre, len(c.area))
    centroid /= np.maximum(pair_area, 1e-300)[:, None]
    # from lo to hi: lo's faces point that way, hi's the other
    sign = np.where(c.face_owner == c.lo[c.face_pair], 1.0, -1.0)
    normal = _sums(c.face_pair, sign[:, None] * c.face_doubled, len(c.area))
    normal /= np.maximum(np.linalg.norm(normal, axis=1), 1e-300)[:, None]
    # a non-convex contact (a plane through a concave mesh) can have its centroid off its faces:
    # the nearest point of its faces, measured only on the faces that can hold it (a face whose
    # centre lies farther from the centroid, less its reach, than some face's centre is not nearer)
    point = np.take(centroid, c.face_pair, axis=0)  # (np.take: a fancy row index gathers several times slower)
    to_centre = np.linalg.norm(point - c.face_centre, axis=1)
    # (the farthest corner's squared distance, then its root: ``norm`` of each and their ``max``, the same float)
    square = []
    for i in range(3):
        gap = c.face_triangles[:, i] - c.face_centre
        square.append(gap[:, 0] * gap[:, 0] + gap[:, 1] * gap[:, 1] + gap[:, 2] * gap[:, 2])
    reach = np.sqrt(np.maximum(np.maximum(square[0], square[1]), square[2]))
    bound = np.full(len(c.area), np.inf)
    np.minimum.at(bound, c.face_pair, to_centre)
    tolerance = TOL.on_plane * extent
    # most contacts hold their centroid in the face whose centre is nearest it: those keep their
    # centroid (its nearest face point is within the tolerance, and so the nearest of all), and
    # only the others are measured on every face that can hold it. (Half the tolerance: a float
    # of the one-face measure cannot decide otherwise than the measure of every face would.)
    nearest = np.flatnonzero(to_centre == bound[c.face_pair])
    gap = np.linalg.norm(_closest_on_triangles(point[nearest], c.face_triangles[nearest]) - point[nearest], axis=1)
    settled = np.zeros(len(c.area), dtype=bool)
    settled[c.face_pair[nearest[gap <= 0.5 * tolerance]]] = True
    maybe = np.flatnonzero((to_centre - reach <= bound[c.face_pair] + 1e-9 * extent) & ~settled[c.face_pair])
    pair = c.face_pair[maybe]
    near = _closest_on_triangles(np.take(point, maybe, axis=0), np.take(c.face_triangles, maybe, axis=0))
    dist = np.linalg.norm(near - np.take(point, maybe, axis=0), axis=1)
    order = np.lexsort((dist, pair))
    first = order[np.concatenate([[True], pair[order][1:] != pair[order][:-1]])] if len(order) else order
    off = dist[first] > tolerance
    centroid[pair[first[off]]] = near[first[off]]
    return _BondTable(c.lo, c.hi, c.area, normal, centroid)


def _sums(label: I64, values: F64, n: int) -> F64:
    """Row sums of ``values`` (k, 3) by ``label`` (k,) into (n, 3)."""
    return np.stack([np.bincount(label, weights=values[:, j], minlength=n) for j in range(3)], axis=1)


def attach_bonds(
    infos: list[PieceInfo], pieces: list[Piece], extent: float, world: Callable[[Any], list[float]]
) -> None:
    """Fill every piece's ``bonds`` and ``neighbours`` (by id) with its bonds, seen from that piece
    (in the order of the other piece's id); ``world`` turns an engine point into world coordinates
    for the manifest."""
    table = _bond_table(pieces, extent)
    lo, hi, area, normal, centroid = table.lists()
    # both sides of every bond: row k < p is lo's view, p + k hi's (its normal reversed)
    n = len(lo)
    owner = np.concatenate([table.lo, table.hi])
    by_piece = np.lexsort((np.concatenate([table.hi, table.lo]), owner))
    start = np.searchsorted(owner[by_piece], np.arange(len(infos) + 1)).tolist() if n else [0] * (len(infos) + 1)
    # every row's fields, in piece order: the other piece, its bond, the world centroid
    rows = by_piece.tolist()
    bond_of = (by_piece % n if n else by_piece).tolist()
    other_of = np.concatenate([table.hi, table.lo])[by_piece].tolist()
    normals = normal + (-table.normal).tolist()  # by row
    points = [(c[0], c[1], c[2]) for c in centroid]
    at = [world(c) for c in centroid]
    entries = [
        (other, Bond(area[j], (nrm[0], nrm[1], nrm[2]), points[j]))
        for other, j, nrm in zip(other_of, bond_of, [normals[r] for r in rows], strict=True)
    ]
    neighbours = [
        {"id": other, "area": area[j], "normal": normals[r], "centroid": list(at[j])}
        for other, j, r in zip(other_of, bond_of, rows, strict=True)
    ]
    for k, info in enumerate(infos):
        info.bonds = entries[start[k] : start[k + 1]]
        info.neighbours = neighbours[start[k] : start[k + 1]]


@dataclass
class _Contacts:
    """Touching pairs and the cut faces that make each contact."""

    lo: I64  # (p,) the pairs, lo < hi, in key order
    hi: I64
    area: F64  # (p,) mean of both sides' areas
    index: dict[tuple[int, int], int]  # (lo, hi) -> pair, in key order
    face_pair: I64  # (f,) every face counted in a contact: its pair
    face_owner: I64  # (f,) the piece it belongs to
    face_area: F64  # (f,)
    face_doubled: F64  # (f, 3) its cross product: twice its area times its unit normal
    face_centre: F64  # (f, 3)
    face_triangles: F64  # (f, 3, 3)


def _contacts(pieces: list[Piece]) -> _Contacts:
    """Every touching pair (see ``contact_graph``), with the faces that make its contact."""
    ints, floats, vectors = np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros((0, 3))
    none = _Contacts(ints, ints, floats, {}, ints, ints, floats, vectors, vectors, np.zeros((0, 3, 3)))
    if not pieces:
        return none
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
    # coordinates as contiguous columns: gathers of them are several times cheaper than of rows
    x, y, z = np.concatenate([p.positions for p in pieces]).T.copy()
    faces = np.take(np.concatenate([p.faces for p in pieces]), chosen, axis=0) + vert_start[owner][:, None]
    a, b, c = faces[:, 0], faces[:, 1], faces[:, 2]
    xa, ya, za = x[a], y[a], z[a]
    e1 = (x[b] - xa, y[b] - ya, z[b] - za)
    e2 = (x[c] - xa, y[c] - ya, z[c] - za)
    doubled = np.empty((len(faces), 3))  # geometry.cross of the edges, the same floats
    doubled[:, 0] = e1[1] * e2[2] - e1[2] * e2[1]
    doubled[:, 1] = e1[2] * e2[0] - e1[0] * e2[2]
    doubled[:, 2] = e1[0] * e2[1] - e1[1] * e2[0]
    areas = 0.5 * np.sqrt(np.einsum("ij,ij->i", doubled, doubled))  # geometry.triangle_areas
    # groups: the cut faces of piece a towards cell j, with their summed area
    key = owner * n_cells + neighbour[chosen]
    order, ks = stable_order(key)
    bounds = np.concatenate([[0], np.flatnonzero(ks[1:] != ks[:-1]) + 1, [len(ks)]]) if len(ks) else np.zeros(1, int)
    g_key = ks[bounds[:-1]]
    g_piece, g_cell = g_key // n_cells, g_key % n_cells
    g_area = np.add.reduceat(areas[order], bounds[:-1]) if len(ks) else np.zeros(0)
    # every face's partner piece across its crack (-1: none found)
    partner = np.full(len(chosen), -1, dtype=np.int64)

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
    group_of = np.repeat(np.arange(len(g_key)), np.diff(bounds))
    partner[order] = np.where(ok[group_of], b_single[group_of], -1)
    pair_a, pair_b, pair_area = [g_piece[ok]], [b_single[ok]], [g_area[ok]]
    # several islands of cell j face the crack: each face goes to the island that contains it
    by_cell: dict[int, list[int]] = {}
    for k in np.flatnonzero(per_cell[cell] > 1).tolist():
        by_cell.setdefault(int(cell[k]), []).append(k)
    local = chosen - face_start[owner]
    groups = set(g_key.tolist())  # ``has`` of one (piece, cell) at a time
    cells = cell.tolist()
    many_a: list[int] = []  # their pairs, in the loop's order (after the single islands')
    many_b: list[int] = []
    many_area: list[float] = []
    for g in np.flatnonzero(~single).tolist():
        a, j = int(g_piece[g]), int(g_cell[g])
        candidates = [b for b in by_cell.get(j, []) if b * n_cells + cells[a] in groups]
        if not candidates:
            continue
        members = order[bounds[g] : bounds[g + 1]]
        sel = local[members]
        face_area = areas[members]
        if len(candidates) == 1:
            partner[members] = candidates[0]
            many_a.append(a)
            many_b.append(candidates[0])
            many_area.append(face_area.sum())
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
        partner[members] = found
        for b in candidates:
            area = float(face_area[found == b].sum())
            if area > 0:
                many_a.append(a)
                many_b.append(b)
                many_area.append(area)
    pair_a.append(np.array(many_a, dtype=np.int64))
    pair_b.append(np.array(many_b, dtype=np.int64))
    pair_area.append(np.array(many_area, dtype=np.float64))
    ma = np.concatenate(pair_a).astype(np.int64)
    mb = np.concatenate(pair_b).astype(np.int64)
    marea = np.concatenate(pair_area).astype(np.float64)
    if not len(ma):
        return none
    # both sides measured the contact: the area is their mean (one side alone counts as it is)
    fwd = ma * n_pieces + mb
    rev = mb * n_pieces + ma
    by_key, fwd_sorted = stable_order(fwd)
    at = np.minimum(np.searchsorted(fwd_sorted, rev), len(fwd) - 1)
    mirrored = by_key[at]
    has_mirror = fwd[mirrored] == rev
    other = np.where(has_mirror, marea[mirrored], marea)
    keep = (ma < mb) | ~has_mirror
    lo, hi = np.minimum(ma, mb)[keep], np.maximum(ma, mb)[keep]
    mean = 0.5 * (marea[keep] + other[keep])
    # each pair once (its first row in key order)
    by_pair = np.lexsort((hi, lo))
    key = lo[by_pair] * n_pieces + hi[by_pair]
    pick = by_pair[np.concatenate([[True], key[1:] != key[:-1]])]
    pair_lo, pair_hi = lo[pick], hi[pick]
    index = {pair: k for k, pair in enumerate(zip(pair_lo.tolist(), pair_hi.tolist(), strict=True))}
    counted = np.flatnonzero(partner >= 0)
    mine, theirs = owner[counted], partner[counted]
    f_key = np.minimum(mine, theirs) * n_pieces + np.maximum(mine, theirs)
    pair_key = pair_lo * n_pieces + pair_hi
    at = np.minimum(np.searchsorted(pair_key, f_key), len(pair_key) - 1)
    known = pair_key[at] == f_key
    counted, at = counted[known], at[known]
    # the counted faces' corners (f, 3, 3), gathered column by column
    tri = np.empty((len(counted), 3, 3))
    for i in range(3):
        corner = faces[counted, i]
        tri[:, i, 0], tri[:, i, 1], tri[:, i, 2] = x[corner], y[corner], z[corner]
    return _Contacts(
        pair_lo,
        pair_hi,
        mean[pick],
        index,
        at,
        owner[counted],
        areas[counted],
        doubled[counted],
        (tri[:, 0] + tri[:, 1] + tri[:, 2]) / 3.0,
        tri,
    )


def _closest_on_triangles(points: F64, tri: F64) -> F64:
    """The point of each triangle (n, 3, 3) nearest to its point (n, 3) (Ericson's regions, vectorised)."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    ab, ac, ap = b - a, c - a, points - a
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    bp = points - b
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    cp = points - c
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v, w = vb / denom, vc / denom
        out = a + ab * v[:, None] + ac * w[:, None]  # inside the face
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    on_bc = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)
    out = np.where(on_bc[:, None], b + (c - b) * t_bc[:, None], out)
    on_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    out = np.where(on_ac[:, None], a + ac * t_ac[:, None], out)
    on_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    out = np.where(on_ab[:, None], a + ab * t_ab[:, None], out)
    out = np.where(((d6 >= 0) & (d5 <= d6))[:, None], c, out)
    out = np.where(((d3 >= 0) & (d4 <= d3))[:, None], b, out)
    out = np.where(((d1 <= 0) & (d2 <= 0))[:, None], a, out)
    # degenerate triangles (no area): their nearest corner
    bad = ~np.isfinite(out).all(axis=1)
    if bad.any():
        corners = tri[bad]
        nearest = np.argmin(np.linalg.norm(corners - points[bad, None], axis=2), axis=1)
        out[bad] = corners[np.arange(len(corners)), nearest]
    return out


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

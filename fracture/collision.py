"""Collision shapes of the pieces, for physics engines: one reduced convex hull each, or a few.

**Reduced hull** (``collision.mode = "hull"``). A collider is the intersection of at most
``F = (max_vertices + 4) // 2`` half-spaces ``{x : n·x ≤ h(n)}``, each a *supporting* half-space of
the points it must hold (``h(n)`` = the largest ``n·x`` over them). That alone gives what a
collider needs:

- it holds every one of those points (up to rounding: ``TOL.collider`` states how far a piece's
  vertex may lie outside), so it holds their convex hull, which holds the piece: its volume is at
  least the piece's;
- a bounded convex polyhedron with at most ``F`` faces has at most ``2F − 4`` vertices, so the
  collider has at most ``max_vertices`` of them, however the directions are chosen;
- the directions include the piece's crack planes (``pins``, the cut faces' own cell-plane
  normals). A Voronoi piece lies in its cell, the intersection of its crack half-spaces; a
  collider that keeps them lies in the cell too, so the colliders of pieces of different cells do
  not overlap (the two sides of a crack are the same plane, ``n`` and ``−n``). Islands of one
  cell have no crack between them: a plane that separates their hulls is a pin of both. Only
  when the budget cannot hold every pin (small ``max_vertices``) are the smallest given up.

The remaining directions approximate the rest of the piece's convex hull: normals of its facets,
picked by area-weighted farthest-point sampling (deterministic), one supporting plane each. A
piece whose exact hull already has at most ``max_vertices`` vertices keeps that hull.

**Decomposition** (``"decompose"``): a piece whose volume / hull volume (its ``convexity``) is
under ``CONVEX_ENOUGH`` is split into at most ``max_hulls`` convex parts by CoACD (Wei et al.,
SIGGRAPH 2022; the ``coacd`` package). Every vertex of the piece is then given to the part that
holds it best and each part is reduced as above, with the piece's crack planes among its
directions: every piece vertex lies in one of the piece's colliders, and none leaves the cell.
CoACD takes seconds per concave piece, so a job has a time budget (``Limits.collision_seconds``):
pieces are decomposed in id order until it runs out, the rest keep their single hull and the
manifest's notes say how many. (Such a result depends on the machine's speed: the same request
gives the same bytes only while the budget suffices.)
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from . import kernel
from .geometry import cross, exact_classes, exact_classes_of_columns, stable_order, unique_ints, volume_terms
from .model import F64, I64, INTERIOR, Piece
from .options import CollisionOptions

#: a piece with at least this volume / hull volume keeps its single hull under ``decompose``
CONVEX_ENOUGH = 0.98
#: the four directions of a tetrahedron: supporting planes along them always enclose
_TETRAHEDRON = np.array([[1.0, 1.0, 1.0], [1.0, -1.0, -1.0], [-1.0, 1.0, -1.0], [-1.0, -1.0, 1.0]]) / np.sqrt(3.0)
_AXES = np.vstack([np.eye(3), -np.eye(3)])
#: OpenBLAS hands a product of m·n·k ≥ 2**18 (a matrix-vector product of m·n ≥ 9216) to its
#: threads. For these thin products (k = 3) that costs far more than it saves, and its spinning
#: threads and manifold3d's fight for the cores: a 320k-triangle job's collision stage ran 1.7×
#: slower. So every large product here is taken in slices that stay on the calling thread.
_BLAS_SLICE = 9000
#: CoACD's search, lighter than its defaults (about half the time on a Voronoi piece for the same
#: number of parts at this size); concavity threshold as CoACD's default
_COACD = {
    "threshold": 0.05,
    "preprocess_mode": "off",  # the pieces are closed manifolds already: no remeshing
    "resolution": 1000,
    "mcts_nodes": 10,
    "mcts_iterations": 60,
    "mcts_max_depth": 2,
    "max_ch_vertex": 256,
}


@dataclass
class Hull:
    """One convex collider: positions (k, 3) in engine coordinates, outward faces (m, 3)."""

    positions: F64
    faces: I64
    volume: float


@dataclass
class Collider:
    """A piece's collision shape: one hull, or a decomposition's few."""

    hulls: list[Hull]
    #: piece volume / the volume of its exact convex hull (1 for a convex piece)
    convexity: float

    def summary(self) -> dict[str, Any]:
        """What the manifest says about it."""
        return {
            "hulls": [{"vertices": len(h.positions), "volume": h.volume} for h in self.hulls],
            "convexity": self.convexity,
        }


Clock = Callable[[], float]


def collision_shapes(
    pieces: list[Piece],
    options: CollisionOptions,
    *,
    seed: int = 0,
    budget_seconds: float | None = None,
    clock: Clock = time.monotonic,
) -> tuple[list[Collider], list[str]]:
    """The collider of every piece (none for ``mode = "none"``) and notes for the manifest."""
    if options.mode == "none" or not pieces:
        return [], []
    shapes = piece_shapes(pieces)
    colliders = [
        Collider([hull], s.convexity)
        for hull, s in zip(reduce_hulls(shapes, options.max_vertices), shapes, strict=True)
    ]
    notes: list[str] = []
    if options.mode == "decompose":
        concave = [k for k, s in enumerate(shapes) if s.convexity < CONVEX_ENOUGH]
        deadline = None if budget_seconds is None else clock() + budget_seconds
        done = 0
        for k in concave:
            if deadline is not None and clock() >= deadline:
                break
            hulls = shapes[k].decomposed(pieces[k], options.max_vertices, options.max_hulls, seed)
            if hulls is not None:
                colliders[k] = Collider(hulls, shapes[k].convexity)
            done += 1
        if done < len(concave):
            notes.append(
                f"collision: the time budget ({budget_seconds:g} s) ran out after decomposing {done} of "
                f"{len(concave)} concave pieces; the other {len(concave) - done} keep a single convex hull"
            )
    return colliders, notes


@dataclass
class PieceShape:
    """A piece as the collider builder sees it: its convex hull's facets and corners, its pins."""

    points: F64  # (n, 3) its positions
    pins: F64  # (c, 3) unit normals of planes its collider keeps (crack planes first by area)
    convexity: float
    facets: tuple[F64, F64]  # its convex hull's facets: unit normals (m, 3), areas (m,)
    corners: int  # at most this many corners has its convex hull
    exact: Hull | None = None  # its convex hull, once built
    welded: I64 | None = None  # a convex piece's faces on its welded vertices (some collapsed): its own hull
    volume: float = 0.0
    extent: float | None = None  # its largest extent (measured when None)

    def hull(self) -> Hull:
        """The exact convex hull (a convex piece's own surface, welded)."""
        if self.exact is None:
            assert self.welded is not None
            w = self.welded
            welded = w[(w[:, 0] != w[:, 1]) & (w[:, 1] != w[:, 2]) & (w[:, 2] != w[:, 0])]
            used, inverse = np.unique(welded, return_inverse=True)
            self.exact = Hull(self.points[used], inverse.reshape(-1, 3), self.volume)
        return self.exact

    def decomposed(self, piece: Piece, max_vertices: int, max_hulls: int, seed: int) -> list[Hull] | None:
        """At most ``max_hulls`` reduced hulls that hold every vertex of the piece between them,
        or None when CoACD gives back nothing usable (the piece keeps its single hull)."""
        import coacd

        points, inverse = np.unique(piece.positions, axis=0, return_inverse=True)
        faces = inverse.reshape(-1)[piece.faces]
        faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 2] != faces[:, 0])]
        coacd.set_log_level("error")
        parts = coacd.run_coacd(
            coacd.Mesh(points, faces),
            max_convex_hull=max_hulls,
            seed=seed % 2**32,
            **_COACD,
        )
        parts = [(np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64)) for v, f in parts if len(f) >= 4]
        if not 1 < len(parts) <= max_hulls:
            return None
        # each vertex of the piece goes to the part whose hull holds it best (least outside), so
        # that the parts' reduced hulls, each holding its points, hold every vertex between them
        outside = np.stack([_outside(points, v, f) for v, f in parts], axis=1)
        owner = np.argmin(outside, axis=1)
        return [
            reduce_hull(np.vstack([v, points[owner == j]]), self.pins, max_vertices) for j, (v, _) in enumerate(parts)
        ]


def piece_shapes(pieces: list[Piece]) -> list[PieceShape]:
    """Every piece's shape: its exact convex hull, the convexity that gives, and its crack planes.

    One pass over all the pieces finds the convex ones by their edges (a closed surface convex at
    every edge bounds a convex solid): such a piece is its own hull, welded, with convexity 1, and
    needs no hull built. The others get theirs from ``convex_hulls``, all together; a noisy piece's
    is taken pushed straight away (see ``_hulls_with_facets``)."""
    n_verts = np.array([len(p.positions) for p in pieces], dtype=np.int64)
    n_faces = np.array([len(p.faces) for p in pieces], dtype=np.int64)
    vert_start = np.cumsum(n_verts) - n_verts
    face_start = np.cumsum(n_faces) - n_faces
    positions = np.concatenate([p.positions for p in pieces])
    face_piece = np.repeat(np.arange(len(pieces)), n_faces)
    faces = np.empty((int(n_faces.sum()), 3), dtype=np.int64)
    for p, lo, f0 in zip(pieces, vert_start.tolist(), face_start.tolist(), strict=True):
        np.add(p.faces, lo, out=faces[f0 : f0 + len(p.faces)])
    owner = np.repeat(np.arange(len(pieces)), n_verts)
    weld = weld_by_piece(positions, owner)
    welded = weld[faces]  # every face on its welded vertices
    # coordinates as contiguous columns: gathers of them are several times cheaper than of rows
    x, y, z = positions.T.copy()
    unit, length = _face_normals((x, y, z), faces)
    cuts = [p.face_material == INTERIOR for p in pieces]
    cut = np.concatenate(cuts)
    # the edge test only for the pieces that one of their crack planes does not already show concave
    size = _largest((x, y, z), vert_start)
    maybe = _maybe_convex((x, y, z), faces, unit, cut, n_verts, face_start, face_piece, size=size)
    if maybe.all():
        convex = _convex(
            (x, y, z), faces, weld, unit, vert_start, n_verts, n_faces, face_piece, welded=welded, size=size
        )
    else:
        mine = maybe[face_piece]
        convex = _convex(
            (x, y, z),
            faces[mine],
            weld,
            unit[mine],
            vert_start,
            n_verts,
            n_faces * maybe,
            face_piece[mine],
            welded=welded[mine],
            size=size,
        )
    starts = np.minimum(vert_start, max(len(positions) - 1, 0))
    extents = (np.maximum.reduceat(positions, starts) - np.minimum.reduceat(positions, starts)).max(axis=1).tolist()
    area = 0.5 * length
    which = np.flatnonzero(cut)
    normals_cut = np.concatenate([p.face_normal[c] for p, c in zip(pieces, cuts, strict=True)])
    unit_cut, area_cut, piece_cut = unit[which], area[which], face_piece[which]
    pins = _pins(normals_cut, area_cut, piece_cut, len(pieces))
    # a piece's distinct positions: its vertices that are their own class's first
    first = weld == np.arange(len(weld))
    distinct = np.bincount(owner[first], minlength=len(pieces))
    shapes = []
    degenerate = np.zeros(len(pieces), dtype=bool)
    degenerate[face_piece[np.flatnonzero(length <= 0)]] = True
    small = _own_hulls(positions, welded, weld, convex & (distinct <= _MOST_VERTICES), face_piece, vert_start)
    concave = np.flatnonzero(~convex).tolist()
    noisy = _noisy(unit_cut, normals_cut, area_cut, piece_cut, len(pieces))
    # a noisy piece's distinct positions only (a quarter of its vertices are copies, along its seams):
    # each copy would be pushed its own way, all but one inside the hull, and cost the kernel time
    sets = [
        positions[vert_start[k] : vert_start[k] + n_verts[k]][first[vert_start[k] : vert_start[k] + n_verts[k]]]
        if noisy[k]
        else pieces[k].positions
        for k in concave
    ]
    hulls = dict(
        zip(
            concave,
            _hulls_with_facets(sets, [extents[k] for k in concave], fold_likely=noisy[concave]),
            strict=True,
        )
    )
    for k, piece in enumerate(pieces):
        if convex[k]:
            f0, f1 = face_start[k], face_start[k] + n_faces[k]
            own_welded = welded[f0:f1] - vert_start[k]
            if degenerate[k]:
                ok = length[f0:f1] > 0
                facets = (unit[f0:f1][ok], area[f0:f1][ok])
            else:
                facets = (unit[f0:f1], area[f0:f1])
            own = small.get(k)
            exact = Hull(own[0], own[1], piece.volume) if own is not None else None
            shape = PieceShape(
                piece.positions, pins[k], 1.0, facets, int(distinct[k]), exact, own_welded, piece.volume, extents[k]
            )
        else:
            exact, facets = hulls[k]
            convexity = 1.0 if exact.volume <= 0 else min(1.0, piece.volume / exact.volume)
            shape = PieceShape(
                piece.positions, pins[k], convexity, facets, len(exact.positions), exact, extent=extents[k]
            )
        shapes.append(shape)
    for k, extra in enumerate(_separating(pieces, shapes)):
        if len(extra):
            shapes[k].pins = np.vstack([extra, shapes[k].pins])
    return shapes


#: the multipliers of ``weld_by_piece``'s hash of a vertex's coordinates and piece


#: the most vertices a collider may have (``CollisionOptions.max_vertices``' bound)
_MOST_VERTICES = 255


def _own_hulls(
    positions: F64, welded: I64, weld: I64, chosen: np.ndarray, face_piece: I64, vert_start: I64
) -> dict[int, tuple[F64, I64]]:
    """The ``chosen`` (convex) pieces' own surfaces as their hulls, all at once: their welded
    vertices in index order and their faces on them (``welded``: every face on its welded
    vertices), those that collapsed left out (what ``PieceShape.hull`` makes of one piece)."""
    if not chosen.any():
        return {}
    mine = np.flatnonzero(chosen[face_piece])
    w = welded[mine]
    keep = (w[:, 0] != w[:, 1]) & (w[:, 1] != w[:, 2]) & (w[:, 2] != w[:, 0])
    w, owner = w[keep], face_piece[mine][keep]
    used = np.zeros(len(weld) + 1, dtype=bool)
    used[w] = True
    number = np.cumsum(used) - 1
    corners = np.flatnonzero(used[: len(weld)])
    # each piece's vertices numbered from its first used one's number
    corner_piece = np.searchsorted(vert_start, corners, side="right") - 1
    c_bounds = np.searchsorted(corner_piece, np.arange(len(vert_start) + 1))
    first = number[corners[np.minimum(c_bounds[:-1], max(len(corners) - 1, 0))]]
    local = number[w] - first[owner][:, None]
    f_bounds = np.searchsorted(owner, np.arange(len(vert_start) + 1))
    return {
        k: (positions[corners[c_bounds[k] : c_bounds[k + 1]]], local[f_bounds[k] : f_bounds[k + 1]])
        for k in np.flatnonzero(chosen).tolist()
    }


def weld_by_piece(positions: F64, owner: I64) -> I64:
    """For each vertex, the first vertex of its piece at the bit-same position (global indices):
    ``geometry.exact_classes_of_columns`` of (x, y, z, piece), without stacking them."""
    if len(positions) == 0:
        return np.zeros(0, dtype=np.int64)
    first, inverse = exact_classes_of_columns([positions[:, 0], positions[:, 1], positions[:, 2], owner])
    return first[inverse]


def _face_normals(columns: tuple[F64, F64, F64], faces: I64) -> tuple[F64, F64]:
    """Each face's unit normal (m, 3) and twice its area (m,): ``cross`` of its edges, column by
    column, in blocks that stay in cache (the same floats)."""
    x, y, z = columns
    unit = np.empty((len(faces), 3))
    length = np.empty(len(faces))
    for lo in range(0, len(faces), _BLOCK):
        hi = min(lo + _BLOCK, len(faces))
        a, b, c = faces[lo:hi, 0], faces[lo:hi, 1], faces[lo:hi, 2]
        xa, ya, za = x[a], y[a], z[a]
        ax, ay, az = x[b] - xa, y[b] - ya, z[b] - za
        bx, by, bz = x[c] - xa, y[c] - ya, z[c] - za
        nx, ny, nz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
        size = np.sqrt(nx * nx + ny * ny + nz * nz)
        length[lo:hi] = size
        scale = np.maximum(size, 1e-300)
        unit[lo:hi, 0], unit[lo:hi, 1], unit[lo:hi, 2] = nx / scale, ny / scale, nz / scale
    return unit, length


def _maybe_convex(
    columns: tuple[F64, F64, F64],
    faces: I64,
    unit: F64,
    cut: np.ndarray,
    n_verts: I64,
    face_start: I64,
    face_piece: I64,
    *,
    size: F64 | None = None,
) -> np.ndarray:
    """Which pieces may be convex: no vertex lies above the plane of the piece's first cut face
    (a noisy crack's bumps rise above it), beyond ``_rises``' tolerance. A necessary condition,
    for a fraction of the edge test's cost. ``size``: each piece's largest coordinate
    (``_largest``), where known."""
    x, y, z = columns
    n_pieces = len(n_verts)
    cuts = np.flatnonzero(cut)
    at = np.minimum(np.searchsorted(face_piece[cuts], np.arange(n_pieces)), max(len(cuts) - 1, 0))
    face = np.where(face_piece[cuts[at]] == np.arange(n_pieces), cuts[at], face_start) if len(cuts) else face_start
    u = unit[face]
    a = faces[face, 0]
    offset = u[:, 0] * x[a] + u[:, 1] * y[a] + u[:, 2] * z[a]
    starts = np.cumsum(n_verts) - n_verts
    if size is None:
        size = _largest(columns, starts)
    if n_verts.all():
        # piece by piece: its plane's products with its own columns (the same floats as with the
        # normals repeated per vertex), each in cache, no whole-mesh temporaries
        highest = np.empty(n_pieces)
        bounds = zip(starts.tolist(), (starts + n_verts).tolist(), u.tolist(), strict=True)
        for k, (lo, hi, (ux, uy, uz)) in enumerate(bounds):
            highest[k] = (ux * x[lo:hi] + uy * y[lo:hi] + uz * z[lo:hi]).max()
    else:
        rise = np.repeat(u[:, 0], n_verts) * x + np.repeat(u[:, 1], n_verts) * y + np.repeat(u[:, 2], n_verts) * z
        highest = np.maximum.reduceat(rise, starts)
    above = highest - offset
    return np.asarray(above <= 1e-9 * size)


def _largest(columns: tuple[F64, F64, F64], starts: I64) -> F64:
    """Each piece's largest coordinate (by magnitude), its vertices from ``starts`` on."""
    x, y, z = columns
    corner = np.maximum(np.maximum(np.abs(x), np.abs(y)), np.abs(z))
    return np.asarray(np.maximum.reduceat(corner, np.minimum(starts, max(len(x) - 1, 0))))


def _convex(
    columns: tuple[F64, F64, F64],
    faces: I64,
    weld: I64,
    unit: F64,
    vert_start: I64,
    n_verts: I64,
    n_faces: I64,
    face_piece: I64,
    *,
    welded: I64 | None = None,
    size: F64 | None = None,
) -> np.ndarray:
    """Which pieces are convex: across every edge, the neighbour face's far corner lies on or below
    the face's plane (``unit``: the faces' unit normals), and every edge has exactly one twin running
    the other way (a closed, consistently wound two-manifold after welding; anything else counts as
    concave and gets its hull built). ``columns``: the x, y and z of every vertex; ``faces``: the
    pieces' faces in piece order (``n_faces`` of each); ``welded``: ``weld[faces]`` and ``size``:
    ``_largest``, where known."""
    head = (weld[faces] if welded is None else welded).reshape(-1)
    tail = _next_corner(head, 1)
    far = _next_corner(faces.reshape(-1), 2)  # the corner across from each edge, in its own face
    order, keys = _edge_order(head, tail, len(weld), 3 * n_faces)
    # a pair is one edge each way (ways 0 and 2) or two collapsed ones (1 and 1): its keys sum to
    # 8 · edge + 2; a second key of a larger edge would add at least 4 more
    paired = False
    if len(order) % 2 == 0:
        k0, k1 = keys[0::2], keys[1::2]
        pair = k0 >> 2
        pair <<= 3
        pair += 2
        paired = bool(np.array_equal(k0 + k1, pair)) and not bool(np.any(keys[2::2] >> 2 == keys[1:-1:2] >> 2))
    if not paired:
        return _convex_slow(columns, faces, head, tail, far, unit, vert_start, face_piece, len(n_faces))
    # each edge's twin is its neighbour in the sorted order: the far corner across it is the twin's
    swapped = np.empty_like(order)
    swapped[0::2], swapped[1::2] = order[1::2], order[0::2]
    across = np.empty(len(order), dtype=np.int64)
    across[order] = far[swapped]
    bad = _rises(columns, faces, across.reshape(-1, 3).T, unit, vert_start, face_piece, size)
    return (n_faces > 0) & (np.bincount(face_piece, weights=bad, minlength=len(n_faces)) == 0)


def _next_corner(corners: I64, step: int) -> I64:
    """Of the faces' corners (3m,: face after face), each one's ``step``-th next within its face
    (``np.roll(corners.reshape(-1, 3), -step, axis=1)`` flat), by shifted copies."""
    out = np.empty_like(corners)
    if step == 1:
        out[:-1] = corners[1:]
        out[2::3] = corners[0::3]
    else:
        out[1:] = corners[:-1]
        out[0::3] = corners[2::3]
    return out


def _edge_order(head: I64, tail: I64, n: int, n_edges: I64) -> tuple[I64, I64]:
    """The edges (``head`` to ``tail``, vertices below ``n``; ``n_edges`` of each piece, one piece's
    after another's) sorted by (undirected edge, way): ``(order, key[order])`` with each edge's
    key ``(min · n + max) · 4 + 1 + sign(head − tail)``. Each key is packed with its index (as in
    ``geometry.stable_order``) and each piece's run sorted on its own: a piece's vertices follow
    the previous piece's, so its keys do too and the runs sorted are the whole sorted; a run stays
    in cache and the gathers by its order stay in the piece's rows."""
    key = np.minimum(head, tail)
    key *= n - 1
    key += head
    key += tail  # min · n + max
    key <<= 2
    way = np.subtract(head, tail)
    np.sign(way, out=way)
    key += way
    key += 1
    bits = max(len(key) - 1, 1).bit_length()
    bounds = np.cumsum(n_edges).tolist()
    if len(key) == 0 or (4 * n * n) << bits >= 2**63 or bounds[-1] != len(key):
        order, ordered = stable_order(key, consume=True)
        return order, np.asarray(ordered, dtype=np.int64)
    key <<= bits
    np.bitwise_or(key, np.arange(len(key), dtype=np.int64), out=key)
    for lo, hi in zip([0, *bounds[:-1]], bounds, strict=True):
        if hi - lo > 1:
            key[lo:hi].sort()
    order = key & ((1 << bits) - 1)
    key >>= bits
    return order, key


def _rises(
    columns: tuple[F64, F64, F64],
    faces: I64,
    across: I64,
    unit: F64,
    vert_start: I64,
    face_piece: I64,
    size: F64 | None = None,
) -> np.ndarray:
    """Per face: whether one of the far corners ``across`` its edges (3, m: slot by slot) lies above
    its plane by more than 1e-9 × its piece's largest coordinate (``size``, ``_largest``)."""
    x, y, z = columns
    if size is None:
        size = _largest(columns, vert_start)
    out = np.empty(len(faces), dtype=bool)
    # in blocks that stay in cache: the arithmetic is memory-bound
    for lo in range(0, len(faces), _BLOCK):
        hi = min(lo + _BLOCK, len(faces))
        ux, uy, uz = unit[lo:hi, 0], unit[lo:hi, 1], unit[lo:hi, 2]
        a = faces[lo:hi, 0]
        xa, ya, za = x[a], y[a], z[a]
        limit = 1e-9 * size[face_piece[lo:hi]]
        above = out[lo:hi]
        for j in range(3):
            c = across[j, lo:hi]
            rise = ux * (x[c] - xa) + uy * (y[c] - ya) + uz * (z[c] - za)
            if j:
                above |= rise > limit
            else:
                np.greater(rise, limit, out=above)
    return out


#: faces per block of ``_rises``
_BLOCK = 1 << 14


def _convex_slow(
    columns: tuple[F64, F64, F64],
    faces: I64,
    head: I64,
    tail: I64,
    far: I64,
    unit: F64,
    vert_start: I64,
    face_piece: I64,
    n_pieces: int,
) -> np.ndarray:
    """``_convex`` when some edge has no twin, several, or one running the same way: each edge's
    twin looked up, the pieces of the unpaired ones concave."""
    n = len(columns[0])
    by_key, keys = stable_order(head * n + tail)
    want = tail * n + head
    at = np.minimum(np.searchsorted(keys, want), len(keys) - 1)
    twin = by_key[at]
    repeated = np.zeros(len(keys), dtype=bool)
    same = keys[1:] == keys[:-1]
    repeated[by_key[1:][same]] = True
    repeated[by_key[:-1][same]] = True
    paired = (keys[at] == want) & ~repeated & ~repeated[twin]
    bad = ~paired.reshape(-1, 3).all(axis=1) | _rises(
        columns, faces, far[twin].reshape(-1, 3).T, unit, vert_start, face_piece
    )
    return np.bincount(face_piece, weights=bad, minlength=n_pieces) == 0


def _separating(pieces: list[Piece], shapes: list[PieceShape]) -> list[F64]:
    """For each piece, the normals of planes between it and its siblings (islands of the same cell).

    No crack plane lies between two islands of one cell, so a reduced hull could bulge into its
    sibling. Where their hulls are disjoint, a plane between them (the best of the centroids'
    direction and either hull's facet normals) becomes a pin of both, facing each its own way."""
    out = [np.zeros((0, 3)) for _ in pieces]
    by_cell: dict[int, list[int]] = {}
    for k, piece in enumerate(pieces):
        by_cell.setdefault(piece.cell, []).append(k)
    for members in by_cell.values():
        for i, a in enumerate(members):
            for b in members[i + 1 :]:
                ha, hb = shapes[a].hull(), shapes[b].hull()
                pa, pb = ha.positions, hb.positions
                pad = 0.05 * max(float(np.ptp(pa, axis=0).max()), float(np.ptp(pb, axis=0).max()))
                if np.any(pa.min(axis=0) > pb.max(axis=0) + pad) or np.any(pb.min(axis=0) > pa.max(axis=0) + pad):
                    continue  # far apart: no bulge reaches across
                towards = pb.mean(axis=0) - pa.mean(axis=0)
                candidates = np.vstack(
                    [
                        towards / max(float(np.linalg.norm(towards)), 1e-300),
                        shapes[a].facets[0],
                        -shapes[b].facets[0],
                    ]
                )
                gap = _times(pb, candidates).min(axis=0) - _times(pa, candidates).max(axis=0)
                best = int(np.argmax(gap))
                if gap[best] > 0:
                    out[a] = np.vstack([out[a], candidates[best]])
                    out[b] = np.vstack([out[b], -candidates[best]])
    return out


def _noisy(unit: F64, plane: F64, area: F64, piece: I64, n_pieces: int) -> np.ndarray:
    """Which pieces have noisy cracks: most of their cut faces' area (``unit``: their own normals)
    turned from their cell planes' normals (``plane``). (A flat crack's faces lie in its plane: on
    Voronoi and noisy jobs of a sphere, the Duck and the Fox, none of their area turned; a noisy
    piece's turned 97-100 %.)"""
    turned = np.einsum("ij,ij->i", unit, plane) < 1.0 - 1e-9
    share = np.bincount(piece, weights=area * turned, minlength=n_pieces)
    return np.asarray(share > 0.5 * np.bincount(piece, weights=area, minlength=n_pieces))


def _pins(normals: F64, area: F64, piece: I64, n_pieces: int) -> list[F64]:
    """Each piece's distinct crack-plane normals (k, 3), by contact area, largest first."""
    out = [np.zeros((0, 3)) for _ in range(n_pieces)]
    if len(normals) == 0:
        return out
    # a crack's faces come one after another, with their plane's very normal: runs of them first
    changed = piece[1:] != piece[:-1]
    for j in range(3):  # column by column: a reduction along an (n, 4) array's rows is not vectorised
        column = normals[:, j]
        changed |= column[1:] != column[:-1]
    run = np.flatnonzero(np.concatenate([[True], changed]))
    piece, normals, area = piece[run], normals[run], np.add.reduceat(area, run)
    rows = np.hstack([piece[:, None].astype(np.float64), normals])  # (of the runs only: far fewer)
    first, inverse = exact_classes(rows)
    group_area = np.bincount(inverse, weights=area)
    group_piece, group_normal = piece[first], normals[first]
    length = np.linalg.norm(group_normal, axis=1)
    keep = np.flatnonzero(length > 0.5)  # unit normals; anything else is not a plane's
    order = keep[np.lexsort((-group_area[keep], group_piece[keep]))]
    bounds = np.searchsorted(group_piece[order], np.arange(n_pieces + 1))
    for k in np.flatnonzero(np.diff(bounds)).tolist():
        sel = order[bounds[k] : bounds[k + 1]]
        out[k] = group_normal[sel] / length[sel, None]
    return out


def _facets(positions: F64, faces: I64) -> tuple[F64, F64]:
    """Unit normals (m, 3) and areas (m,) of a mesh's non-degenerate faces."""
    tri = positions[faces]
    doubled = cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(doubled, axis=1)
    ok = length > 0
    return doubled[ok] / length[ok, None], 0.5 * length[ok]


def _times(a: F64, b: F64) -> F64:
    """``a @ b.T`` of (n, 3) and (k, 3) rows, in products small enough for one thread (the same
    floats: each entry is its own three-term dot product)."""
    if len(a) * len(b) <= _BLAS_SLICE * 9:
        return a @ b.T
    if len(a) >= len(b):
        step = max(1, _BLAS_SLICE * 9 // max(len(b), 1))
        return np.vstack([a[lo : lo + step] @ b.T for lo in range(0, len(a), step)])
    step = max(1, _BLAS_SLICE * 9 // max(len(a), 1))
    return np.hstack([a @ b[lo : lo + step].T for lo in range(0, len(b), step)])


def _row_max(a: F64, b: F64) -> F64:
    """``_times(a, b).max(axis=1)`` for ``len(a) < len(b)``: the same slices' products, each slice's
    row maxima taken as it comes (the whole product is never stacked)."""
    if len(a) >= len(b) or len(a) * len(b) <= _BLAS_SLICE * 9:
        return np.asarray(_times(a, b).max(axis=1))
    step = max(1, _BLAS_SLICE * 9 // max(len(a), 1))
    out = (a @ b[:step].T).max(axis=1)
    for lo in range(step, len(b), step):
        np.maximum(out, (a @ b[lo : lo + step].T).max(axis=1), out=out)
    return np.asarray(out)


def _outside(points: F64, hull_positions: F64, hull_faces: I64, *, farthest: bool = False) -> F64:
    """How far each point lies outside a convex hull given by its faces (≤ 0: inside); only the
    farthest, (1,), for ``farthest`` (one maximum over the whole product, not one per short row)."""
    unit, _ = _facets(hull_positions, hull_faces)
    offset = np.einsum("ij,ij->i", unit, hull_positions[hull_faces[_nondegenerate(hull_positions, hull_faces), 0]])
    height = _times(points, unit) - offset
    return np.asarray(height.max(keepdims=True)[0] if farthest else height.max(axis=1))


def reduce_hull(points: F64, pins: F64, max_vertices: int) -> Hull:
    """A convex hull of at most ``max_vertices`` vertices holding ``points`` (n, 3): their exact hull
    when it is small enough, else the intersection of supporting half-spaces along the ``pins``
    (unit normals, kept first) and along normals of the exact hull's facets."""
    exact = convex_hull(points)
    shape = PieceShape(points, pins, 1.0, _facets(exact.positions, exact.faces), len(exact.positions), exact)
    return reduce_hulls([shape], max_vertices)[0]


def reduce_hulls(shapes: list[PieceShape], max_vertices: int) -> list[Hull]:
    """``reduce_hull`` for every piece: the directions of all of them picked together, one
    half-space intersection each, their surfaces built together."""
    plans = [_plan(s, max_vertices) for s in shapes]
    todo = [p for p in plans if isinstance(p, _Plan)]
    chosen = _cluster_many([(p.unit, p.area) for p in todo], [p.free for p in todo])
    directions = [np.vstack([p.kept, c]) for p, c in zip(todo, chosen, strict=True)]
    cut = _corners_many([p.points for p in todo], directions, [p.centre for p in todo], [p.extent for p in todo])
    good = [(c, p.extent) for p, c in zip(todo, cut, strict=True) if c is not None]
    meshes = iter(_polytopes([c for c, _ in good], [e for _, e in good]))
    done = iter([next(meshes) if c is not None else None for c in cut])
    out = []
    for plan in plans:
        if isinstance(plan, Hull):
            out.append(plan)
            continue
        hull = next(done)
        out.append(hull if hull is not None and len(hull.positions) <= max_vertices else plan.fallback())
    return out


@dataclass
class _Plan:
    """A hull to reduce: its points, the pins kept, the facets left to pick directions from."""

    points: F64
    kept: F64  # (c, 3) pin normals that stay
    unit: F64  # (m, 3) the other facets' unit normals
    area: F64  # (m,) and areas
    free: int  # how many picked directions fit beside the kept ones
    max_vertices: int
    centre: F64  # the points' mean: inside their hull
    extent: float

    def fallback(self) -> Hull:
        """Numerically unlucky (unbounded, degenerate, split corners): fewer directions, the axes to
        close it, and at the last four planes along a tetrahedron's directions (always bounded)."""
        centre, extent = self.centre, self.extent
        for free in range(self.free - 1, 0, -1):
            for extra in (np.zeros((0, 3)), _AXES):
                if free <= len(extra):
                    continue
                fewer = _cluster_many([(self.unit, self.area)], [free - len(extra)])[0]
                hull = _intersect(self.points, np.vstack([self.kept, fewer, extra]), centre, extent)
                if hull is not None and len(hull.positions) <= self.max_vertices:
                    return hull
        hull = _intersect(self.points, _TETRAHEDRON, centre, extent)
        assert hull is not None
        return hull


def _plan(shape: PieceShape, max_vertices: int) -> Hull | _Plan:
    points = shape.points
    if shape.corners <= max_vertices:
        if shape.welded is not None:  # a convex piece: its own surface
            return shape.hull()
        exact = shape.hull()
        extent = shape.extent if shape.extent is not None else _extent(points)
        # the kernel's hull as the collider itself: it must hold every point
        if _outside(points, exact.positions, exact.faces, farthest=True).max() > _FOLD * extent:
            pushed = _pushed_hull(points, extent, None)
            exact = pushed if pushed is not None else _qhull(points)
        if len(exact.positions) <= max_vertices:
            return exact
        # more corners than the budget (the check's hull keeps some the kernel's dropped): reduce it
        shape = replace(shape, facets=_facets(exact.positions, exact.faces), corners=len(exact.positions), exact=exact)
    planes = (max_vertices + 4) // 2
    unit, area = shape.facets
    keep = min(len(shape.pins), planes - min(4, planes))
    kept = shape.pins[:keep]
    if keep and len(unit):
        # facets on a kept plane are that plane already (few: the rows of the products over the bound)
        on_pin = np.zeros(len(unit), dtype=bool)
        on_pin[np.flatnonzero(_times(unit, kept) > 1.0 - 1e-9) // keep] = True
        unit, area = np.compress(~on_pin, unit, axis=0), np.compress(~on_pin, area)
    extent = shape.extent if shape.extent is not None else _extent(points)
    return _Plan(points, kept, unit, area, planes - keep, max_vertices, points.mean(axis=0), extent)


#: corners of a halfspace intersection closer than this (× the extent) are one
_MERGE = 1e-9
#: padded facets × directions per chunk of ``_cluster_many``: a chunk's arrays (a few MB) stay in
#: cache over its rounds (at 1 << 22 a noisy 50-piece job's one chunk ran twice as slow). The chunks
#: do not change the floats: each facet's product with a direction is its own three-term dot product
_CLUSTER_CHUNK = 1 << 20


def _cluster_many(items: list[tuple[F64, F64]], ks: list[int]) -> list[F64]:
    """For each (unit normals (m, 3), areas (m,)) and ``k``: ``k`` unit directions summarising them.

    Area-weighted farthest points on the sphere of normals: the largest facet first, then each time
    the facet whose area times its distance (1 − cos) to the nearest chosen direction is largest.
    (Lloyd rounds of spherical k-means after it were tried: they pull the directions towards the
    mean normals and the colliders came out slightly larger, at ten times the cost.) All the hulls
    at once, padded with zero-area facets (never chosen), in chunks of similar sizes."""
    out: list[F64] = [np.zeros((0, 3))] * len(items)
    chunk: list[int] = []
    widest = 0
    for i in sorted(range(len(items)), key=lambda i: (len(items[i][0]), i)):
        widest = max(widest, ks[i], 1)
        if chunk and len(items[i][0]) * widest * (len(chunk) + 1) > _CLUSTER_CHUNK:
            for j, centres in zip(
                chunk, _cluster_chunk([items[j] for j in chunk], [ks[j] for j in chunk]), strict=True
            ):
                out[j] = centres
            chunk, widest = [], max(ks[i], 1)
        chunk.append(i)
    if chunk:
        for j, centres in zip(chunk, _cluster_chunk([items[j] for j in chunk], [ks[j] for j in chunk]), strict=True):
            out[j] = centres
    return out


def _cluster_chunk(items: list[tuple[F64, F64]], ks: list[int]) -> list[F64]:
    counts = np.array([min(k, len(u)) for (u, _), k in zip(items, ks, strict=True)], dtype=np.int64)
    p, m, k = len(items), max(len(u) for u, _ in items), int(counts.max(initial=0))
    if k == 0 or m == 0:
        return [np.zeros((0, 3))] * p
    unit = np.zeros((p, m, 3))
    area = np.zeros((p, m))
    for j, (u, a) in enumerate(items):
        unit[j, : len(u)] = u
        area[j, : len(a)] = a
    rows = np.arange(p)
    centres = np.empty((p, k, 3))
    centres[:, 0] = unit[rows, np.argmax(area, axis=1)]
    nearest = _along(unit, centres[:, 0])
    score = np.empty((p, m))  # (in place each round: the same floats, no fresh arrays)
    flat_score, flat_unit, row_start = score.reshape(-1), unit.reshape(-1, 3), rows * m
    for s in range(1, k):
        np.multiply(area, np.subtract(1.0, nearest, out=score), out=score)
        far = np.argmax(score, axis=1) + row_start  # (flat indices: one gather each)
        # nothing left uncovered (fewer distinct normals than directions): repeat the first
        centres[:, s] = np.where((flat_score[far] > 0)[:, None], flat_unit[far], centres[:, 0])
        if s < k - 1:  # (after the last direction no score is needed)
            np.maximum(nearest, _along(unit, centres[:, s]), out=nearest)
    return [centres[j, : counts[j]] for j in range(p)]


def _along(unit: F64, direction: F64) -> F64:
    """Each row of ``unit`` (p, m, 3) dotted with its stack's ``direction`` (p, 3): (p, m), in
    matrix-vector products small enough for one thread (``_BLAS_SLICE``)."""
    step = _BLAS_SLICE // 3
    column = direction[:, :, None]
    if unit.shape[1] <= step:
        return np.asarray(np.matmul(unit, column)[..., 0])
    out = np.empty(unit.shape[:2])
    into = out[:, :, None]  # each slice's products written in place (the same products)
    for lo in range(0, unit.shape[1], step):
        np.matmul(unit[:, lo : lo + step], column, out=into[:, lo : lo + step])
    return out


def _intersect(points: F64, directions: F64, centre: F64, extent: float) -> Hull | None:
    """The intersection of the supporting half-spaces of ``points`` along ``directions``, or None
    when it is unbounded or degenerate."""
    found = _corners(points, directions, centre, extent)
    return _polytopes([found], [extent])[0] if found is not None else None


@dataclass
class _Corners:
    """A half-space intersection: its corners, and the three planes meeting at each."""

    corners: F64  # (k, 3)
    directions: F64  # (f, 3) the planes' unit normals
    plane: I64  # (3k,) each corner's three planes (a triangulated dual hull's facets)
    corner: I64  # (3k,) and the corner of each
    centre: F64


def _corners(points: F64, directions: F64, centre: F64, extent: float) -> _Corners | None:
    """``_corners_many`` of one intersection."""
    return _corners_many([points], [directions], [centre], [extent])[0]


def _corners_many(
    points: list[F64], directions: list[F64], centres: list[F64], extents: list[float]
) -> list[_Corners | None]:
    """The corners of each intersection of the supporting half-spaces of ``points[i]`` along
    ``directions[i]`` (None where it is unbounded), through its dual: plane ``j`` (``n·x ≤ h``,
    ``d = h − n·c > 0`` about the centre ``c``) is the point ``n / d``; each facet of those points'
    hull is a corner, where its three planes meet, and the intersection is bounded exactly when the
    dual hull holds the origin strictly.

    The kernel builds each dual hull; all of them are checked together (convex, holding every dual
    point and the origin), and Qhull (imported only then) builds the ones that fail. A corner is
    solved from its three planes in one order (their indices sorted), so the same planes give the
    same point however the hull was triangulated; each corner must then lie within every one of its
    half-spaces (a wrong facet would put it outside), or the intersection is None."""
    count = len(points)
    if count == 0:
        return []
    sizes = np.array([len(d) for d in directions], dtype=np.int64)
    owner = np.repeat(np.arange(count), sizes)
    start = np.cumsum(sizes) - sizes
    normal = np.concatenate(directions)
    support = np.concatenate([_row_max(d, p) for p, d in zip(points, directions, strict=True)])
    depth = support - np.einsum("ij,ij->i", normal, np.asarray(centres)[owner])
    bounded = np.minimum.reduceat(depth, start) > 0
    dual = normal / np.where(depth > 0, depth, 1.0)[:, None]
    hulls = [
        kernel.positions_and_faces(kernel.hull(dual[start[k] : start[k] + sizes[k]])) if bounded[k] else None
        for k in range(count)
    ]
    facets = _dual_facets(dual, sizes, hulls)
    for k in np.flatnonzero(bounded).tolist():
        if facets[k] is None:  # the kernel's hull is not sound: Qhull decides
            facets[k] = _qhull_facets(dual[start[k] : start[k] + sizes[k]])
    return _solve_corners(normal, support, start, sizes, facets, np.asarray(extents), centres)


#: a solved corner farther than this × the extent outside one of the half-spaces: a wrong dual facet
_CORNER_TOL = 1e-7


def _solve_corners(
    normal: F64,
    support: F64,
    start: I64,
    sizes: I64,
    facets: list[I64 | None],
    extents: F64,
    centres: list[F64],
) -> list[_Corners | None]:
    """For each intersection with facets (triples of its planes, rows ``start[k]`` on of ``normal``
    and ``support``), the corners where those triples meet, checked to lie within every plane."""
    out: list[_Corners | None] = [None] * len(sizes)
    done = [k for k, f in enumerate(facets) if f is not None and len(f)]
    if not done:
        return out
    triples = [np.sort(facets[k], axis=1) for k in done]  # type: ignore[arg-type]
    n_corners = np.array([len(t) for t in triples], dtype=np.int64)
    which = np.array(done, dtype=np.int64)
    rows = np.concatenate(triples) + np.repeat(start[which], n_corners)[:, None]
    matrix = normal[rows]
    corner_of = np.repeat(np.arange(len(done)), n_corners)
    try:
        corners = np.linalg.solve(matrix, support[rows][:, :, None])[:, :, 0]
        flat = np.zeros(len(rows), dtype=bool)
    except np.linalg.LinAlgError:  # three planes of one direction: that intersection is given up
        flat = np.abs(np.linalg.det(matrix)) < 1e-12
        matrix[flat] = np.eye(3)
        corners = np.linalg.solve(matrix, support[rows][:, :, None])[:, :, 0]
    # three nearly parallel planes meet far off: the check against every plane below finds it
    bad = flat | ~np.isfinite(corners).all(axis=1)
    # every corner within every plane of its intersection (padded to the widest)
    width = int(sizes[which].max())
    slot = np.minimum(np.arange(width)[None, :], sizes[which][:, None] - 1)  # padding repeats a plane
    planes = start[which][:, None] + slot
    reach = np.einsum("kj,kpj->kp", np.nan_to_num(corners), normal[planes][corner_of]) - support[planes][corner_of]
    bad |= reach.max(axis=1) > _CORNER_TOL * extents[which][corner_of]
    bad_of = np.bincount(corner_of, weights=bad, minlength=len(done)) > 0
    corner_start = np.cumsum(n_corners) - n_corners
    for j, k in enumerate(done):
        if bad_of[j]:
            continue
        mine = slice(corner_start[j], corner_start[j] + n_corners[j])
        out[k] = _Corners(
            corners[mine],
            normal[start[k] : start[k] + sizes[k]],
            triples[j].reshape(-1),
            np.repeat(np.arange(n_corners[j]), 3),
            np.asarray(centres[k]),
        )
    return out


def _dual_facets(dual: F64, sizes: I64, hulls: list[tuple[F64, I64] | None]) -> list[I64 | None]:
    """For each dual point set (the next ``sizes[k]`` rows of ``dual``), its kernel hull's facets
    (m, 3) as indices into the set, where the hull is sound: its corners points of the set, every
    point of the set on or below every facet (so the surface is convex). A sound hull that does
    not hold the origin strictly (the intersection is unbounded) gives no facets, (0, 3); a hull
    that is not sound gives None."""
    count = len(sizes)
    out: list[I64 | None] = [None] * count
    built = [k for k in range(count) if hulls[k] is not None and len(hulls[k][1]) >= 4]  # type: ignore[index]
    if not built:
        return out
    which = np.array(built, dtype=np.int64)
    start = np.cumsum(sizes) - sizes
    pos = [hulls[k][0] for k in built]  # type: ignore[index]
    tri = [hulls[k][1] for k in built]  # type: ignore[index]
    n_pos = np.array([len(p) for p in pos], dtype=np.int64)
    n_tri = np.array([len(t) for t in tri], dtype=np.int64)
    # which dual point each hull corner is: the kernel's hull keeps its corners bit for bit
    owner = np.repeat(np.arange(count), sizes).astype(np.float64)
    rows = np.vstack(
        [np.column_stack([owner, dual]), np.column_stack([np.repeat(which, n_pos).astype(np.float64), np.vstack(pos)])]
    )
    first, inverse = exact_classes(rows)
    index = first[inverse[len(dual) :]]
    pos_start = np.cumsum(n_pos) - n_pos
    faces = np.vstack(tri) + np.repeat(pos_start, n_tri)[:, None]
    face_hull = np.repeat(np.arange(len(built)), n_tri)
    corners = np.vstack(pos)
    a = corners[faces[:, 0]]
    w = cross(corners[faces[:, 1]] - a, corners[faces[:, 2]] - a)
    length = np.linalg.norm(w, axis=1)
    size = (np.maximum.reduceat(dual, start, axis=0) - np.minimum.reduceat(dual, start, axis=0)).max(axis=1)
    size = size[which][face_hull]
    offset = np.einsum("ij,ij->i", w, a)
    # the origin strictly inside every facet, or the intersection is unbounded
    open_side = np.bincount(face_hull, weights=offset <= 1e-9 * size * length, minlength=len(built)) > 0
    # every dual point of the set on or below every facet: padded to the largest set
    width = int(sizes[which].max())
    slot = np.minimum(np.arange(width)[None, :], sizes[which][:, None] - 1)
    members = dual[start[which][:, None] + slot]  # (hulls, width, 3)
    height = np.einsum("fj,fpj->fp", w, members[face_hull]) - offset[:, None]
    bad = height.max(axis=1) > _FOLD * size * length
    bad_hull = np.bincount(face_hull, weights=bad, minlength=len(built)) > 0
    missing = index >= len(dual)  # a corner that is none of the points
    bad_hull |= np.bincount(np.repeat(np.arange(len(built)), n_pos), weights=missing, minlength=len(built)) > 0
    tri_start = np.cumsum(n_tri) - n_tri
    for j, k in enumerate(built):
        if bad_hull[j]:
            continue
        if open_side[j]:
            out[k] = np.zeros((0, 3), dtype=np.int64)
            continue
        mine = faces[tri_start[j] : tri_start[j] + n_tri[j]]
        out[k] = np.asarray(index[mine] - start[k], dtype=np.int64)
    return out


def _qhull_facets(dual: F64) -> I64 | None:
    """``_dual_facets`` by Qhull (imported only when the kernel's hull fails), or None when the
    dual hull does not hold the origin (unbounded) or cannot be built."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        hull = ConvexHull(dual, qhull_options="Qt")
    except (QhullError, ValueError):
        return None
    if hull.equations[:, 3].max() >= 0:
        return None
    return np.asarray(hull.simplices, dtype=np.int64)


def _polytopes(found: list[_Corners], extents: list[float]) -> list[Hull | None]:
    """The surfaces of several half-space intersections, built together: each plane's face is its
    corners in turn about its normal, fanned into triangles (the dual hull said which planes meet
    at each corner: no hull of the corners is built again). None for one that comes out flat."""
    if not found:
        return []
    sizes = np.array([len(f.corners) for f in found], dtype=np.int64)
    n_planes = np.array([len(f.directions) for f in found], dtype=np.int64)
    corner_start = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    plane_start = np.concatenate([[0], np.cumsum(n_planes)[:-1]])
    owner = np.repeat(np.arange(len(found)), sizes)
    corners = np.concatenate([f.corners for f in found])
    directions = np.concatenate([f.directions for f in found])
    # a corner where more than three planes meet comes back once per triple, a rounding apart:
    # one copy each (moving a corner by 1e-9 of the extent leaves every point inside to that)
    step = _MERGE * np.maximum(np.asarray(extents), 1e-300)
    centre = np.stack([f.centre for f in found])
    grid = np.round((corners - centre[owner]) / step[owner, None]).astype(np.int64)
    first, copy_of = exact_classes(np.hstack([owner[:, None], grid]))
    representative = first[copy_of]
    plane = np.concatenate([f.plane + s for f, s in zip(found, plane_start, strict=True)])
    at = representative[np.concatenate([f.corner + s for f, s in zip(found, corner_start, strict=True)])]
    # each (plane, corner) once, ordered about the plane's normal
    total = len(corners)
    pairs = unique_ints(plane * total + at)
    plane, at = pairs // total, pairs % total
    normal = directions[plane]
    helper = np.where(np.abs(normal[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    t1 = cross(normal, helper)
    t2 = cross(normal, t1)
    bounds = np.concatenate([[0], np.flatnonzero(plane[1:] != plane[:-1]) + 1, [len(plane)]])
    count = np.diff(bounds)
    rel = corners[at] - np.repeat(np.add.reduceat(corners[at], bounds[:-1], axis=0) / count[:, None], count, axis=0)
    ring = at[np.lexsort((np.arctan2(np.einsum("ij,ij->i", rel, t2), np.einsum("ij,ij->i", rel, t1)), plane))]
    # fans: corner 0 of each ring with each following pair
    fan = np.maximum(count - 2, 0)
    first_of = np.repeat(bounds[:-1], fan)
    step_in = np.arange(int(fan.sum())) - np.repeat(np.cumsum(fan) - fan, fan)
    tri = np.stack([ring[first_of], ring[first_of + step_in + 1], ring[first_of + step_in + 2]], axis=1)
    tri_owner = owner[tri[:, 0]]
    order = np.argsort(tri_owner, kind="stable")
    tri, tri_owner = tri[order], tri_owner[order]
    # corners kept: those on some face, numbered within their intersection
    used = np.zeros(total, dtype=bool)
    used[tri.reshape(-1)] = True
    number = np.cumsum(used) - 1
    kept_start = np.concatenate([[0], np.cumsum(np.bincount(owner[used], minlength=len(found)))[:-1]])
    local = number - kept_start[owner]
    t = corners[tri] - centre[tri_owner][:, None, :]
    volume = np.bincount(
        tri_owner, weights=np.einsum("ij,ij->i", t[:, 0], cross(t[:, 1], t[:, 2])) / 6.0, minlength=len(found)
    )
    tri_bounds = np.searchsorted(tri_owner, np.arange(len(found) + 1))
    out: list[Hull | None] = []
    for k in range(len(found)):
        if volume[k] <= 0:
            out.append(None)
            continue
        mine = used & (owner == k)
        out.append(Hull(corners[mine], local[tri[tri_bounds[k] : tri_bounds[k + 1]]], float(volume[k])))
    return out


def convex_hull(points: F64, *, strict: bool = False, extent: float | None = None) -> Hull:
    """The exact convex hull of ``points`` (n, 3), faces outward, its corners points of ``points``.

    The kernel's hull (the fastest). On these point sets (many points on each crack plane, noisy
    cracks' nearly flat sheets) it returns a wrong surface for about one piece in eight (one in two
    of a noisy job's): folded (faces turned inward across the solid) or missing a corner. Each
    result is checked: its surface convex, and the points lie inside it (``strict``: all of them;
    else those extreme along ``_PROBES``, which finds every gross miss for a fraction of the cost).
    Where the check fails, the points are hulled again pushed outward from their centre by about
    ``_PUSH`` of their extent (seeded, so that they are in general position: no fold was seen then)
    and the hull's corners mapped back to the points they came from; points still outside are
    hulled again with its corners. Qhull (scipy, imported only then) is the last resort."""
    return convex_hulls([points], [extent], strict=strict)[0]


def convex_hulls(point_sets: list[F64], extents: list[float | None], *, strict: bool = False) -> list[Hull]:
    """``convex_hull`` of each point set: the kernel's hulls one by one, their checks (and those of
    the pushed hulls that replace the failed ones) all at once. A check costs as much as the hull
    on these sizes, nearly all of it numpy's per-call overhead on arrays of a few hundred rows, so
    one pass over every piece's faces costs a few of them. The same hulls as one at a time."""
    return [hull for hull, _ in _hulls_with_facets(point_sets, extents, strict=strict)]


Facets = tuple[F64, F64]  # a hull's non-degenerate faces: unit normals (m, 3), areas (m,)


def _hulls_with_facets(
    point_sets: list[F64],
    extents: list[float | None],
    *,
    strict: bool = False,
    fold_likely: np.ndarray | None = None,
) -> list[tuple[Hull, Facets]]:
    """``convex_hulls``, each with its facets (``_facets``' floats, measured by the check).

    ``fold_likely``: the sets whose kernel hull would likely fold (a noisy piece's: one in two did,
    against one in eight of flat concave pieces), hulled pushed straight away (no fold of a pushed
    hull was seen: the kernel's hull of the points themselves would mostly be built in vain)."""
    count = len(point_sets)
    span = [float(e) if e is not None else _extent(p) for p, e in zip(point_sets, extents, strict=True)]
    first = [k for k in range(count) if fold_likely is None or not fold_likely[k]]
    built = {k: kernel.hull_mesh(point_sets[k]) for k in first}
    tested = [np.arange(len(p)) if strict else _extreme(p) for p in point_sets]
    closed = [k for k in first if len(built[k][1]) >= 4]
    verdict, facets, volumes = _holds_many(
        [point_sets[k] for k in closed],
        [built[k] for k in closed],
        [span[k] for k in closed],
        [tested[k] for k in closed],
    )
    out: list[tuple[Hull, Facets] | None] = [None] * count
    for k, bad, facet, size in zip(closed, verdict, facets, volumes, strict=True):
        if bad is None and facet is not None:
            # the volume summed in the faces' fixed order (the kernel's sum follows its own order)
            out[k] = (Hull(built[k][0], built[k][1], size), facet)
    failed = [k for k in range(count) if out[k] is None]
    pushed = _pushed_hulls([point_sets[k] for k in failed], [span[k] for k in failed], [tested[k] for k in failed])
    for k, found in zip(failed, pushed, strict=True):
        if found is None:
            hull = _qhull(point_sets[k])
            found = (hull, _facets(hull.positions, hull.faces))
        out[k] = found
    return out  # type: ignore[return-value]


def _extent(points: F64) -> float:
    return float(np.ptp(points, axis=0).max()) if len(points) else 0.0


#: the kernel's hull is taken again of the points pushed out from their centre by up to this × extent
_PUSH = 1e-9
#: pushed hulls tried (each with fresh pushes), and repair rounds of each (points left outside added)
_PUSH_TRIES = 3
_REPAIRS = 2
#: the fixed seed of the pushes: a piece's hull depends on its points only
_PUSH_SEED = 20240613


def _probe_directions() -> F64:
    axes = np.array([(x, y, z) for x in (0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1) if (x, y, z) > (0, 0, 0)], float)
    more = np.random.default_rng(_PUSH_SEED).normal(size=(8, 3))
    out = np.vstack([axes, more])
    return np.asarray(out / np.linalg.norm(out, axis=1, keepdims=True), dtype=np.float64)


#: the points extreme along these 21 directions and their opposites (the 26 of a cube's faces,
#: edges and corners, and 16 seeded ones) are the ones a hull that is not strictly checked must
#: hold: on 660 piece point sets, every kernel hull that missed a point by more than
#: ``PROBED_MISS`` of the extent missed one of these. Smaller misses pass: a noisy set hulled by
#: the kernel directly missed a point by 7.9e-5 (a job hulls noisy pieces pushed, which held
#: within 1.3e-7, and its colliders are checked against every vertex)
_PROBES = _probe_directions()
#: what a hull checked along ``_PROBES`` only is known to hold its points to (× their extent)
PROBED_MISS = 4e-4


def _extreme(points: F64) -> I64:
    """The points extreme along ``_PROBES`` (either way)."""
    along = _times(_PROBES, points)
    return unique_ints(np.concatenate([np.argmax(along, axis=1), np.argmin(along, axis=1)]))


def _holds_many(
    point_sets: list[F64], surfaces: list[tuple[F64, I64]], extents: list[float], tested: list[I64]
) -> tuple[list[I64 | None], list[Facets | None], list[float]]:
    """``_holds`` of each (points, surface, extent, tested points), over all of them at once (the
    same tests: the surface's mean corner within every face's plane, then the tested points within
    every non-degenerate face's plane, to ``_FOLD`` × the extent); the facets of each convex
    surface (``_facets``' floats: the same products, taken column by column); and each surface's
    ``geometry.volume`` (the same floats: its faces' terms, summed over its own faces)."""
    count = len(surfaces)
    if count == 0:
        return [], [], []
    n_pos = np.array([len(p) for p, _ in surfaces], dtype=np.int64)
    n_tri = np.array([len(f) for _, f in surfaces], dtype=np.int64)
    pos_start = np.cumsum(n_pos) - n_pos
    positions = np.concatenate([p for p, _ in surfaces])
    face_of = np.repeat(np.arange(count), n_tri)
    faces = np.concatenate([f + s for (_, f), s in zip(surfaces, pos_start.tolist(), strict=True)])
    x, y, z = positions.T.copy()  # columns: their gathers are several times cheaper than rows'
    unit, length = _face_normals((x, y, z), faces)
    det = volume_terms((x, y, z), faces)
    tri_start = (np.cumsum(n_tri) - n_tri).tolist()
    volumes = [float(det[lo : lo + n].sum()) / 6.0 for lo, n in zip(tri_start, n_tri.tolist(), strict=True)]
    a = faces[:, 0]
    offset = unit[:, 0] * x[a] + unit[:, 1] * y[a] + unit[:, 2] * z[a]
    # ``_convex_surface``: its own extent (the corners'), the mean corner below every face
    at = np.minimum(pos_start, max(len(positions) - 1, 0))
    own = (np.maximum.reduceat(positions, at) - np.minimum.reduceat(positions, at)).max(axis=1)
    mean = np.add.reduceat(positions, at) / np.maximum(n_pos, 1)[:, None]
    inside = np.einsum("ij,ij->i", unit, mean[face_of]) - offset
    folded = np.bincount(face_of, weights=inside > _FOLD * own[face_of], minlength=count) > 0
    out: list[I64 | None] = [np.zeros(0, dtype=np.int64) if folded[k] else None for k in range(count)]
    facets: list[Facets | None] = [None] * count
    # ``_outside`` of the tested points, hull by hull (one product each), over its faces with an area
    keep = ~folded[face_of] & (length > 0)
    if keep.all():  # (as a rule: no fold, no face without an area)
        area, kept_of = 0.5 * length, face_of
    else:
        mine = np.flatnonzero(keep)
        unit, offset, area, kept_of = unit[mine], offset[mine], 0.5 * length[mine], face_of[mine]
    bounds = np.searchsorted(kept_of, np.arange(count + 1))
    for k in np.flatnonzero(~folded).tolist():
        lo, hi = bounds[k], bounds[k + 1]
        if lo == hi:  # closed, yet no face with an area: not a hull (pushed or Qhull's instead)
            out[k] = np.zeros(0, dtype=np.int64)
            continue
        facets[k] = (unit[lo:hi], area[lo:hi])
        # (points, faces): each point's heights along its own contiguous row, whose max is the fastest
        height = _times(point_sets[k][tested[k]], unit[lo:hi]) - offset[lo:hi]
        away = height.max(axis=1) > _FOLD * extents[k]
        if away.any():
            out[k] = tested[k][away]
    return out, facets, volumes


def _holds(points: F64, positions: F64, faces: I64, extent: float, tested: I64 | None) -> I64 | None:
    """None when the surface (``positions``, ``faces``) is convex and holds the ``tested`` points
    (all of them when None) to ``_FOLD`` × ``extent``; else the indices of the points found
    outside (empty for a surface that is not convex)."""
    if not _convex_surface(positions, faces):
        return np.zeros(0, dtype=np.int64)
    if tested is None:
        tested = np.arange(len(points))
    out = _outside(points[tested], positions, faces) > _FOLD * extent
    return tested[out] if out.any() else None


def _pushed_hull(points: F64, extent: float, tested: I64 | None) -> Hull | None:
    """``convex_hull`` of the points pushed apart (see there), checked (``_holds_many``); None
    when every try fails."""
    found = _pushed_hulls([points], [extent], [np.arange(len(points)) if tested is None else tested])[0]
    return found[0] if found is not None else None


def _pushed_hulls(point_sets: list[F64], extents: list[float], tested: list[I64]) -> list[tuple[Hull, Facets] | None]:
    """``_pushed_hull`` of each point set (with its facets), in rounds: each round every set still
    without a hull takes its next step (a fresh try, or a repair with the points its last hull
    missed), the round's pushes taken together, its hulls mapped back and checked together. Each
    set has its own seeded pushes: its hull depends on its points only."""
    count = len(point_sets)
    out: list[tuple[Hull, Facets] | None] = [None] * count
    # every set's pushes are the draws of one seeded generator, from its first: one stream of
    # them, shared, each set reading on from where it left off (the same floats as a generator each)
    stream = _Draws()
    drawn = [0] * count
    centres = [p.mean(axis=0) for p in point_sets]
    subsets: list[I64 | None] = [None] * count  # the points hulled (None: all of them)
    tries = [0] * count  # the try each set is on, and its repairs within it
    repairs = [0] * count
    active = list(range(count))

    def again(k: int) -> None:  # the next try of set k, afresh
        tries[k] += 1
        repairs[k] = 0
        subsets[k] = None

    while active:
        members = {k: point_sets[k] if subsets[k] is None else point_sets[k][subsets[k]] for k in active}
        sizes = [len(members[k]) for k in active]
        draws = [stream.take(drawn[k], n) for k, n in zip(active, sizes, strict=True)]
        for k, n in zip(active, sizes, strict=True):
            drawn[k] += n
        moved_all = _pushed_many(
            [members[k] for k in active], [centres[k] for k in active], [extents[k] for k in active], draws
        )
        moved = dict(zip(active, moved_all, strict=True))
        built = {k: kernel.hull_mesh(moved[k]) for k in active}
        for k in active:
            if len(built[k][1]) < 4:  # flat
                again(k)
        round_ = [k for k in active if len(built[k][1]) >= 4]
        corners = _which_points([moved[k] for k in round_], [built[k][0] for k in round_])
        for k, c in zip(round_, corners, strict=True):
            if c is None:  # a corner that is none of the moved points
                again(k)
        good = [(k, members[k][c], c) for k, c in zip(round_, corners, strict=True) if c is not None]
        verdict, facets, volumes = _holds_many(
            [point_sets[k] for k, _, _ in good],
            [(positions, built[k][1]) for k, positions, _ in good],
            [extents[k] for k, _, _ in good],
            [tested[k] for k, _, _ in good],
        )
        for (k, positions, c), outside, facet, size in zip(good, verdict, facets, volumes, strict=True):
            if outside is None and facet is not None:
                out[k] = (Hull(positions, built[k][1], size), facet)
            elif outside is None or not len(outside) or repairs[k] == _REPAIRS:  # not convex: push again
                again(k)
            else:
                repairs[k] += 1
                subset = subsets[k]
                hulled = c if subset is None else subset[c]
                subsets[k] = np.union1d(hulled, outside)  # its corners and the points it missed
        active = [k for k in active if out[k] is None and tries[k] < _PUSH_TRIES]
    return out


class _Draws:
    """The draws of ``rng.uniform(0.5, 1.0)`` of ``default_rng(_PUSH_SEED)``, in order, made as far
    as asked for. (A generator's uniform draws of n and then m values are its draws of n + m: each
    value is its own 64 bits of the stream, scaled; so this is every fresh generator's sequence.)"""

    def __init__(self) -> None:
        self._rng = np.random.default_rng(_PUSH_SEED)
        self._values = np.zeros((0, 1))

    def take(self, start: int, count: int) -> F64:
        """Draws ``start`` to ``start + count`` (a (count, 1) column)."""
        short = start + count - len(self._values)
        if short > 0:
            # at least double what is there: few, large draws
            more = self._rng.uniform(0.5, 1.0, (max(short, len(self._values)), 1))
            self._values = np.vstack([self._values, more])
        return self._values[start : start + count]


def _pushed_many(point_sets: list[F64], centres: list[F64], extents: list[float], draws: list[F64]) -> list[F64]:
    """Each point set pushed away from its centre, each point by its draw (0.5-1) × ``_PUSH`` × the
    set's extent (the kernel's tolerance is relative to the largest coordinate), all the sets at
    once: the same floats as set by set (each row's arithmetic is its own; its length's sum runs
    along its own row)."""
    sizes = [len(p) for p in point_sets]
    if not point_sets:
        return []
    points = np.concatenate(point_sets)
    away = points - np.repeat(np.asarray(centres, dtype=np.float64).reshape(-1, 3), sizes, axis=0)
    length = np.linalg.norm(away, axis=1, keepdims=True)
    scale = np.repeat(np.array([_PUSH * e for e in extents], dtype=np.float64), sizes)[:, None]
    push = scale * np.concatenate(draws)
    moved = np.asarray(away + away / np.maximum(length, 1e-300) * push, dtype=np.float64)
    bounds = np.cumsum([0, *sizes]).tolist()
    return [moved[lo:hi] for lo, hi in zip(bounds[:-1], bounds[1:], strict=True)]


def _which_points(point_sets: list[F64], corner_sets: list[F64]) -> list[I64 | None]:
    """For each (points, a hull's corners), which point each corner is (the kernel's hull keeps its
    corners bit for bit), or None where a corner is none of them. Pushed points have distinct x
    (their pushes are random): a search by x, its finds compared whole; a set with repeated x goes
    to ``_which_rows``. (Set by set: the same search over all the sets at once, its checks and
    gathers batched, was no faster, ~6 ms either way on a noisy 50-piece job.)"""
    out: list[I64 | None] = []
    rest = []
    for k, (points, corners) in enumerate(zip(point_sets, corner_sets, strict=True)):
        x = points[:, 0]
        order = np.argsort(x)
        sorted_x = x[order]
        at = order[np.minimum(np.searchsorted(sorted_x, corners[:, 0]), max(len(x) - 1, 0))]
        if len(x) and np.all(sorted_x[1:] != sorted_x[:-1]) and np.array_equal(points[at], corners):
            out.append(at)
        else:
            out.append(None)
            rest.append(k)
    for k, found in zip(rest, _which_rows([point_sets[k] for k in rest], [corner_sets[k] for k in rest]), strict=True):
        out[k] = found
    return out


def _which_rows(point_sets: list[F64], corner_sets: list[F64]) -> list[I64 | None]:
    """``_which_points`` by ``exact_classes``, all the sets in one."""
    if not point_sets:
        return []
    n_points = np.array([len(p) for p in point_sets], dtype=np.int64)
    n_corners = np.array([len(c) for c in corner_sets], dtype=np.int64)
    label = np.arange(len(point_sets), dtype=np.float64)
    rows = np.vstack(
        [
            np.column_stack([np.repeat(label, n_points), np.concatenate(point_sets)]),
            np.column_stack([np.repeat(label, n_corners), np.concatenate(corner_sets)]),
        ]
    )
    first, inverse = exact_classes(rows)
    index = first[inverse[len(rows) - int(n_corners.sum()) :]]  # a row of the points, or a corner's own
    point_start = np.cumsum(n_points) - n_points
    corner_start = np.cumsum(n_corners) - n_corners
    out: list[I64 | None] = []
    for k in range(len(point_sets)):
        mine = index[corner_start[k] : corner_start[k] + n_corners[k]] - point_start[k]
        out.append(mine if np.all((mine >= 0) & (mine < n_points[k])) else None)
    return out


#: a hull's corner farther than this (× its extent) beyond one of its faces' planes: a fold, not rounding
_FOLD = 1e-7


def _convex_surface(positions: F64, faces: I64) -> bool:
    """Whether a hull's surface is convex, cheaply: the solid's mean corner lies inside every face's
    plane. (A fold of the kernel's hull turns faces inward across the solid: the mean corner is
    then outside them.)"""
    tri = positions[faces]
    doubled = cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(doubled, axis=1)
    extent = float(np.ptp(positions, axis=0).max())
    inside = np.einsum("ij,ij->i", doubled, positions.mean(axis=0) - tri[:, 0])
    return bool(np.all(inside <= _FOLD * extent * length))


def _nondegenerate(positions: F64, faces: I64) -> np.ndarray:
    tri = positions[faces]
    return np.linalg.norm(cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1) > 0


def _qhull(points: F64) -> Hull:
    """``convex_hull`` by Qhull: the last resort, imported only here (importing scipy.spatial costs
    about 0.4 s)."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        qhull = ConvexHull(points)
    except QhullError:  # (nearly) flat: joggled input still gives a closed hull around it
        qhull = ConvexHull(points, qhull_options="QJ")
    simplices = qhull.simplices.astype(np.int64)
    tri = points[simplices]
    flip = np.einsum("ij,ij->i", cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), qhull.equations[:, :3]) < 0
    simplices[flip] = simplices[flip][:, ::-1]
    used, inverse = np.unique(simplices, return_inverse=True)
    return Hull(points[used], inverse.reshape(-1, 3), float(qhull.volume))

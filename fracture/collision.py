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
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import kernel
from .geometry import cross, exact_classes, stable_order
from .model import F64, I64, INTERIOR, Piece
from .options import CollisionOptions

#: a piece with at least this volume / hull volume keeps its single hull under ``decompose``
CONVEX_ENOUGH = 0.98
#: the four directions of a tetrahedron: supporting planes along them always enclose
_TETRAHEDRON = np.array([[1.0, 1.0, 1.0], [1.0, -1.0, -1.0], [-1.0, 1.0, -1.0], [-1.0, -1.0, 1.0]]) / np.sqrt(3.0)
_AXES = np.vstack([np.eye(3), -np.eye(3)])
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
    welded: I64 | None = None  # a convex piece's faces on distinct positions: its own hull
    volume: float = 0.0

    def hull(self) -> Hull:
        """The exact convex hull (a convex piece's own surface, welded)."""
        if self.exact is None:
            assert self.welded is not None
            used, inverse = np.unique(self.welded, return_inverse=True)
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
    needs no hull built. The others get theirs from ``convex_hull``."""
    n_verts = np.array([len(p.positions) for p in pieces], dtype=np.int64)
    n_faces = np.array([len(p.faces) for p in pieces], dtype=np.int64)
    vert_start = np.concatenate([[0], np.cumsum(n_verts)[:-1]]).astype(np.int64)
    face_start = np.concatenate([[0], np.cumsum(n_faces)[:-1]]).astype(np.int64)
    positions = np.concatenate([p.positions for p in pieces])
    faces = np.concatenate([p.faces + v for p, v in zip(pieces, vert_start, strict=True)])
    face_piece = np.repeat(np.arange(len(pieces)), n_faces)
    owner = np.repeat(np.arange(len(pieces)), n_verts)
    weld = _weld(positions, owner)
    tri = positions[faces]
    doubled = cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # 2 × area × unit normal
    length = np.linalg.norm(doubled, axis=1)
    unit = doubled / np.maximum(length, 1e-300)[:, None]
    convex = _convex(positions, faces, weld, unit, vert_start, n_verts, n_faces)
    cut = np.concatenate([p.face_material == INTERIOR for p in pieces])
    area = 0.5 * length
    normals = np.concatenate([p.face_normal for p in pieces])
    pins = _pins(normals[cut], area[cut], face_piece[cut], len(pieces))
    # a piece's distinct positions: its vertices that are their own class's first
    distinct = np.bincount(owner[weld == np.arange(len(weld))], minlength=len(pieces))
    shapes = []
    for k, piece in enumerate(pieces):
        if convex[k]:
            lo, hi = vert_start[k], vert_start[k] + n_verts[k]
            welded = (weld[lo:hi] - lo)[piece.faces]
            welded = welded[
                (welded[:, 0] != welded[:, 1]) & (welded[:, 1] != welded[:, 2]) & (welded[:, 2] != welded[:, 0])
            ]
            f0, f1 = face_start[k], face_start[k] + n_faces[k]
            ok = length[f0:f1] > 0
            facets = (unit[f0:f1][ok], area[f0:f1][ok])
            shape = PieceShape(piece.positions, pins[k], 1.0, facets, int(distinct[k]), None, welded, piece.volume)
        else:
            exact = convex_hull(piece.positions)
            convexity = 1.0 if exact.volume <= 0 else min(1.0, piece.volume / exact.volume)
            facets = _facets(exact.positions, exact.faces)
            shape = PieceShape(piece.positions, pins[k], convexity, facets, len(exact.positions), exact)
        shapes.append(shape)
    for k, extra in enumerate(_separating(pieces, shapes)):
        if len(extra):
            shapes[k].pins = np.vstack([extra, shapes[k].pins])
    return shapes


def _weld(positions: F64, owner: I64) -> I64:
    """For each vertex, the first vertex of its piece at the bit-same position (global indices)."""
    first, inverse = exact_classes(np.hstack([positions, owner[:, None].astype(np.float64)]))
    return first[inverse]


def _convex(
    positions: F64, faces: I64, weld: I64, unit: F64, vert_start: I64, n_verts: I64, n_faces: I64
) -> np.ndarray:
    """Which pieces are convex: across every edge, the neighbour face's far corner lies on or below
    the face's plane (``unit``: the faces' unit normals), and every edge has exactly one twin running
    the other way (a closed, consistently wound two-manifold after welding; anything else counts as
    concave and gets its hull built)."""
    welded = weld[faces]
    head = welded.reshape(-1)
    tail = welded[:, [1, 2, 0]].reshape(-1)
    far = faces[:, [2, 0, 1]].reshape(-1)  # the corner across from each edge, in its own face
    n = len(positions)
    face_piece = np.repeat(np.arange(len(n_faces)), n_faces)
    # one sort by the undirected edge: an edge and its twin land side by side
    order, keys = stable_order(np.minimum(head, tail) * n + np.maximum(head, tail))
    first, second = order[0::2], order[1::2]
    paired = (
        len(order) % 2 == 0
        and bool(np.array_equal(keys[0::2], keys[1::2]))
        and not bool(np.any(keys[2::2] == keys[1:-1:2]))
        and bool(np.array_equal(head[first], tail[second]))
    )
    if not paired:
        return _convex_slow(positions, faces, head, tail, far, unit, vert_start, face_piece, len(n_faces))
    twin = np.empty(len(order), dtype=np.int64)
    twin[first], twin[second] = second, first
    # the far corners' heights over each face's plane, the three of a face at once
    offset = np.einsum("ij,ij->i", unit, positions[faces[:, 0]])
    rise = np.einsum("fj,fkj->fk", unit, positions[far[twin]].reshape(-1, 3, 3)) - offset[:, None]
    size = np.maximum.reduceat(np.abs(positions).max(axis=1), np.minimum(vert_start, max(n - 1, 0)))
    bad = (rise > 1e-9 * size[face_piece][:, None]).any(axis=1)
    return (n_faces > 0) & (np.bincount(face_piece, weights=bad, minlength=len(n_faces)) == 0)


def _convex_slow(
    positions: F64,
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
    n = len(positions)
    by_key, keys = stable_order(head * n + tail)
    want = tail * n + head
    at = np.minimum(np.searchsorted(keys, want), len(keys) - 1)
    twin = by_key[at]
    repeated = np.zeros(len(keys), dtype=bool)
    same = keys[1:] == keys[:-1]
    repeated[by_key[1:][same]] = True
    repeated[by_key[:-1][same]] = True
    paired = (keys[at] == want) & ~repeated & ~repeated[twin]
    offset = np.einsum("ij,ij->i", unit, positions[faces[:, 0]])
    rise = np.einsum("fj,fkj->fk", unit, positions[far[twin]].reshape(-1, 3, 3)) - offset[:, None]
    size = np.maximum.reduceat(np.abs(positions).max(axis=1), np.minimum(vert_start, max(n - 1, 0)))
    bad = (~paired.reshape(-1, 3) | (rise > 1e-9 * size[face_piece][:, None])).any(axis=1)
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
                gap = (pb @ candidates.T).min(axis=0) - (pa @ candidates.T).max(axis=0)
                best = int(np.argmax(gap))
                if gap[best] > 0:
                    out[a] = np.vstack([out[a], candidates[best]])
                    out[b] = np.vstack([out[b], -candidates[best]])
    return out


def _pins(normals: F64, area: F64, piece: I64, n_pieces: int) -> list[F64]:
    """Each piece's distinct crack-plane normals (k, 3), by contact area, largest first."""
    out = [np.zeros((0, 3)) for _ in range(n_pieces)]
    if len(normals) == 0:
        return out
    first, inverse = exact_classes(np.hstack([piece[:, None].astype(np.float64), normals]))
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


def _outside(points: F64, hull_positions: F64, hull_faces: I64) -> F64:
    """How far each point lies outside a convex hull given by its faces (≤ 0: inside)."""
    unit, _ = _facets(hull_positions, hull_faces)
    offset = np.einsum("ij,ij->i", unit, hull_positions[hull_faces[_nondegenerate(hull_positions, hull_faces), 0]])
    return (points @ unit.T - offset).max(axis=1)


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
    cut = [_corners(p.points, np.vstack([p.kept, c]), p.centre) for p, c in zip(todo, chosen, strict=True)]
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
        extent = float(np.ptp(points, axis=0).max())
        # the kernel's hull as the collider itself: it must hold the points, whatever the fold check let through
        return exact if _outside(points, exact.positions, exact.faces).max() <= _FOLD * extent else _qhull(points)
    planes = (max_vertices + 4) // 2
    unit, area = shape.facets
    keep = min(len(shape.pins), planes - min(4, planes))
    kept = shape.pins[:keep]
    if keep and len(unit):
        on_pin = (unit @ kept.T).max(axis=1) > 1.0 - 1e-9  # facets on a kept plane are that plane already
        unit, area = unit[~on_pin], area[~on_pin]
    extent = float(np.ptp(points, axis=0).max())
    return _Plan(points, kept, unit, area, planes - keep, max_vertices, points.mean(axis=0), extent)


#: corners of a halfspace intersection closer than this (× the extent) are one
_MERGE = 1e-9
#: padded facets × directions per chunk of ``_cluster_many`` (bounds its memory to tens of MB)
_CLUSTER_CHUNK = 1 << 22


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
    nearest = np.matmul(unit, centres[:, 0, :, None])[..., 0]
    for s in range(1, k):
        score = area * (1.0 - nearest)
        far = np.argmax(score, axis=1)
        # nothing left uncovered (fewer distinct normals than directions): repeat the first
        centres[:, s] = np.where((score[rows, far] > 0)[:, None], unit[rows, far], centres[:, 0])
        nearest = np.maximum(nearest, np.matmul(unit, centres[:, s, :, None])[..., 0])
    return [centres[j, : counts[j]] for j in range(p)]


def _intersect(points: F64, directions: F64, centre: F64, extent: float) -> Hull | None:
    """The intersection of the supporting half-spaces of ``points`` along ``directions``, or None
    when it is unbounded or degenerate."""
    found = _corners(points, directions, centre)
    return _polytopes([found], [extent])[0] if found is not None else None


@dataclass
class _Corners:
    """A half-space intersection as Qhull gives it: corners, and the planes meeting at each."""

    corners: F64  # (k, 3)
    directions: F64  # (f, 3) the planes' unit normals
    plane: I64  # (3k,) each corner's three planes (Qhull's triangulated dual)
    corner: I64  # (3k,) and the corner of each
    centre: F64


def _corners(points: F64, directions: F64, centre: F64) -> _Corners | None:
    """The corners of the supporting half-spaces' intersection, through its dual: plane ``j``
    (``n·x ≤ h``, ``h − n·c > 0``) is the point ``n / (h − n·c)``; a facet ``m·y + d = 0`` of those
    points' hull (Qhull, triangulated) is the corner ``c − m / d`` of its three planes, and the
    intersection is bounded exactly when every ``d < 0`` (the dual hull holds the origin)."""
    from scipy.spatial import ConvexHull, QhullError

    support = (points @ directions.T).max(axis=0)
    depth = support - directions @ centre
    if depth.min() <= 0:
        return None
    try:
        dual = ConvexHull(directions / depth[:, None], qhull_options="Qt")
    except (QhullError, ValueError):
        return None
    offset = dual.equations[:, 3]
    if offset.max() >= 0:
        return None
    corners = centre - dual.equations[:, :3] / offset[:, None]
    if not np.isfinite(corners).all():
        return None
    plane = dual.simplices.astype(np.int64).reshape(-1)
    return _Corners(corners, directions, plane, np.repeat(np.arange(len(corners)), 3), centre)


def _polytopes(found: list[_Corners], extents: list[float]) -> list[Hull | None]:
    """The surfaces of several half-space intersections, built together: each plane's face is its
    corners in turn about its normal, fanned into triangles (Qhull said which planes meet at each
    corner: no hull of the corners is built again). None for one that comes out flat."""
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
    pairs = np.unique(plane * total + at)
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


def convex_hull(points: F64) -> Hull:
    """The exact convex hull of ``points`` (n, 3), faces outward.

    The kernel's hull first (the fastest); on these point sets (many points on each crack plane)
    it returns a folded surface for about one piece in ten, faces turned inward across the solid,
    so its result is checked (every corner on the inner side of every face) and Qhull (scipy)
    builds the hull where it fails."""
    solid = kernel.hull(points)
    positions, faces = kernel.positions_and_faces(solid)
    if len(faces) >= 4 and _convex_surface(positions, faces):
        return Hull(positions, faces, float(solid.volume()))
    return _qhull(points)


#: a hull's corner farther than this (× its extent) beyond one of its faces' planes: a fold, not rounding
_FOLD = 1e-7


def _convex_surface(positions: F64, faces: I64) -> bool:
    """Whether a hull's surface is convex, cheaply: the solid's mean corner lies inside every face's
    plane, and across every edge the neighbour's far corner lies on or below it. (A fold of the
    kernel's hull turns faces inward across the solid: the mean corner is then outside them.)"""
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

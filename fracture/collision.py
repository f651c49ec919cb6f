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
  not overlap (the two sides of a crack are the same plane, ``n`` and ``−n``). Only when the budget
  cannot hold every crack plane (small ``max_vertices``) are the smallest ones given up.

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
manifest's notes say how many.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import kernel
from .geometry import cross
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
    """A piece as the collider builder sees it: its exact convex hull, its crack planes."""

    points: F64  # (n, 3) its positions
    exact: Hull  # its exact convex hull
    pins: F64  # (c, 3) unit crack-plane normals, largest contact first
    convexity: float

    def decomposed(self, piece: Piece, max_vertices: int, max_hulls: int, seed: int) -> list[Hull] | None:
        """At most ``max_hulls`` reduced hulls that hold every vertex of the piece between them,
        or None when CoACD gives back nothing usable (the piece keeps its single hull)."""
        import coacd

        points, inverse = np.unique(piece.positions, axis=0, return_inverse=True)
        coacd.set_log_level("error")
        parts = coacd.run_coacd(
            coacd.Mesh(points, inverse.reshape(-1)[piece.faces]),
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
    """Every piece's shape: its exact convex hull, the convexity that gives, and its crack planes
    (grouped for all pieces in one pass)."""
    n_faces = np.array([len(p.faces) for p in pieces], dtype=np.int64)
    face_piece = np.repeat(np.arange(len(pieces)), n_faces)
    cut = np.concatenate([p.face_material == INTERIOR for p in pieces])
    tri = np.concatenate([p.positions[p.faces[p.face_material == INTERIOR]] for p in pieces])
    area = 0.5 * np.linalg.norm(cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    normals = np.concatenate([p.face_normal[p.face_material == INTERIOR] for p in pieces])
    pins = _pins(normals, area, face_piece[cut], len(pieces))
    exact = [convex_hull(piece.positions) for piece in pieces]
    extra = _separating(pieces, exact)
    out = []
    for k, piece in enumerate(pieces):
        convexity = 1.0 if exact[k].volume <= 0 else min(1.0, piece.volume / exact[k].volume)
        out.append(PieceShape(piece.positions, exact[k], np.vstack([extra[k], pins[k]]), convexity))
    return out


def _separating(pieces: list[Piece], exact: list[Hull]) -> list[F64]:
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
                pa, pb = exact[a].positions, exact[b].positions
                pad = 0.05 * max(float(np.ptp(pa, axis=0).max()), float(np.ptp(pb, axis=0).max()))
                if np.any(pa.min(axis=0) > pb.max(axis=0) + pad) or np.any(pb.min(axis=0) > pa.max(axis=0) + pad):
                    continue  # far apart: no bulge reaches across
                towards = pb.mean(axis=0) - pa.mean(axis=0)
                candidates = np.vstack(
                    [
                        towards / max(float(np.linalg.norm(towards)), 1e-300),
                        _facets(exact[a].positions, exact[a].faces)[0],
                        -_facets(exact[b].positions, exact[b].faces)[0],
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
    rows = np.ascontiguousarray(np.hstack([piece[:, None].astype(np.float64), normals + 0.0]))
    _, first, inverse = np.unique(
        rows.view(np.dtype((np.void, 32))).reshape(-1), return_index=True, return_inverse=True
    )
    group_area = np.bincount(inverse.reshape(-1), weights=area)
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


def reduce_hull(points: F64, pins: F64, max_vertices: int, exact: Hull | None = None) -> Hull:
    """A convex hull of at most ``max_vertices`` vertices holding ``points`` (n, 3): their exact hull
    when it is small enough, else the intersection of supporting half-spaces along the ``pins``
    (unit normals, kept first) and along clustered normals of the exact hull's facets."""
    plan = _plan(points, pins, max_vertices, exact)
    if isinstance(plan, Hull):
        return plan
    return plan.finish(_cluster_many([(plan.unit, plan.area)], [plan.free])[0])


def reduce_hulls(shapes: list[PieceShape], max_vertices: int) -> list[Hull]:
    """``reduce_hull`` for every piece, the clustering of all of them done together."""
    plans = [_plan(s.points, s.pins, max_vertices, s.exact) for s in shapes]
    todo = [p for p in plans if isinstance(p, _Plan)]
    centres = iter(_cluster_many([(p.unit, p.area) for p in todo], [p.free for p in todo]))
    return [p.finish(next(centres)) if isinstance(p, _Plan) else p for p in plans]


@dataclass
class _Plan:
    """A hull to reduce: its points, the crack planes kept, the facets left to cluster."""

    points: F64
    kept: F64  # (c, 3) crack-plane normals that stay
    unit: F64  # (m, 3) the other facets' unit normals
    area: F64  # (m,) and areas
    free: int  # how many clustered directions fit beside the kept ones
    max_vertices: int

    def finish(self, centres: F64) -> Hull:
        centre = self.points.mean(axis=0)
        extent = float(np.ptp(self.points, axis=0).max())
        hull = _intersect(self.points, np.vstack([self.kept, centres]), centre, extent)
        if hull is not None and len(hull.positions) <= self.max_vertices:
            return hull
        # numerically unlucky (unbounded, degenerate, split corners): fewer directions, the axes to close it
        for free in range(self.free - 1, 0, -1):
            for extra in (np.zeros((0, 3)), _AXES):
                if free <= len(extra):
                    continue
                fewer = _cluster_many([(self.unit, self.area)], [free - len(extra)])[0]
                hull = _intersect(self.points, np.vstack([self.kept, fewer, extra]), centre, extent)
                if hull is not None and len(hull.positions) <= self.max_vertices:
                    return hull
        hull = _intersect(self.points, _TETRAHEDRON, centre, extent)
        assert hull is not None  # four supporting planes along a tetrahedron's directions always enclose
        return hull


def _plan(points: F64, pins: F64, max_vertices: int, exact: Hull | None) -> Hull | _Plan:
    exact = exact if exact is not None else convex_hull(points)
    if len(exact.positions) <= max_vertices:
        extent = float(np.ptp(points, axis=0).max())
        # the collider itself: it must hold the points, whatever the fold check let through
        return exact if _outside(points, exact.positions, exact.faces).max() <= _FOLD * extent else _qhull(points)
    planes = (max_vertices + 4) // 2
    unit, area = _facets(exact.positions, exact.faces)
    keep = min(len(pins), planes - min(4, planes))
    kept = pins[:keep]
    if keep and len(unit):
        on_pin = (unit @ kept.T).max(axis=1) > 1.0 - 1e-9  # facets on a kept crack plane are that plane already
        unit, area = unit[~on_pin], area[~on_pin]
    return _Plan(points, kept, unit, area, planes - keep, max_vertices)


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
    from scipy.spatial import HalfspaceIntersection, QhullError

    support = (points @ directions.T).max(axis=0)
    halfspaces = np.hstack([directions, -support[:, None]])
    try:
        with np.errstate(divide="ignore", invalid="ignore"):  # an unbounded one divides by zero
            corners = HalfspaceIntersection(halfspaces, centre).intersections
    except (QhullError, ValueError):
        return None
    if not np.isfinite(corners).all() or np.abs(corners - centre).max() > 100.0 * max(extent, 1e-300):
        return None
    # a corner where more than three planes meet comes back once per triple, a rounding apart:
    # one copy each (moving a corner by 1e-9 of the extent leaves every point inside to that)
    step = _MERGE * max(extent, 1e-300)
    _, first = np.unique(np.round((corners - centre) / step), axis=0, return_index=True)
    hull = convex_hull(corners[np.sort(first)])
    # Qhull answers an unbounded intersection too (with corners that bound nothing): the hull must
    # hold the points, or it is not the intersection
    if _outside(points, hull.positions, hull.faces).max() > _FOLD * extent:
        return None
    return hull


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

"""Repair: make an open or badly wound mesh a closed solid, step by step.

    drop degenerate triangles → fix winding → fill holes → turn inside-out bodies round
    → sort bodies (kept, not closed, filled across themselves) → refill crossing fans flat
    → settle the bodies whose fills still cross → assemble → unite overlapping bodies

Why the result can be cut exactly. Every step works on the position-welded topology and maps
each repaired face back onto the original seam-split vertices, so attributes travel with the
corners. After the winding fix every edge two faces share runs opposite ways in them (a body
where no order is consistent keeps some misoriented edges and is left out below). Holes whose
rim is a simple loop are closed by a fan from the rim's centroid: the body is then closed, and
the sign of its volume says which way it faces. Only bodies that are closed, consistently
wound and of positive volume are kept; each one is a closed solid unless a fill passes through
its own surface, which would make it cross itself. Such a fan is replaced by a fill in the
rim's plane where that crosses nothing; bodies that still cross are left out while they hold at
most ``_SELF_CROSSING_SHARE`` of the volume, else the input is refused with the counts. What
is left is a set of closed bodies, none crossing itself through a fill; bodies that overlap
each other are replaced by their exact union (``validate.unite_bodies``), and whatever still
crosses is found by the pipeline's self-crossing check afterwards.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components

from .errors import NotClosedError, SelfIntersectingError, ZeroVolumeError
from .geometry import cross, edge_key, edge_runs, unique_ints
from .holes import boundary_loops, dominant, flat_fill
from .model import F64, I64, Surface
from .tolerances import TOL
from .validate import Topology, face_bodies, label_groups, topology, unite_bodies

#: bodies whose hole fills cross their own surface are left out (with a note) while their volume is at
#: most this share of the whole, like bodies that cannot be closed at all; above it the input is
#: rejected. DamagedHelmet's six such bodies hold 2 % of it, BrainStem's two 2 %, ToyCar's four 99 %.
_SELF_CROSSING_SHARE = 0.05


@dataclass
class Draft:
    """The mesh between the steps: per-vertex attributes (the input's, then one vertex at the centre
    of each filled hole), faces on those vertices, and which hole each fill face closes.

    positions, normals, uvs, colors : (n, 3|3|2|4) float64
    weld      : (n,) int64, representative vertex of each vertex's position class
    faces     : (m, 3) int64
    material  : (m,) int64
    fill_loop : (m,) int64, the hole (index into ``loops``) a fill face closes, -1 for the input's
    loops     : the holes' rims, welded vertices in the order the faces run along them
    """

    positions: F64
    normals: F64
    uvs: F64
    colors: F64
    weld: I64
    faces: I64
    material: I64
    fill_loop: I64
    loops: list[I64]
    notes: list[str] = field(default_factory=list)

    @property
    def filled(self) -> npt.NDArray[np.bool_]:
        return self.fill_loop >= 0

    def welded(self) -> I64:
        return self.weld[self.faces]


@dataclass
class Sorted:
    """Which bodies (face indices into the draft) the repair keeps, and why the others go."""

    kept: list[I64]
    dropped: int  # not closed, misoriented or without volume
    crossing: list[I64]  # closed, but a fill crosses their own surface
    crossing_volume: list[float]
    kept_volume: float
    flat_fills: list[I64]  # fills in a rim's plane (welded vertices) replacing fans that crossed
    refilled: int  # holes filled that way


def repair(surface: Surface) -> Surface:
    """A copy of ``surface`` made closed and consistently wound, or ``NotClosedError``."""
    notes = list(surface.notes)
    keep = _drop_degenerate(surface, notes)
    faces = _fix_orientation(surface, keep)
    draft = _fill_holes(surface, faces, surface.face_material[keep], notes)
    bodies, shapes = _bodies(draft)
    _turn_round(draft, bodies, shapes)
    sort = _sort_bodies(draft, bodies, shapes)
    _add_flat_fills(draft, sort)
    crossed = _settle_crossing(draft, sort)
    repaired = _assemble(surface, draft, sort, crossed)
    # several bodies may overlap (or nest): cut as one mesh they would be one self-intersecting solid
    return unite_bodies(repaired)


def _drop_degenerate(surface: Surface, notes: list[str]) -> I64:
    """The faces to keep: none whose welded corners coincide or span no area, each triangle once."""
    welded = surface.welded_faces()
    tri = surface.positions[welded]
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    distinct = (welded[:, 0] != welded[:, 1]) & (welded[:, 1] != welded[:, 2]) & (welded[:, 0] != welded[:, 2])
    keep = np.flatnonzero(distinct & (area2 > 0))
    # identical triangles (same three welded vertices) are kept once
    _, first = np.unique(np.sort(welded[keep], axis=1), axis=0, return_index=True)
    keep = keep[np.sort(first)]
    if len(keep) < len(welded):
        notes.append(f"repair: dropped {len(welded) - len(keep)} degenerate or duplicate triangles")
    return keep


def _fix_orientation(surface: Surface, keep: I64) -> I64:
    """The kept faces wound consistently, each body facing the way its volume says (trimesh's
    ``fix_inversion``), on the original seam-split vertices."""
    welded = surface.welded_faces()[keep]
    mesh = trimesh.Trimesh(surface.positions, fix_winding(welded), process=False, validate=False)
    trimesh.repair.fix_inversion(mesh, multibody=True)
    return _follow_permutation(surface.faces[keep], surface.weld, np.asarray(mesh.faces, dtype=np.int64))


def _fill_holes(surface: Surface, faces: I64, material: I64, notes: list[str]) -> Draft:
    """Each hole closed with a fan around a new vertex at its rim's centroid; its attributes are the
    mean of the rim's, so a filled hole looks like its rim."""
    positions, normals, uvs, colors, weld = (
        surface.positions,
        surface.normals,
        surface.uvs,
        surface.colors,
        surface.weld,
    )
    loops = boundary_loops(weld[faces])
    fill_loop = np.full(len(faces), -1, dtype=np.int64)
    if loops:
        start = len(positions)
        centre = np.array([positions[lp].mean(axis=0) for lp in loops])
        fan = [np.stack([np.roll(lp, -1), lp, np.full(len(lp), start + k)], axis=1) for k, lp in enumerate(loops)]
        positions = np.vstack([positions, centre])
        normals = np.vstack([normals, [normals[lp].mean(axis=0) for lp in loops]])
        uvs = np.vstack([uvs, [uvs[lp].mean(axis=0) for lp in loops]])
        colors = np.vstack([colors, [colors[lp].mean(axis=0) for lp in loops]])
        weld = np.concatenate([weld, np.arange(start, start + len(loops))])
        added = np.vstack(fan)
        faces = np.vstack([faces, added])
        material = np.concatenate([material, np.full(len(added), dominant(material))])
        fill_loop = np.concatenate([fill_loop, np.repeat(np.arange(len(loops)), [len(lp) for lp in loops])])
        notes.append(f"repair: filled {len(loops)} holes with {len(added)} triangles")
    return Draft(positions, normals, uvs, colors, weld, faces, material, fill_loop, loops, notes)


def _bodies(draft: Draft) -> tuple[list[I64], list[Topology]]:
    """The draft's bodies (face indices) and the shape of each."""
    welded = draft.welded()
    labels = face_bodies(welded)
    bodies = label_groups(labels, int(labels.max()) + 1 if len(labels) else 0)
    return bodies, [topology(draft.positions, welded[idx]) for idx in bodies]


def _no_volume(draft: Draft) -> float:
    return TOL.zero_volume * float(np.ptp(draft.positions, axis=0).max()) ** 3 if len(draft.positions) else 0.0


def _turn_round(draft: Draft, bodies: list[I64], shapes: list[Topology]) -> None:
    """Where no body with a volume came out facing out, turn round the filled ones that face in.

    An open body faces whichever way its lowest face did (fix_winding): once its holes are
    filled, a negative volume says it faces in. Where no body with a volume came out right, turn
    those round rather than reject the input. (Turning them where others are kept too would keep
    bodies that used to be left out, some for the worse: VC's box around the whole city, fills
    that cross DamagedHelmet.)"""
    no_volume = _no_volume(draft)
    if any(t.closed and t.misoriented_edges == 0 and t.volume > no_volume for t in shapes):
        return
    filled = draft.filled
    for k, (idx, t) in enumerate(zip(bodies, shapes, strict=True)):
        if t.closed and t.misoriented_edges == 0 and t.volume < -no_volume and filled[idx].any():
            draft.faces[idx] = draft.faces[idx, ::-1]
            for hole in unique_ints(draft.fill_loop[idx[filled[idx]]]):
                draft.loops[int(hole)] = draft.loops[int(hole)][::-1]
            shapes[k] = topology(draft.positions, draft.welded()[idx])


def _sort_bodies(draft: Draft, bodies: list[I64], shapes: list[Topology]) -> Sorted:
    """Keep the bodies that are now closed; a fan that crosses its own body is first refilled in its
    rim's plane (``_refill_flat``), and a body that still crosses is set aside."""
    welded, filled = draft.welded(), draft.filled
    sort = Sorted(kept=[], dropped=0, crossing=[], crossing_volume=[], kept_volume=0.0, flat_fills=[], refilled=0)
    for idx, t in zip(bodies, shapes, strict=True):
        if not (t.closed and t.misoriented_edges == 0 and t.volume > 0):
            sort.dropped += 1
        elif filled[idx].any() and (crossed_fills := _fills_crossing(draft.positions, welded, idx, filled)).any():
            flat = _refill_flat(draft.positions, welded, idx, filled, draft.fill_loop, draft.loops, crossed_fills)
            if flat is None:
                sort.crossing.append(idx)
                sort.crossing_volume.append(t.volume)
            else:
                rest, tris, n_holes = flat
                sort.kept.append(rest)
                sort.flat_fills.append(tris)
                sort.refilled += n_holes
                sort.kept_volume += t.volume
        else:
            sort.kept.append(idx)
            sort.kept_volume += t.volume
    return sort


def _add_flat_fills(draft: Draft, sort: Sorted) -> None:
    """Append the flat fills to the draft's faces (they use welded vertices, as the fans do) and keep them."""
    if not sort.flat_fills:
        return
    extra = np.vstack(sort.flat_fills)
    sort.kept.append(len(draft.faces) + np.arange(len(extra)))
    draft.faces = np.vstack([draft.faces, extra])
    draft.material = np.concatenate([draft.material, np.full(len(extra), dominant(draft.material))])
    draft.fill_loop = np.concatenate([draft.fill_loop, np.full(len(extra), -1, dtype=np.int64)])
    draft.notes.append(
        f"repair: {sort.refilled} filled holes whose fan crossed the surface were filled in their rim's plane"
    )


def _settle_crossing(draft: Draft, sort: Sorted) -> int:
    """How many bodies whose fills cross their own surface are left out, or the refusal.

    A hole fill through the body's own surface makes a self-intersecting solid, which cannot be
    cut exactly: such bodies are left out while they are a small part of the whole (leaves,
    flaps); otherwise the input is rejected, saying which holes cross and how often."""
    if not sort.crossing:
        return 0
    share = sum(sort.crossing_volume) / (sort.kept_volume + sum(sort.crossing_volume))
    if share <= _SELF_CROSSING_SHARE:
        return len(sort.crossing)
    raise _self_crossing_error(
        draft.positions, draft.welded(), draft.filled, draft.fill_loop, sort.crossing, len(draft.loops), share
    )


def _assemble(surface: Surface, draft: Draft, sort: Sorted, crossed: int) -> Surface:
    """The kept bodies as a surface, with notes on what was left out; or the error that says why
    nothing could be kept."""
    if not sort.kept:
        t = topology(draft.positions, draft.welded())
        if t.closed and t.misoriented_edges == 0:  # closed now, but flat: say so, not "not closed"
            raise ZeroVolumeError("mesh encloses no volume (it is flat), also after repair", **t.as_dict())
        raise NotClosedError(
            f"mesh is not closed and repair could not close it: {t.boundary_edges} boundary edges "
            f"in {t.holes} holes, {t.nonmanifold_edges} non-manifold edges remain",
            **t.as_dict(),
        )
    total = sort.dropped + crossed + len(sort.kept)
    notes = draft.notes
    if sort.dropped:
        notes.append(f"repair: left out {sort.dropped} of {total} bodies that could not be closed")
    if crossed:
        notes.append(f"repair: left out {crossed} of {total} bodies whose filled holes would cross their own surface")
    idx = np.sort(np.concatenate(sort.kept))
    return replace(
        surface,
        positions=draft.positions,
        faces=draft.faces[idx],
        normals=draft.normals,
        uvs=draft.uvs,
        colors=draft.colors,
        face_material=draft.material[idx],
        weld=draft.weld,
        notes=notes,
    )


def fix_winding(welded: I64) -> I64:
    """``welded`` with faces reversed so that every edge two faces share runs opposite ways in them.

    trimesh.repair.fix_winding's rule, without its per-face Python walk (7 s for BrainStem's 61k
    triangles, against milliseconds here): faces joined by edges that exactly two faces use form
    components; in each, the face with the lowest index keeps its order and the others follow it
    across a spanning tree (a breadth-first one from a root joined to every component's lowest
    face). A shared edge that runs the same way in both faces says one of them must turn. Where no
    order is consistent (a Möbius strip) some edges stay misoriented, as with trimesh, and the
    body is later left out as one that could not be closed. Which way each body ends up facing
    is settled afterwards from the sign of its volume.
    """
    n = len(welded)
    if n == 0:
        return welded
    directed = welded[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    order, _, starts = edge_runs(edge_key(directed[:, 0], directed[:, 1], int(welded.max()) + 1))
    size = np.diff(np.append(starts, len(order)))
    pair = starts[size == 2]
    e0, e1 = order[pair], order[pair + 1]
    a, b = e0 // 3, e1 // 3
    same = directed[e0, 0] == directed[e1, 0]  # the shared edge runs the same way in both faces
    if not same.any():
        return welded
    _, labels = connected_components(coo_matrix((np.ones(len(a)), (a, b)), shape=(n, n)), directed=False)
    _, roots = np.unique(labels, return_index=True)
    # one breadth-first search from an extra node n joined to every component's root
    tails, heads = np.concatenate([a, np.full(len(roots), n)]), np.concatenate([b, roots])
    joined = coo_matrix((np.ones(len(tails)), (tails, heads)), shape=(n + 1, n + 1)).tocsr()
    _, parent = breadth_first_order(joined, n, directed=False, return_predecessors=True)
    # the turn across each face's tree edge, then XOR up the tree by pointer jumping
    turn = np.zeros(n + 1, dtype=bool)
    down = parent[b] == a
    turn[b[down]] = same[down]
    up = parent[a] == b
    turn[a[up]] = same[up]
    parent[n] = n  # the roots' parent already
    while (parent[:n] != n).any():
        turn[:n] ^= turn[parent[:n]]
        parent[:n] = parent[parent[:n]]
    flip = turn[:n]
    out = welded.copy()
    out[flip] = welded[flip][:, ::-1]
    return out


def _follow_permutation(faces: I64, weld: I64, new_welded: I64) -> I64:
    """Reorder each original face's corners the way the repair reordered its welded face."""
    welded = weld[faces]
    out = np.empty_like(faces)
    for j in range(3):
        match = welded == new_welded[:, j : j + 1]
        corner = np.argmax(match, axis=1)
        out[:, j] = faces[np.arange(len(faces)), corner]
    return out


def _fills_crossing(positions: F64, welded: I64, idx: I64, filled: npt.NDArray[np.bool_]) -> npt.NDArray[np.bool_]:
    """Which fill triangles of the body ``idx`` cross its own surface (all of them: the refill needs each)."""
    return _crossings(positions, welded[idx[filled[idx]]], welded[idx], first_only=False)[1]


def _refill_flat(
    positions: F64,
    welded: I64,
    idx: I64,
    filled: npt.NDArray[np.bool_],
    fill_loop: I64,
    loops: list[I64],
    hit: npt.NDArray[np.bool_],
) -> tuple[I64, I64, int] | None:
    """The body ``idx`` with the fans that cross it replaced by fills in each rim's best-fit plane.

    ``hit`` marks the body's fill triangles that cross it (``_crossings``).
    Returns (the body's faces that stay, the new fill triangles, how many holes were refilled),
    or None when a rim is not a simple polygon in its plane or the new fills cross the body too.
    A fan from the rim's centroid folds over itself where the rim is not star-shaped around it
    (a long, bent opening); a triangulation of the rim's projection does not.
    """
    fill = idx[filled[idx]]
    bad = unique_ints(fill_loop[fill[hit]])
    f = welded[idx]
    edges = {(int(a), int(b)) for a, b in np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]).tolist()}
    tris = [flat_fill(positions, loops[int(k)], edges) for k in bad]
    if any(t is None for t in tris):
        return None
    new = np.vstack([t for t in tris if t is not None])
    rest = idx[~np.isin(fill_loop[idx], bad)]
    body = np.vstack([welded[rest], new])
    t = topology(positions, body)
    if not (t.closed and t.misoriented_edges == 0 and t.volume > 0):
        return None
    still_filled = rest[filled[rest]]
    if _crossings(positions, np.vstack([welded[still_filled], new]), body)[0]:
        return None
    return rest, new, len(bad)


def _self_crossing_error(
    positions: F64,
    welded: I64,
    filled: npt.NDArray[np.bool_],
    fill_loop: I64,
    crossing: list[I64],
    n_holes: int,
    share: float,
) -> SelfIntersectingError:
    """The rejection of bodies whose filled holes cross their own surface, with every crossing counted."""
    pairs = 0
    holes: set[int] = set()
    for idx in crossing:
        fill = idx[filled[idx]]
        n, hit = _crossings(positions, welded[fill], welded[idx], first_only=False)
        pairs += n
        holes.update(int(h) for h in unique_ints(fill_loop[fill[hit]]))
    bodies = len(crossing)
    return SelfIntersectingError(
        f"repair could not make a solid: {len(holes)} of {n_holes} filled hole{'s' if n_holes != 1 else ''} "
        f"cross{'es' if len(holes) == 1 else ''} the mesh's own surface ({pairs} intersecting triangle "
        f"pair{'s' if pairs != 1 else ''}, in {bodies} bod{'y' if bodies == 1 else 'ies'} "
        f"holding {share:.0%} of the volume) and no flat fill avoids it: the solid would intersect "
        "itself; close those holes in the source asset",
        crossing_holes=len(holes),
        filled_holes=n_holes,
        intersecting_pairs=pairs,
        bodies=bodies,
        volume_share=share,
    )


def _crossings(positions: F64, fill: I64, body: I64, first_only: bool = True) -> tuple[int, npt.NDArray[np.bool_]]:
    """(pairs, hit): how many ``fill`` triangles cross a triangle of ``body`` they share no corner with.

    ``pairs`` counts the crossing (fill, body) pairs and ``hit`` marks the fill
    triangles in one; with ``first_only`` it stops at the first block of pairs
    that holds a crossing (``pairs`` > 0 then says only that there is one).
    Triangles are welded vertex indices into ``positions``. Two triangles cross
    when an edge of one passes through the other (touching or coplanar
    contact does not count).
    """
    hit = np.zeros(len(fill), dtype=bool)
    pairs = 0
    f_tri, b_tri = positions[fill], positions[body]
    f_lo, f_hi, b_lo, b_hi = f_tri.min(axis=1), f_tri.max(axis=1), b_tri.min(axis=1), b_tri.max(axis=1)
    # candidate pairs: overlapping boxes, a block of fill triangles against every body triangle at once
    # (a fan's long thin triangles reach far: spheres around their centres found 10-100× more pairs)
    step = max(1, (1 << 22) // max(len(body), 1))
    for s in range(0, len(fill), step):
        blo, bhi = f_lo[s : s + step, None, :], f_hi[s : s + step, None, :]
        overlap = np.all((blo <= b_hi[None]) & (b_lo[None] <= bhi), axis=2)
        ci, cj = np.nonzero(overlap)
        ci = ci + s
        # that share no corner, and whose planes each separate the other triangle's corners
        shared = (fill[ci][:, :, None] == body[cj][:, None, :]).any(axis=(1, 2))
        ci, cj = ci[~shared], cj[~shared]
        a, b = f_tri[ci], b_tri[cj]
        keep = _straddles(a, b) & _straddles(b, a)
        a, b, ci = a[keep], b[keep], ci[keep]
        if len(a):
            through = _edges_through(a, b) | _edges_through(b, a)
            pairs += int(through.sum())
            hit[ci[through]] = True
            if first_only and pairs:
                break
    return pairs, hit


def _straddles(tri: F64, other: F64) -> np.ndarray:
    """(k,) whether the plane of ``tri[k]`` has corners of ``other[k]`` strictly on both sides."""
    n = cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    d = np.einsum("kj,kcj->kc", n, other - tri[:, None, 0])
    return (d.max(axis=1) > 0) & (d.min(axis=1) < 0)


def _edges_through(edges_of: F64, tri: F64) -> np.ndarray:
    """(k,) whether an edge of triangle ``edges_of[k]`` passes through triangle ``tri[k]``."""
    x, y, z = tri[:, 0], tri[:, 1], tri[:, 2]
    out = np.zeros(len(tri), dtype=bool)
    for e in range(3):
        p, q = edges_of[:, e], edges_of[:, (e + 1) % 3]
        sp, sq = _orient(x, y, z, p), _orient(x, y, z, q)
        straddle = sp * sq < 0
        s1, s2, s3 = _orient(p, q, x, y), _orient(p, q, y, z), _orient(p, q, z, x)
        inside = ((s1 > 0) & (s2 > 0) & (s3 > 0)) | ((s1 < 0) & (s2 < 0) & (s3 < 0))
        out |= straddle & inside
    return out


def _orient(a: F64, b: F64, c: F64, d: F64) -> F64:
    """Six times the signed volume of the tetrahedra (a, b, c, d), row-wise."""
    return np.einsum("ij,ij->i", b - a, cross(c - a, d - a))

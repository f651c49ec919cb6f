"""Repair: fix winding and orientation, fill holes, keep the closed bodies.

Works on the position-welded topology and carries the per-corner attributes
along by mapping every repaired face back onto the original seam-split vertices.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components

from . import kernel
from .errors import NotClosedError, SelfIntersectingError, ZeroVolumeError
from .geometry import cross, edge_key, edge_runs
from .interior import tangent_frame
from .model import F64, I64, Surface
from .tolerances import TOL
from .validate import face_bodies, label_groups, topology, unite_bodies

#: bodies whose hole fills cross their own surface are left out (with a note) while their volume is at
#: most this share of the whole, like bodies that cannot be closed at all; above it the input is
#: rejected. DamagedHelmet's six such bodies hold 2 % of it, BrainStem's two 2 %, ToyCar's four 99 %.
_SELF_CROSSING_SHARE = 0.05


def repair(surface: Surface) -> Surface:
    """A copy of ``surface`` made closed and consistently wound, or ``NotClosedError``."""
    notes = list(surface.notes)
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
    faces = surface.faces[keep]
    material = surface.face_material[keep]

    mesh = trimesh.Trimesh(surface.positions, fix_winding(welded[keep]), process=False, validate=False)
    trimesh.repair.fix_inversion(mesh, multibody=True)
    faces = _follow_permutation(faces, surface.weld, np.asarray(mesh.faces, dtype=np.int64))
    positions, normals, uvs, colors, weld = (
        surface.positions,
        surface.normals,
        surface.uvs,
        surface.colors,
        surface.weld,
    )
    loops = _boundary_loops(weld[faces])
    if loops:
        # Close each hole with a fan around a new vertex at the loop's centroid; its
        # attributes are the mean of the loop's, so a filled hole looks like its rim.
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
        material = np.concatenate([material, np.full(len(added), _dominant(material))])
        notes.append(f"repair: filled {len(loops)} holes with {len(added)} triangles")

    # Keep the bodies that are now closed; a multi-body asset is fractured body by body.
    welded_new = weld[faces]
    labels = face_bodies(welded_new)
    kept: list[I64] = []
    dropped = 0
    crossing: list[I64] = []
    crossing_volume: list[float] = []
    kept_volume = 0.0
    filled = np.zeros(len(faces), dtype=bool)
    fill_loop = np.full(len(faces), -1, dtype=np.int64)  # the hole a fill triangle closes
    if loops:
        filled[len(faces) - len(added) :] = True
        fill_loop[len(faces) - len(added) :] = np.repeat(np.arange(len(loops)), [len(lp) for lp in loops])
    flat_fills: list[I64] = []  # fills in the rim's plane that replace fans that crossed their body
    refilled = 0
    bodies = label_groups(labels, int(labels.max()) + 1 if len(labels) else 0)
    shapes = [topology(positions, welded_new[idx]) for idx in bodies]
    no_volume = TOL.zero_volume * float(np.ptp(positions, axis=0).max()) ** 3 if len(positions) else 0.0
    if not any(t.closed and t.misoriented_edges == 0 and t.volume > no_volume for t in shapes):
        # An open body faces whichever way its lowest face did (fix_winding): once its holes are
        # filled, a negative volume says it faces in. Where no body with a volume came out right,
        # turn those round rather than reject the input. (Turning them where others are kept too
        # would keep bodies that used to be left out, some for the worse: VC's box around the
        # whole city, fills that cross DamagedHelmet.)
        for k, (idx, t) in enumerate(zip(bodies, shapes, strict=True)):
            if t.closed and t.misoriented_edges == 0 and t.volume < -no_volume and filled[idx].any():
                faces[idx] = faces[idx, ::-1]
                welded_new[idx] = welded_new[idx, ::-1]
                for hole in np.unique(fill_loop[idx[filled[idx]]]):
                    loops[int(hole)] = loops[int(hole)][::-1]
                shapes[k] = topology(positions, welded_new[idx])
    for idx, t in zip(bodies, shapes, strict=True):
        if not (t.closed and t.misoriented_edges == 0 and t.volume > 0):
            dropped += 1
        elif filled[idx].any() and (crossed_fills := _fills_crossing(positions, welded_new, idx, filled)).any():
            flat = _refill_flat(positions, welded_new, idx, filled, fill_loop, loops, crossed_fills)
            if flat is None:
                crossing.append(idx)
                crossing_volume.append(t.volume)
            else:
                rest, tris, n_holes = flat
                kept.append(rest)
                flat_fills.append(tris)
                refilled += n_holes
                kept_volume += t.volume
        else:
            kept.append(idx)
            kept_volume += t.volume
    if flat_fills:
        # the fill triangles use welded (representative) vertices, as the fans do
        extra = np.vstack(flat_fills)
        kept.append(len(faces) + np.arange(len(extra)))
        faces = np.vstack([faces, extra])
        material = np.concatenate([material, np.full(len(extra), _dominant(material))])
        notes.append(f"repair: {refilled} filled holes whose fan crossed the surface were filled in their rim's plane")
    # A hole fill through the body's own surface makes a self-intersecting solid, which cannot be
    # cut exactly. A fan that crosses is first replaced by a fill in the rim's plane (_refill_flat);
    # bodies that still cross are left out while they are a small part of the whole (leaves, flaps);
    # otherwise the input is rejected, saying which holes cross and how often.
    crossed = 0
    share = sum(crossing_volume) / (kept_volume + sum(crossing_volume)) if crossing else 0.0
    if crossing and share <= _SELF_CROSSING_SHARE:
        crossed = len(crossing)
    elif crossing:
        raise _self_crossing_error(positions, welded_new, filled, fill_loop, crossing, len(loops), share)
    if not kept:
        t = topology(positions, welded_new)
        if t.closed and t.misoriented_edges == 0:  # closed now, but flat: say so, not "not closed"
            raise ZeroVolumeError("mesh encloses no volume (it is flat), also after repair", **t.as_dict())
        raise NotClosedError(
            f"mesh is not closed and repair could not close it: {t.boundary_edges} boundary edges "
            f"in {t.holes} holes, {t.nonmanifold_edges} non-manifold edges remain",
            **t.as_dict(),
        )
    if dropped:
        notes.append(f"repair: left out {dropped} of {dropped + crossed + len(kept)} bodies that could not be closed")
    if crossed:
        notes.append(
            f"repair: left out {crossed} of {dropped + crossed + len(kept)} bodies whose filled holes "
            "would cross their own surface"
        )
    idx = np.sort(np.concatenate(kept))
    repaired = Surface(
        positions=positions,
        faces=faces[idx],
        normals=normals,
        uvs=uvs,
        colors=colors,
        face_material=material[idx],
        weld=weld,
        has_normals=surface.has_normals,
        has_uvs=surface.has_uvs,
        has_colors=surface.has_colors,
        materials=surface.materials,
        images=surface.images,
        origin=surface.origin,
        notes=notes,
    )
    # several bodies may overlap (or nest): cut as one mesh they would be one self-intersecting solid
    return unite_bodies(repaired)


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


def _boundary_loops(welded: I64) -> list[I64]:
    """Ordered vertex loops of the open boundary (holes whose rim is a simple cycle).

    Each boundary half-edge a→b belongs to an existing face; a loop lists the
    vertices in that direction. Rims that touch themselves are left alone.
    """
    directed = np.stack([welded[:, [0, 1]], welded[:, [1, 2]], welded[:, [2, 0]]], axis=1).reshape(-1, 2)
    key = np.sort(directed, axis=1)
    _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    boundary = directed[counts[inv.reshape(-1)] == 1]
    if len(boundary) == 0:
        return []
    starts, n_out = np.unique(boundary[:, 0], return_counts=True)
    if (n_out > 1).any():
        bad = set(starts[n_out > 1].tolist())
        boundary = boundary[[a not in bad and b not in bad for a, b in boundary]]
    nxt = {int(a): int(b) for a, b in boundary}
    loops: list[I64] = []
    seen: set[int] = set()
    for a in sorted(nxt):
        if a in seen:
            continue
        loop = [a]
        seen.add(a)
        cur = nxt[a]
        while cur != a and cur in nxt and cur not in seen:
            loop.append(cur)
            seen.add(cur)
            cur = nxt[cur]
        if cur == a and len(loop) >= 3:
            loops.append(np.asarray(loop, dtype=np.int64))
    return loops


def _dominant(material: I64) -> int:
    if len(material) == 0:
        return -1
    values, counts = np.unique(material, return_counts=True)
    return int(values[np.argmax(counts)])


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
    bad = np.unique(fill_loop[fill[hit]])
    f = welded[idx]
    edges = {(int(a), int(b)) for a, b in np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]).tolist()}
    tris = [_flat_fill(positions, loops[int(k)], edges) for k in bad]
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


def _flat_fill(positions: F64, loop: I64, edges: set[tuple[int, int]]) -> I64 | None:
    """Triangles closing ``loop`` in a plane of its rim, wound like its fan, or None.

    The rim is projected onto the plane across its area vector (Newell), else onto its best-fit
    plane; a projection that is not a simple polygon is not used. A chord the triangulation
    draws along an edge the body already has (``edges``, sorted vertex pairs) is flipped away.
    """
    pts = positions[loop]
    centred = pts - pts.mean(axis=0)
    area = np.sum(cross(pts, np.roll(pts, -1, axis=0)), axis=0)
    frames = [np.linalg.svd(centred, full_matrices=False)[2][:2]]
    if np.linalg.norm(area) > 0:
        t1, t2 = tangent_frame((area / np.linalg.norm(area))[None, :])
        frames.insert(0, np.stack([t1[0], t2[0]]))
    ring = loop[::-1]  # the fill runs along each rim edge against the face it closes, as the fan does
    index = {int(v): k for k, v in enumerate(ring)}
    taken = {(min(index[a], index[b]), max(index[a], index[b])) for a, b in edges if a in index and b in index}
    for frame in frames:
        q = np.ascontiguousarray((centred @ frame.T)[::-1])
        if np.sum(q[:, 0] * np.roll(q[:, 1], -1) - np.roll(q[:, 0], -1) * q[:, 1]) < 0:
            q[:, 1] = -q[:, 1]  # counter-clockwise for the triangulator, keeping the order of the ring
        if not _simple(q):
            continue
        tri = kernel.triangulate([q]).reshape(-1, 3)
        if len(tri) != len(loop) - 2:
            continue
        flipped = _flip_off(tri, q, taken)
        if flipped is not None:
            return ring[flipped]
    return None


def _flip_off(tri: I64, q: F64, taken: set[tuple[int, int]]) -> I64 | None:
    """``tri`` with every inner edge found in ``taken`` flipped to the quad's other diagonal, or None."""
    n = len(q)
    tri = tri.copy()
    for _ in range(4 * n):
        owner: dict[tuple[int, int], int] = {}
        bad = None
        for f, (a, b, c) in enumerate(tri.tolist()):
            for u, v in ((a, b), (b, c), (c, a)):
                if (v - u) % n in (1, n - 1):
                    continue  # a rim edge
                key = (min(u, v), max(u, v))
                if key in taken and key in owner:
                    bad = (owner[key], f, key)
                owner[key] = f
        if bad is None:
            return tri
        f1, f2, (u, v) = bad
        a = int(next(x for x in tri[f1] if x not in (u, v)))
        b = int(next(x for x in tri[f2] if x not in (u, v)))
        if (min(a, b), max(a, b)) in taken:
            return None
        # f1 = (a, p, r) runs along the chord p → r, f2 = (r, p, b) back: the quad is a, p, b, r
        t1 = [int(x) for x in tri[f1]]
        i = t1.index(a)
        p_, r_ = t1[(i + 1) % 3], t1[(i + 2) % 3]
        new1, new2 = np.array([a, p_, b]), np.array([a, b, r_])
        for t in (new1, new2):
            o = (q[t[1], 0] - q[t[0], 0]) * (q[t[2], 1] - q[t[0], 1]) - (q[t[1], 1] - q[t[0], 1]) * (
                q[t[2], 0] - q[t[0], 0]
            )
            if not o > 0:
                return None  # the quad is not convex: its other diagonal leaves it
        tri[f1], tri[f2] = new1, new2
    return None


def _simple(q: F64) -> bool:
    """Whether the closed polygon ``q`` (n, 2) has no two non-adjacent edges that meet."""
    n = len(q)
    a, b = q, np.roll(q, -1, axis=0)
    i, j = np.triu_indices(n, k=2)
    keep = (j - i) % n != n - 1  # the last edge is adjacent to the first
    i, j = i[keep], j[keep]

    def side(p: F64, r: F64, s: F64) -> F64:
        return np.asarray((r[:, 0] - p[:, 0]) * (s[:, 1] - p[:, 1]) - (r[:, 1] - p[:, 1]) * (s[:, 0] - p[:, 0]))

    for s in range(0, len(i), 1 << 18):
        ci, cj = i[s : s + (1 << 18)], j[s : s + (1 << 18)]
        d1, d2 = side(a[ci], b[ci], a[cj]), side(a[ci], b[ci], b[cj])
        d3, d4 = side(a[cj], b[cj], a[ci]), side(a[cj], b[cj], b[ci])
        # meeting includes touching: a rim that touches itself in projection is not filled this way
        collinear = (d1 == 0) & (d2 == 0)
        meet = (d1 * d2 <= 0) & (d3 * d4 <= 0) & ~collinear
        if collinear.any():  # on one line: they meet where their spans along it overlap
            e = b[ci] - a[ci]
            t0 = np.einsum("ij,ij->i", a[cj] - a[ci], e)
            t1 = np.einsum("ij,ij->i", b[cj] - a[ci], e)
            span = np.einsum("ij,ij->i", e, e)
            meet |= collinear & (np.maximum(t0, t1) >= 0) & (np.minimum(t0, t1) <= span)
        if np.any(meet):
            return False
    return True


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
        holes.update(int(h) for h in np.unique(fill_loop[fill[hit]]))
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

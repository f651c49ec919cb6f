"""Repair: fix winding and orientation, fill holes, keep the closed bodies.

Works on the position-welded topology and carries the per-corner attributes
along by mapping every repaired face back onto the original seam-split vertices.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import trimesh

from .errors import NotClosedError, SelfIntersectingError, ZeroVolumeError
from .geometry import cross
from .model import F64, I64, Surface
from .validate import face_bodies, topology, unite_bodies

#: bodies whose hole fills cross their own surface are left out while their volume is at most this share
_SELF_CROSSING_SHARE = 0.01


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

    mesh = trimesh.Trimesh(surface.positions, welded[keep], process=False, validate=False)
    trimesh.repair.fix_winding(mesh)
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
    for body in range(labels.max() + 1 if len(labels) else 0):
        idx = np.flatnonzero(labels == body)
        t = topology(positions, welded_new[idx])
        if not (t.closed and t.misoriented_edges == 0 and t.volume > 0):
            dropped += 1
        elif filled[idx].any() and _crossings(positions, welded_new[idx[filled[idx]]], welded_new[idx])[0]:
            crossing.append(idx)
            crossing_volume.append(t.volume)
        else:
            kept.append(idx)
            kept_volume += t.volume
    # A hole fill through the body's own surface makes a self-intersecting solid, which cannot be
    # cut exactly: such bodies are left out while they are a small part of the whole (leaves, flaps);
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
        notes=notes,
    )
    # several bodies may overlap (or nest): cut as one mesh they would be one self-intersecting solid
    return unite_bodies(repaired)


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
        f"holding {share:.0%} of the volume): the surface passes through those holes, so closing them "
        "flat makes a solid that intersects itself; close them in the source asset",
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

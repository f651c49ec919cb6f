"""Holes in a triangle mesh: their rims, and triangles that close them.

A hole is a loop of boundary half edges (edges used by one face only). Its rim is closed either
by a fan from a new vertex at the rim's centroid (``repair``'s first choice) or, where the fan
would cross the mesh, by a triangulation of the rim in a plane of its own (``flat_fill``).
"""

from __future__ import annotations

import numpy as np

from . import kernel
from .geometry import cross
from .interior import tangent_frame
from .model import F64, I64


def boundary_loops(welded: I64) -> list[I64]:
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


def dominant(material: I64) -> int:
    """The material most faces use (-1, the default material, for none)."""
    if len(material) == 0:
        return -1
    values, counts = np.unique(material, return_counts=True)
    return int(values[np.argmax(counts)])


def flat_fill(positions: F64, loop: I64, edges: set[tuple[int, int]]) -> I64 | None:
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

"""Small, fast geometric kernels on numpy arrays (no per-call overhead of np.cross)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from .model import F64, I64


def cross(a: F64, b: F64) -> F64:
    """Row-wise cross product of (n, 3) arrays."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def plane_frame(normals: F64) -> tuple[F64, F64]:
    """Two unit axes (across, up) in the plane of each of (n, 3) unit ``normals``, with (across, up,
    normal) right-handed: counter-clockwise in the plane's 2D is about the normal. (Not
    ``interior.tangent_frame``, whose second axis turns the other way.)"""
    ref = np.where(np.abs(normals[:, 0:1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    across = cross(normals, ref)
    across /= np.linalg.norm(across, axis=1, keepdims=True)
    return across, cross(normals, across)


def bounds(points: F64) -> tuple[F64, F64]:
    """(lo, hi): the least and greatest coordinate of (n, 3) ``points`` on each axis, the values
    ``points.min(axis=0)`` and ``points.max(axis=0)`` give (a zero's sign may differ: see
    ``validate.local_origin``), twenty times faster (a reduction down the rows of an (n, 3) array
    is not vectorised; one down a column is)."""
    lo = np.array([points[:, k].min() for k in range(3)])
    hi = np.array([points[:, k].max() for k in range(3)])
    return lo, hi


def volume(positions: F64, faces: npt.NDArray[np.int64]) -> float:
    """Signed volume enclosed by a closed triangle mesh."""
    x, y, z = positions.T.copy()  # contiguous coordinate rows: faster gathers
    return float(volume_terms((x, y, z), faces).sum()) / 6.0


def volume_terms(columns: tuple[F64, F64, F64], faces: npt.NDArray[np.int64]) -> F64:
    """Each face's term of ``volume`` (six times its signed tetrahedron's volume about the origin)
    from the positions' coordinate columns: a surface's volume is the sum of its faces' terms / 6,
    so several surfaces' volumes come from one pass over all their faces."""
    x, y, z = columns
    det = np.empty(len(faces))
    for first, last, (a, b, c) in face_blocks(faces):
        det[first:last] = x[a] * (y[b] * z[c] - z[b] * y[c]) + y[a] * (z[b] * x[c] - x[b] * z[c])
        det[first:last] += z[a] * (x[b] * y[c] - y[b] * x[c])
    return det


#: faces per block of a per-face sum: a block's gathered corners and temporaries stay in cache,
#: and whole-mesh temporaries are not allocated (at 320k faces each is 2.6 MB of fresh pages)
FACE_BLOCK = 1 << 13


def face_blocks(faces: npt.NDArray[np.int64]) -> Iterator[tuple[int, int, tuple[I64, I64, I64]]]:
    """(first, last, (a, b, c)): the faces first..last-1 in blocks of ``FACE_BLOCK``, with their
    corners' indices."""
    m = len(faces)
    for first in range(0, m, FACE_BLOCK):
        last = min(first + FACE_BLOCK, m)
        block = faces[first:last]
        yield first, last, (block[:, 0], block[:, 1], block[:, 2])


def edge_key(a: I64, b: I64, n: int) -> I64:
    """One int64 per undirected edge (a, b) of vertices below ``n``: sorting it is far cheaper than rows."""
    return np.minimum(a, b) * n + np.maximum(a, b)


def stable_order(key: npt.NDArray[np.integer], *, consume: bool = False) -> tuple[I64, npt.NDArray[np.integer]]:
    """``(order, key[order])`` with ``order = np.argsort(key, kind="stable")``, faster.

    Each key is packed with its index into one int64 (the index in the low bits), so all are
    distinct and any sort gives the stable order: numpy's SIMD quicksort then does it (a million
    edge keys: 13 ms, against 100 ms for its stable argsort), and shifts and masks unpack it (an
    int64 division costs more than the sort's share per key). Keys too wide to pack fall back to
    the stable argsort, and so do keys nearly in order (a sixty-fourth or fewer of them below the key
    before). ``consume``: an int64 ``key`` the caller no longer needs is packed and
    sorted in place (each 8 MB array less is some 2,000 page faults fewer).
    """
    n = len(key)
    if n == 0 or key.dtype.kind not in "iu":
        order = np.argsort(key, kind="stable")
        return order, key[order]
    lo, hi = int(key.min()), int(key.max())
    bits = max(n - 1, 1).bit_length()
    # keys too wide to pack, or nearly in order already (few descents: numpy's stable sort, a
    # timsort, merges the few runs faster than the packed keys are made and sorted)
    if (hi - lo + 1) << bits >= 2**63 or 64 * int(np.count_nonzero(key[1:] < key[:-1])) <= n:
        order = np.argsort(key, kind="stable")
        return order, key[order]
    packed = key if consume and key.dtype == np.int64 else key.astype(np.int64)
    if lo:
        packed -= lo
    packed <<= bits
    np.bitwise_or(packed, np.arange(n, dtype=np.int32 if n < 2**31 else np.int64), out=packed)
    packed.sort()
    order = packed & ((1 << bits) - 1)
    packed >>= bits
    if lo:
        packed += lo
    return order, packed.astype(key.dtype, copy=False)


def ragged_arange(counts: I64) -> I64:
    """``concatenate([arange(c) for c in counts])`` without the Python loop."""
    return np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)


def edge_runs(key: I64) -> tuple[I64, I64, I64]:
    """Sort order of the edge keys, the run (distinct edge) of each sorted key, and each run's start."""
    order, ks = stable_order(key)
    new_run = np.concatenate([[True], ks[1:] != ks[:-1]]) if len(ks) else np.zeros(0, dtype=bool)
    return order, np.cumsum(new_run) - 1, np.flatnonzero(new_run)


def triangle_areas(tri: F64) -> F64:
    """Areas of triangles (m, 3, 3)."""
    c = cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return 0.5 * np.sqrt(np.einsum("ij,ij->i", c, c))


@dataclass
class MassProperties:
    """Mass properties of many closed meshes, one row each."""

    volume: F64  # (k,)
    centroid: F64  # (k, 3)
    inertia: F64  # (k, 3, 3) about the centroid, scaled by density
    lo: F64  # (k, 3) bounding box
    hi: F64  # (k, 3)


_BLOCK = 1 << 14


def _mass_terms(pts: F64, tri: npt.NDArray[np.int64], terms: F64, areas: F64) -> None:
    """Eberly's per-triangle integrals (10 of them) and areas, written into ``terms`` and ``areas``."""
    # np.take: a fancy column index gathers several times slower
    v0, v1, v2 = (np.take(pts, tri[:, k], axis=1) for k in range(3))
    e1, e2 = v1 - v0, v2 - v0
    d = np.stack([e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]])
    areas[:] = 0.5 * np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    s0 = v0 + v1
    f1 = s0 + v2
    t1 = v0 * v0
    t2 = t1 + v1 * s0
    f2 = t2 + v2 * f1
    f3 = v0 * t1 + v1 * t2 + v2 * f2
    g0 = f2 + v0 * (f1 + v0)
    g1 = f2 + v1 * (f1 + v1)
    g2 = f2 + v2 * (f1 + v2)
    terms[0] = d[0] * f1[0] / 6.0
    terms[1:4] = d * f2 / 24.0
    terms[4:7] = d * f3 / 60.0
    terms[7] = d[0] * (v0[1] * g0[0] + v1[1] * g1[0] + v2[1] * g2[0]) / 120.0
    terms[8] = d[1] * (v0[2] * g0[1] + v1[2] * g1[1] + v2[2] * g2[1]) / 120.0
    terms[9] = d[2] * (v0[0] * g0[2] + v1[0] * g1[2] + v2[0] * g2[2]) / 120.0


def mass_properties_many(
    positions: list[F64], faces: list[npt.NDArray[np.int64]], density: float = 1.0
) -> tuple[MassProperties, F64]:
    """Volume, centroid, inertia (about the centroid) and bounds of many closed meshes, in one pass.

    Eberly's polyhedral mass properties (divergence theorem), each mesh around its
    bounding-box centre for precision. Every mesh needs at least one vertex.

    Also returns the area of every triangle, all meshes concatenated.
    """
    k = len(positions)
    if not k:
        z = np.zeros((0, 3))
        return MassProperties(np.zeros(0), z, np.zeros((0, 3, 3)), z, z), np.zeros(0)
    counts = np.array([len(f) for f in faces])
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    n_verts = np.array([len(p) for p in positions])
    offsets = np.concatenate([[0], np.cumsum(n_verts)[:-1]])
    every = np.concatenate(positions)
    lo = np.minimum.reduceat(every, offsets, axis=0)
    hi = np.maximum.reduceat(every, offsets, axis=0)
    shift = 0.5 * (lo + hi)
    # coordinates as contiguous rows (axis, triangle): the sums below are memory-bound
    pts = (every - np.repeat(shift, n_verts, axis=0)).T.copy()
    tri = np.concatenate([f + o for f, o in zip(faces, offsets, strict=True)])
    terms = np.empty((10, len(tri)))
    areas = np.empty(len(tri))
    # in blocks that stay in cache: the arithmetic is memory-bound (2.5× faster than whole arrays)
    for first in range(0, len(tri), _BLOCK):
        last = min(first + _BLOCK, len(tri))
        _mass_terms(pts, tri[first:last], terms[:, first:last], areas[first:last])
    sums = np.add.reduceat(terms, np.minimum(starts, max(len(tri) - 1, 0)), axis=1) if len(tri) else np.zeros((10, k))
    sums[:, counts == 0] = 0.0  # reduceat repeats a neighbour's term for an empty mesh
    vol = sums[0]
    empty = vol == 0
    safe = np.where(empty, 1.0, vol)
    c = np.where(empty[:, None], 0.0, (sums[1:4] / safe).T)  # (k, 3) about the box centre
    sq = sums[4:7].T  # ∫x², ∫y², ∫z²
    xy, yz, zx = sums[7], sums[8], sums[9]
    inertia = np.empty((k, 3, 3))
    inertia[:, 0, 0] = sq[:, 1] + sq[:, 2] - vol * (c[:, 1] ** 2 + c[:, 2] ** 2)
    inertia[:, 1, 1] = sq[:, 0] + sq[:, 2] - vol * (c[:, 2] ** 2 + c[:, 0] ** 2)
    inertia[:, 2, 2] = sq[:, 0] + sq[:, 1] - vol * (c[:, 0] ** 2 + c[:, 1] ** 2)
    inertia[:, 0, 1] = inertia[:, 1, 0] = -(xy - vol * c[:, 0] * c[:, 1])
    inertia[:, 1, 2] = inertia[:, 2, 1] = -(yz - vol * c[:, 1] * c[:, 2])
    inertia[:, 0, 2] = inertia[:, 2, 0] = -(zx - vol * c[:, 2] * c[:, 0])
    inertia *= density
    inertia[empty] = 0.0
    return MassProperties(np.where(empty, 0.0, vol), c + shift, inertia, lo, hi), areas


def ring_means(points: F64, rings: list[list[int]]) -> tuple[F64, I64, I64, F64]:
    """Each ring's mean point, every ring at once: (means (r, 3), each ring's length and first row,
    the rings' points (sum of lengths, 3) one ring after another). Each mean is its points summed
    in ring order and divided by their count, the floats of ``points[ring].mean(axis=0)``."""
    lengths = np.fromiter((len(r) for r in rings), dtype=np.int64, count=len(rings))
    first = np.cumsum(lengths) - lengths
    ring_ids = np.fromiter((v for r in rings for v in r), dtype=np.int64, count=int(lengths.sum()))
    ring_pts = np.take(points, ring_ids, axis=0)  # (a fancy row index gathers several times slower)
    if not len(rings):
        return np.zeros((0, 3)), lengths, first, ring_pts.reshape(0, 3)
    # bincount adds each ring's points in order, as ``mean`` does (``np.add.reduceat`` does not:
    # its sums differ in the last bits on most rings)
    ring_of = np.repeat(np.arange(len(rings)), lengths)
    sums = [np.bincount(ring_of, weights=ring_pts[:, j], minlength=len(rings)) for j in range(3)]
    means = np.stack(sums, axis=1) / lengths[:, None].astype(np.float64)
    return means, lengths, first, ring_pts


def dense_labels(keys: npt.NDArray[np.integer], n: int | None = None) -> tuple[I64, I64]:
    """``np.unique(keys, return_inverse=True)`` for non-negative integers below ``n`` (their largest
    + 1 when None): (the sorted distinct values, each key's place among them, in ``keys``' shape).

    A mark array over [0, n) instead of a sort where the keys are not far fewer than n; where they
    are (a cell's keys into a whole job's vertices, once per cell), the sort: a mark array would
    cost n each time."""
    flat = np.asarray(keys).reshape(-1)
    if len(flat) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(np.shape(keys), dtype=np.int64)
    size = int(flat.max()) + 1 if n is None else n
    if 8 * len(flat) < size:
        used, place = np.unique(flat, return_inverse=True)
        return used.astype(np.int64), place.reshape(np.shape(keys)).astype(np.int64)
    mark = np.zeros(size, dtype=bool)
    mark[flat] = True
    used = np.flatnonzero(mark)
    index = np.empty(size, dtype=np.int64)
    index[used] = np.arange(len(used))
    return used, index[flat].reshape(np.shape(keys))


_HASH_MULTIPLIERS = (0x9E3779B97F4A7C15, 0xC2B2AE3D27D4EB4F, 0x165667B19E3779F9, 0xD6E8FEB86659FD93)


def exact_classes(rows: npt.NDArray[np.generic]) -> tuple[I64, I64]:
    """(first, inverse): the first row of each class of bit-equal rows and each row's class.

    ``rows`` is (n, k) of 8-byte values (float64 positions, int64 ids; k ≤ 4; -0.0 and 0.0 are
    one value): ``exact_classes_of_columns`` of its columns."""
    if len(rows) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    data = np.asarray(rows)
    return exact_classes_of_columns([data[:, c] for c in range(data.shape[1])])


def exact_classes_of_columns(columns: list[npt.NDArray[np.generic]]) -> tuple[I64, I64]:
    """``exact_classes`` of the rows whose columns these are (float64 or int64, at most four),
    without making the rows.

    A 64-bit hash of each row sorted by numpy's SIMD quicksort, several times faster than sorting
    the rows as bytes; equal hashes of different rows (possible, never seen) fall back to that
    sort. Classes are numbered in hash order, not first-appearance order. The hashes are sorted
    with each row's index in their low bits (a sort of one uint64 array, three times faster than
    an argsort of the hashes): where rows that differ share the rest of their hash (at a million
    rows, one call in thirty or so; at five million, most), that order is sorted again by the
    whole hashes (stable, nearly in order already: about linear time). Rows of one hash are
    compared a column at a time (gathers of whole rows cost several times more).
    """
    n = len(columns[0])
    if n == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    bits = [_bits(c) for c in columns]
    h = bits[0] * np.uint64(_HASH_MULTIPLIERS[0])
    for c in range(1, len(bits)):
        h ^= bits[c] * np.uint64(_HASH_MULTIPLIERS[c]) + (h >> np.uint64(29 + c))
    width = max(n - 1, 1).bit_length()
    shift = np.uint64(width)
    packed = h >> shift
    packed <<= shift
    packed |= np.arange(n, dtype=np.uint64)
    packed.sort()
    order = (packed & np.uint64((1 << width) - 1)).view(np.int64)
    packed >>= shift  # the hashes less their low bits, in order
    found = _sorted_classes(bits, order, packed)
    if found is not None:
        return found
    # rows that differ share the hash's high bits (likely past a few million rows): the order by
    # the whole hash, from this one by a stable sort of a nearly sorted array rather than afresh
    order = order[np.argsort(h[order], kind="stable")]
    found = _sorted_classes(bits, order, h[order])
    if found is not None:
        return found
    as_bytes = np.ascontiguousarray(np.stack(bits, axis=1)).view(np.dtype((np.void, 8 * len(bits))))
    _, first, inverse = np.unique(as_bytes.reshape(-1), return_index=True, return_inverse=True)
    return first.astype(np.int64), inverse.reshape(-1).astype(np.int64)


def _bits(column: npt.NDArray[np.generic]) -> npt.NDArray[np.uint64]:
    """The 64 bits of each value (floats with -0.0 made 0.0)."""
    if column.dtype.kind == "f":
        return np.add(column, 0.0, dtype=np.float64).view(np.uint64)
    return np.ascontiguousarray(column, dtype=np.int64).view(np.uint64)


def _sorted_classes(
    bits: list[npt.NDArray[np.uint64]], order: I64, hs: npt.NDArray[np.uint64]
) -> tuple[I64, I64] | None:
    """``exact_classes`` from the rows' order by hash (``hs``: the hashes in that order), or None
    where two rows that differ share a hash."""
    n = len(order)
    new = np.empty(n, dtype=bool)
    new[:1] = True
    np.not_equal(hs[1:], hs[:-1], out=new[1:])
    again = np.flatnonzero(~new[1:])  # sorted rows i + 1 with the hash of row i: they must be equal
    if len(again):
        a, b = order[again], order[again + 1]
        if any(bool(np.any(np.take(col, a) != np.take(col, b))) for col in bits):
            return None
    starts = np.flatnonzero(new)
    first = np.minimum.reduceat(order, starts)
    inverse = np.empty(n, dtype=np.int64)
    inverse[order] = np.cumsum(new) - 1
    return first.astype(np.int64), inverse


def connected_labels(n: int, a: I64, b: I64) -> I64:
    """The component of each of ``n`` nodes joined by the edges (a[i], b[i]): its least node.

    Hooking roots onto the least root across every edge, then pointer jumping to the roots, until
    no edge joins two components: a few rounds of whole-array steps (scipy's sparse
    ``connected_components`` spends about a millisecond just building its matrix). An edge whose
    ends share a root keeps them together, so each round looks only at the edges still apart
    (the jumps stay whole-array: in node order they read memory in order, and beat jumping only
    the nodes that move).
    """
    parent = np.arange(n, dtype=np.int64)
    while True:
        pa, pb = parent[a], parent[b]
        apart = np.flatnonzero(pa != pb)
        if not len(apart):
            return parent
        if len(apart) < len(a):
            a, b, pa, pb = a[apart], b[apart], pa[apart], pb[apart]
        np.minimum.at(parent, np.maximum(pa, pb), np.minimum(pa, pb))
        while True:
            up = parent[parent]
            if np.array_equal(up, parent):
                break
            parent = up


def components(n: int, a: I64, b: I64) -> tuple[int, I64]:
    """(count, label): the connected components of ``n`` nodes joined by the edges (a[i], b[i]),
    numbered in the order of their least node (as scipy's ``connected_components`` numbers them)."""
    if n == 0:
        return 0, np.zeros(0, dtype=np.int64)
    least = connected_labels(n, np.asarray(a, np.int64), np.asarray(b, np.int64))
    # each component's least node is its own label: numbered by a running count of those (what
    # np.unique's inverse gives, without its sort)
    root = least == np.arange(n)
    rank = np.cumsum(root) - 1
    return int(rank[-1]) + 1, rank[least]


def near_pairs(points: F64, radius: float) -> I64:
    """Every pair (i, j), i < j, of ``points`` (n, 3) at most ``radius`` apart, sorted: what
    ``scipy.spatial.cKDTree.query_pairs`` gives, for the tiny radii of a weld.

    The pairs are those of ``near_pairs_grid``: points binned in cubes of ``_NEAR_CELLS`` ×
    radius, a point within ``radius`` of a cube's lower face also put in the cube below it, every
    pair sharing a cube measured. Found here without binning every point: the points are sorted
    along a generic direction w (``projection``), and ``near_in_order`` measures only the pairs
    that close along it.
    """
    n = len(points)
    if n < 2 or radius <= 0:
        return np.zeros((0, 2), dtype=np.int64)
    lo, hi = bounds(points)
    proj = projection(points)
    order = np.argsort(proj)
    slots = near_in_order(points, order, proj[order], radius, lo, hi)
    if slots is None:
        return near_pairs_grid(points, radius)
    a, b = order[slots[:, 0]], order[slots[:, 1]]
    key = np.sort(edge_key(a, b, n))
    return np.stack([key // n, key % n], axis=1).astype(np.int64)


def projection(points: F64) -> F64:
    """Each of (n, 3) ``points`` along ``_NEAR_W`` (the sort key of ``near_in_order``)."""
    proj = points[:, 0] + _NEAR_W[1] * points[:, 1]
    proj += _NEAR_W[2] * points[:, 2]
    return proj


def near_in_order(points: F64, order: I64, s: F64, radius: float, lo: F64, hi: F64) -> I64 | None:
    """``near_pairs`` of the points ``points[order]``, whose ``projection`` is ``s`` (ascending), as
    (k, 2) positions i < j in that order; ``lo``, ``hi``: the points' ``bounds``. None where the
    projections crowd (more than a few candidates per point): ``near_pairs_grid`` is then faster.

    Two points at most ``radius`` apart lie at most ``|w|₁ · radius`` apart along w (plus a bound
    on the rounding of the projections), so only the pairs that close along w are measured, and
    the near ones keep the pairs that share one of the grid's cubes, computed as the grid does.
    At a weld's radius (1e-9 of the mesh) that is a few dozen pairs of a 160k-vertex mesh.
    """
    k = len(s)
    none = np.zeros((0, 2), dtype=np.int64)
    if k < 2:
        return none
    # |w · d| <= |w|₁ |d|; each projection is off by under 4 ulps of |w|₁ max |coordinate|
    w1 = 1.0 + _NEAR_W[1] + _NEAR_W[2]
    biggest = float(max(np.abs(lo).max(), np.abs(hi).max()))
    reach = w1 * (radius * (1.0 + 1e-9) + 1e-14 * biggest)
    end = np.searchsorted(s, s + reach, side="right")
    count = end - np.arange(1, k + 1)
    total = int(count.sum())
    if total > 4 * k + 1024:
        return None
    if total == 0:
        return none
    i = np.repeat(np.arange(k), count)
    j = i + 1 + ragged_arange(count)
    pi, pj = order[i], order[j]
    d = np.take(points, pi, axis=0) - np.take(points, pj, axis=0)
    close = np.einsum("ij,ij->i", d, d) <= radius * radius
    i, j, pi, pj = i[close], j[close], pi[close], pj[close]
    if len(i) == 0:
        return none
    # the grid's cubes of both points, as the grid computes them (``near_pairs_grid``)
    size = radius * _NEAR_CELLS
    both = np.concatenate([pi, pj])
    grid = np.floor((points[both] - lo) / size).astype(np.int64)
    frac = (points[both] - lo) / size - grid
    low = frac * size <= radius
    c = len(pi)
    gi, gj, li, lj = grid[:c], grid[c:], low[:c], low[c:]
    # a point is in the cubes g - s over the subsets s of its low axes: per axis g, or g - 1 where low
    shared = np.all((gi == gj) | (li & (gi - 1 == gj)) | (lj & (gj - 1 == gi)), axis=1)
    return np.stack([i[shared], j[shared]], axis=1).astype(np.int64)


#: the direction ``near_pairs`` sorts along (any with no simple ratio between its coordinates: a
#: mesh's vertices line up along the axes and the diagonals, which would crowd the projections)
_NEAR_W = (1.0, 0.7548776662466927, 0.5698402909980532)


def near_pairs_grid(points: F64, radius: float) -> I64:
    """``near_pairs`` by its definition: every pair (i, j), i < j, of ``points`` (n, 3) at most
    ``radius`` apart (``|d|² <= radius²`` in floating point) that shares a cube, sorted.

    Points are binned in cubes of ``_NEAR_CELLS`` × radius; a point within ``radius`` of a cube's
    face is also put in the cube across it, so every near pair shares a cube; the pairs in each
    cube are then measured. At a weld's radius (1e-9 of the mesh) almost no point is near a face.
    """
    n = len(points)
    if n < 2 or radius <= 0:
        return np.zeros((0, 2), dtype=np.int64)
    size = radius * _NEAR_CELLS
    lo = points.min(axis=0)
    grid = np.floor((points - lo) / size).astype(np.int64)
    frac = (points - lo) / size - grid
    low = frac * size <= radius  # within radius of the cube's lower face, on each axis
    # copies into the cubes below on the axes where a point is near the lower face (up to 8)
    copies = [np.arange(n)]
    keys = [grid]
    for mask in range(1, 8):
        axes = [k for k in range(3) if mask >> k & 1]
        sel = np.flatnonzero(np.all(low[:, axes], axis=1))
        if len(sel):
            shifted = grid[sel].copy()
            shifted[:, axes] -= 1
            copies.append(sel)
            keys.append(shifted)
    idx = np.concatenate(copies)
    _, cube = exact_classes(np.vstack(keys))
    # only the cubes holding two or more points matter (at a weld's radius: almost none)
    crowd = np.flatnonzero(np.bincount(cube)[cube] > 1)
    if len(crowd) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    idx, cube = idx[crowd], cube[crowd]
    order = np.argsort(cube, kind="stable")
    cube_sorted = cube[order]
    starts = np.flatnonzero(np.concatenate([[True], cube_sorted[1:] != cube_sorted[:-1]]))
    count = np.diff(np.append(starts, len(order)))
    crowded = np.arange(len(starts))
    # all pairs within each crowded cube (small groups: near-duplicates), the cubes of one size at once
    pairs_i: list[I64] = []
    pairs_j: list[I64] = []
    for size in unique_ints(count[crowded]).tolist():
        cubes = crowded[count[crowded] == size]
        members = idx[order[starts[cubes][:, None] + np.arange(size)[None, :]]]  # (cubes, size)
        i, j = np.triu_indices(size, 1)
        pairs_i.append(members[:, i].reshape(-1))
        pairs_j.append(members[:, j].reshape(-1))
    pi, pj = np.concatenate(pairs_i), np.concatenate(pairs_j)
    d = np.take(points, pi, axis=0) - np.take(points, pj, axis=0)
    close = np.einsum("ij,ij->i", d, d) <= radius * radius
    lo_ij, hi_ij = np.minimum(pi, pj)[close], np.maximum(pi, pj)[close]
    keep = lo_ij != hi_ij
    out = np.unique(np.stack([lo_ij[keep], hi_ij[keep]], axis=1), axis=0)
    return np.asarray(out, dtype=np.int64).reshape(-1, 2)


#: near_pairs' cube size, in radii: large enough that few points are near a face, small enough
#: that a cube holds few points
_NEAR_CELLS = 1024.0


def cycle_labels(succ: I64) -> I64:
    """For a permutation ``succ`` (every node on one cycle), each node's cycle: its least node,
    by pointer jumping (ceil(log2 n) rounds)."""
    n = len(succ)
    label = np.arange(n, dtype=np.int64)
    jump = np.asarray(succ, dtype=np.int64).copy()
    for _ in range(max(1, int(np.ceil(np.log2(max(n, 2)))) + 1)):
        label = np.minimum(label, label[jump])
        jump = jump[jump]
    return label


def unique_ints(values: npt.ArrayLike) -> I64:
    """``np.unique`` of integers (the same array: the distinct values, ascending, of a flattened
    ``values``) by one sort. numpy 2's ``unique`` without an inverse or counts hashes integers
    first, which is many times slower here: the 164k vertex ids of a 320k-triangle sphere 32 ms
    against 1.9 ms, 200k shuffled ids 42 ms against 2.3 ms."""
    ordered = np.sort(np.asarray(values).reshape(-1))
    if len(ordered) == 0:
        return ordered
    keep = np.empty(len(ordered), dtype=bool)
    keep[0] = True
    np.not_equal(ordered[1:], ordered[:-1], out=keep[1:])
    return ordered[keep]  # of the values' own integer type (typed I64, which every caller passes)

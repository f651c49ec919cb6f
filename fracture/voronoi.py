"""Voronoi cells without Qhull: each cell as the polar dual of a convex hull, by manifold3d.

The cell of site s is {x : n_j · (x - s) <= d_j} over the bisector planes of the other sites j
(unit normal n_j towards s_j, distance d_j = |s_j - s| / 2 > 0). Taken about s, the polar dual of
that intersection is the convex hull of the points q_j = n_j / d_j: a plane is a face of the
cell exactly when its q_j is a corner of the hull, and each facet of the hull is a corner of
the cell. So one hull per cell gives its corners and its neighbours.

Only the nearest sites can be neighbours: a site farther than twice the cell's farthest corner
from s cannot cut it (its bisector lies beyond that corner). Each hull starts from the nearest
few sites and takes more until that holds.

A corner where four sites meet is computed from those four sites in one fixed order (the
centre of their sphere, sites sorted), so every cell that has it has the very same point; where
more than four sites are co-spherical, the facets of that one corner are merged within a
tolerance in each cell.

Why not Qhull (``scipy.spatial.Voronoi``: 3.5 ms at 100 sites, 30 ms at 1000): importing
``scipy.spatial`` costs about 0.4 s, a third of a whole ``fracture run`` on a small mesh; the
hulls cost about 0.1 ms a cell.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from . import kernel
from .geometry import exact_classes, ragged_arange, unique_ints
from .model import F64, I64

#: neighbour candidates to start with (enough for almost every cell of random sites)
_FIRST_CANDIDATES = 32
#: corners of one cell closer than this × the cell's size are one corner (co-spherical sites)
_SAME_CORNER = 1e-10
#: ``_sound_all`` pads every cell's (corner, plane) distances to the largest cell's: at most this
#: many entries at once (a few float arrays of 32 MB), more in blocks of like cells
_SOUND_BLOCK = 1 << 22


#: the faces of the bounding box have neighbour ids -1 - f, f = 0..5 for +x, +y, +z, -x, -y, -z
BOX_NORMALS = np.vstack([np.eye(3), -np.eye(3)])


def voronoi(sites: F64, lo: F64, hi: F64) -> list[tuple[F64, I64]]:
    """(corners (v, 3), planes (p,) ascending) of the Voronoi cells of ``sites`` within the box
    [lo, hi] (which must hold every site): a plane is a neighbour's index, or -1 - f for face f
    of the box (``BOX_NORMALS[f] · x <= box_offsets(lo, hi)[f]``)."""
    n = len(sites)
    box_n = BOX_NORMALS
    box_o = box_offsets(lo, hi)
    d2 = np.sum((sites[:, None, :] - sites[None, :, :]) ** 2, axis=2)
    d2[np.arange(n), np.arange(n)] = np.inf
    take = min(n - 1, _FIRST_CANDIDATES)
    near = np.argpartition(d2, take - 1, axis=1)[:, :take] if take < n - 1 else np.argsort(d2, axis=1)[:, : n - 1]
    near = np.take_along_axis(near, np.argsort(np.take_along_axis(d2, near, axis=1), axis=1, kind="stable"), axis=1)
    candidates = [row for row in near]
    todo = np.arange(n)
    out: list[tuple[F64, I64] | None] = [None] * n
    while len(todo):
        cells = _dual_cells(sites, todo, [candidates[k] for k in todo.tolist()], box_n, box_o)
        # a site cuts a cell only if a corner lies beyond its bisector; only sites within twice
        # the farthest corner can (their bisector is nearer than that corner): test those
        n_c = np.array([len(c) for c, _ in cells], dtype=np.int64)
        c_owner = np.repeat(np.arange(len(todo)), n_c)
        rel = np.vstack([c for c, _ in cells]) - np.take(sites, todo[c_owner], axis=0)
        reach = np.zeros(len(todo))
        np.maximum.at(reach, c_owner, 4.0 * np.sum(rel * rel, axis=1))
        outside = d2[todo] <= reach[:, None]
        for row, k in enumerate(todo.tolist()):
            outside[row, candidates[k]] = False
        row_e, site_e = np.nonzero(outside)
        c_start = np.cumsum(n_c) - n_c
        per = n_c[row_e]
        pair = np.repeat(np.arange(len(row_e)), per)
        corner = c_start[row_e][pair] + ragged_arange(per)
        e = np.take(sites, site_e, axis=0) - np.take(sites, todo[row_e], axis=0)
        # (np.take: a fancy row index gathers several times slower; the same rows, laid out alike)
        along = np.einsum("ij,ij->i", np.take(rel, corner, axis=0), np.take(e, pair, axis=0))
        beyond = along > 0.5 * np.sum(e * e, axis=1)[pair] * (1 + 1e-12)
        redo = np.zeros(len(todo), dtype=bool)
        redo[row_e[pair[beyond]]] = True
        done = np.flatnonzero(~redo)
        sound = np.zeros(len(todo), dtype=bool)
        sound[done] = _sound_all(
            sites, todo[done], [cells[r] for r in done.tolist()], [candidates[k] for k in todo[done].tolist()], box_o
        )
        for row, k in enumerate(todo.tolist()):
            if redo[row]:
                ball = np.flatnonzero(d2[k] <= reach[row])
                candidates[k] = ball[np.argsort(d2[k, ball], kind="stable")]
            elif sound[row]:
                out[k] = cells[row]
            else:  # the kernel's hull folded (coplanar dual points): Qhull decides this cell
                out[k] = _qhull_cell(sites, k, candidates[k], box_o)
        todo = todo[redo]
    return [c for c in out if c is not None]


def _planes_all(sites: F64, ks: I64, cands: list[I64], box_o: F64) -> tuple[F64, F64, I64, I64]:
    """The planes of each cell (site ``ks[r]`` and its candidates ``cands[r]``), the box's faces
    first: normals (unscaled), offsets, ids (a candidate, or -1 - f for box face f), owner row."""
    nb = len(box_o)
    n_p = nb + np.array([len(c) for c in cands], dtype=np.int64)
    owner = np.repeat(np.arange(len(ks)), n_p)
    slot = ragged_arange(n_p)
    is_box = slot < nb
    ids = -1 - slot
    ids[~is_box] = np.concatenate(cands)
    s = np.take(sites, ks[owner], axis=0)
    other = np.take(sites, np.maximum(ids, 0), axis=0)
    n = other - s
    face = np.minimum(slot, nb - 1)
    normals = np.where(is_box[:, None], BOX_NORMALS[face], n)
    offsets = np.where(is_box, box_o[face], np.einsum("ij,ij->i", n, 0.5 * (other + s)))
    return normals, offsets, ids, owner


def _sound_all(
    sites: F64, ks: I64, cells: list[tuple[F64, I64]], cands: list[I64], box_o: F64
) -> npt.NDArray[np.bool_]:
    """Whether each cell (of site ``ks[r]``, from its candidates ``cands[r]``) is its planes'
    intersection: every corner inside every plane (the box's faces and the candidates'
    bisectors), on at least three of them, and the planes it lists exactly those that carry three
    corners. All cells at once, over every (corner, plane) pair of each cell: the corners and the
    planes padded to the most of any cell, so each cell's distances are one (corner, plane) block
    of whole-array arithmetic, no pair gathered (a padded plane lies infinitely far out, padded
    corners are masked)."""
    m = len(ks)
    if m == 0:
        return np.zeros(0, dtype=bool)
    nb = len(box_o)
    n_c = np.array([len(c) for c, _ in cells], dtype=np.int64)
    n_cand = np.array([len(c) for c in cands], dtype=np.int64) + nb
    if m > 1 and m * int(n_c.max()) * int(n_cand.max()) > _SOUND_BLOCK:
        return _sound_in_blocks(sites, ks, cells, cands, box_o, n_c, n_cand)
    normals, offsets, ids, p_owner = _planes_all(sites, ks, cands, box_o)
    n_p = np.bincount(p_owner, minlength=m)
    scale = np.sqrt(np.einsum("ij,ij->i", normals, normals))
    corners = np.vstack([c for c, _ in cells])
    c_start = np.cumsum(n_c) - n_c
    width_c, width_p = max(int(n_c.max()), 1), int(n_p.max())
    # the planes as (cell, slot) rows; a padded plane 0 · x <= inf holds every corner strictly
    p_slot = ragged_arange(n_p)
    normal_pad = np.zeros((3, m, width_p))
    offset_pad = np.full((m, width_p), np.inf)
    scale_pad = np.ones((m, width_p))
    id_pad = np.zeros((m, width_p), dtype=np.int64)
    for k in range(3):
        normal_pad[k, p_owner, p_slot] = normals[:, k]
    offset_pad[p_owner, p_slot] = offsets
    scale_pad[p_owner, p_slot] = scale
    id_pad[p_owner, p_slot] = ids
    c_owner = np.repeat(np.arange(m), n_c)
    c_slot = ragged_arange(n_c)
    corner_pad = np.zeros((3, m, width_c))
    for k in range(3):
        corner_pad[k, c_owner, c_slot] = corners[:, k]
    real = np.zeros((m, width_c), dtype=bool)
    real[c_owner, c_slot] = True
    # corner · normal summed as einsum("ij,ij->i") on this build sums three terms, (x + z) + y:
    # the same floats as before (checked), in an explicit order whatever the build
    dist = np.multiply(corner_pad[0][:, :, None], normal_pad[0][:, None, :])  # (cell, corner, plane)
    term = np.multiply(corner_pad[2][:, :, None], normal_pad[2][:, None, :])
    dist += term
    np.multiply(corner_pad[1][:, :, None], normal_pad[1][:, None, :], out=term)
    dist += term
    del term
    dist -= offset_pad[:, None, :]
    dist /= scale_pad[:, None, :]  # <= 0 inside
    starts = c_start[n_c > 0]
    size = np.ones(m)
    if len(starts):
        size[n_c > 0] = (np.maximum.reduceat(corners, starts) - np.minimum.reduceat(corners, starts)).max(axis=1)
    size[size == 0] = 1.0
    tol = 1e-9 * size
    ok = n_c >= 4
    worst = np.where(real, dist.max(axis=2), -np.inf).max(axis=1)
    ok &= worst <= tol
    on = np.abs(dist, out=dist) <= tol[:, None, None]
    on &= real[:, :, None]
    ok &= ~(real & (np.count_nonzero(on, axis=2) < 3)).any(axis=1)
    # the planes with three corners on them, against the planes each cell lists (ids are distinct
    # within a cell): the same count, and every listed one among them
    face = np.count_nonzero(on, axis=1) >= 3  # (cell, plane)
    width = len(sites) + nb + 1
    face_owner = np.nonzero(face)[0]
    got = face_owner * width + id_pad[face] + nb
    listed_owner = np.repeat(np.arange(m), [len(p) for _, p in cells])
    listed = listed_owner * width + (np.concatenate([p for _, p in cells]) if len(listed_owner) else 0) + nb
    ok &= np.count_nonzero(face, axis=1) == np.bincount(listed_owner, minlength=m)
    missing = listed_owner[~np.isin(listed, got)]
    ok[missing] = False
    return ok


def _sound_in_blocks(
    sites: F64, ks: I64, cells: list[tuple[F64, I64]], cands: list[I64], box_o: F64, n_c: I64, n_p: I64
) -> npt.NDArray[np.bool_]:
    """``_sound_all`` over blocks of cells of like size (``n_c`` corners, at most ``n_p`` planes
    each), each block's padded (cell, corner, plane) arrays within ``_SOUND_BLOCK`` entries (or
    one cell): one cell far larger than the rest (clustered sites) would pad every cell to its
    size. A cell's verdict is its own rows' arithmetic whatever it is padded to."""
    order = np.argsort(n_c * n_p, kind="stable")
    out = np.empty(len(ks), dtype=bool)
    start = 0
    while start < len(order):
        end, wide_c, wide_p = start + 1, int(n_c[order[start]]), int(n_p[order[start]])
        while end < len(order):
            c, p = max(wide_c, int(n_c[order[end]])), max(wide_p, int(n_p[order[end]]))
            if (end + 1 - start) * c * p > _SOUND_BLOCK:
                break
            end, wide_c, wide_p = end + 1, c, p
        idx = order[start:end]
        out[idx] = _sound_all(sites, ks[idx], [cells[i] for i in idx], [cands[i] for i in idx], box_o)
        start = end
    return out


def _qhull_cell(sites: F64, k: int, cand: I64, box_o: F64) -> tuple[F64, I64]:
    """The cell by Qhull's half-space intersection (imported only for this rare case)."""
    from scipy.spatial import HalfspaceIntersection

    normals, offsets, ids, _ = _planes_all(sites, np.array([k]), [cand], box_o)
    hs = HalfspaceIntersection(np.hstack([normals, -offsets[:, None]]), sites[k])
    corners = np.asarray(hs.intersections, dtype=np.float64)
    size = float(np.ptp(corners, axis=0).max()) or 1.0
    first, _ = exact_classes(np.round(corners / (_SAME_CORNER * size)))
    corners = corners[np.sort(first)]
    dist = np.abs(corners @ normals.T - offsets) / np.linalg.norm(normals, axis=1)
    faces = ids[(dist <= 1e-9 * size).sum(axis=0) >= 3]
    return corners, np.sort(faces).astype(np.int64)


def _dual_cells(sites: F64, todo: I64, candidates: list[I64], box_n: F64, box_o: F64) -> list[tuple[F64, I64]]:
    """One hull per site (its candidates' bisectors and the box's faces), then every cell's
    corners at once."""
    m = len(todo)
    take = np.array([len(c) for c in candidates], dtype=np.int64)
    per = take + len(box_o)
    owner = np.repeat(np.arange(m), per)
    slot = ragged_arange(per)
    is_box = slot < len(box_o)
    cand = -1 - slot  # the box's faces first
    rows = np.flatnonzero(~is_box)
    cand[rows] = np.concatenate(candidates) if m else np.zeros(0, np.int64)
    s = np.take(sites, todo[owner], axis=0)
    dual = np.empty((len(owner), 3))
    rel = np.take(sites, cand[rows], axis=0) - np.take(s, rows, axis=0)
    dual[rows] = rel / (0.5 * np.sum(rel * rel, axis=1))[:, None]  # n / d: n = rel / |rel|, d = |rel| / 2
    b = np.flatnonzero(is_box)
    face = slot[b]
    dual[b] = box_n[face] / (box_o[face] - np.einsum("ij,ij->i", box_n[face], s[b]))[:, None]
    starts = np.cumsum(per) - per
    hull_pos: list[F64] = []
    hull_tri: list[I64] = []
    for r in range(m):
        pos, tri = kernel.positions_and_faces(kernel.hull(dual[starts[r] : starts[r] + per[r]]))
        hull_pos.append(pos)
        hull_tri.append(tri)
    # which plane each hull corner is: the hull keeps its input points, bit for bit
    n_pos = np.array([len(p) for p in hull_pos], dtype=np.int64)
    pos_owner = np.repeat(np.arange(m), n_pos)
    both = np.empty((len(owner) + len(pos_owner), 4))
    both[: len(owner), 0] = owner
    both[: len(owner), 1:] = dual
    both[len(owner) :, 0] = pos_owner
    both[len(owner) :, 1:] = np.vstack(hull_pos)
    first, inverse = exact_classes(both)
    of_pos = first[inverse[len(owner) :]]  # the plane row each hull corner is
    which = cand[of_pos]
    pos_start = np.cumsum(n_pos) - n_pos
    n_tri = np.array([len(t) for t in hull_tri], dtype=np.int64)
    tri_owner = np.repeat(np.arange(m), n_tri)
    tri = np.vstack(hull_tri) + pos_start[tri_owner][:, None]
    # a corner is where three planes meet; computed from what it is, in one order, so every cell
    # that has it has the very same point: the sphere through four sites, or the point on the
    # box's faces equidistant from the sites (the lowest site's bisectors with the others)
    corners = canonical_corners(sites, np.column_stack([todo[tri_owner], which[tri]]), box_n, box_o)
    # one corner per facet: merge the triangles of a facet (co-spherical sites) within a tolerance
    lo = np.full((m, 3), np.inf)
    hi = np.full((m, 3), -np.inf)
    np.minimum.at(lo, tri_owner, corners)
    np.maximum.at(hi, tri_owner, corners)
    size = np.maximum((hi - lo).max(axis=1), 1e-300)
    key = np.round(corners / (_SAME_CORNER * size[tri_owner])[:, None])
    first_c, _ = exact_classes(np.column_stack([tri_owner.astype(np.float64), key]))
    keep = np.sort(first_c)
    c_owner, c_pos = tri_owner[keep], corners[keep]
    c_start = np.searchsorted(c_owner, np.arange(m + 1))
    # each cell's distinct planes, ascending: one int64 key per (cell, plane id >= -nb) pair
    width = len(sites) + len(box_o)
    nb_key = unique_ints(pos_owner * width + (which + len(box_o)))
    nb_owner = nb_key // width
    nb_plane = nb_key - nb_owner * width - len(box_o)
    nb_start = np.searchsorted(nb_owner, np.arange(m + 1))
    out: list[tuple[F64, I64]] = []
    for r in range(m):
        corners_r: F64 = np.asarray(c_pos[c_start[r] : c_start[r + 1]], dtype=np.float64)
        planes_r: I64 = np.asarray(nb_plane[nb_start[r] : nb_start[r + 1]], dtype=np.int64)
        out.append((corners_r, planes_r))
    return out


def canonical_corners(sites: F64, ids: I64, box_n: F64, box_o: F64) -> F64:
    """The corner of each row of four plane ids (k, 4): the cell's own site and three planes, each
    a site (its bisector with the cell's site) or -1 - f (box face f). The same point for every
    ordering of the same four ids."""
    ids = np.sort(ids, axis=1)  # box faces (negative) first, then sites in order
    n_box = np.sum(ids < 0, axis=1)
    out = np.empty((len(ids), 3))
    quad = n_box == 0
    if quad.any():
        out[quad] = circumcentres(np.take(sites, ids[quad], axis=0))
    rest = np.flatnonzero(~quad)
    if len(rest):
        normals = np.empty((len(rest), 3, 3))
        offsets = np.empty((len(rest), 3))
        r_ids, r_box = ids[rest], n_box[rest]
        for row in range(3):  # plane row: a box face while there are any, then bisectors a0-a_t
            is_box = row < r_box
            face = np.where(is_box, -1 - r_ids[:, row], 0)
            a0 = r_ids[np.arange(len(rest)), np.minimum(r_box, 3)]
            other = r_ids[:, np.minimum(row + 1, 3)]
            a, b = sites[np.maximum(a0, 0)], sites[np.maximum(other, 0)]
            n = b - a
            o = np.einsum("ij,ij->i", n, 0.5 * (a + b))
            normals[:, row] = np.where(is_box[:, None], box_n[face], n)
            offsets[:, row] = np.where(is_box, box_o[face], o)
        out[rest] = np.linalg.solve(normals, offsets[:, :, None])[:, :, 0]
    return out


def box_offsets(lo: F64, hi: F64) -> F64:
    return np.concatenate([hi, -lo])


def circumcentres(tets: F64) -> F64:
    """Centres (k, 3) of the spheres through the four points of each tetrahedron (k, 4, 3)."""
    a = tets[:, 0]
    e = tets[:, 1:] - a[:, None, :]  # (k, 3, 3)
    rhs = 0.5 * np.einsum("kij,kij->ki", e, e)
    return a + np.linalg.solve(e, rhs[:, :, None])[:, :, 0]


def halfspace_vertices(normals: F64, offsets: F64, inner: F64) -> F64 | None:
    """Corners of {x : normals · x <= offsets} (a bounded intersection), or None when ``inner``
    is not strictly inside: the polar dual of the hull of normals / (offsets - normals · inner)."""
    depth = offsets - normals @ inner
    if np.any(depth <= 1e-12):
        return None
    dual = normals / depth[:, None]
    pos, tri = kernel.positions_and_faces(kernel.hull(dual))
    if len(tri) == 0:
        return None
    # each facet m · q = 1 of the hull is the corner inner + m
    a, b, c = pos[tri[:, 0]], pos[tri[:, 1]], pos[tri[:, 2]]
    m = np.linalg.solve(np.stack([a, b, c], axis=1), np.ones((len(tri), 3, 1)))[:, :, 0]
    corners = inner + m
    size = float(np.ptp(corners, axis=0).max()) or 1.0
    first, _ = exact_classes(np.round(corners / (_SAME_CORNER * size)))
    return np.asarray(corners[np.sort(first)], dtype=np.float64)

"""Band: which triangles need cutting at all.

A triangle whose three corners lie strictly inside one convex cell lies wholly
inside it, so the cut leaves it as it is. Such "pure" triangles form patches;
only the band of the other triangles, near the cell faces, meets a cut plane.

The geometry kernel still needs a closed solid, so every patch is replaced by a
fan from the centre of each of its boundary loops. The fan lies in the convex
hull of the loop, which lies strictly inside the patch's convex cell: it never
meets a cell face and does not change which points of any cell face are inside
the solid. So ``(band + fans) ∩ cell`` has exactly the cut faces and clipped
band triangles of ``mesh ∩ cell``, and the fans come out untouched; putting the
patches back in place of their fans gives the exact piece. The booleans then
see the band (a few per cent of a large mesh) instead of the whole mesh.

A noisy cell (``noise.py``) is not convex, but the convex cell with each plane moved in by
the largest displacement of its face lies inside it, and that is the cell a corner must be
strictly inside here: the argument above holds with that convex cell in place of the cell.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .cells import Cell
from .geometry import bounds, components, edge_key, edge_runs, ragged_arange, stable_order
from .model import F64, I64, Surface

#: a patch is worth replacing only when it saves the kernel this many triangles
_MIN_PURE_FRACTION = 0.15


@dataclass
class Band:
    """The triangles that need cutting, and the patches that do not.

    band_faces   : (b,) int64 indices into ``surface.faces`` of triangles to cut
    fan_faces    : (f, 3) int64 fan triangles; an index n + l (n surface vertices) is loop centre l
    fan_loop     : (f,) int64 the loop each fan triangle closes
    loop_centres : (l, 3) float64
    loop_patch   : (l,) int64 the patch each loop bounds
    patch_faces  : list of int64 arrays, the surface faces of each patch
    patch_cell   : (p,) int64 position in ``cells`` of each patch's cell
    patch_fans   : (p,) int64 number of fan triangles that close each patch
    """

    band_faces: I64
    fan_faces: I64
    fan_loop: I64
    loop_centres: F64
    loop_patch: I64
    patch_faces: list[I64]
    patch_cell: I64
    patch_fans: I64 = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    @property
    def trivial(self) -> bool:
        return len(self.patch_faces) == 0


def no_band(surface: Surface) -> Band:
    """Every triangle is cut (the plain boolean per cell)."""
    empty = np.zeros(0, dtype=np.int64)
    return Band(
        band_faces=np.arange(len(surface.faces), dtype=np.int64),
        fan_faces=np.zeros((0, 3), dtype=np.int64),
        fan_loop=empty,
        loop_centres=np.zeros((0, 3)),
        loop_patch=empty,
        patch_faces=[],
        patch_cell=empty,
    )


def find_band(surface: Surface, cells: list[Cell], margin: float) -> Band:
    """Split the surface into the band and the patches of triangles inside one cell.

    ``margin``: a corner counts as inside a cell only this far (world units)
    from each of its planes, so fans stay clear of every cell face.
    """
    positions = surface.positions
    n = len(positions)
    welded = surface.weld[surface.faces]
    m = len(welded)
    if m == 0 or len(cells) < 2:
        return no_band(surface)
    reps = np.flatnonzero(surface.weld == np.arange(n))  # faces index only these after welding
    label = vertex_cells(positions, reps, cells, margin)
    corner = label[welded]
    pure = (corner[:, 0] >= 0) & (corner[:, 0] == corner[:, 1]) & (corner[:, 1] == corner[:, 2])
    # a triangle with a repeated corner pairs its own edges: leave it to the kernel
    pure &= (welded[:, 0] != welded[:, 1]) & (welded[:, 1] != welded[:, 2]) & (welded[:, 2] != welded[:, 0])
    if pure.sum() < _MIN_PURE_FRACTION * m:
        return no_band(surface)

    # half-edges and their twins (a validated surface is closed: every edge has exactly two faces)
    start = welded.reshape(-1)
    end = welded[:, [1, 2, 0]].reshape(-1)
    face_of = np.repeat(np.arange(m, dtype=np.int64), 3)
    order, _, first = edge_runs(edge_key(start, end, n))
    count = np.diff(np.append(first, len(order)))
    twin = np.full(3 * m, -1, dtype=np.int64)
    # an edge with exactly two half-edges pairs them; anything else (degenerate, odd) stays in the band
    two = first[count == 2]
    twin[order[two]] = order[two + 1]
    twin[order[two + 1]] = order[two]
    pure[face_of[twin < 0]] = False

    # patches must meet their band along simple loops: drop pure faces around pinch vertices
    while True:
        twin_face = face_of[np.maximum(twin, 0)]
        boundary = pure[face_of] & ~pure[twin_face]
        outgoing = np.bincount(start[boundary], minlength=n)
        pinch = outgoing > 1
        if not pinch.any():
            break
        pure[pinch[welded].any(axis=1)] = False
    if pure.sum() < _MIN_PURE_FRACTION * m:
        return no_band(surface)

    # patches: connected pure faces (twins of pure faces are pure only within the same cell)
    inner = pure[face_of] & pure[twin_face] & (face_of < twin_face)
    _, comp = components(m, face_of[inner], twin_face[inner])
    # a patch without boundary is a whole body inside one cell: the kernel takes it as it is
    # (it drops degenerate sheets that are closed only by index)
    bounded = np.zeros(m, dtype=bool)
    bounded[comp[face_of[boundary]]] = True
    pure &= bounded[comp]
    boundary &= pure[face_of]
    pure_faces = np.flatnonzero(pure)
    patch_of_comp, patch_of_face = np.unique(comp[pure_faces], return_inverse=True)
    n_patch = len(patch_of_comp)
    by_patch = np.argsort(patch_of_face, kind="stable")
    cuts = np.searchsorted(patch_of_face[by_patch], np.arange(n_patch + 1))
    patch_faces = [pure_faces[by_patch[cuts[p] : cuts[p + 1]]] for p in range(n_patch)]
    patch_cell = corner[pure_faces[by_patch[cuts[:-1]]], 0]
    face_patch = np.full(m, -1, dtype=np.int64)
    face_patch[pure_faces] = patch_of_face

    # loops: the boundary half-edges of the patches; no pinches, so each vertex starts one
    b_start, b_end = start[boundary], end[boundary]
    nodes, local = np.unique(np.concatenate([b_start, b_end]), return_inverse=True)
    a, b = local[: len(b_start)], local[len(b_start) :]
    n_loops, loop_of_node = components(len(nodes), a, b)
    loop_of_edge = loop_of_node[a]
    count = np.bincount(loop_of_node, minlength=n_loops).astype(np.float64)
    centres = np.stack(
        [np.bincount(loop_of_node, weights=positions[nodes, k], minlength=n_loops) / count for k in range(3)], axis=1
    )
    loop_patch = np.zeros(n_loops, dtype=np.int64)
    loop_patch[loop_of_edge] = face_patch[face_of[boundary]]
    fan = np.stack([b_start, b_end, n + loop_of_edge], axis=1)
    return Band(
        band_faces=np.flatnonzero(~pure),
        fan_faces=fan,
        fan_loop=loop_of_edge,
        loop_centres=centres,
        loop_patch=loop_patch,
        patch_faces=patch_faces,
        patch_cell=patch_cell.astype(np.int64),
        patch_fans=np.bincount(loop_patch[loop_of_edge], minlength=n_patch),
    )


def vertex_cells(positions: F64, used: I64, cells: list[Cell], margin: float) -> I64:
    """Position in ``cells`` of the cell each vertex lies inside by ``margin``, or -1.

    The nearest site's cell is the candidate (for Voronoi cells it is the cell), and the cell's
    own planes decide: gaps shrink cells, a noisy cell's planes count moved in by their
    displacement (the convex cell so shrunk lies inside it). A wrong candidate (cells that are not
    Voronoi, a site only nearly the nearest) only leaves the vertex unlabelled: its triangles are
    then cut, as any in the band.
    """
    label = np.full(len(positions), -1, dtype=np.int64)
    if len(used) == 0 or not cells:
        return label
    near = nearest_site(positions[used], np.array([c.site for c in cells]))
    order, sorted_near = stable_order(near)
    cuts = np.searchsorted(sorted_near, np.arange(len(cells) + 1))
    for k, cell in enumerate(cells):
        sel = used[order[cuts[k] : cuts[k + 1]]]
        if len(sel) == 0:
            continue
        # the distances plane by plane (rows of the transpose): the same values as the (vertex,
        # plane) array's, without an inner loop as short as the cell's planes
        depth = np.ascontiguousarray((np.take(positions, sel, axis=0) @ cell.normals.T).T)
        depth -= cell.offsets[:, None]
        depth += cell.displacement[:, None]
        label[sel[depth.max(axis=0) < -margin]] = k
    return label


#: points whose nearest site is found against all sites at once, in blocks of this many
_NEAREST_BLOCK = 4096
#: with more sites than this the nearest is looked for among the sites of nearby grid cells
_NEAREST_BRUTE_MAX = 16


def nearest_site(points: F64, sites: F64) -> I64:
    """The index of a nearest site of each point (the nearest, for up to ``_NEAREST_BRUTE_MAX``
    sites; else the nearest among the sites binned near it, which may miss by a little where a
    region holds no site: good enough for a candidate). No k-d tree: importing scipy.spatial
    costs about 0.4 s."""
    if len(sites) <= _NEAREST_BRUTE_MAX:
        return _nearest_of(points, sites, np.arange(len(sites)))
    # bounds and bins a column at a time (the same values; numpy's loops over rows of three cost
    # several times more)
    (s_lo, s_hi), (p_lo, p_hi) = bounds(sites), bounds(points)
    lo = np.minimum(s_lo, p_lo)
    span = np.maximum(np.maximum(s_hi, p_hi) - lo, 1e-300)
    per_axis = max(1, int(round((len(sites) / 4.0) ** (1 / 3))))  # about four sites a bin

    def bins(p: F64) -> I64:
        b = [np.clip(((p[:, k] - lo[k]) / span[k] * per_axis).astype(np.int64), 0, per_axis - 1) for k in range(3)]
        return np.asarray((b[0] * per_axis + b[1]) * per_axis + b[2], dtype=np.int64)

    site_order, site_sorted = stable_order(bins(sites))
    site_start = np.searchsorted(site_sorted, np.arange(per_axis**3 + 1))
    point_order, point_sorted = stable_order(bins(points))
    point_start = np.searchsorted(point_sorted, np.arange(per_axis**3 + 1))
    out = np.empty(len(points), dtype=np.int64)
    for b in np.flatnonzero(np.diff(point_start)).tolist():
        x, r = divmod(b, per_axis * per_axis)
        y, z = divmod(r, per_axis)
        # the sites of the bins around this one (a ring more where those hold none)
        for reach in range(1, per_axis + 1):
            near = [
                site_order[site_start[k] : site_start[k + 1]]
                for i in range(max(0, x - reach), min(per_axis, x + reach + 1))
                for j in range(max(0, y - reach), min(per_axis, y + reach + 1))
                for k in range(
                    max(0, z - reach) + (i * per_axis + j) * per_axis,
                    min(per_axis, z + reach + 1) + (i * per_axis + j) * per_axis,
                )
            ]
            ids = np.concatenate(near) if near else np.zeros(0, np.int64)
            if len(ids):
                break
        # a bin at a time: its arrays stay in the cache
        mine = point_order[point_start[b] : point_start[b + 1]]
        out[mine] = _nearest_pruned(np.take(points, mine, axis=0), sites[ids], ids)
    return out


#: ``_nearest_pruned`` splits its points into boxes of about this many
_PRUNE_BOX_POINTS = 32
#: relative slack on the bounds (far above the rounding of a squared distance)
_PRUNE_SLACK = 1e-9


def _nearest_pruned(points: F64, sites: F64, ids: I64) -> I64:
    """``_nearest_of(points, sites, ids)``, the same ids, measured to fewer sites: the points are
    split into small boxes, and a site is measured for a box's points only where its distance from
    the box is within the least farthest distance of any site from the box (with a slack far above
    the rounding of a distance). Every site at the least distance from a point is measured for it,
    in the sites' order, so the first least is the same site ``_nearest_of`` finds."""
    n = len(points)
    if n < 2 * _PRUNE_BOX_POINTS or len(sites) < 4:
        return _nearest_of(points, sites, ids)
    cols = [np.ascontiguousarray(points[:, k]) for k in range(3)]
    lo, hi = bounds(points)
    span = np.maximum(hi - lo, 1e-300)
    per = max(1, min(8, int(round((n / _PRUNE_BOX_POINTS) ** (1 / 3)))))
    b = np.zeros(n, dtype=np.int64)
    for k in range(3):
        b = b * per + np.clip(((cols[k] - lo[k]) / span[k] * per).astype(np.int64), 0, per - 1)
    order, box_sorted = stable_order(b)
    starts = np.flatnonzero(np.r_[True, box_sorted[1:] != box_sorted[:-1]])
    px, py, pz = (c[order] for c in cols)
    # per box and site: the least and the greatest squared distance from the box
    gap2 = np.zeros((len(starts), len(sites)))
    far2 = np.zeros((len(starts), len(sites)))
    for k, c in enumerate((px, py, pz)):
        blo, bhi = np.minimum.reduceat(c, starts)[:, None], np.maximum.reduceat(c, starts)[:, None]
        s = sites[:, k][None, :]
        gap2 += np.maximum(np.maximum(blo - s, s - bhi), 0.0) ** 2
        far2 += np.maximum(np.abs(blo - s), np.abs(bhi - s)) ** 2
    reach = far2.min(axis=1) * (1 + _PRUNE_SLACK) + 1e-300  # (+: squares that underflow)
    if not np.isfinite(reach).all():  # a coordinate that is not a finite number: no box to prune by
        return _nearest_of(points, sites, ids)
    keep = gap2 * (1 - _PRUNE_SLACK) <= reach[:, None]
    kept_n = keep.sum(axis=1)
    kept_site = np.nonzero(keep)[1]  # box by box, in site order
    kept_start = np.cumsum(kept_n) - kept_n
    # a box that keeps one site: that is its points' nearest
    box_n = np.diff(np.r_[starts, n])
    point_n = np.repeat(kept_n, box_n)
    out = np.empty(n, dtype=np.int64)
    alone = point_n == 1
    out[order[alone]] = ids[kept_site[np.repeat(kept_start, box_n)[alone]]]
    rest = np.flatnonzero(~alone)
    if len(rest) == 0:
        return out
    # every other point against its box's sites, as ``_nearest_of`` measures them
    point_n = point_n[rest]
    pair_point = np.repeat(rest, point_n)
    rest_start = np.repeat(kept_start, np.where(kept_n == 1, 0, box_n))  # each other point's box's first
    site = kept_site[np.repeat(rest_start, point_n) + ragged_arange(point_n)]
    sx, sy, sz = (np.ascontiguousarray(sites[:, k]) for k in range(3))
    d = (px[pair_point] - sx[site]) ** 2 + (py[pair_point] - sy[site]) ** 2
    d += (pz[pair_point] - sz[site]) ** 2
    first_pair = np.cumsum(point_n) - point_n
    least = np.repeat(np.minimum.reduceat(d, first_pair), point_n)
    first = np.minimum.reduceat(np.where(d == least, np.arange(len(d)), len(d)), first_pair)
    if np.any(first == len(d)):  # a distance that is not a number: measure every site
        return _nearest_of(points, sites, ids)
    out[order[rest]] = ids[site[first]]
    return out


def _nearest_of(points: F64, sites: F64, ids: I64) -> I64:
    """The nearest of ``sites`` to each point, against all of them, in blocks (no BLAS: the
    distances are the same bits in every process)."""
    out = np.empty(len(points), dtype=np.int64)
    sx, sy, sz = (np.ascontiguousarray(sites[:, k]) for k in range(3))
    for a in range(0, len(points), _NEAREST_BLOCK):
        p = points[a : a + _NEAREST_BLOCK]
        d = (p[:, 0:1] - sx) ** 2 + (p[:, 1:2] - sy) ** 2 + (p[:, 2:3] - sz) ** 2
        out[a : a + len(p)] = ids[np.argmin(d, axis=1)]
    return out

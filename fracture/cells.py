"""Convex Voronoi cells of the sites, bounded by guard sites around a box.

One Qhull call for all cells. 26 guard sites far outside the box (around its
centre, on a slightly jittered 3×3×3 grid) bound every real cell; a cell may
reach past the box, which changes nothing since the mesh lies inside it.
(Mirroring every site across the box faces bounds the cells by the box
exactly, but makes every pair of sites co-circular with its mirrors, and
Qhull was 10× slower on that: 30 ms against 3.5 ms at 100 sites.)
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from scipy.spatial import HalfspaceIntersection, QhullError, Voronoi

from .errors import EngineError, OptionsError
from .model import F64, I64

BOX_FACE = -1  # neighbour id of a cell face towards a guard site (outside the box)

#: guard directions: the 3×3×3 grid without its centre, jittered by a fixed amount so no
#: four guards are co-spherical with a site by construction
_GUARDS = np.array([p for p in itertools.product((-1.0, 0.0, 1.0), repeat=3) if any(p)]) + np.random.default_rng(
    20261213
).uniform(-0.05, 0.05, (26, 3))
#: guards sit this many box half-diagonals from the centre: every point of the box is nearer some site
_GUARD_DISTANCE = 4.0


@dataclass
class Cell:
    """One convex cell.

    site       : (3,) float64
    vertices   : (v, 3) float64 corners of the convex polytope
    normals    : (p, 3) float64 unit outward plane normals
    offsets    : (p,) float64, plane i is normals[i] · x = offsets[i]
    neighbours : (p,) int64 site index across each plane, or BOX_FACE
    """

    index: int
    site: F64
    vertices: F64
    normals: F64
    offsets: F64
    neighbours: I64

    @property
    def lo(self) -> F64:
        return self.vertices.min(axis=0)

    @property
    def hi(self) -> F64:
        return self.vertices.max(axis=0)


def voronoi_cells(sites: F64, lo: F64, hi: F64, gap: float = 0.0) -> list[Cell]:
    """Cells of ``sites``, covering the box [lo, hi]; with ``gap`` each face moves in by gap / 2."""
    k = len(sites)
    if k < 2:
        raise OptionsError("need at least two sites", field="pieces")
    centre = 0.5 * (lo + hi)
    radius = 0.5 * float(np.linalg.norm(hi - lo)) or 1.0
    pts = np.vstack([sites, centre + _GUARDS * (_GUARD_DISTANCE * radius)])
    try:
        vor = Voronoi(pts)
    except QhullError as exc:
        raise EngineError(f"Voronoi diagram failed: {str(exc).splitlines()[0]}") from None
    # planes of each real cell from Voronoi ridges
    ridges = np.asarray(vor.ridge_points, dtype=np.int64)
    real = ridges[(ridges[:, 0] < k) | (ridges[:, 1] < k)]
    a = np.concatenate([real[:, 0], real[:, 1]])
    b = np.concatenate([real[:, 1], real[:, 0]])
    keep = a < k
    a, b = a[keep], b[keep]
    order = np.lexsort((b, a))
    a, b = a[order], b[order]
    starts = np.searchsorted(a, np.arange(k + 1))
    d = pts[b] - sites[a]
    all_normals = d / np.linalg.norm(d, axis=1, keepdims=True)
    all_offsets = np.einsum("ij,ij->i", all_normals, 0.5 * (pts[b] + sites[a]))
    all_neighbours = np.where(b < k, b, BOX_FACE)
    cells: list[Cell] = []
    for i in range(k):
        span = slice(starts[i], starts[i + 1])
        normals, offsets, neighbours = all_normals[span], all_offsets[span], all_neighbours[span]
        region = vor.regions[vor.point_region[i]]
        if -1 in region or not region:
            raise EngineError(f"Voronoi cell {i} is unbounded")
        verts = vor.vertices[region]
        if gap > 0:
            inner = neighbours != BOX_FACE
            offsets = offsets - np.where(inner, gap / 2, 0.0)
            verts = _halfspace_vertices(normals, offsets, sites[i])
            if verts is None:
                continue  # the gap swallowed the whole cell
        cells.append(Cell(i, sites[i], verts, normals, offsets, neighbours))
    return cells


def clipped_vertices(cell: Cell, lo: F64, hi: F64) -> F64:
    """Corners of the cell ∩ the box [lo, hi] (padded by 1e-3): cells reach far past the mesh."""
    if np.all(cell.lo >= lo) and np.all(cell.hi <= hi):
        return cell.vertices
    pad = 1e-3 * float(np.max(hi - lo))
    eye = np.eye(3)
    normals = np.vstack([cell.normals, eye, -eye])
    offsets = np.concatenate([cell.offsets, hi + pad, -(lo - pad)])
    verts = _halfspace_vertices(normals, offsets, np.clip(cell.site, lo, hi))
    # no interior point at hand: keep the whole cell (correct, only slower)
    return cell.vertices if verts is None else verts


def _halfspace_vertices(normals: F64, offsets: F64, inner: F64) -> F64 | None:
    """Corners of {x : normals · x <= offsets}, or None when ``inner`` is not strictly inside."""
    if np.any(offsets - normals @ inner <= 1e-12):
        return None  # e.g. the site within gap / 2 of a face: nothing left
    try:
        hs = HalfspaceIntersection(np.hstack([normals, -offsets[:, None]]), inner)
    except QhullError:
        return None
    return np.asarray(hs.intersections, dtype=np.float64)

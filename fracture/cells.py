"""Convex Voronoi cells of the sites, clipped to a box around the mesh and the sites.

One Qhull call for all cells: every site is mirrored across the six faces of
the box, which bounds every real cell exactly by the box (a cell's mirror
neighbours put their bisector on the box face).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import HalfspaceIntersection, QhullError, Voronoi

from .errors import EngineError, OptionsError
from .model import F64, I64

BOX_FACE = -1  # neighbour id of a cell face that lies on the bounding box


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
    """Cells of ``sites`` inside the box [lo, hi]; with ``gap`` each face moves in by gap / 2."""
    k = len(sites)
    if k < 2:
        raise OptionsError("need at least two sites", field="pieces")
    mirrored = [sites]
    for axis in range(3):
        for bound in (lo[axis], hi[axis]):
            m = sites.copy()
            m[:, axis] = 2 * bound - m[:, axis]
            mirrored.append(m)
    pts = np.vstack(mirrored)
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
    cells: list[Cell] = []
    for i in range(k):
        nb = b[starts[i] : starts[i + 1]]
        other = pts[nb]
        d = other - sites[i]
        normals = d / np.linalg.norm(d, axis=1, keepdims=True)
        offsets = np.einsum("ij,ij->i", normals, 0.5 * (other + sites[i]))
        region = vor.regions[vor.point_region[i]]
        if -1 in region or not region:
            raise EngineError(f"Voronoi cell {i} is unbounded")
        verts = vor.vertices[region]
        neighbours = np.where(nb < k, nb, BOX_FACE)
        if gap > 0:
            inner = neighbours != BOX_FACE
            offsets = offsets - np.where(inner, gap / 2, 0.0)
            verts = _halfspace_vertices(normals, offsets, sites[i], gap)
            if verts is None:
                continue  # the gap swallowed the whole cell
        cells.append(Cell(i, sites[i], verts, normals, offsets, neighbours))
    return cells


def _halfspace_vertices(normals: F64, offsets: F64, site: F64, gap: float) -> F64 | None:
    inside = offsets - normals @ site
    if np.any(inside <= 1e-12):
        return None  # the site itself is within gap / 2 of a face: nothing left
    try:
        hs = HalfspaceIntersection(np.hstack([normals, -offsets[:, None]]), site)
    except QhullError:
        return None
    return np.asarray(hs.intersections, dtype=np.float64)

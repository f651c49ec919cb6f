"""Point-in-solid queries by ray parity, accelerated by a 2D grid over the triangles.

Used to place sites inside the volume (not just its bounding box). A vertical
ray from each point counts the triangles above it; random points hit an edge
with probability zero, so no tie-breaking is needed for sampling.
"""

from __future__ import annotations

import numpy as np

from .geometry import ragged_arange, stable_order
from .model import F64, I64

#: on a large mesh, queries of at most this many points skip the grid: they sweep the triangles
#: against the points sorted by x instead (400 points on a 328k-triangle mesh: 0.32 s with the grid
#: built for them, 0.13 s; on small meshes the grid is the faster one)
_SWEEP_MAX_POINTS = 4096
_SWEEP_MIN_TRIANGLES = 50_000


class InsideTest:
    """Reusable parity test for one closed mesh; the grid is built on the first large query."""

    def __init__(self, positions: F64, faces: I64) -> None:
        self._mesh: tuple[F64, I64] | None = (positions, faces)

    def _build(self) -> None:
        assert self._mesh is not None
        positions, faces = self._mesh
        self._mesh = None
        tri = np.take(positions, faces, axis=0)  # (np.take: a fancy row index gathers several times slower)
        self.tri = tri
        lo, hi = tri[:, :, :2].min(axis=1), tri[:, :, :2].max(axis=1)
        self.lo, self.hi = positions[:, :2].min(axis=0), positions[:, :2].max(axis=0)
        span = np.maximum(self.hi - self.lo, 1e-300)
        g = int(np.clip(np.sqrt(len(faces)) / 2, 1, 512))
        self.g = g
        self.cell = span / g
        c0 = np.clip(((lo - self.lo) / self.cell).astype(np.int64), 0, g - 1)
        c1 = np.clip(((hi - self.lo) / self.cell).astype(np.int64), 0, g - 1)
        nx, ny = c1[:, 0] - c0[:, 0] + 1, c1[:, 1] - c0[:, 1] + 1
        count = nx * ny
        tri_id = np.repeat(np.arange(len(faces)), count)
        k = ragged_arange(count)
        cx = c0[tri_id, 0] + k % nx[tri_id]
        cy = c0[tri_id, 1] + k // nx[tri_id]
        key = cx * g + cy
        order, sorted_key = stable_order(key)
        self.sorted_tri = tri_id[order]
        self.starts = np.searchsorted(sorted_key, np.arange(g * g + 1))

    def __call__(self, points: F64) -> np.ndarray:
        points = np.asarray(points, dtype=np.float64)
        if self._mesh is not None and len(points) <= _SWEEP_MAX_POINTS and len(self._mesh[1]) >= _SWEEP_MIN_TRIANGLES:
            return self._sweep(points)
        if self._mesh is not None:
            self._build()
        out = np.zeros(len(points), dtype=bool)
        xy = points[:, :2]
        ok = np.all((xy >= self.lo) & (xy <= self.hi), axis=1)
        idx = np.flatnonzero(ok)
        if len(idx) == 0:
            return out
        c = np.clip(((xy[idx] - self.lo) / self.cell).astype(np.int64), 0, self.g - 1)
        key = c[:, 0] * self.g + c[:, 1]
        a, b = self.starts[key], self.starts[key + 1]
        n = b - a
        pt = np.repeat(idx, n)
        cand = self.sorted_tri[np.repeat(a, n) + ragged_arange(n)]
        return _parity(np.take(self.tri, cand, axis=0), points, pt)

    def _sweep(self, points: F64) -> np.ndarray:
        """The same parity, for a few points: each triangle meets the points in its x-range."""
        assert self._mesh is not None
        positions, faces = self._mesh
        if len(points) == 0 or len(faces) == 0:
            return np.zeros(len(points), dtype=bool)
        x = positions[:, 0][faces]
        by_x = np.argsort(points[:, 0], kind="stable")
        xs = points[by_x, 0]
        first = np.searchsorted(xs, x.min(axis=1), side="left")
        n = np.searchsorted(xs, x.max(axis=1), side="right") - first
        tri_id = np.repeat(np.arange(len(faces)), n)
        pt = by_x[np.repeat(first, n) + ragged_arange(n)]
        y = positions[:, 1][faces[tri_id]]
        near = (y.min(axis=1) <= points[pt, 1]) & (points[pt, 1] <= y.max(axis=1))
        tri_id, pt = tri_id[near], pt[near]
        return _parity(np.take(positions, faces[tri_id], axis=0), points, pt)


def _parity(t: F64, points: F64, pt: I64) -> np.ndarray:
    """Whether each point has an odd number of crossings: triangle t[i] (k, 3, 3) above point pt[i]."""
    p = np.take(points, pt, axis=0)
    # barycentric coordinates of p.xy in the projected triangle
    v0, v1, v2 = t[:, 0, :2], t[:, 1, :2], t[:, 2, :2]
    d = (v1[:, 1] - v2[:, 1]) * (v0[:, 0] - v2[:, 0]) + (v2[:, 0] - v1[:, 0]) * (v0[:, 1] - v2[:, 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        w0 = ((v1[:, 1] - v2[:, 1]) * (p[:, 0] - v2[:, 0]) + (v2[:, 0] - v1[:, 0]) * (p[:, 1] - v2[:, 1])) / d
        w1 = ((v2[:, 1] - v0[:, 1]) * (p[:, 0] - v2[:, 0]) + (v0[:, 0] - v2[:, 0]) * (p[:, 1] - v2[:, 1])) / d
        w2 = 1 - w0 - w1
        hit = (d != 0) & (w0 >= 0) & (w1 >= 0) & (w2 >= 0)
        z = w0 * t[:, 0, 2] + w1 * t[:, 1, 2] + w2 * t[:, 2, 2]
        hit &= z > p[:, 2]
    crossings = np.bincount(pt[hit], minlength=len(points))
    return (crossings % 2) == 1

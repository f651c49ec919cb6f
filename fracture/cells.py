"""Cells: what the cut takes. Convex Voronoi cells of the sites, bounded by guard sites around a box;
and cells from a tiling (``tiling.py``: noisy Voronoi cells, slices, bricks), which may carry
their own surface.

One Qhull call for all Voronoi cells. 26 guard sites far outside the box (around its
centre, on a slightly jittered 3×3×3 grid) bound every real cell; a cell may
reach past the box, which changes nothing since the mesh lies inside it.
(Mirroring every site across the box faces bounds the cells by the box
exactly, but makes every pair of sites co-circular with its mirrors, and
Qhull was 10× slower on that: 30 ms against 3.5 ms at 100 sites.)

Every cell keeps one neighbour per plane. Where a face meets several cells across one plane
(a brick's top meets two bricks), the plane is listed once per neighbour with that
neighbour's polygon, and ``resolve_split_planes`` tells which a cut face lies on; the kernel
keeps the polygons apart (each plane's triangles are one face id), so no cut face straddles two.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from . import kernel
from .crackfans import CellFans
from .errors import OptionsError
from .geometry import unique_ints
from .model import F64, I64
from .tiling import BOX, Tiling
from .voronoi import BOX_NORMALS, box_offsets, halfspace_vertices, voronoi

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
    """One cell: a convex polytope, or (noisy cracks) a closed mesh near one.

    site         : (3,) float64
    vertices     : (v, 3) float64 corners of the convex polytope
    normals      : (p, 3) float64 unit outward plane normals
    offsets      : (p,) float64, plane i is normals[i] · x = offsets[i]
    neighbours   : (p,) int64 site index across each plane, or BOX_FACE
    surface      : the cell's own closed triangle mesh (vertices (n, 3), triangles (m, 3), the plane
                   of each triangle (m,)) where the convex hull of ``vertices`` is not the cell:
                   noisy faces, or faces split between several neighbours (bricks); None for a
                   plain convex cell
    displacement : (p,) float64, the largest distance the surface moves off each plane (0: flat).
                   The convex cell with every plane moved in by it lies inside the surface, and
                   the convex cell with every plane moved out by its largest value holds it
    polygons     : per plane, the face's corners (k, 3) in order (cells built from a tiling);
                   several planes may be one plane with a neighbour each (a brick's top face)
    fans         : noisy cells: the surface the kernel cuts with, the parts of the cracks clear of
                   the mesh's surface as fans, and how to put them back (``crackfans.py``); None
                   where the kernel takes ``surface`` as it is
    """

    index: int
    site: F64
    vertices: F64
    normals: F64
    offsets: F64
    neighbours: I64
    surface: tuple[F64, I64, I64] | None = None
    displacement: F64 = field(default_factory=lambda: np.zeros(0))
    polygons: list[F64] | None = None
    fans: CellFans | None = None

    def __post_init__(self) -> None:
        if len(self.displacement) != len(self.offsets):
            self.displacement = np.zeros(len(self.offsets))
        pts = self.vertices if self.surface is None else self.surface[0]
        self._lo = pts.min(axis=0)
        self._hi = pts.max(axis=0)
        self._groups: list[list[int]] | None = None if self.polygons is not None else []

    @property
    def lo(self) -> F64:
        return self._lo

    @property
    def hi(self) -> F64:
        return self._hi

    @property
    def noisy(self) -> bool:
        return bool(self.displacement.any())


def voronoi_cells(sites: F64, lo: F64, hi: F64, gap: float = 0.0) -> list[Cell]:
    """Cells of ``sites``, each clipped to the box [lo, hi] (which holds the mesh and the sites;
    its faces are ``BOX_FACE`` planes); with ``gap`` each face between cells moves in by gap / 2."""
    k = len(sites)
    if k < 2:
        raise OptionsError("need at least two sites", field="pieces")
    box_o = box_offsets(lo, hi)
    found = voronoi(sites, lo, hi)
    # every cell's planes at once (the same row-wise arithmetic as one cell at a time)
    counts = np.array([len(planes) for _, planes in found], dtype=np.int64)
    planes = np.concatenate([p for _, p in found]) if found else np.zeros(0, dtype=np.int64)
    owner = np.repeat(np.arange(len(found)), counts)
    across = planes >= 0
    other = np.take(sites, np.maximum(planes, 0), axis=0)  # (np.take: fancy row indices gather slower)
    own = np.take(sites, owner, axis=0)
    d = other - own
    length = np.linalg.norm(d, axis=1, keepdims=True)
    normals = np.divide(d, length, out=np.zeros_like(d), where=across[:, None])
    offsets = np.einsum("ij,ij->i", normals, 0.5 * (other + own))
    face = np.where(across, 0, -1 - planes)
    normals[~across] = BOX_NORMALS[face[~across]]
    offsets[~across] = box_o[face[~across]]
    neighbours = np.where(across, planes, BOX_FACE)
    if gap > 0:
        offsets -= np.where(across, gap / 2, 0.0)
    ends = np.cumsum(counts)
    cells: list[Cell] = []
    for i, (corners, _) in enumerate(found):
        first, last = int(ends[i] - counts[i]), int(ends[i])
        verts = corners
        if gap > 0:
            shrunk = halfspace_vertices(normals[first:last], offsets[first:last], sites[i])
            if shrunk is None:
                continue  # the gap swallowed the whole cell
            verts = shrunk
        cells.append(Cell(i, sites[i], verts, normals[first:last], offsets[first:last], neighbours[first:last]))
    return cells


def voronoi_guards(lo: F64, hi: F64) -> F64:
    """The guard sites that bound every real cell of the box [lo, hi]."""
    centre = 0.5 * (lo + hi)
    radius = 0.5 * float(np.linalg.norm(hi - lo)) or 1.0
    return np.asarray(centre + _GUARDS * (_GUARD_DISTANCE * radius), dtype=np.float64)


def clipped_vertices(cell: Cell, lo: F64, hi: F64) -> F64:
    """Points whose hull holds the cell ∩ the box [lo, hi] (padded by 1e-3): cells reach far past
    the mesh. A noisy cell's convex cell is first moved out by its largest displacement."""
    if np.all(cell.lo >= lo) and np.all(cell.hi <= hi):
        return cell.vertices if cell.surface is None else cell.surface[0]
    pad = 1e-3 * float(np.max(hi - lo))
    eye = np.eye(3)
    grow = float(cell.displacement.max(initial=0.0))
    normals = np.vstack([cell.normals, eye, -eye])
    offsets = np.concatenate([cell.offsets + grow, hi + pad, -(lo - pad)])
    verts = halfspace_vertices(normals, offsets, np.clip(cell.site, lo, hi))
    # no interior point at hand: keep the whole cell (correct, only slower)
    if verts is None:
        return cell.vertices if cell.surface is None else cell.surface[0]
    return verts


def cell_kernel_solid(cell: Cell) -> kernel.Manifold:
    """The noisy cell as the kernel cuts it: its cracks' clear parts as fans (``crackfans.py``)."""
    assert cell.fans is not None
    verts, tris, face_id = cell.fans.surface
    return kernel.solid(verts, tris, what=f"cell {cell.index} (with fans)", face_id=face_id)


def cell_solid(cell: Cell) -> kernel.Manifold:
    """The cell as a kernel solid: its own surface where it has one, else the hull of its corners."""
    if cell.surface is None:
        return kernel.hull(cell.vertices)
    # each plane's triangles one face for the kernel: a cut never re-triangulates across two of
    # them (the two halves of a brick's top face towards different bricks stay apart)
    verts, tris, plane = cell.surface
    return kernel.solid(verts, tris, what=f"cell {cell.index}", face_id=plane)


def tiling_cells(
    tiling: Tiling,
    surfaces: dict[int, tuple[F64, I64, I64]] | None = None,
    displacement: dict[int, F64] | None = None,
    fans: dict[int, CellFans] | None = None,
) -> list[Cell]:
    """The cells of a tiling, in index order: one plane per face, polygons as the faces' rings.

    ``surfaces``/``displacement``: a cell's own mesh and per-face displacement (noise.py), in the
    order of the cell's faces (sorted face ids); ``fans``: a noisy cell's surface for the kernel
    (crackfans.py).
    """
    out = []
    for c in sorted(tiling.cells):
        fids = sorted(tiling.cells[c])
        if not fids:
            continue
        rings, normals, offsets, neighbours = [], [], [], []
        for fid in fids:
            ring, normal, offset = tiling.oriented(fid, c)
            rings.append(np.array([tiling.points[v] for v in ring]))
            normals.append(normal)
            offsets.append(offset)
            across = tiling.neighbour(fid, c)
            neighbours.append(BOX_FACE if across == BOX else across)
        verts = np.array([tiling.points[v] for v in tiling.cell_vertices(c)])
        out.append(
            Cell(
                c,
                np.asarray(tiling.site.get(c, verts.mean(axis=0)), dtype=np.float64),
                verts,
                np.array(normals),
                np.array(offsets),
                np.array(neighbours, dtype=np.int64),
                surface=None if surfaces is None else surfaces.get(c),
                displacement=np.zeros(len(fids)) if displacement is None else displacement.get(c, np.zeros(len(fids))),
                polygons=rings,
                fans=None if fans is None else fans.get(c),
            )
        )
    return out


def plane_scores(h: F64, slot: I64, blocked: np.ndarray) -> F64:
    """Scores (lower is better) of each cut face's candidate planes on a noisy cell: its plane is
    the one that is farthest out at the face (max signed distance h) among its cell's planes.

    A displaced face stays where its own plane is the farthest out (inside the cell, its
    closest-plane region; outside, the region beyond its bisectors), so this holds where the
    nearest plane does not. ``h`` (f, w): signed distance to each plane; ``slot`` (f, w): which
    of the piece's cells each plane belongs to (-1: padding); ``blocked``: planes towards a cell
    of the same (merged) piece. Among cells, the one whose farthest plane is nearest wins.
    """
    score = np.full(h.shape, np.inf)
    for s in unique_ints(slot[slot >= 0]).tolist():
        mine = slot == s
        top = np.where(mine, h, -np.inf).max(axis=1, keepdims=True)
        best = mine & (h == top) & ~blocked
        score = np.where(best, np.abs(h), score)
    return score


def choose_planes(
    best: I64, centroid: F64, normals: F64, offsets: F64, neighbours: I64, owner: I64, cells_of: list[list[Cell]]
) -> I64:
    """The cut's plane for each cut face (``cut._tag_and_measure``), where the nearest one is not it.

    ``best`` (f,): the nearest outward plane of each face's piece; ``normals`` (f, w, 3),
    ``offsets`` (f, w), ``neighbours`` (f, w): each face's piece's stacked planes; ``owner``
    (f,): the piece (sorted); ``cells_of``: each piece's cells. Noisy pieces take the farthest
    plane out (``plane_scores``); a plane facing several neighbours takes the one whose polygon
    holds the face.
    """
    best = best.copy()
    bounds = np.searchsorted(owner, np.arange(len(cells_of) + 1))
    for k, cs in enumerate(cells_of):
        lo, hi = int(bounds[k]), int(bounds[k + 1])
        if lo == hi or not cs:
            continue
        if any(c.noisy for c in cs):
            width = normals.shape[1]
            slot = np.full(width, -1, dtype=np.int64)
            at = 0
            for s, c in enumerate(cs):
                slot[at : at + len(c.offsets)] = s
                at += len(c.offsets)
            own = np.isin(neighbours[lo], [c.index for c in cs]) & (slot >= 0)
            h = np.einsum("fj,fpj->fp", centroid[lo:hi], normals[lo:hi]) - offsets[lo:hi]
            scores = plane_scores(h, np.broadcast_to(slot, h.shape), np.broadcast_to(own, h.shape))
            best[lo:hi] = np.argmin(scores, axis=1)
        if any(_coplanar_groups(c) for c in cs):
            best[lo:hi] = resolve_split_planes(cs, best[lo:hi], centroid[lo:hi])
    return best


def resolve_split_planes(cells: list[Cell], plane: I64, points: F64) -> I64:
    """Each point's plane among the cells' stacked planes, moved to the coplanar one whose polygon
    holds it: where one plane of a cell faces several neighbours (a brick's top), the nearest
    plane is any of them, and the polygon decides. ``plane`` (f,) indexes the stacked planes."""
    plane = plane.copy()
    base = 0
    for cell in cells:
        p = len(cell.offsets)
        mine = np.flatnonzero((plane >= base) & (plane < base + p))
        if len(mine) and cell.polygons is not None:
            local = plane[mine] - base
            for group in _coplanar_groups(cell):
                sel = np.flatnonzero(np.isin(local, group))
                if len(sel) == 0:
                    continue
                depth = np.stack([_inside_depth(cell.polygons[g], cell.normals[g], points[mine[sel]]) for g in group])
                plane[mine[sel]] = base + np.asarray(group)[np.argmax(depth, axis=0)]
        base += p
    return plane


def _coplanar_groups(cell: Cell) -> list[list[int]]:
    """Groups of two or more planes of the cell that are one plane (its polygons tell them apart)."""
    if cell._groups is None:
        key: dict[tuple[float, ...], list[int]] = {}
        rounded = np.round(np.hstack([cell.normals, cell.offsets[:, None]]), 9).tolist()
        for i, row in enumerate(rounded):
            key.setdefault(tuple(row), []).append(i)
        cell._groups = [g for g in key.values() if len(g) > 1]
    return cell._groups


def _inside_depth(polygon: F64, normal: F64, points: F64) -> F64:
    """How far inside the convex polygon (CCW about ``normal``) each point's projection lies
    (negative outside): the least distance to its edge lines."""
    a = polygon
    b = np.roll(polygon, -1, axis=0)
    inward = np.cross(normal, b - a)
    length = np.linalg.norm(inward, axis=1)
    ok = length > 0
    inward = inward[ok] / length[ok, None]
    return np.asarray(np.einsum("pkj,kj->pk", points[:, None, :] - a[ok][None], inward).min(axis=1))

"""Built-in fracture patterns: reusable site sets and cell layouts in a unit frame.

The thesis's idea: artists make a few fracture patterns instead of
pre-fractured models, then place them on any mesh by point, scale and
rotation. The fixed patterns (shatter, splinter, chunks, slabs) are generated
once from their own seeds, so they are the same points in every request,
process and release. The parametric ones take parameters (``options.py``:
``BrickParams``, ``RadialParams``, ``SliceParams``, ``ClusteredParams``) and draw
their jitter from the job's seed:

- ``radial`` and ``clustered`` are Voronoi sites, like the fixed ones;
- ``slice`` and ``brick`` are not Voronoi at all: their cells are built directly as a
  ``tiling.Tiling`` (an arrangement of planes; boxes in running bond), which the cut
  takes like any other cells. A brick's top meets two bricks above: its top is two
  faces on one plane, one per brick (``cells.resolve_split_planes`` tells them apart).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np

from .errors import OptionsError
from .model import F64
from .options import PATTERN_PARAMS, BrickParams, ClusteredParams, RadialParams, SliceParams
from .tiling import BOX, Face, Tiling, box_tiling, renumbered


@dataclass(frozen=True)
class Placement:
    """Pattern frame -> engine frame: x = point + scale · rotation @ p."""

    point: F64
    scale: float
    rotation: F64  # (3, 3)

    def world(self, p: F64) -> F64:
        return np.asarray(self.point + (p * self.scale) @ self.rotation.T, dtype=np.float64)

    def plane(self, normal: F64, offset: float) -> tuple[F64, float]:
        """The plane ``normal · p = offset`` of the pattern frame, in the engine frame."""
        n = self.rotation @ normal
        return n, float(offset * self.scale + n @ self.point)


@dataclass(frozen=True)
class Pattern:
    """A built-in pattern: fixed sites (``build``), sites drawn from its parameters
    (``generate``), or cells built directly (``tile``)."""

    name: str
    description: str
    build: Callable[[np.random.Generator], F64] | None = None
    generate: Callable[[Any, np.random.Generator], F64] | None = None
    tile: Callable[[Any, np.random.Generator, Placement, F64, F64, float], Tiling] | None = None

    @property
    def parametric(self) -> bool:
        return self.build is None

    @property
    def points(self) -> F64:
        """The sites in the unit frame: a parametric pattern's with its default parameters and seed 0
        (the cells' centres for slice and brick)."""
        return _points(self.name)

    def describe(self) -> dict[str, object]:
        pts = self.points
        out: dict[str, object] = {
            "name": self.name,
            "description": self.description,
            "sites": len(pts),
            "extent": [round(float(x), 6) for x in np.abs(pts).max(axis=0)],
        }
        if self.parametric:
            out["params"] = PATTERN_PARAMS[self.name]().model_dump(mode="json")
            out["cells"] = "voronoi" if self.tile is None else "direct"
        return out


def _shatter(rng: np.random.Generator) -> F64:
    # Concentric shells: many small shards near the hit at the origin, few large ones outside.
    shells = [(0.06, 8), (0.18, 14), (0.4, 16), (0.75, 12), (1.0, 8)]
    pts = [np.zeros((1, 3))]
    for radius, count in shells:
        d = rng.normal(size=(count, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        pts.append(d * radius * rng.uniform(0.85, 1.15, size=(count, 1)))
    return np.vstack(pts)


def _splinter(rng: np.random.Generator) -> F64:
    # Sites on a tight hexagonal lattice across the grain (x, y), sparse along it (z):
    # the Voronoi cells come out long and thin along z, like splintered wood.
    pts = []
    for i in range(-3, 4):
        for j in range(-3, 4):
            x = (i + 0.5 * (j % 2)) * 0.28
            y = j * 0.28 * np.sqrt(3) / 2
            if x * x + y * y > 1.0:
                continue
            for k in range(3):
                z = (k - 1) * 0.9 + rng.uniform(-0.25, 0.25)
                pts.append((x + rng.uniform(-0.05, 0.05), y + rng.uniform(-0.05, 0.05), z))
    return np.asarray(pts, dtype=np.float64)


def _chunks(rng: np.random.Generator) -> F64:
    # A jittered 3×3×3 grid: blocky, similar-sized chunks, like stone.
    g = np.linspace(-0.67, 0.67, 3)
    base = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    return base + rng.uniform(-0.18, 0.18, size=base.shape)


def _slabs(rng: np.random.Generator) -> F64:
    # Layers along y with a few sites each: plates, like slate or a cracked floor.
    pts = []
    for layer, y in enumerate(np.linspace(-0.8, 0.8, 5)):
        for _ in range(4 + layer % 2):
            pts.append((rng.uniform(-0.9, 0.9), y + rng.uniform(-0.04, 0.04), rng.uniform(-0.9, 0.9)))
    return np.asarray(pts, dtype=np.float64)


def _radial(p: RadialParams, rng: np.random.Generator) -> F64:
    # glass: rays out of the point, rings growing by ``growth`` out to radius 1; the spacing of
    # each site (along its ring and to the next ring) scales its jitter. All sites lie in the
    # xy plane, so the cells run straight through the pane along z. A jitter of at least 0.1% of
    # the spacing keeps four sites from lying on one circle (a degenerate Voronoi vertex).
    radii = p.growth ** (np.arange(p.rings) - (p.rings - 1))
    pts = [np.zeros((1, 3))]
    for i, r in enumerate(radii):
        angle = 2 * np.pi * (np.arange(p.rays) + 0.5 * (i % 2)) / p.rays
        ring = np.stack([r * np.cos(angle), r * np.sin(angle), np.zeros(p.rays)], axis=1)
        spacing = min(2 * np.pi * r / p.rays, r - (radii[i - 1] if i else 0.0))
        jitter = max(p.jitter, 1e-3) * spacing
        ring[:, :2] += rng.uniform(-0.5, 0.5, size=(p.rays, 2)) * jitter
        pts.append(ring)
    return np.vstack(pts)


def _clustered(p: ClusteredParams, rng: np.random.Generator) -> F64:
    # clusters of sites (normal, ``spread`` wide) around centres spread in the unit ball, and
    # background sites spread through the unit cube
    centres = _in_ball(rng, p.clusters)
    pts = [c + rng.normal(scale=p.spread / 2, size=(p.per_cluster, 3)) for c in centres]
    pts.append(rng.uniform(-1.0, 1.0, size=(p.background, 3)))
    return np.vstack(pts)


def _in_ball(rng: np.random.Generator, count: int) -> F64:
    d = rng.normal(size=(count, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.asarray(d * rng.random((count, 1)) ** (1 / 3), dtype=np.float64)


def _slice(p: SliceParams, rng: np.random.Generator, place: Placement, lo: F64, hi: F64, gap: float) -> Tiling:
    # full planes: counts[a] - 1 along each axis a, evenly over [-1, 1], each shifted by up to
    # offset_jitter of the spacing and tilted by up to angle_jitter about a random axis across it
    eye = np.eye(3)
    tiling = box_tiling(lo, hi)
    for axis, count in enumerate(p.counts):
        spacing = 2.0 / count
        for k in range(1, count):
            offset = -1.0 + k * spacing + p.offset_jitter * spacing * rng.uniform(-1.0, 1.0)
            tilt = math.radians(p.angle_jitter) * rng.uniform(-1.0, 1.0)
            turn = rng.uniform(0.0, 2 * np.pi)
            across = eye[(axis + 1) % 3] * math.cos(turn) + eye[(axis + 2) % 3] * math.sin(turn)
            normal = eye[axis] * math.cos(tilt) + across * math.sin(tilt)
            # the plane through the jittered point on the axis: offset along the axis, tilted there
            tiling.split(*place.plane(normal, float(offset * normal[axis])))
    tiling.site = {}
    out = renumbered(tiling)
    return out.shrunk(gap) if gap > 0 else out


def _brick(p: BrickParams, rng: np.random.Generator, place: Placement, lo: F64, hi: F64, gap: float) -> Tiling:
    # courses along y, bricks along x in running bond (every other course shifted by ``bond``
    # lengths), wythes along z; ``mortar`` (and the job's gap) between the bricks. The bricks that
    # reach the box [lo, hi] are built; faces towards bricks not built are outer faces.
    length, height, depth = p.size
    corners = np.array([[hi[k] if c >> k & 1 else lo[k] for k in range(3)] for c in range(8)])
    local = ((corners - place.point) @ place.rotation) / place.scale
    p_lo, p_hi = local.min(axis=0), local.max(axis=0)
    c_range = range(math.floor(p_lo[1] / height), math.ceil(p_hi[1] / height))
    w_range = range(math.floor(p_lo[2] / depth), math.ceil(p_hi[2] / depth))

    def shift(c: int) -> float:
        return p.bond * (c % 2)

    def k_range(c: int) -> range:
        return range(math.floor(p_lo[0] / length - shift(c)), math.ceil(p_hi[0] / length - shift(c)))

    count = len(c_range) * len(w_range) * max((len(k_range(c)) for c in c_range), default=0)
    if count > MAX_CELLS:
        raise OptionsError(
            f"sites.pattern.params.size: bricks this small make about {count} cells over the mesh; "
            f"at most {MAX_CELLS}: use larger bricks or a larger sites.scale",
            field="sites.pattern.params.size",
        )
    shrink = (p.mortar * place.scale + gap) / 2.0  # engine units, each side
    m = shrink / place.scale  # the same in pattern units
    index: dict[tuple[int, int, int], int] = {}
    for c in c_range:
        for w in w_range:
            for k in k_range(c):
                index[(c, k, w)] = len(index)
    tiling = Tiling([], [], {i: set() for i in index.values()}, {}, float(np.max(hi - lo)) or 1.0)
    shared = m == 0
    ids: dict[tuple[float, float, float], int] = {}

    def vid(x: float, y: float, z: float, owner: int) -> int:
        key = (x, y, z) if shared else (x, y, z, owner)  # type: ignore[assignment]
        got = ids.get(key)  # type: ignore[arg-type]
        if got is None:
            got = tiling.add_point(place.world(np.array([x, y, z])))
            ids[key] = got  # type: ignore[index]
        return got

    def joints(c: int, x0: float, x1: float) -> list[float]:
        """The joints of course c strictly between x0 and x1."""
        s = shift(c)
        first = math.floor(x0 / length - s) + 1
        out = []
        j = first
        while (j + s) * length < x1:
            xj = (j + s) * length
            if xj > x0:
                out.append(xj)
            j += 1
        return out

    def face(
        corners: list[tuple[float, float, float]],
        extra: list[list[tuple[float, float, float]]],
        normal: F64,
        owner: int,
        across: int,
    ) -> None:
        """A rectangle from its corners counter-clockwise about ``normal`` and the points on each of
        its edges (edge i from corner i, in order along it), in the pattern frame."""
        ring = []
        for i, corner in enumerate(corners):
            ring.append(vid(*corner, owner))
            ring.extend(vid(*q, owner) for q in extra[i])
        centre = np.mean(corners, axis=0)
        n_w, off_w = place.plane(normal, float(normal @ centre))
        tiling.add_face(Face(ring, n_w, off_w, owner, across, shared, 2 * shrink if across != BOX else 0.0))

    eye = np.eye(3)
    for (c, k, w), i in index.items():
        s = shift(c)
        x0, x1 = (k + s) * length, (k + 1 + s) * length
        y0, y1 = c * height, (c + 1) * height
        z0, z1 = w * depth, (w + 1) * depth
        bx0, bx1, by0, by1, bz0, bz1 = x0 + m, x1 - m, y0 + m, y1 - m, z0 + m, z1 - m
        up, down = joints(c + 1, bx0, bx1), joints(c - 1, bx0, bx1)

        def mine(other: tuple[int, int, int], i: int = i) -> int | None:
            """The neighbour across a face, or None when that face is the neighbour's to make."""
            j = index.get(other)
            if j is None:
                return BOX
            return j if (not shared or i < j) else None

        none: list[tuple[float, float, float]] = []
        # ends (x): plain rectangles
        for xf, sign, other in ((bx0, -1.0, (c, k - 1, w)), (bx1, 1.0, (c, k + 1, w))):
            nb = mine(other)
            if nb is not None:
                quad = [(xf, by0, bz0), (xf, by1, bz0), (xf, by1, bz1), (xf, by0, bz1)]
                face(quad if sign > 0 else quad[::-1], [none] * 4, sign * eye[0], i, nb)
        # sides (z): the joints above and below sit on their top and bottom edges
        for zf, sign in ((bz0, -1.0), (bz1, 1.0)):
            nb = mine((c, k, w + (1 if sign > 0 else -1)))
            if nb is None:
                continue
            top = [(x, by1, zf) for x in up]
            bottom = [(x, by0, zf) for x in down]
            if sign > 0:  # counter-clockwise about +z: along the bottom, up, back along the top
                quad = [(bx0, by0, zf), (bx1, by0, zf), (bx1, by1, zf), (bx0, by1, zf)]
                face(quad, [bottom, none, top[::-1], none], eye[2], i, nb)
            else:
                quad = [(bx0, by0, zf), (bx0, by1, zf), (bx1, by1, zf), (bx1, by0, zf)]
                face(quad, [none, top, none, bottom[::-1]], -eye[2], i, nb)
        # top and bottom: one face per brick across, split at that course's joints
        for yf, sign, course, cuts in ((by1, 1.0, c + 1, up), (by0, -1.0, c - 1, down)):
            edges = [bx0, *cuts, bx1]
            for xa, xb in zip(edges[:-1], edges[1:], strict=True):
                kk = math.floor(((xa + xb) / 2) / length - shift(course))
                nb = mine((course, kk, w))
                if nb is None:
                    continue
                # counter-clockwise about +y runs z -> x; about -y the other way
                quad = [(xa, yf, bz0), (xa, yf, bz1), (xb, yf, bz1), (xb, yf, bz0)]
                face(quad if sign > 0 else quad[::-1], [none] * 4, sign * eye[1], i, nb)
    for i in tiling.cells:
        tiling.site[i] = tiling.centroid(i)
    return tiling


#: the most cells a directly built pattern (brick, slice) may make
MAX_CELLS = 4000


PATTERNS: dict[str, Pattern] = {
    p.name: p
    for p in (
        Pattern("shatter", "radial shards around the placement point (glass, ceramics, impacts)", _shatter),
        Pattern("splinter", "long thin pieces along the pattern's z axis (wood, bone)", _splinter),
        Pattern("chunks", "blocky, similar-sized chunks (stone, concrete)", _chunks),
        Pattern("slabs", "plates stacked along the pattern's y axis (slate, floors)", _slabs),
        Pattern(
            "radial",
            "glass: rays and rings around the placement point in the pattern's xy plane, denser near it",
            generate=_radial,
        ),
        Pattern(
            "clustered",
            "clusters of small pieces around random centres among larger ones (Clustered Voronoi)",
            generate=_clustered,
        ),
        Pattern(
            "slice",
            "full planes along the pattern's axes with angle and offset jitter (planks, columns)",
            tile=_slice,
        ),
        Pattern(
            "brick",
            "bricks in running bond: courses along the pattern's x, stacked along y, with mortar (walls)",
            tile=_brick,
        ),
    )
}


@cache
def _points(name: str) -> F64:
    pattern = PATTERNS[name]
    if pattern.build is not None:
        seed = sum(ord(c) * 131**i for i, c in enumerate(name)) % (2**32)
        pts = pattern.build(np.random.default_rng(seed))
    elif pattern.generate is not None:
        pts = pattern.generate(PATTERN_PARAMS[name](), np.random.default_rng(0))
    else:
        assert pattern.tile is not None
        place = Placement(np.zeros(3), 1.0, np.eye(3))
        tiling = pattern.tile(PATTERN_PARAMS[name](), np.random.default_rng(0), place, -np.ones(3), np.ones(3), 0.0)
        pts = np.array([tiling.site[c] for c in sorted(tiling.cells)])
    pts.setflags(write=False)
    return pts

"""Voronoi sites: where the pieces' cells are centred, reproducible from the seed."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np

from .cells import Cell, tiling_cells, voronoi_cells, voronoi_guards
from .crackfans import crack_fans
from .errors import OptionsError
from .geometry import ring_means, unique_ints
from .inside import InsideTest
from .model import F64, Solid
from .noise import cell_meshes
from .options import (
    ExplicitSites,
    FractureOptions,
    ImpactSites,
    NoiseOptions,
    PatternSites,
    SavedPattern,
    UniformSites,
)
from .patterns import PATTERNS, Placement
from .tiling import Tiling, voronoi_tiling
from .tolerances import TOL

if TYPE_CHECKING:
    from scipy.spatial import cKDTree

#: saved patterns a job may use, by id (and by display name, where it has one)
SavedPatterns = Mapping[str, SavedPattern]

_MAX_DRAWS = 200


def sample_inside(inside: InsideTest, lo: F64, hi: F64, count: int, rng: np.random.Generator) -> F64:
    """``count`` points uniform in the solid, by rejection from its bounding box."""
    kept: list[F64] = []
    have = 0
    rate = 0.5
    for _ in range(_MAX_DRAWS):
        if have >= count:
            break
        batch = int(min(1 << 20, max(64, 2 * (count - have) / max(rate, 1e-3))))
        cand = lo + rng.random((batch, 3)) * (hi - lo)
        sel = cand[inside(cand)]
        rate = max(len(sel) / batch, 1e-4)
        kept.append(sel)
        have += len(sel)
    if have < count:
        raise OptionsError(f"could not place {count} sites inside the volume; the solid is too thin")
    return np.concatenate(kept)[:count]


def sample_ball_inside(
    inside: InsideTest, center: F64, radius: float, count: int, rng: np.random.Generator
) -> F64 | None:
    """``count`` points in the solid, denser towards ``center`` (density ~ 1/r²)."""
    kept: list[F64] = []
    have = 0
    for _ in range(_MAX_DRAWS // 4):
        if have >= count:
            break
        n = max(64, 4 * count)
        d = rng.normal(size=(n, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        cand = center + d * (radius * rng.random((n, 1)))  # uniform radius => dense centre
        sel = cand[inside(cand)]
        kept.append(sel)
        have += len(sel)
    if have < count:
        return None
    return np.concatenate(kept)[:count]


def saved_pattern(name: str, saved: SavedPatterns | None) -> SavedPattern | None:
    """The saved pattern ``name`` stands for (an id, or a display name), or None."""
    if not saved:
        return None
    if name in saved:
        return saved[name]
    named = [p for p in saved.values() if p.name == name]
    return named[0] if named else None


def make_sites(
    options: FractureOptions,
    inside: InsideTest,
    lo: F64,
    hi: F64,
    origin: F64 | None = None,
    saved: SavedPatterns | None = None,
) -> F64:
    """The (K, 3) site positions for ``options.sites``, relative to ``origin`` (the surface's: the
    options give points in world units); ``saved``: the saved patterns the job may use."""
    spec = options.sites
    shift = np.zeros(3) if origin is None else np.asarray(origin, dtype=np.float64)
    rng = np.random.default_rng(options.seed)
    if isinstance(spec, UniformSites):
        pts = sample_inside(inside, lo, hi, options.pieces, rng)
    elif isinstance(spec, ImpactSites):
        near = int(round(options.pieces * spec.concentration))
        center = np.asarray(spec.point, dtype=np.float64) - shift
        ball = sample_ball_inside(inside, center, spec.radius, near, rng) if near else np.zeros((0, 3))
        if ball is None:
            raise OptionsError(
                "sites.point: the impact sphere does not reach inside the mesh; "
                "pick a point on or in the mesh or a larger radius",
                field="sites.point",
            )
        far = sample_inside(inside, lo, hi, options.pieces - near, rng) if options.pieces > near else np.zeros((0, 3))
        pts = np.vstack([ball, far])
    elif isinstance(spec, ExplicitSites):
        pts = np.asarray(spec.points, dtype=np.float64) - shift
    elif isinstance(spec, PatternSites):
        pattern = PATTERNS.get(spec.name)
        own = saved_pattern(spec.name, saved) if pattern is None else None
        if pattern is None and own is None:
            raise OptionsError(
                f"sites.name: unknown pattern {spec.name!r}; built-in patterns: {', '.join(sorted(PATTERNS))}"
                + (f"; saved: {', '.join(sorted(saved))}" if saved else ""),
                field="sites.name",
            )
        if pattern is not None and pattern.tile is not None:
            # cells built directly (slice, brick): the sites are their centres, cell by cell
            tiling = pattern_tiling(options, lo, hi, shift)
            return np.array([tiling.site[c] for c in sorted(tiling.cells)])
        if pattern is not None and pattern.generate is not None:
            points = pattern.generate(spec.params, rng)
        elif pattern is not None:
            points = pattern.points
        else:
            assert own is not None
            points = np.asarray(own.sites, dtype=np.float64)
        pts = place(points, spec.point, spec.scale, spec.rotation) - shift
    else:  # pragma: no cover - the options union is closed
        raise OptionsError(f"unknown site mode {spec!r}")
    if not isinstance(spec, UniformSites):
        _check_reach(pts, lo, hi, *_REACH_FIELD[type(spec)])
    _, first = np.unique(pts, axis=0, return_index=True)
    if len(first) != len(pts):
        if isinstance(spec, ExplicitSites):
            raise OptionsError("sites.points: two or more points are identical", field="sites.points")
        pts = pts[np.sort(first)]
    return pts


#: sites may lie outside the mesh (their cells still cut it), but not this many mesh sizes from its
#: box: at 1e300 Qhull overflowed and the job failed as an engine error
MAX_SITE_DISTANCE = 1000.0


#: the option field to blame for a far site, and how the message names site ``k``
_REACH_FIELD = {
    ExplicitSites: ("sites.points", "sites.points[{k}]"),
    ImpactSites: ("sites.point", "sites.point"),
    PatternSites: ("sites.scale", "the pattern's site {k} (sites.point, sites.scale)"),
}


def _check_reach(pts: F64, lo: F64, hi: F64, field: str, name: str) -> None:
    extent = float(np.max(hi - lo)) or 1.0
    # the largest per-axis distance outside the box: a Euclidean norm would overflow at 1e300
    away = np.maximum(np.maximum(lo - pts, pts - hi), 0.0).max(axis=1)
    far = np.flatnonzero(away > MAX_SITE_DISTANCE * extent)
    if len(far):
        k = int(far[0])
        raise OptionsError(
            f"{name.format(k=k)} lies {float(away[k]):.3g} from the mesh, which is {extent:.3g} across: "
            f"sites must be within {MAX_SITE_DISTANCE:g} times the mesh's size of it",
            field=field,
        )


def place(points: F64, point: list[float], scale: float, rotation: list[float]) -> F64:
    """Pattern frame -> world: rotate (quaternion x, y, z, w), scale, translate."""
    return np.asarray(point, dtype=np.float64) + (points * scale) @ rotation_matrix(rotation).T


def rotation_matrix(rotation: list[float]) -> F64:
    """The rotation of a quaternion (x, y, z, w), normalised first."""
    x, y, z, w = (float(v) for v in rotation)
    n = np.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def pattern_tiling(options: FractureOptions, lo: F64, hi: F64, shift: F64, gap: float = 0.0) -> Tiling:
    """The cells of a directly built pattern (slice, brick) over the mesh's box [lo, hi], padded
    past what noise can reach; ``shift``: the engine frame's origin in world units."""
    spec = options.sites
    assert isinstance(spec, PatternSites)
    pattern = PATTERNS[spec.name]
    assert pattern.tile is not None
    extent = float(np.max(hi - lo)) or 1.0
    amplitude = options.noise.amplitude if options.noise is not None else 0.0
    pad = (TOL.box_pad + amplitude) * extent
    placement = Placement(
        np.asarray(spec.point, dtype=np.float64) - shift, float(spec.scale), rotation_matrix(spec.rotation)
    )
    return pattern.tile(spec.params, np.random.default_rng(options.seed), placement, lo - pad, hi + pad, gap)


def effective_noise(options: FractureOptions, saved: SavedPatterns | None = None) -> NoiseOptions | None:
    """The job's noise: its own, else the saved pattern's it names, else none (flat cracks)."""
    if options.noise is not None:
        return options.noise
    spec = options.sites
    if isinstance(spec, PatternSites) and spec.name not in PATTERNS:
        own = saved_pattern(spec.name, saved)
        if own is not None:
            return own.noise
    return None


#: how far (× extent) past twice the noise's reach the noisy cells reach outside the mesh's hull
_NOISY_PAD = 0.01


def make_cells(
    options: FractureOptions,
    sites: F64,
    lo: F64,
    hi: F64,
    solid: Solid,
    inside: InsideTest,
    saved: SavedPatterns | None = None,
) -> tuple[list[Cell], list[str]]:
    """The cells the cut takes, and notes for the manifest.

    Flat Voronoi cells (``[lo, hi]``: the box of mesh and sites) are the plain convex cells. With
    noise the Voronoi cells become a tiling clipped to the mesh's box (padded past what noise can
    reach), whose shared faces are displaced (``noise.py``); faces that lie off the mesh stay flat.
    """
    noise = effective_noise(options, saved)
    noisy = noise is not None and noise.amplitude > 0
    spec = options.sites
    pattern = PATTERNS.get(spec.name) if isinstance(spec, PatternSites) else None
    direct = pattern is not None and pattern.tile is not None
    if not noisy and not direct:
        return voronoi_cells(sites, lo, hi, options.gap), []
    mesh_lo, mesh_hi = solid.lo, solid.hi
    extent = float(np.max(mesh_hi - mesh_lo)) or 1.0
    near = np.all((sites >= mesh_lo - TOL.box_pad * extent) & (sites <= mesh_hi + TOL.box_pad * extent), axis=1)
    # the mean cell size the noise is measured in: the mesh's volume over the cells that reach it
    cell_size = float((abs(solid.volume) / max(1, int(near.sum()) or len(sites))) ** (1.0 / 3.0))
    reach = noise.amplitude * cell_size if noise is not None and noisy else 0.0
    if direct:
        tiling = pattern_tiling(options, mesh_lo, mesh_hi, solid.surface.origin, options.gap)
    else:
        tiling = voronoi_tiling(sites, voronoi_guards(lo, hi), float(np.max(hi - lo)) or 1.0)
        # twice the reach: a crack's displacement is held within half its distance to an outer face,
        # so at the mesh's surface the outer faces hold nothing back; more only meshes crack outside it
        pad = _NOISY_PAD * extent + 2.0 * reach
        s = solid.surface
        # each welded vertex once (a vertex is the corner of ~6 triangles): the same maxima
        tiling.clip_around(s.positions[unique_ints(s.weld[s.faces])], pad)
        if options.gap > 0:
            tiling = tiling.shrunk(options.gap)
    fans = None
    if noisy:
        flat = _faces_off_the_mesh(tiling, solid, inside, reach)
        meshes = cell_meshes(tiling, noise, options.seed, cell_size, flat)
        # the kernel cuts with the cracks' parts clear of the mesh's surface as fans (crackfans.py)
        s = solid.surface
        fans = crack_fans(
            tiling,
            meshes.moved,
            meshes.flat,
            meshes.face_tris,
            meshes.face_dmax,
            s.positions[s.weld[s.faces]],
            TOL.on_plane * extent,
        )
    elif pattern is not None and pattern.name == "brick":
        # a brick's top faces two bricks: its planes do not describe it, its own (flat) mesh does
        meshes = cell_meshes(tiling, None, options.seed, cell_size)
    else:
        return tiling_cells(tiling), []
    return tiling_cells(tiling, meshes.surfaces, meshes.displacement, fans), meshes.notes


def _faces_off_the_mesh(tiling: Tiling, solid: Solid, inside: InsideTest, reach: float) -> set[int]:
    """Faces to leave flat: those that, moved by up to ``reach`` either way, meet no triangle of the
    mesh and lie outside it (nothing of them shows, so they need not cost triangles), and those
    that lie in the plane of a mesh triangle they touch (a brick course or a slice along a wall's
    face: displaced, it would weave in and out of the surface and pinch the pieces there)."""
    s = solid.surface
    tri = s.positions[s.weld[s.faces]]
    centroid = (tri[:, 0] + tri[:, 1] + tri[:, 2]) / 3.0  # tri.mean(axis=1), the same floats, without its strides
    # the largest corner distance as norm's sqrt of its sum of squares (summed in the same order),
    # taken once at the largest sum: sqrt is monotonic and correctly rounded, so the same float
    rel = tri - centroid[:, None, :]
    square = rel * rel
    sums = square[:, :, 0] + square[:, :, 1] + square[:, :, 2]
    tri_radius = float(np.sqrt(sums.max(initial=0.0)))
    geo = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(geo, axis=1)
    tri_normal = geo / np.where(length > 0, length, 1.0)[:, None]
    tol = TOL.on_plane * (float(np.max(solid.hi - solid.lo)) or 1.0)
    from scipy.spatial import cKDTree  # noisy cells only: importing it costs ~0.4 s

    fids = [fid for fid, f in enumerate(tiling.faces) if f is not None]
    if not fids:
        return set()
    # unbalanced: built in a third of the time, and the counts it answers are the same
    tree = cKDTree(centroid, balanced_tree=False)
    rings = [tiling.faces[fid].ring for fid in fids]  # type: ignore[union-attr]
    points = np.asarray(tiling.points, dtype=np.float64).reshape(-1, 3)
    centres_a, lengths, starts, ring_pts = ring_means(points, rings)
    spread = np.linalg.norm(ring_pts - np.repeat(centres_a, lengths, axis=0), axis=1)
    radii_a = np.maximum.reduceat(spread, starts) + reach + tri_radius
    near_any = _near_any(tree, centres_a, radii_a)
    flat: set[int] = set()
    clear = np.flatnonzero(~near_any).tolist()
    if clear:
        outside = ~inside(centres_a[clear])
        flat |= {fids[k] for k, out in zip(clear, outside.tolist(), strict=True) if out}
    # faces in the plane of a triangle they come near: the pairs with parallel normals first
    normals = np.array([tiling.faces[fid].normal for fid in fids])  # type: ignore[union-attr]
    parallel = _parallel_triangles(tri_normal, normals)
    ask = [k for k in sorted(parallel) if near_any[k]]
    near_of = tree.query_ball_point(centres_a[ask], radii_a[ask]) if ask else []
    for k, hits in zip(ask, near_of, strict=True):
        for t in sorted(parallel[k] & set(hits)):
            if abs(float(tri_normal[t] @ normals[k])) <= 1.0 - 1e-9 or fids[k] in flat:
                continue
            if np.abs((ring_pts[starts[k] : starts[k] + lengths[k]] - tri[t, 0]) @ tri_normal[t]).max() <= tol:
                flat.add(fids[k])
    return flat


def _parallel_triangles(tri_normal: F64, normals: F64) -> dict[int, set[int]]:
    """Per face (by its index in ``normals``), the triangles whose normals lie within 1e-4 of
    its normal or its opposite in every coordinate (those of an empty set left out): a superset
    of the pairs with |cos| > 1 - 1e-9 (unit normals that close differ by under 5e-5), by a
    kd-tree of the triangles' normals in the max norm. (A window on the sorted x coordinates
    alone found the same pairs, but on an axis-aligned mesh every face with x near 0 took every
    triangle with x near 0 as a candidate: faces × triangles in memory at once.)"""
    if len(tri_normal) == 0 or len(normals) == 0:
        return {}
    from scipy.spatial import cKDTree as KDTree  # noisy cells only (imported with the caller's)

    ask = np.vstack([normals, -normals])
    hits = KDTree(tri_normal, balanced_tree=False).query_ball_point(ask, 1e-4, p=np.inf)
    parallel: dict[int, set[int]] = {}
    for j, found in enumerate(hits):
        if found:
            parallel.setdefault(j % len(normals), set()).update(found)
    return parallel


def _near_any(tree: cKDTree, centres: F64, radii: F64) -> np.ndarray:
    """Whether any of the tree's points lies within ``radii[k]`` of ``centres[k]``: what
    ``query_ball_point(..., return_length=True) > 0`` answers, for about half its cost. The
    nearest point decides, found under one bound per eighth of the faces by radius (a bound
    prunes the search of faces far from every triangle); where its distance is within rounding
    of the radius, the count decides, as before."""
    order = np.argsort(radii, kind="stable")
    d = np.empty(len(radii))
    for part in np.array_split(order, 8):
        if len(part):
            bound = float(radii[part].max()) * (1 + 1e-6)
            d[part] = tree.query(centres[part], k=1, distance_upper_bound=bound)[0]
    near = d < radii * (1 - 1e-9)
    unsure = np.flatnonzero(~near & (d <= radii * (1 + 1e-9)))
    if len(unsure):
        counts = tree.query_ball_point(centres[unsure], radii[unsure], return_length=True)
        near[unsure] = np.asarray(counts) > 0
    return near

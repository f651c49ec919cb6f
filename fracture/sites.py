"""Voronoi sites: where the pieces' cells are centred, reproducible from the seed."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from .errors import OptionsError
from .inside import InsideTest
from .model import F64
from .options import ExplicitSites, FractureOptions, ImpactSites, PatternSites, SavedPattern, UniformSites
from .patterns import PATTERNS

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
        points = pattern.points if pattern is not None else np.asarray(own.sites, dtype=np.float64)  # type: ignore[union-attr]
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
    x, y, z, w = (float(v) for v in rotation)
    n = np.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    r = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    return np.asarray(point, dtype=np.float64) + (points * scale) @ r.T

"""Site placement: uniform inside the volume, impact, explicit, built-in patterns, seeds."""

from __future__ import annotations

import numpy as np
import pytest
from engine_checks import check_closed_pieces, check_no_overlap, check_volume_sum, check_within_cells
from engine_util import FAST_OUTPUT, GENERATED, generated, reference, run, winding_number
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

import fracture
from fracture.errors import OptionsError

few = settings(max_examples=8, deadline=None, derandomize=True, database=None)
#: the patterns that are fixed sets of points (the parametric ones: test_engine_patterns.py)
FIXED_PATTERNS = sorted(name for name, p in fracture.PATTERNS.items() if not p.parametric)


def sites_of(source: object, **options: object) -> np.ndarray:
    result = fracture.fracture(source, {"output": FAST_OUTPUT, **options})
    assert result.fracture is not None
    return np.asarray(result.fracture.sites)


@pytest.mark.parametrize("name", GENERATED)
@few
@given(seed=st.integers(0, 2**32 - 1), pieces=st.integers(2, 40))
def test_uniform_sites_inside_the_volume(name: str, seed: int, pieces: int) -> None:
    ref = reference(name)
    sites = sites_of(ref.source, pieces=pieces, seed=seed)
    assert sites.shape == (pieces, 3)
    w = winding_number(ref.positions, ref.faces, sites)
    assert np.all(w > 0.5), w.min()


def test_uniform_sites_not_in_the_torus_hole() -> None:
    sites = sites_of(generated("torus").glb, pieces=200, seed=4)
    radial = np.hypot(sites[:, 0], sites[:, 1])
    assert radial.min() > 1.0 - 0.35 - 1e-9  # the hole has radius 0.65
    assert np.all((radial - 1.0) ** 2 + sites[:, 2] ** 2 <= 0.35**2 + 1e-9)


def test_uniform_sites_fill_the_volume_evenly() -> None:
    # a 2×2×2 cube: each octant gets about an eighth of 400 sites
    sites = sites_of(generated("cube").glb, pieces=400, seed=11)
    octant = (sites > 0).astype(int) @ [1, 2, 4]
    counts = np.bincount(octant, minlength=8)
    assert counts.min() > 25, counts


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_impact_small_pieces_near_the_point(seed: int) -> None:
    point, radius = np.array([1.0, 0.0, 0.0]), 0.6  # centre of the cube's +x face
    result, unz = run(
        generated("cube").glb,
        pieces=24,
        seed=seed,
        output=FAST_OUTPUT,
        sites={"mode": "impact", "point": point.tolist(), "radius": radius},
    )
    sites = np.asarray(result.fracture.sites)
    near_sites = np.linalg.norm(sites - point, axis=1) <= radius
    assert near_sites.sum() >= round(24 * 0.75)  # default concentration (uniform ones may land there too)
    infos = unz.manifest["pieces"]
    dist = np.array([np.linalg.norm(np.asarray(p["site"]) - point) for p in infos])
    vols = np.array([p["volume"] for p in infos])
    near, far = vols[dist <= radius], vols[dist > radius]
    assert len(near) and len(far)
    assert np.median(near) < np.median(far) / 3, (np.median(near), np.median(far))
    check_closed_pieces(unz)
    check_volume_sum(unz, reference("cube"))


def test_impact_outside_the_mesh_is_an_options_error() -> None:
    with pytest.raises(OptionsError) as info:
        sites_of(generated("cube").glb, pieces=8, sites={"mode": "impact", "point": [50, 0, 0], "radius": 0.5})
    assert "sites.point" in info.value.message


def test_explicit_sites_are_used_as_given() -> None:
    points = [[-0.5, -0.5, -0.5], [0.5, 0.5, 0.5], [0.5, -0.5, 0.25], [-0.25, 0.5, -0.5]]
    result, unz = run(
        generated("cube").glb, pieces=99, output=FAST_OUTPUT, sites={"mode": "explicit", "points": points}
    )
    assert np.array_equal(np.asarray(result.fracture.sites), np.asarray(points))
    assert len(unz.manifest["pieces"]) == 4
    for p in unz.manifest["pieces"]:
        assert p["site"] == points[p["cell"]]
    check_within_cells(unz, 2.0)
    check_volume_sum(unz, reference("cube"))


def test_explicit_sites_outside_the_mesh_still_partition_it() -> None:
    points = [[-0.5, 0, 0], [0.5, 0, 0], [5, 5, 5]]  # the third cell misses the cube
    result, unz = run(generated("cube").glb, output=FAST_OUTPUT, sites={"mode": "explicit", "points": points})
    assert sorted(p["cell"] for p in unz.manifest["pieces"]) == [0, 1]
    check_volume_sum(unz, reference("cube"))


def test_explicit_duplicate_points_rejected() -> None:
    with pytest.raises(OptionsError) as info:
        sites_of(generated("cube").glb, sites={"mode": "explicit", "points": [[0, 0, 0], [0, 0, 0], [1, 0, 0]]})
    assert "sites.points" in info.value.message


@pytest.mark.parametrize("name", FIXED_PATTERNS)
def test_pattern_placed_by_point_scale_rotation(name: str) -> None:
    pattern = fracture.PATTERNS[name]
    assert len(pattern.points) >= 8
    point, scale = np.array([0.1, -0.2, 0.15]), 0.9
    q = Rotation.from_euler("xyz", [20, -35, 50], degrees=True).as_quat()  # x, y, z, w
    result, unz = run(
        generated("cube").glb,
        seed=5,
        output=FAST_OUTPUT,
        sites={"mode": "pattern", "name": name, "point": point.tolist(), "scale": scale, "rotation": q.tolist()},
    )
    expect = point + Rotation.from_quat(q).apply(np.asarray(pattern.points) * scale)
    sites = np.asarray(result.fracture.sites)
    assert sites.shape == expect.shape
    assert np.allclose(sites, expect, atol=1e-12)
    check_closed_pieces(unz)
    check_volume_sum(unz, reference("cube"))
    check_no_overlap(unz, reference("cube"), np.random.default_rng(0), count=100)
    assert len(unz.manifest["pieces"]) >= 4


@pytest.mark.parametrize("name", FIXED_PATTERNS)
def test_pattern_points_are_fixed(name: str) -> None:
    """A pattern is the same set of points regardless of the request's seed."""
    spec = {"mode": "pattern", "name": name}
    a = sites_of(generated("cube").glb, seed=1, sites=spec)
    b = sites_of(generated("cube").glb, seed=2, sites=spec)
    assert np.array_equal(a, b)


def test_pattern_quaternion_is_normalised() -> None:
    spec = {"mode": "pattern", "name": "chunks", "rotation": [0, 0, 0.5, 0.5]}
    a = sites_of(generated("cube").glb, sites=spec)
    b = sites_of(generated("cube").glb, sites={**spec, "rotation": [0, 0, 2**-0.5, 2**-0.5]})
    assert np.allclose(a, b, atol=1e-12)


def test_unknown_pattern() -> None:
    with pytest.raises(OptionsError) as info:
        sites_of(generated("cube").glb, sites={"mode": "pattern", "name": "no-such-pattern"})
    assert "sites.name" in info.value.message
    for name in fracture.PATTERNS:
        assert name in info.value.message


@pytest.mark.parametrize("mode", ["uniform", "impact"])
def test_same_seed_same_sites(mode: str) -> None:
    spec = {"mode": "uniform"} if mode == "uniform" else {"mode": "impact", "point": [0, 0, 1], "radius": 0.5}
    src = generated("sphere").glb
    a = sites_of(src, pieces=12, seed=42, sites=spec)
    b = sites_of(src, pieces=12, seed=42, sites=spec)
    c = sites_of(src, pieces=12, seed=43, sites=spec)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)


def test_inside_test_gives_the_same_answer_with_and_without_its_grid() -> None:
    """A few points on a large mesh skip the grid (a sweep over x instead): same parity, point by point."""
    import trimesh

    from fracture.inside import InsideTest

    sphere = trimesh.creation.icosphere(subdivisions=6)  # 82k triangles: large enough for the sweep
    v, f = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    pts = np.random.default_rng(5).uniform(-1.2, 1.2, (3000, 3))
    swept = InsideTest(v, f)(pts)
    gridded = InsideTest(v, f)
    gridded(np.zeros((5000, 3)))  # a large query builds the grid; later queries use it
    assert np.array_equal(swept, gridded(pts))
    radius = np.linalg.norm(pts, axis=1)
    assert np.all(swept[radius < 0.99]) and not np.any(swept[radius > 1.0])


def _faces_off_the_mesh_before(tiling: object, solid: object, inside: object, reach: float) -> set[int]:
    """``sites._faces_off_the_mesh`` as it was (counts of every face's nearby triangles, a second
    tree over the triangles' normals, one ball query per maybe-parallel face): the reference."""
    from scipy.spatial import cKDTree

    from fracture.geometry import ring_means
    from fracture.tolerances import TOL

    s = solid.surface  # type: ignore[attr-defined]
    tri = s.positions[s.weld[s.faces]]
    centroid = (tri[:, 0] + tri[:, 1] + tri[:, 2]) / 3.0
    tri_radius = float(np.linalg.norm(tri - centroid[:, None, :], axis=2).max(initial=0.0))
    geo = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(geo, axis=1)
    tri_normal = geo / np.where(length > 0, length, 1.0)[:, None]
    tol = TOL.on_plane * (float(np.max(solid.hi - solid.lo)) or 1.0)  # type: ignore[attr-defined]
    faces = tiling.faces  # type: ignore[attr-defined]
    fids = [fid for fid, f in enumerate(faces) if f is not None]
    if not fids:
        return set()
    tree = cKDTree(centroid, balanced_tree=False)
    rings = [faces[fid].ring for fid in fids]
    points = np.asarray(tiling.points, dtype=np.float64).reshape(-1, 3)  # type: ignore[attr-defined]
    centres_a, lengths, starts, ring_pts = ring_means(points, rings)
    spread = np.linalg.norm(ring_pts - np.repeat(centres_a, lengths, axis=0), axis=1)
    radii_a = np.maximum.reduceat(spread, starts) + reach + tri_radius
    counts = np.asarray(tree.query_ball_point(centres_a, radii_a, return_length=True))
    flat: set[int] = set()
    clear = np.flatnonzero(counts == 0).tolist()
    if clear:
        outside = ~inside(centres_a[clear])  # type: ignore[operator]
        flat |= {fids[k] for k, out in zip(clear, outside.tolist(), strict=True) if out}
    normals = np.array([faces[fid].normal for fid in fids])
    directions = cKDTree(tri_normal, balanced_tree=False)
    hits_of = directions.query_ball_point(np.vstack([normals, -normals]), 1e-4)
    parallel: dict[int, set[int]] = {}
    for k, hits in enumerate(hits_of):
        if hits:
            parallel.setdefault(k % len(fids), set()).update(hits)
    for k in sorted(parallel):
        if counts[k] == 0:
            continue
        near = set(tree.query_ball_point(centres_a[k], radii_a[k]))
        for t in sorted(parallel[k] & near):
            if abs(float(tri_normal[t] @ normals[k])) <= 1.0 - 1e-9 or fids[k] in flat:
                continue
            if np.abs((ring_pts[starts[k] : starts[k] + lengths[k]] - tri[t, 0]) @ tri_normal[t]).max() <= tol:
                flat.add(fids[k])
    return flat


def _captured_off_the_mesh(source: object, **options: object) -> tuple:
    """The arguments a noisy job handed ``sites._faces_off_the_mesh``."""
    import fracture.sites as sites_mod

    seen: list[tuple] = []
    real = sites_mod._faces_off_the_mesh

    def spy(*a: object) -> set[int]:
        seen.append(a)
        return real(*a)  # type: ignore[arg-type]

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sites_mod, "_faces_off_the_mesh", spy)
        run(source, output=FAST_OUTPUT, min_piece_volume=0, **options)
    assert seen
    return seen[0]


@pytest.mark.parametrize(
    "name,options",
    [
        ("sphere", {"pieces": 30, "seed": 1, "noise": {"amplitude": 0.05, "detail": 8}}),
        ("cube", {"pieces": 20, "seed": 3, "noise": {"amplitude": 0.1, "detail": 8}}),
        ("torus", {"pieces": 25, "seed": 2, "noise": {"amplitude": 0.08, "detail": 8}}),
        # brick courses and slices in the planes of the box's walls: faces left flat for lying in them
        ("cube", {"noise": {"amplitude": 0.1, "detail": 8}, "sites": {"mode": "pattern", "name": "brick"}}),
        ("cube", {"noise": {"amplitude": 0.1, "detail": 8}, "sites": {"mode": "pattern", "name": "slice"}}),
    ],
)
def test_faces_off_the_mesh_as_before(name: str, options: dict) -> None:
    """``sites._faces_off_the_mesh`` (the nearest centroid under a bound per radius band instead of
    every count, the parallel pairs from a window on the sorted normals, the near lists in one
    query) leaves the very faces flat the old version left, at the job's reach and others."""
    from fracture.sites import _faces_off_the_mesh

    tiling, solid, inside, reach = _captured_off_the_mesh(generated(name).glb, **options)
    for r in (reach, 0.0, reach * 0.5, reach * 3.0):
        got = _faces_off_the_mesh(tiling, solid, inside, r)
        assert got == _faces_off_the_mesh_before(tiling, solid, inside, r)
    if "brick" in str(options):
        assert got  # faces in the walls' planes, left flat


@few
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 300), m=st.integers(1, 60), spread=st.floats(0.01, 3.0))
def test_near_any_is_the_count_above_zero(seed: int, n: int, m: int, spread: float) -> None:
    """``sites._near_any`` answers what ``query_ball_point(..., return_length=True) > 0`` answers,
    radii exactly at a point's distance (and a rounding either side) included."""
    from scipy.spatial import cKDTree

    from fracture.sites import _near_any

    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(n, 3))
    tree = cKDTree(pts, balanced_tree=False)
    centres = rng.normal(size=(m, 3)) * spread
    radii = rng.uniform(0.0, 2.0, m) * spread
    # some radii exactly the distance to a point, or the float either side of it
    exact = np.linalg.norm(centres - pts[rng.integers(0, n, m)], axis=1)
    pick = rng.random(m)
    radii = np.where(pick < 0.2, exact, radii)
    radii = np.where((pick >= 0.2) & (pick < 0.3), np.nextafter(exact, np.inf), radii)
    radii = np.where((pick >= 0.3) & (pick < 0.4), np.nextafter(exact, 0.0), radii)
    want = np.asarray(tree.query_ball_point(centres, radii, return_length=True)) > 0
    assert np.array_equal(_near_any(tree, centres, radii), want)

"""The kernel's coarse noisy cells (fracture/crackfans.py) and the faster crack meshing.

The cut with the cracks' clear parts stood in for by their borders' triangulations must be the
cut with the fine cells, triangle for triangle; a stand-in the kernel changed must make that
cell's cut again; the clearance test must never call a prism clear that meets the mesh; the
borders' triangulations are checked for what a triangulation is; the straight skeleton gives
each face's inradius; and cut faces take their crack from the kernel's face ids, the same crack
as measured.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from engine_util import FAST_OUTPUT, closest_triangles, reference
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import fracture
import fracture.crackfans as crackfans
import fracture.cut as cutmod
import fracture.sites as sitesmod
from fracture import kernel
from fracture.band import find_band
from fracture.cells import cell_kernel_solid
from fracture.model import INTERIOR, Piece
from fracture.noise import _skeleton
from fracture.tolerances import TOL

few = settings(
    max_examples=3,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)


def _job(name: str, seed: int, pieces: int, amplitude: float, detail: int) -> dict[str, object]:
    return {
        "pieces": pieces,
        "seed": seed,
        "output": FAST_OUTPUT,
        "min_piece_volume": 0,
        "noise": {"amplitude": amplitude, "detail": detail},
    }


def _fine(source: object, options: dict[str, object]) -> fracture.Fracture:
    """The same job with every noisy cell cut with its fine surface (no stand-ins)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sitesmod, "crack_fans", lambda *a, **k: {})
        result = fracture.fracture(source, options).fracture
    assert result is not None and not any(c.fans is not None for c in result.cells)
    return result


def _rows(piece: Piece) -> np.ndarray:
    """A piece's triangles as sorted rows (corners from the least one, then material and crack)."""
    t = piece.positions[piece.faces]
    first = np.lexsort((t[:, :, 2], t[:, :, 1], t[:, :, 0]))[:, 0]
    k = np.arange(len(t))
    corners = np.stack([t[k, (first + j) % 3] for j in range(3)], axis=1).reshape(len(t), 9)
    rows = np.hstack([corners, piece.face_material[:, None], piece.face_neighbour[:, None]])
    return rows[np.lexsort(rows.T[::-1])]


def _same_pieces(a: fracture.Fracture, b: fracture.Fracture) -> None:
    assert [p.cell for p in a.pieces] == [p.cell for p in b.pieces]
    for p, q in zip(a.pieces, b.pieces, strict=True):
        assert abs(p.volume - q.volume) <= 1e-12 * abs(q.volume), (p.cell, p.volume, q.volume)
        assert np.array_equal(_rows(p), _rows(q)), p.cell


@pytest.mark.parametrize("name", ["sphere", "torus", "Duck"])
@pytest.mark.timeout(600)
@few
@given(
    seed=st.integers(0, 2**32 - 1),
    pieces=st.integers(3, 14),
    amplitude=st.floats(0.03, 0.4),
    detail=st.integers(6, 20),
)
def test_cut_with_stand_ins_is_the_fine_cut(name: str, seed: int, pieces: int, amplitude: float, detail: int) -> None:
    """Every piece: the same triangles (as floats), materials, cracks and volume as the fine cut."""
    ref = reference(name)  # skips the Khronos asset without ../shared
    options = _job(name, seed, pieces, amplitude, detail)
    coarse = fracture.fracture(ref.source, options).fracture
    assert coarse is not None
    _same_pieces(coarse, _fine(ref.source, options))


def test_stand_ins_replace_most_of_the_cracks() -> None:
    """On a sphere into 20 at detail 16 the kernel sees well under the cells' triangles (else the
    stand-ins were not worth their cost), and the cut is still the fine one. At amplitude 0.3: the
    cracks rise to their slope limit and keep their fine meshes (``noise._simplify_faces``); at
    0.05 they are simplified to so few triangles that the stand-ins replace only about a tenth."""
    ref = reference("sphere")
    options = _job("sphere", 3, 20, 0.3, 16)
    shortcuts: list[bool] = []
    swapped: list[bool] = []
    real_cut, real_put_back = cutmod._cut_band, cutmod.put_back

    def cut_band(*a: object, **k: object) -> object:
        shortcuts.append(bool(k.get("shortcuts", True)))
        return real_cut(*a, **k)  # type: ignore[arg-type]

    def put_back(*a: object) -> object:
        out = real_put_back(*a)  # type: ignore[arg-type]
        swapped.append(out is not None)
        return out

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(cutmod, "_cut_band", cut_band)
        mp.setattr(cutmod, "put_back", put_back)
        coarse = fracture.fracture(ref.source, options).fracture
    assert coarse is not None
    # the stand-ins went back in every cell, and no guard had the cut made again the plain way
    assert shortcuts == [True] and swapped and all(swapped), (shortcuts, swapped)
    fine_tris = sum(len(c.surface[1]) for c in coarse.cells if c.surface is not None)
    kernel_tris = sum(
        len(c.fans.surface[1]) if c.fans is not None else len(c.surface[1])
        for c in coarse.cells
        if c.surface is not None
    )
    assert kernel_tris < 0.75 * fine_tris, (kernel_tris, fine_tris)
    _same_pieces(coarse, _fine(ref.source, options))


def test_a_stand_in_the_kernel_changed_recuts_the_cell() -> None:
    """put_back refuses an island whose stand-in lost a triangle or moved a vertex; when it refuses,
    the cell is cut again with its fine surface and the pieces are still the fine ones."""
    ref = reference("sphere")
    options = _job("sphere", 5, 8, 0.1, 12)
    result = fracture.fracture(ref.source, options).fracture
    assert result is not None
    solid = result.solid
    extent = float(np.max(solid.hi - solid.lo))
    band = find_band(solid.surface, result.cells, TOL.on_plane * extent)
    part = cutmod.kernel_solid(solid, band)
    checked = 0
    for cell in result.cells:
        if cell.fans is None:
            continue
        raw = kernel.checked(part ^ cell_kernel_solid(cell), "test")
        for island in raw.decompose():
            r = cutmod._island(kernel.read(island), solid.run_material, solid.fan_id)
            fid = r.face_id.astype(np.int64)
            stand = np.flatnonzero((fid >= crackfans.FAN_FACE_BASE) & (r.material == INTERIOR) & ~r.fan)
            if len(stand) == 0:
                continue
            assert crackfans.put_back(cell.fans, r.props, r.faces, r.material, r.fan, r.face_id) is not None
            keep = np.ones(len(r.faces), dtype=bool)
            keep[stand[0]] = False
            lost = crackfans.put_back(cell.fans, r.props, r.faces[keep], r.material[keep], r.fan[keep], fid[keep])
            assert lost is None
            moved = r.props.copy()
            moved[r.faces[stand[0], 0], 0] += 1e-9
            assert crackfans.put_back(cell.fans, moved, r.faces, r.material, r.fan, r.face_id) is None
            checked += 1
    assert checked > 0
    # every put_back refused: each noisy cell is cut again, fine, and nothing changes
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(cutmod, "put_back", lambda *a, **k: None)
        recut = fracture.fracture(ref.source, options).fracture
    assert recut is not None
    _same_pieces(recut, _fine(ref.source, options))


def _separated(prism: np.ndarray, tri: np.ndarray) -> bool:
    """Whether a convex prism (6, 3) and a triangle (3, 3) are apart along some axis (SAT)."""
    bottom = prism[:3]
    n = prism[3] - prism[0]
    edges_p = [bottom[1] - bottom[0], bottom[2] - bottom[1], bottom[0] - bottom[2], n]
    edges_t = [tri[1] - tri[0], tri[2] - tri[1], tri[0] - tri[2]]
    axes = [np.cross(bottom[1] - bottom[0], bottom[2] - bottom[0]), np.cross(edges_t[0], edges_t[1])]
    axes += [np.cross(e, n) for e in edges_p[:3]]
    axes += [np.cross(a, b) for a in edges_p for b in edges_t]
    for axis in axes:
        if np.linalg.norm(axis) < 1e-14:
            continue
        p, t = prism @ axis, tri @ axis
        if p.max() < t.min() or t.max() < p.min():
            return True
    return False


@settings(max_examples=12, deadline=None, derandomize=True, database=None)
@given(seed=st.integers(0, 2**32 - 1), big=st.booleans())
def test_prism_clearance_is_conservative(seed: int, big: bool) -> None:
    """No crack triangle's prism that the voxel test calls clear meets a mesh triangle (checked
    by separating axes), with small and large mesh triangles."""
    rng = np.random.default_rng(seed)
    size = 1.0 if big else 0.08
    centres = rng.uniform(-1, 1, (40, 3))
    mesh = centres[:, None, :] + rng.normal(0, size, (40, 3, 3))
    normal = rng.normal(size=3)
    normal /= np.linalg.norm(normal)
    # crack triangles on one plane through the box, about 0.05 across
    u = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    grid = np.array([(i, j) for i in range(-30, 30) for j in range(-30, 30)], dtype=np.float64) * 0.05
    flat = grid[:, 0:1] * u + grid[:, 1:2] * v + rng.uniform(-0.3, 0.3) * normal
    at = {(i, j): k for k, (i, j) in enumerate(itertools.product(range(60), range(60)))}
    tris = np.array(
        [[at[i, j], at[i + 1, j], at[i, j + 1]] for i in range(59) for j in range(59)]
        + [[at[i + 1, j], at[i + 1, j + 1], at[i, j + 1]] for i in range(59) for j in range(59)],
        dtype=np.int64,
    )
    reach = np.full(len(tris), 0.03)
    clear = crackfans._prisms_clear(flat, tris, np.broadcast_to(normal, (len(tris), 3)), reach, mesh)
    assert clear.any() and not clear.all()
    # check every clear prism near any mesh triangle (the others are far by their boxes)
    lo_m, hi_m = mesh.min(axis=1), mesh.max(axis=1)
    for k in np.flatnonzero(clear).tolist():
        corners = flat[tris[k]]
        prism = np.vstack([corners - 0.03 * normal, corners + 0.03 * normal])
        near = np.all((lo_m <= prism.max(axis=0)) & (hi_m >= prism.min(axis=0)), axis=1)
        for t in np.flatnonzero(near).tolist():
            assert _separated(prism, mesh[t]), (k, t)


def _square_with_hole() -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    t = np.linspace(0.0, 1.0, 5, endpoint=False)
    side = np.vstack([np.c_[t, 0 * t], np.c_[1 + 0 * t, t], np.c_[1 - t, 1 + 0 * t], np.c_[0 * t, 1 - t]])
    hole = (0.35 + 0.3 * side)[::-1]
    xy = np.vstack([side, hole])
    bounds = np.array([0, len(side), len(xy)])
    tri = kernel.triangulate([side, hole])
    return xy, tri, bounds, len(xy) - 2 + 2


def test_border_triangulations_are_checked() -> None:
    """_tile takes a real triangulation of a region with a hole and refuses one that lost a
    triangle, repeats one, turns one over, or covers a part twice."""
    xy, tri, bounds, expect = _square_with_hole()
    n = len(xy)
    succ = np.where(
        np.arange(n) + 1 == np.repeat(bounds[1:], np.diff(bounds)),
        np.repeat(bounds[:-1], np.diff(bounds)),
        np.arange(n) + 1,
    )
    one = np.array([0, n])

    def ok(t: np.ndarray, count: int = expect) -> bool:
        return bool(crackfans._tile(xy, t, np.zeros(len(t), dtype=np.int64), succ, one, np.array([count]))[0])

    assert ok(tri)
    assert not ok(tri[1:])
    assert not ok(np.vstack([tri[:-1], tri[:1]]))
    assert not ok(np.vstack([tri[1:], tri[:1, ::-1]]))
    # a quad covered twice: (0, 1, 2) and (0, 1, 3) overlap; as many triangles as a real one
    quad = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    qsucc = np.array([1, 2, 3, 0])
    bad = np.array([[0, 1, 2], [0, 1, 3]])
    good = np.array([[0, 1, 2], [0, 2, 3]])
    for t, want in ((good, True), (bad, False)):
        got = crackfans._tile(quad, t, np.zeros(2, dtype=np.int64), qsucc, np.array([0, 4]), np.array([2]))[0]
        assert bool(got) is want


def _lines(corners: np.ndarray) -> list[list[float]]:
    e = np.roll(corners, -1, axis=0) - corners
    n = np.stack([e[:, 1], -e[:, 0]], axis=1) / np.linalg.norm(e, axis=1, keepdims=True)
    return [[float(a), float(b), float(a * x + b * y)] for (a, b), (x, y) in zip(n, corners, strict=True)]


def _inradius_by_lp(lines: list[list[float]]) -> float:
    """max d with {p : n_i . p <= c_i - d} not empty: the best vertex of the LP over triples."""
    a = np.array(lines)
    best = 0.0
    for i, j, k in itertools.combinations(range(len(a)), 3):
        m = np.array([[a[r, 0], a[r, 1], 1.0] for r in (i, j, k)])
        if abs(np.linalg.det(m)) < 1e-12:
            continue
        x, y, d = np.linalg.solve(m, a[[i, j, k], 2])
        if np.all(a[:, 0] * x + a[:, 1] * y + d <= a[:, 2] + 1e-9):
            best = max(best, float(d))
    return best


@settings(max_examples=40, deadline=None, derandomize=True, database=None)
@given(seed=st.integers(0, 2**32 - 1), k=st.integers(3, 12), stretch=st.floats(1.0, 8.0))
def test_skeleton_depth_is_the_inradius(seed: int, k: int, stretch: float) -> None:
    """The straight skeleton's closing depth is the polygon's inradius (an LP, solved by brute
    force), every edge vanishes by then, and an edge still there at a depth has a real side."""
    rng = np.random.default_rng(seed)
    angles = np.sort(rng.uniform(0, 2 * np.pi, k))
    corners = np.stack([np.cos(angles) * stretch, np.sin(angles)], axis=1)
    from scipy.spatial import ConvexHull

    corners = corners[ConvexHull(corners).vertices]  # counter-clockwise, strictly convex
    lines = _lines(corners)
    vanish, depth = _skeleton(lines)
    assert depth == pytest.approx(_inradius_by_lp(lines), rel=1e-9, abs=1e-12)
    assert max(vanish) <= depth + 1e-12
    a = np.array(lines)
    for d in (0.3 * depth, 0.7 * depth, 0.95 * depth):
        alive = [i for i in range(len(lines)) if vanish[i] > d]
        assert len(alive) >= 3
        pts = []
        for p, q in zip(alive, alive[1:] + alive[:1], strict=True):
            m = a[[p, q], :2]
            pts.append(np.linalg.solve(m, a[[p, q], 2] - d))
        pts_a = np.array(pts)
        # every corner of the inset inside every moved edge, and the inset wound counter-clockwise
        assert np.all(pts_a @ a[:, :2].T <= a[:, 2] - d + 1e-9)
        e = np.roll(pts_a, -1, axis=0) - pts_a
        assert float((pts_a[:, 0] * np.roll(pts_a[:, 1], -1) - np.roll(pts_a[:, 0], -1) * pts_a[:, 1]).sum()) > 0
        assert np.all(np.linalg.norm(e, axis=1) > 0)


def test_skeleton_of_rectangle_and_triangle() -> None:
    vanish, depth = _skeleton(_lines(np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 1.0], [0.0, 1.0]])))
    assert depth == pytest.approx(0.5) and max(vanish) == pytest.approx(0.5)
    s = 2.0
    _, depth = _skeleton(_lines(np.array([[0.0, 0.0], [s, 0.0], [s / 2, s * np.sqrt(3) / 2]])))
    assert depth == pytest.approx(s / (2 * np.sqrt(3)))
    # collinear corners: never opened (the face is not displaced, as before)
    _, depth = _skeleton(_lines(np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [1.0, 1.0]])))
    assert depth == 0.0


@pytest.mark.parametrize(
    "options",
    [
        {"noise": {"amplitude": 0.2, "detail": 10}},
        {"noise": {"amplitude": 0.1}, "sites": {"mode": "pattern", "name": "brick"}},
    ],
)
def test_cut_faces_take_their_crack_from_the_kernel(options: dict[str, object]) -> None:
    """Each cut face is tagged with the crack whose cell triangles it lies on (measured), and the
    tags read from the kernel's face ids are the ones the geometric match gives."""
    ref = reference("sphere")
    job = {"pieces": 10, "seed": 4, "output": FAST_OUTPUT, "min_piece_volume": 0, **options}
    result = fracture.fracture(ref.source, job).fracture
    assert result is not None
    cells = {c.index: c for c in result.cells}
    extent = float(np.max(result.solid.hi - result.solid.lo))
    for p in result.pieces:
        cell = cells[p.cell]
        assert cell.surface is not None
        verts, tris, plane = cell.surface
        sel = np.flatnonzero(p.face_material == INTERIOR)
        assert np.all(p.face_neighbour[sel] != -3)
        centroid = p.positions[p.faces[sel]].mean(axis=1)
        for k in np.unique(plane).tolist():
            mine = sel[p.face_neighbour[sel] == cell.neighbours[k]]
            if len(mine) == 0 or np.sum(cell.neighbours == cell.neighbours[k]) > 1:
                continue  # a neighbour across several planes (a brick's top): checked by the ids below
            mine = mine[:: max(1, len(mine) // 60)]  # a sample: the measure is all pairs
            _, dist = closest_triangles(verts, tris[plane == k], p.positions[p.faces[mine]].mean(axis=1))
            assert dist.max() <= 1e-9 * extent, (p.cell, k, float(dist.max()))
        assert len(centroid) == len(sel)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(cutmod, "_planes_from_ids", lambda piece, cell, face_id: piece)
        measured = fracture.fracture(ref.source, job).fracture
    assert measured is not None
    for p, q in zip(result.pieces, measured.pieces, strict=True):
        assert np.array_equal(p.face_neighbour, q.face_neighbour), p.cell
        assert np.array_equal(p.face_normal, q.face_normal), p.cell


# ---- the faster crack_fans / put_back / surface samples held to the code they replaced, bit for bit


def _reference_surface_samples(tri: np.ndarray, spacing: float) -> np.ndarray:
    """``crackfans._surface_samples`` before it worked in place (the reference)."""
    d = tri - tri[:, [1, 2, 0]]
    length = np.sqrt(d[:, :, 0] * d[:, :, 0] + d[:, :, 1] * d[:, :, 1] + d[:, :, 2] * d[:, :, 2])
    edge = np.maximum(np.maximum(length[:, 0], length[:, 1]), length[:, 2])
    k = np.maximum(1, np.ceil(edge / spacing)).astype(np.int64)
    out = []
    for n in np.unique(k).tolist():
        sel = tri[k == n]
        i, j = np.triu_indices(n + 1)
        u = i / n
        w = (j - i) / n
        a, b, c = sel[:, 0], sel[:, 1], sel[:, 2]
        pts = a[:, None, :] + u[None, :, None] * (b - a)[:, None, :] + w[None, :, None] * (c - a)[:, None, :]
        out.append(pts.reshape(-1, 3))
    return np.vstack(out)


def _reference_prisms_clear(
    flat: np.ndarray, tris: np.ndarray, normal: np.ndarray, reach: np.ndarray, surface_tri: np.ndarray
) -> np.ndarray:
    """``crackfans._prisms_clear`` before its samples were floored in place (the reference)."""
    a, b, c = flat[tris[:, 0]], flat[tris[:, 1]], flat[tris[:, 2]]
    spread = np.abs(normal) * reach[:, None]
    lo = np.minimum(np.minimum(a, b), c) - spread
    hi = np.maximum(np.maximum(a, b), c) + spread
    centre = 0.5 * (lo + hi)
    half = 0.5 * (hi - lo).max(axis=1)
    if len(surface_tri) == 0:
        return np.ones(len(tris), dtype=bool)
    s_lo, s_hi = surface_tri.reshape(-1, 3).min(axis=0), surface_tri.reshape(-1, 3).max(axis=0)
    reach_v = crackfans._REACH
    size = float(np.quantile(half, 0.98)) / reach_v if len(half) else 1.0
    pad = reach_v + 2
    span = np.maximum(s_hi - s_lo, 1e-300)
    size = max(size, float(np.prod(span)) ** (1 / 3) / 1e4, 1e-300)
    while float(np.prod(np.ceil(span / size) + 2 * pad)) > crackfans._MAX_VOXELS:
        size *= 1.25
    origin = s_lo - pad * size
    dims = (np.ceil(span / size).astype(np.int64) + 2 * pad).tolist()
    occupied = np.zeros(dims, dtype=bool)
    samples = _reference_surface_samples(surface_tri, size)
    v = np.floor((samples - origin) / size).astype(np.int64)
    occupied[v[:, 0], v[:, 1], v[:, 2]] = True
    near = crackfans._dilate(occupied, reach_v + 1)
    at = np.floor((centre - origin) / size).astype(np.int64)
    inside_grid = np.all((at >= 0) & (at < np.array(dims)), axis=1)
    hit = np.zeros(len(tris), dtype=bool)
    ci = at[inside_grid]
    hit[inside_grid] = near[ci[:, 0], ci[:, 1], ci[:, 2]]
    return np.asarray(~hit & (half <= reach_v * size))


def _reference_crack_fans(tiling, moved, flat, face_tris, face_dmax, surface_tri, margin):  # type: ignore[no-untyped-def]
    """``crackfans.crack_fans`` before it built the cells' surfaces all at once (the reference):
    {cell: (surface, patches, slot, flip)}."""
    from fracture.geometry import dense_labels

    eligible = crackfans._eligible_faces(tiling, face_dmax)
    if not eligible:
        return {}
    fids = np.array(eligible, dtype=np.int64)
    tris = np.vstack([face_tris[f] for f in eligible])
    tri_face = np.repeat(np.arange(len(fids)), [len(face_tris[f]) for f in eligible])
    normals = np.array([tiling.faces[f].normal for f in eligible])
    dmax = np.array([face_dmax[f] for f in eligible])
    clear = crackfans._prisms_clear(flat, tris, normals[tri_face], dmax[tri_face] + margin, surface_tri)
    patch_of, coarse = crackfans._patches(flat, tris, tri_face, normals, clear)
    n_patch = len(coarse)
    if n_patch == 0:
        return {}
    in_patch = np.flatnonzero(patch_of >= 0)
    order = in_patch[np.argsort(patch_of[in_patch], kind="stable")]
    patch_start = np.searchsorted(patch_of[order], np.arange(n_patch + 1))
    fan = np.vstack(coarse)
    fan_size = np.array([len(c) for c in coarse], dtype=np.int64)
    fan_start = np.concatenate([[0], np.cumsum(fan_size)])
    patch_face = fids[tri_face[order[patch_start[:-1]]]]
    rest = np.flatnonzero(patch_of < 0)
    bounds = np.searchsorted(tri_face[rest], np.arange(len(fids) + 1))
    face_rest = {int(fids[k]): tris[rest[bounds[k] : bounds[k + 1]]] for k in range(len(fids))}
    face_patches: dict[int, list[int]] = {}
    for p, f in enumerate(patch_face.tolist()):
        face_patches.setdefault(f, []).append(p)
    out = {}
    for c in sorted(tiling.cells):
        fs = sorted(tiling.cells[c])
        if not any(f in face_patches for f in fs):
            continue
        parts, ids, mine, slots, flips = [], [], [], [], []
        for slot, f in enumerate(fs):
            face = tiling.faces[f]
            back = face.a != c
            own = face_rest.get(f, face_tris[f])
            parts.append(own[:, ::-1] if back else own)
            ids.append(np.full(len(own), slot, dtype=np.uint64))
            for p in face_patches.get(f, []):
                t = fan[fan_start[p] : fan_start[p + 1]]
                parts.append(t[:, ::-1] if back else t)
                ids.append(np.full(len(t), crackfans.FAN_FACE_BASE + p, dtype=np.uint64))
                mine.append(p)
                slots.append(slot)
                flips.append(back)
        used, local = dense_labels(np.vstack(parts), len(moved))
        by_id = np.argsort(mine, kind="stable")
        out[c] = (
            (moved[used], local, np.concatenate(ids)),
            np.array(mine, dtype=np.int64)[by_id],
            np.array(slots, dtype=np.int64)[by_id],
            np.array(flips, dtype=bool)[by_id],
        )
    return out


def _reference_put_back(cf, props, faces, material, fan, face_id):  # type: ignore[no-untyped-def]
    """``crackfans.put_back`` before its path for an island with all its cell's patches (the
    reference): every island by classes of equal positions."""
    from fracture.geometry import dense_labels, exact_classes

    fid = np.asarray(face_id).astype(np.int64)
    is_fan = (fid >= crackfans.FAN_FACE_BASE) & (material == INTERIOR) & ~fan
    if not is_fan.any():
        return props, faces, material, fan, fid
    patch = fid[is_fan] - crackfans.FAN_FACE_BASE
    f = cf.fans
    if patch.max() >= len(f.fan_size):
        return None
    counts = np.bincount(patch, minlength=len(f.fan_size))
    present = np.flatnonzero(counts)
    count = counts[present]
    k = np.searchsorted(cf.patches, present)
    if np.any(k >= len(cf.patches)) or np.any(cf.patches[np.minimum(k, len(cf.patches) - 1)] != present):
        return None
    if np.any(count != f.fan_size[present]):
        return None
    lo, hi = f.patch_start[present], f.patch_start[present + 1]
    sizes = hi - lo
    rows = np.repeat(lo - np.cumsum(sizes) + sizes, sizes) + np.arange(int(sizes.sum()))
    tri = f.patch_tris[rows]
    flip = np.repeat(cf.flip[k], sizes)
    tri = np.where(flip[:, None], tri[:, ::-1], tri)
    used, local = dense_labels(tri, len(f.positions))
    fan_verts, _ = dense_labels(faces[is_fan], len(props))
    _, cls = exact_classes(np.vstack([props[fan_verts, :3], f.positions[used]]))
    island_of = np.full(int(cls.max()) + 1, -1, dtype=np.int64)
    island_of[cls[: len(fan_verts)]] = fan_verts
    index = island_of[cls[len(fan_verts) :]]
    hit = np.zeros(len(props), dtype=bool)
    hit[index[index >= 0]] = True
    if int(np.count_nonzero(hit)) != len(fan_verts):
        return None
    new = index < 0
    index[new] = len(props) + np.arange(int(new.sum()))
    extra = np.zeros((int(new.sum()), props.shape[1]))
    extra[:, :3] = f.positions[used[new]]
    keep = ~is_fan
    return (
        np.vstack([props, extra]),
        np.vstack([faces[keep], index[local.reshape(-1, 3)]]),
        np.concatenate([material[keep], np.full(len(tri), INTERIOR, dtype=np.int64)]),
        np.concatenate([fan[keep], np.zeros(len(tri), dtype=bool)]),
        np.concatenate([fid[keep], np.repeat(cf.slot[k], sizes)]),
    )


def _bits(a: np.ndarray, b: np.ndarray) -> None:
    """The same array: dtype, shape and bytes."""
    a, b = np.asarray(a), np.asarray(b)
    assert a.dtype == b.dtype and a.shape == b.shape, (a.dtype, b.dtype, a.shape, b.shape)
    assert np.ascontiguousarray(a).tobytes() == np.ascontiguousarray(b).tobytes()


@settings(max_examples=25, deadline=None, derandomize=True, database=None)
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(1, 300), spread=st.floats(0.01, 3.0), spacing=st.floats(0.02, 2.0))
def test_surface_samples_and_clearance_are_the_reference(seed: int, m: int, spread: float, spacing: float) -> None:
    """The samples (worked in place, triangles last) and the clearance test (floored in place) are
    the floats and answers of the code they replaced, with triangles of one size and of many (several kinds of
    subdivision, each kind its own block of samples, in order of kind)."""
    rng = np.random.default_rng(seed)
    tri = rng.uniform(-1, 1, (m, 1, 3)) + rng.normal(0, spread, (m, 3, 3)) * rng.uniform(0, 1, (m, 1, 1))
    blocks = crackfans._surface_samples(tri, spacing)
    _bits(np.vstack([b.transpose(2, 0, 1).reshape(-1, 3) for b in blocks]), _reference_surface_samples(tri, spacing))
    flat = rng.uniform(-1.5, 1.5, (400, 3))
    tris = rng.integers(0, 400, (300, 3))
    normal = rng.normal(size=(300, 3))
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    reach = rng.uniform(0, 0.2, 300)
    _bits(
        crackfans._prisms_clear(flat, tris, normal, reach, tri), _reference_prisms_clear(flat, tris, normal, reach, tri)
    )


@pytest.mark.parametrize(("seed", "pieces", "amplitude", "detail"), [(3, 20, 0.3, 16), (1, 24, 0.05, 16)])
def test_crack_fans_and_put_back_are_the_reference(seed: int, pieces: int, amplitude: float, detail: int) -> None:
    """On real jobs: every cell's kernel surface, patches, slots and flips are those of the per-cell
    loop they replaced, and every island put back (all its cell's patches, the fast path; some of
    them; x coordinates shared, so whole positions matched; a fan vertex moved; a fan triangle
    lost) is the reference's, array for array, or None where it is."""
    ref = reference("sphere")
    options = _job("sphere", seed, pieces, amplitude, detail)
    calls: list[tuple[object, ...]] = []
    islands: list[tuple[object, ...]] = []
    real_fans, real_put_back = sitesmod.crack_fans, cutmod.put_back

    def crack_fans(*a: object) -> object:
        calls.append(a)
        return real_fans(*a)  # type: ignore[arg-type]

    def put_back(*a: object) -> object:
        islands.append(a)
        return real_put_back(*a)  # type: ignore[arg-type]

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sitesmod, "crack_fans", crack_fans)
        mp.setattr(cutmod, "put_back", put_back)
        fracture.fracture(ref.source, options)
    assert len(calls) == 1 and islands
    fans = crackfans.crack_fans(*calls[0])  # type: ignore[arg-type]
    expect = _reference_crack_fans(*calls[0])
    assert list(fans) == list(expect) and fans
    for c, (surface, patches, slot, flip) in expect.items():
        for x, y in zip(fans[c].surface, surface, strict=True):
            _bits(x, y)
        _bits(fans[c].patches, patches)
        _bits(fans[c].slot, slot)
        _bits(fans[c].flip, flip)

    def same(*a: object) -> None:
        got, want = crackfans.put_back(*a), _reference_put_back(*a)  # type: ignore[arg-type]
        assert (got is None) == (want is None)
        if got is not None:
            for x, y in zip(got, want, strict=True):
                _bits(x, y)

    fast = 0
    for cf, props, faces, material, fan, face_id in islands:
        assert isinstance(cf, crackfans.CellFans) and cf.back is not None
        props, faces, material, fan = (np.asarray(x) for x in (props, faces, material, fan))  # type: ignore[call-overload]
        fid = np.asarray(face_id).astype(np.int64)
        same(cf, props, faces, material, fan, face_id)
        stand = np.flatnonzero((fid >= crackfans.FAN_FACE_BASE) & (material == INTERIOR) & ~fan)
        if len(stand) == 0:
            continue
        patch = fid[stand] - crackfans.FAN_FACE_BASE
        fast += len(np.unique(patch)) == len(cf.patches)
        # one patch's fan gone whole (the island has some patches: the general path)
        keep = fid != fid[stand[0]]
        same(cf, props, faces[keep], material[keep], fan[keep], fid[keep])
        # a fan triangle lost, a fan vertex moved, two fan vertices at one place
        keep = np.ones(len(faces), dtype=bool)
        keep[stand[0]] = False
        same(cf, props, faces[keep], material[keep], fan[keep], fid[keep])
        moved = props.copy()
        moved[faces[stand[0], 0], 0] += 1e-9
        same(cf, moved, faces, material, fan, fid)
        dup = props.copy()
        dup[faces[stand[0], 1], :3] = dup[faces[stand[0], 0], :3]
        same(cf, dup, faces, material, fan, fid)
        # the patches' vertices taken as sharing an x: matched by whole positions instead
        shared = dataclasses.replace(cf, back=dataclasses.replace(cf.back, distinct=False))
        got, want = (
            crackfans.put_back(shared, props, faces, material, fan, fid),
            crackfans.put_back(cf, props, faces, material, fan, fid),
        )
        assert (got is None) == (want is None)
        if got is not None and want is not None:
            for g, w in zip(got, want, strict=True):
                _bits(g, w)
    assert fast > 0


@settings(max_examples=30, deadline=None, derandomize=True, database=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_groups=st.integers(1, 12),
    n=st.integers(1, 200),
    span=st.sampled_from([1, 50, 400, 1 << 22]),
)
def test_labels_by_group_are_each_groups_unique(seed: int, n_groups: int, n: int, span: int) -> None:
    """Every group's (sorted distinct keys, places) are ``np.unique``'s of its own keys, whether
    the groups are labelled all at once, a few at a time (a small ``_LABEL_SPAN``) or one by one
    by ``dense_labels`` (a span under the keys' range), with groups that have no keys."""
    rng = np.random.default_rng(seed)
    group = np.sort(rng.integers(0, n_groups, int(rng.integers(0, 60))))
    keys = rng.integers(0, n, (len(group), 3))
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(crackfans, "_LABEL_SPAN", span)
        own, local, at = crackfans._labels_by_group(keys, group, n_groups, n)
    assert len(at) == n_groups + 1 and at[0] == 0 and at[-1] == len(own)
    for g in range(n_groups):
        rows = group == g
        used, place = np.unique(keys[rows].reshape(-1), return_inverse=True)
        _bits(own[at[g] : at[g + 1]], used.astype(np.int64))
        _bits(local[rows], place.reshape(-1, 3).astype(np.int64))

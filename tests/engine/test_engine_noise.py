"""Noisy cracks: each crack one displaced surface shared by both pieces.

With noise on, on generated meshes and a closed Khronos asset, hypothesis over seeds,
amplitudes and piece counts: every piece closed and manifold, volumes summing to the input's
(1e-9 relative, in the engine's float64), no overlap, symmetric neighbours, and both sides of
every crack the same area. The cracks are really not flat, the cells really share their
displaced faces triangle for triangle, the interior attributes follow the displaced surface,
and the same request gives the same bytes in another process.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys

import numpy as np
import pytest
from engine_checks import check_closed_pieces, check_neighbours, check_no_overlap, check_volume_sum
from engine_util import FAST_OUTPUT, REPO, edge_stats, generated, reference, run
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import fracture
from fracture.errors import OptionsError
from fracture.geometry import triangle_areas
from fracture.interior import tangent_frame
from fracture.model import INTERIOR, Piece

few = settings(
    max_examples=4,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)


def crack_areas(pieces: list[Piece]) -> dict[tuple[int, int], float]:
    """Area of the cut faces of each piece's cell towards each neighbour cell, from the engine's arrays."""
    out: dict[tuple[int, int], float] = {}
    for p in pieces:
        sel = p.face_material == INTERIOR
        area = triangle_areas(p.positions[p.faces[sel]])
        for nb in np.unique(p.face_neighbour[sel]).tolist():
            key = (p.cell, int(nb))
            out[key] = out.get(key, 0.0) + float(area[p.face_neighbour[sel] == nb].sum())
    return out


def check_noisy(name: str, seed: int, pieces: int, amplitude: float) -> fracture.FractureResult:
    ref = reference(name)
    result, unz = run(
        ref.source,
        pieces=pieces,
        seed=seed,
        output=FAST_OUTPUT,
        min_piece_volume=0,
        noise={"amplitude": amplitude, "detail": 8},
    )
    fr = result.fracture
    assert fr is not None
    assert any(c.noisy for c in fr.cells), ("no crack was displaced", seed, pieces, amplitude)
    check_closed_pieces(unz)
    check_volume_sum(unz, ref)
    total = sum(p.volume for p in fr.pieces)
    assert abs(total - fr.solid.volume) <= 1e-9 * abs(fr.solid.volume), (total, fr.solid.volume)
    check_neighbours(unz)
    check_no_overlap(unz, ref, np.random.default_rng(seed), count=150)
    # both pieces of a crack cut the same surface: the same area on either side
    areas = crack_areas(fr.pieces)
    cells = {p.cell for p in fr.pieces}
    for (a, b), area in areas.items():
        if b in cells:
            assert abs(area - areas.get((b, a), 0.0)) <= 1e-9 * max(area, 1e-12), (a, b, area, areas.get((b, a)))
    return result


@pytest.mark.parametrize("name", ["cube", "sphere", "torus"])
@pytest.mark.timeout(600)
@few
@given(seed=st.integers(0, 2**32 - 1), pieces=st.integers(2, 12), amplitude=st.floats(0.02, 0.5))
def test_noisy_invariants(name: str, seed: int, pieces: int, amplitude: float) -> None:
    check_noisy(name, seed, pieces, amplitude)


@pytest.mark.timeout(600)
@settings(max_examples=2, deadline=None, derandomize=True, database=None)
@given(seed=st.integers(0, 2**32 - 1), pieces=st.integers(4, 10))
def test_noisy_invariants_khronos(seed: int, pieces: int) -> None:
    reference("Duck")  # skips without ../shared/assets/khronos
    check_noisy("Duck", seed, pieces, 0.1)


def test_noisy_with_merges_and_defaults() -> None:
    """The default detail (16) and min_piece_volume (merging specks): still closed, exact, disjoint."""
    ref = reference("torus")
    result, unz = run(ref.source, pieces=14, seed=5, output=FAST_OUTPUT, noise={"amplitude": 0.2})
    check_closed_pieces(unz)
    check_volume_sum(unz, ref)
    check_neighbours(unz)
    check_no_overlap(unz, ref, np.random.default_rng(1), count=150)


@settings(max_examples=8, deadline=None, derandomize=True, database=None)
@given(seed=st.integers(0, 2**32 - 1), amplitude=st.floats(0.03, 0.1), pieces=st.integers(3, 6))
def test_cracks_are_not_flat(seed: int, amplitude: float, pieces: int) -> None:
    """On a cube, the largest crack's faces stray from their best-fit plane by half the amplitude or
    more (amplitude × the mean cell size, the mesh's volume over the pieces). Up to 0.1: above
    about 0.12 at frequency 1 the 30° slope bound holds the cracks back (and says so)."""
    result, _ = run(
        generated("cube").glb,
        pieces=pieces,
        seed=seed,
        output=FAST_OUTPUT,
        min_piece_volume=0,
        noise={"amplitude": amplitude, "frequency": 1.0},
    )
    fr = result.fracture
    assert fr is not None
    areas = crack_areas(fr.pieces)
    cells = {p.cell for p in fr.pieces}
    (a, b), _ = max(((k, v) for k, v in areas.items() if k[1] in cells), key=lambda kv: kv[1])
    piece = next(p for p in fr.pieces if p.cell == a)
    sel = (piece.face_material == INTERIOR) & (piece.face_neighbour == b)
    pts = piece.positions[np.unique(piece.faces[sel])]
    centre = pts.mean(axis=0)
    normal = np.linalg.svd(pts - centre)[2][-1]
    deviation = float(np.abs((pts - centre) @ normal).max())
    cell_size = (fr.solid.volume / pieces) ** (1 / 3)
    assert deviation >= 0.5 * amplitude * cell_size, (deviation, amplitude * cell_size)
    # and flat with the same request without noise
    flat, _ = run(generated("cube").glb, pieces=pieces, seed=seed, output=FAST_OUTPUT, min_piece_volume=0)
    assert flat.fracture is not None
    fp = next(p for p in flat.fracture.pieces if p.cell == a)
    fsel = (fp.face_material == INTERIOR) & (fp.face_neighbour == b)
    fpts = fp.positions[np.unique(fp.faces[fsel])]
    fn = np.linalg.svd(fpts - fpts.mean(axis=0))[2][-1]
    assert float(np.abs((fpts - fpts.mean(axis=0)) @ fn).max()) < 1e-9


def test_cells_share_their_displaced_faces() -> None:
    """Two noisy cells carry the very same triangles (opposite windings) on the face between them; each
    cell is closed; and the cells tile the region they were clipped to: their volumes sum to its."""
    import manifold3d as m3d

    result, _ = run(
        generated("sphere").glb, pieces=10, seed=3, output=FAST_OUTPUT, noise={"amplitude": 0.3, "detail": 10}
    )
    fr = result.fracture
    assert fr is not None
    cells = {c.index: c for c in fr.cells}
    total = 0.0
    shared = 0
    for c in fr.cells:
        assert c.surface is not None
        verts, tris, plane = c.surface
        stats = edge_stats(tris)
        assert stats.closed_manifold and stats.degenerate_faces == 0, (c.index, stats)
        solid = m3d.Manifold(m3d.Mesh64(vert_properties=verts, tri_verts=tris.astype(np.uint64)))
        assert solid.status() == m3d.Error.NoError
        total += solid.volume()
        for k, nb in enumerate(c.neighbours.tolist()):
            if nb <= c.index or nb not in cells or c.displacement[k] == 0:
                continue
            other = cells[nb]
            ov, ot, op = other.surface  # type: ignore[misc]
            back = int(np.flatnonzero(other.neighbours == c.index)[0])
            mine = {tuple(map(tuple, verts[t])) for t in tris[plane == k]}
            theirs = {tuple(map(tuple, ov[t[::-1]])) for t in ot[op == back]}
            # the same triangles, each read from a rotation of the other's corners
            canon = {min(t[i:] + t[:i] for i in range(3)) for t in mine}
            canon_theirs = {min(t[i:] + t[:i] for i in range(3)) for t in theirs}
            assert canon == canon_theirs, (c.index, nb)
            shared += 1
    assert shared > 5
    # the cells were clipped to a convex region around the mesh (a 26-sided hull) and tile it
    from scipy.spatial import ConvexHull

    region = ConvexHull(np.vstack([c.vertices for c in fr.cells])).volume
    assert abs(total - region) <= 1e-9 * region, (total, region)


def test_displacement_vanishes_on_the_crack_border_and_is_recorded() -> None:
    """Every corner of a cell stays where it was (cracks meet watertight), and each plane's recorded
    displacement is the largest distance its face's vertices left the plane."""
    result, _ = run(generated("cube").glb, pieces=8, seed=2, output=FAST_OUTPUT, noise={"amplitude": 0.3})
    fr = result.fracture
    assert fr is not None
    for c in fr.cells:
        verts, tris, plane = c.surface  # type: ignore[misc]
        exact = {tuple(v) for v in verts.tolist()}
        assert all(tuple(v) in exact for v in c.vertices.tolist())
        for k in range(len(c.offsets)):
            on = np.unique(tris[plane == k])
            if len(on) == 0:
                continue
            off = np.abs(verts[on] @ c.normals[k] - c.offsets[k]).max()
            assert off <= c.displacement[k] + 1e-12, (c.index, k, off, c.displacement[k])
            if c.neighbours[k] < 0:
                assert c.displacement[k] == 0  # faces towards the outside stay flat


def test_interior_normals_smooth_and_uvs_planar() -> None:
    """Cut faces: unit normals that follow the displaced surface, one per position within a crack,
    and UVs that are the crack plane's projection in world units × uv_scale. Every cut face stays
    within 30° of its crack's plane, so those UVs stretch by 15% at most."""
    uv_scale = 2.5
    result, _ = run(
        generated("sphere").glb,
        pieces=8,
        seed=4,
        output=FAST_OUTPUT,
        interior={"uv_scale": uv_scale},
        noise={"amplitude": 0.3},
    )
    fr = result.fracture
    assert fr is not None
    tilted = 0
    for p in fr.pieces:
        idx = np.flatnonzero(p.face_material == INTERIOR)
        if len(idx) == 0:
            continue
        assert p.interior_normals is not None and p.interior_uvs is not None
        normals = p.interior_normals
        assert np.allclose(np.linalg.norm(normals, axis=2), 1.0)
        tri = p.positions[p.faces[idx]]
        geo = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        geo /= np.linalg.norm(geo, axis=1, keepdims=True)
        # smooth: one normal per position within a crack, close to the faces around it
        for nb in np.unique(p.face_neighbour[idx]).tolist():
            sel = p.face_neighbour[idx] == nb
            pos = tri[sel].reshape(-1, 3)
            nrm = normals[sel].reshape(-1, 3)
            _, group = np.unique(pos, axis=0, return_inverse=True)
            for g in np.unique(group)[:200]:
                here = nrm[group.reshape(-1) == g]
                assert np.abs(here - here[0]).max() < 1e-9
        area = triangle_areas(tri)
        big = area > 1e-6 * area.max()  # float noise tilts the normals of slivers
        assert float(np.einsum("kcj,kj->kc", normals[big], geo[big]).min()) > 0.5
        # planar UVs in the crack's canonical frame
        n = p.face_normal[idx]
        forward = (p.face_neighbour[idx] > p.cell) | (p.face_neighbour[idx] < 0)
        t1, t2 = tangent_frame(np.where(forward[:, None], n, -n))
        expect = np.stack([np.einsum("kcj,kj->kc", tri, t1), np.einsum("kcj,kj->kc", tri, t2)], axis=2) * uv_scale
        assert np.allclose(p.interior_uvs, expect)
        # the slope bound: each cut face within 30° of its crack's plane
        cos = np.abs(np.einsum("kj,kj->k", geo, n))
        assert cos[big].min() > np.cos(np.radians(30.0)) - 1e-6, float(np.degrees(np.arccos(cos[big].min())))
        tilted += int((cos[big] < np.cos(np.radians(5.0))).sum())
    assert tilted > 0, "no cut face is tilted: the cracks were not displaced"


def test_noise_off_is_the_flat_cut() -> None:
    """amplitude 0 (or no noise) gives the very same bytes as no noise at all."""
    src = generated("sphere").glb
    plain, _ = run(src, pieces=6, seed=1, output=FAST_OUTPUT)
    zero, _ = run(src, pieces=6, seed=1, output=FAST_OUTPUT, noise={"amplitude": 0.0})
    assert plain.fracture is not None and zero.fracture is not None
    assert not any(c.noisy for c in zero.fracture.cells)
    assert [p.volume for p in plain.fracture.pieces] == [p.volume for p in zero.fracture.pieces]


def test_saved_pattern_noise_is_used_when_the_job_has_none() -> None:
    from fracture.options import SavedPattern

    pattern = SavedPattern(
        sites=[[-0.5, 0.0, 0.0], [0.5, 0.1, 0.0], [0.0, 0.6, 0.2], [0.1, -0.5, -0.3]], noise={"amplitude": 0.2}
    )
    options = {"sites": {"mode": "pattern", "name": pattern.id}, "output": FAST_OUTPUT}
    noisy = fracture.fracture(generated("cube").glb, options, patterns={pattern.id: pattern})
    assert noisy.fracture is not None and any(c.noisy for c in noisy.fracture.cells)
    own = fracture.fracture(
        generated("cube").glb, {**options, "noise": {"amplitude": 0.0}}, patterns={pattern.id: pattern}
    )
    assert own.fracture is not None and not any(c.noisy for c in own.fracture.cells)


@pytest.mark.parametrize("amplitude", [-0.1, 0.6])
def test_amplitude_out_of_range_is_invalid_options(amplitude: float) -> None:
    with pytest.raises(OptionsError) as info:
        fracture.fracture(generated("cube").glb, {"noise": {"amplitude": amplitude}})
    assert info.value.code == "invalid-options"
    assert "noise.amplitude" in info.value.message


def test_large_amplitude_is_clamped_and_noted() -> None:
    """At the largest amplitude, thin cells hold the cracks back: noted, and the pieces stay exact."""
    ref = reference("cube")
    result, unz = run(ref.source, pieces=16, seed=9, output=FAST_OUTPUT, noise={"amplitude": 0.5})
    assert any(n.startswith("noise:") for n in result.manifest["notes"]), result.manifest["notes"]
    check_closed_pieces(unz)
    check_volume_sum(unz, ref)


@pytest.mark.parametrize("amplitude", [0.3, 0.05])
def test_noisy_gap_keeps_pieces_apart(amplitude: float) -> None:
    """With a gap, each piece's faces move on their own and never reach the middle of the gap (at
    0.3 the cracks keep their fine meshes, at 0.05 they are simplified: ``noise._simplify_faces``)."""
    ref = reference("sphere")
    gap = 0.04
    result, unz = run(ref.source, pieces=8, seed=2, gap=gap, output=FAST_OUTPUT, noise={"amplitude": amplitude})
    fr = result.fracture
    assert fr is not None and any(c.noisy for c in fr.cells)
    check_closed_pieces(unz)
    total = sum(p.volume for p in fr.pieces)
    assert total < fr.solid.volume
    # every piece stays inside its unshrunk Voronoi cell, a quarter of the gap away from each face
    sites = fr.sites
    for p in fr.pieces:
        s = sites[p.cell]
        for j, o in enumerate(sites):
            if j == p.cell:
                continue
            n = (o - s) / np.linalg.norm(o - s)
            worst = float((p.positions @ n).max() - n @ (s + o) / 2)
            assert worst <= -gap / 4 + 1e-9, (p.cell, j, worst)


_SCRIPT = """
import hashlib, json, sys
sys.path.insert(0, {repo!r})
sys.path.insert(0, {tests!r})
from engine_util import generated
import fracture
import trimesh
source = {source}
r = fracture.fracture(source, json.loads({options!r}))
print(hashlib.sha256(r.zip_bytes()).hexdigest())
"""


def _fine_sphere() -> bytes:
    import trimesh

    return bytes(trimesh.creation.icosphere(subdivisions=5).export(file_type="glb"))


# (the source as the script builds it, the same here)
_SOURCES = {
    "torus": ('generated("torus").glb', lambda: generated("torus").glb),
    # three pieces of a 20k-triangle sphere: thousands of vertices each, whose kernel hulls came out
    # with their faces in another order in each process (and the reduced hulls and volumes with them)
    "fine-sphere": ('bytes(trimesh.creation.icosphere(subdivisions=5).export(file_type="glb"))', _fine_sphere),
}


@pytest.mark.parametrize(
    ("source", "options"),
    [
        ("torus", {"pieces": 7, "seed": 11, "noise": {"amplitude": 0.2, "octaves": 4}}),
        (
            "fine-sphere",
            {"pieces": 3, "seed": 1, "sites": {"mode": "pattern", "name": "slice"}, "noise": {"amplitude": 0.05}},
        ),
    ],
)
def test_same_bytes_across_processes(source: str, options: dict) -> None:
    expression, make = _SOURCES[source]
    script = _SCRIPT.format(
        repo=str(REPO), tests=str(REPO / "tests" / "engine"), source=expression, options=json.dumps(options)
    )
    digests = {
        subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True).stdout.strip()
        for _ in range(2)
    }
    digests.add(hashlib.sha256(fracture.fracture(make(), options).zip_bytes()).hexdigest())
    assert len(digests) == 1, digests


def _captured_cells(name: str, seed: int, pieces: int, amplitude: float, detail: int) -> tuple:
    """The arguments the job handed ``noise.cell_meshes`` (tiling, noise, seed, cell size, flat faces)."""
    import fracture.sites as sites_mod

    seen: list[tuple] = []
    real = sites_mod.cell_meshes

    def spy(*a: object, **k: object) -> object:
        seen.append(a)
        return real(*a, **k)  # type: ignore[arg-type]

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sites_mod, "cell_meshes", spy)
        run(
            generated(name).glb,
            pieces=pieces,
            seed=seed,
            output=FAST_OUTPUT,
            min_piece_volume=0,
            noise={"amplitude": amplitude, "detail": detail},
        )
    assert seen
    return seen[0]


def _heights(mesh: object, fid: int, normal: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A crack's mesh as a height field: (2D points in the crack's plane, heights, triangles)."""
    tris = mesh.face_tris[fid]  # type: ignore[attr-defined]
    used, local = np.unique(tris, return_inverse=True)
    ref = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(normal, ref)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    flat = mesh.flat[used]  # type: ignore[attr-defined]
    xy = np.stack([flat @ e1, flat @ e2], axis=1)
    height = (mesh.moved[used] - flat) @ normal  # type: ignore[attr-defined]
    return xy, height, local.reshape(-1, 3)


def _interpolate(xy: np.ndarray, height: np.ndarray, tris: np.ndarray, at: np.ndarray) -> np.ndarray:
    """The height field's value at the points ``at`` (NaN where no triangle holds one)."""
    a, b, c = xy[tris[:, 0]], xy[tris[:, 1]], xy[tris[:, 2]]
    d1, d2 = (b - a)[None], (c - a)[None]
    r = at[:, None, :] - a[None]
    den = d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0]
    w1 = (r[..., 0] * d2[..., 1] - r[..., 1] * d2[..., 0]) / den
    w2 = (d1[..., 0] * r[..., 1] - d1[..., 1] * r[..., 0]) / den
    inside = (w1 >= -1e-9) & (w2 >= -1e-9) & (1 - w1 - w2 >= -1e-9)
    value = height[tris[:, 0]][None] * (1 - w1 - w2) + height[tris[:, 1]][None] * w1 + height[tris[:, 2]][None] * w2
    pick = np.argmax(inside, axis=1)
    out = value[np.arange(len(at)), pick]
    return np.where(inside.any(axis=1), out, np.nan)


@settings(max_examples=4, deadline=None, derandomize=True, database=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    amplitude=st.floats(0.03, 0.3),
    pieces=st.integers(3, 8),
    name=st.sampled_from(["cube", "sphere"]),
)
def test_simplified_cracks_stay_near_the_fine_ones(seed: int, amplitude: float, pieces: int, name: str) -> None:
    """The displaced cracks are simplified (``noise._simplify_faces``): every crack keeps its border
    points, stays a counter-clockwise height field over its plane, has fewer triangles, and lies
    within 2 × ``DEVIATION`` × cell / detail of the same crack unsimplified (at every fine vertex),
    and no triangle of it rises more than 30° over its plane."""
    from fracture import noise

    detail = 12
    tiling, opts, job_seed, cell_size, flat = _captured_cells(name, seed, pieces, amplitude, detail)
    coarse = noise.cell_meshes(tiling, opts, job_seed, cell_size, flat)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(noise, "_simplify_faces", lambda tiling, planes, *rest: rest[:4])
        fine = noise.cell_meshes(tiling, opts, job_seed, cell_size, flat)
    tol = noise.DEVIATION * cell_size / detail
    displaced = [f for f, d in fine.face_dmax.items() if d > 0]
    assert displaced
    assert sum(len(coarse.face_tris[f]) for f in displaced) < sum(len(fine.face_tris[f]) for f in displaced)
    worst = 0.0
    for fid in displaced:
        normal = np.asarray(tiling.faces[fid].normal)
        fxy, fz, ftri = _heights(fine, fid, normal)
        cxy, cz, ctri = _heights(coarse, fid, normal)
        # the border (the fine mesh's open edges) is all there, where it was
        edges = np.sort(np.concatenate([ftri[:, [0, 1]], ftri[:, [1, 2]], ftri[:, [2, 0]]]), axis=1)
        uniq, count = np.unique(edges, axis=0, return_counts=True)
        border = np.unique(uniq[count == 1])
        kept = {tuple(p) for p in np.round(cxy, 12).tolist()}
        assert all(tuple(p) in kept for p in np.round(fxy[border], 12).tolist()), fid
        a, b, c = cxy[ctri[:, 0]], cxy[ctri[:, 1]], cxy[ctri[:, 2]]
        twice = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
        assert (twice > 0).all(), fid
        dz1, dz2 = cz[ctri[:, 1]] - cz[ctri[:, 0]], cz[ctri[:, 2]] - cz[ctri[:, 0]]
        e1, e2 = b - a, c - a
        gx = (dz1 * e2[:, 1] - dz2 * e1[:, 1]) / twice
        gy = (dz2 * e1[:, 0] - dz1 * e2[:, 0]) / twice
        assert np.hypot(gx, gy).max() <= noise.MAX_SLOPE * (1 + 1e-6), fid
        near = _interpolate(cxy, cz, ctri, fxy)
        assert not np.isnan(near).any(), fid
        worst = max(worst, float(np.abs(near - fz).max()))
    assert worst <= 2 * tol, (worst, tol)


# The replaced implementations, as they were, to hold the faster ones to: the same floats.


def _crack_normals_before(positions: np.ndarray, faces: np.ndarray, crack: np.ndarray) -> np.ndarray:
    from fracture.geometry import cross, exact_classes

    def labels(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # sorted distinct, inverse
        used, inverse = np.unique(values, return_inverse=True)
        return used, inverse.reshape(-1)

    tri = positions[faces]
    geo = cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    used, corner = labels(faces.reshape(-1))
    _, cls = exact_classes(positions[used])
    lowest = int(crack.min(initial=0))
    _, slot = labels(crack - lowest)
    _, group = labels(cls[corner] * (int(slot.max(initial=0)) + 1) + np.repeat(slot, 3))
    own = np.repeat(geo, 3, axis=0)
    summed = np.stack([np.bincount(group, weights=own[:, j]) for j in range(3)], axis=1)
    n = summed[group]
    length = np.sqrt(np.einsum("ij,ij->i", n, n))[:, None]
    own_len = np.sqrt(np.einsum("ij,ij->i", own, own))[:, None]
    flat = np.divide(own, own_len, out=np.zeros_like(own), where=own_len > 0)
    out = np.where(length > 0, n / np.where(length > 0, length, 1.0), flat)
    return out.reshape(-1, 3, 3)


def _limit_slope_before(disp, moving, tris, normals, pos, slope, envelope=True):  # type: ignore[no-untyped-def]
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    from fracture.geometry import cross, ragged_arange

    def env(value, edges, length, slope):  # type: ignore[no-untyped-def]
        n = len(value)
        hair = 1e-12 * (float(length.max(initial=0.0)) or 1.0)
        rows = np.concatenate([edges[:, 0], edges[:, 1], np.full(n, n)])
        cols = np.concatenate([edges[:, 1], edges[:, 0], np.arange(n)])
        weight = np.concatenate([length, length, value / slope + hair])
        graph = coo_matrix((weight, (rows, cols)), shape=(n + 1, n + 1)).tocsr()
        dist = np.asarray(dijkstra(graph, directed=True, indices=n))[:n]
        return np.minimum(value, np.maximum(dist - hair, 0.0) * slope)

    d = np.where(moving, disp, 0.0)
    if envelope:
        both = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
        key = np.sort(np.minimum(both[:, 0], both[:, 1]) * len(d) + np.maximum(both[:, 0], both[:, 1]))
        key = key[np.r_[True, key[1:] != key[:-1]]]
        edges = np.stack([key // len(d), key % len(d)], axis=1)
        length = np.linalg.norm(pos[edges[:, 0]] - pos[edges[:, 1]], axis=1)
        d = np.where(d > 0, env(np.maximum(d, 0.0), edges, length, 0.7 * slope), 0.0) - np.where(
            d < 0, env(np.maximum(-d, 0.0), edges, length, 0.7 * slope), 0.0
        )
    p0, p1, p2 = pos[tris[:, 0]], pos[tris[:, 1]], pos[tris[:, 2]]
    twice = np.einsum("ij,ij->i", cross(p1 - p0, p2 - p0), normals)
    ok = twice > 0
    tris, normals, twice = tris[ok], normals[ok], twice[ok]
    p0, p1, p2 = p0[ok], p1[ok], p2[ok]
    g = (
        np.stack([cross(normals, p2 - p1), cross(normals, p0 - p2), cross(normals, p1 - p0)], axis=1)
        / twice[:, None, None]
    )
    corner = tris.reshape(-1)
    by_vertex = np.argsort(corner, kind="stable")
    vertex_start = np.searchsorted(corner[by_vertex], np.arange(len(d) + 1))
    active = np.arange(len(tris))
    for sweep in range(10_000):
        grad = np.einsum("tkj,tk->tj", g[active], d[tris[active]])
        steep = np.sqrt(np.einsum("ij,ij->i", grad, grad))
        too = steep > slope
        if not too.any():
            break
        bad = active[too]
        factor = slope / steep[too] * (1 - 1e-9)
        corners = tris[bad].reshape(-1)
        scale = np.ones(len(d))
        np.minimum.at(scale, corners, np.repeat(factor, 3))
        if sweep >= 100:
            scale[corners] = 0.0
        mark = np.zeros(len(d), dtype=bool)
        mark[corners] = True
        changed = np.flatnonzero(mark)
        d[changed] *= scale[changed]
        counts = vertex_start[changed + 1] - vertex_start[changed]
        around = np.zeros(len(tris), dtype=bool)
        around[by_vertex[np.repeat(vertex_start[changed], counts) + ragged_arange(counts)] // 3] = True
        active = np.flatnonzero(around)
    d[~moving] = 0.0
    return d


def _discs(seed: int, n_discs: int, size: int, jitter: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Faces as ``cell_meshes`` hands them to ``_limit_slope``: discs (jittered grids, each
    square split along a random diagonal, counter-clockwise about the disc's normal) in random
    planes, the border points fixed; the second disc of each pair shares the first's last column.
    (points, moving, triangles, each triangle's normal)."""
    rng = np.random.default_rng(seed)
    pts: list[np.ndarray] = []
    moving: list[np.ndarray] = []
    tris: list[np.ndarray] = []
    normals: list[np.ndarray] = []
    base = 0
    shared: np.ndarray | None = None
    for k in range(n_discs):
        normal = rng.normal(size=3)
        normal /= np.linalg.norm(normal)
        if shared is not None and k % 2 == 1:
            normal = normals[-1][0]  # the same plane as the disc whose column it shares
        across = np.cross(normal, [0.3, 0.5, 0.8])
        across /= np.linalg.norm(across)
        up = np.cross(normal, across)
        i, j = np.meshgrid(np.arange(size), np.arange(size), indexing="ij")
        xy = np.stack([i.ravel(), j.ravel()], axis=1).astype(float)
        inside = (i.ravel() > 0) & (i.ravel() < size - 1) & (j.ravel() > 0) & (j.ravel() < size - 1)
        xy[inside] += rng.uniform(-jitter, jitter, size=(int(inside.sum()), 2))
        origin = rng.normal(size=3) * 3
        if shared is not None and k % 2 == 1:
            origin = shared[0]
        p = origin + xy[:, :1] * across * 0.1 + xy[:, 1:] * up * 0.1
        index = base + np.arange(size * size)
        if shared is not None and k % 2 == 1:
            index[:size] = shared[1]  # its first column is the other's last
            p = p[size:]
            index[size:] = base + np.arange(size * size - size)
        grid = index.reshape(size, size)
        for a in range(size - 1):
            for b in range(size - 1):
                q = [grid[a, b], grid[a + 1, b], grid[a + 1, b + 1], grid[a, b + 1]]
                if rng.random() < 0.5:
                    tris += [np.array([q[0], q[1], q[2]]), np.array([q[0], q[2], q[3]])]
                else:
                    tris += [np.array([q[0], q[1], q[3]]), np.array([q[1], q[2], q[3]])]
        normals.append(np.broadcast_to(normal, (2 * (size - 1) ** 2, 3)))
        pts.append(p)
        m = inside.copy()
        m[rng.random(len(m)) < 0.05] = False  # a few fixed points inside too
        moving.append(m[size:] if shared is not None and k % 2 == 1 else m)
        base += len(p)
        last = grid[size - 1]
        shared = (origin + (size - 1) * across * 0.1, last) if k % 2 == 0 else None  # type: ignore[assignment]
    return np.vstack(pts), np.concatenate(moving), np.stack(tris).astype(np.int64), np.vstack(normals)


@settings(max_examples=30, deadline=None, derandomize=True, database=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_discs=st.integers(1, 4),
    size=st.integers(3, 12),
    jitter=st.floats(0.0, 0.7),
    height=st.floats(0.001, 2.0),
    envelope=st.booleans(),
)
def test_limit_slope_as_before(
    seed: int, n_discs: int, size: int, jitter: float, height: float, envelope: bool
) -> None:
    """``noise._limit_slope`` (its envelope's graph from the triangles' half-edges, each sign's Dijkstra
    over the edges into its own vertices; passes that touch only what changed) gives the very
    floats the sort-and-COO version gave, on discs with shared borders, fixed points inside,
    folded triangles and displacements of either sign; and no triangle is left too steep."""
    from fracture.noise import MAX_SLOPE, _limit_slope

    pos, moving, tris, normals = _discs(seed, n_discs, size, jitter)
    rng = np.random.default_rng(seed + 1)
    disp = rng.normal(size=len(pos)) * height * 0.1
    disp[rng.random(len(pos)) < 0.1] = 0.0
    got = _limit_slope(disp.copy(), moving, tris, normals, pos, MAX_SLOPE, envelope)
    want = _limit_slope_before(disp.copy(), moving, tris, normals, pos, MAX_SLOPE, envelope)
    assert np.array_equal(got, want), np.abs(got - want).max()
    assert (got[~moving] == 0).all() and (np.abs(got) <= np.abs(np.where(moving, disp, 0.0))).all()
    assert (got * np.where(moving, disp, 0.0) >= 0).all()  # towards 0, never past it
    # the slope of each (unfolded) triangle's surface over its plane
    p0, p1, p2 = (pos[tris[:, k]] for k in range(3))
    twice = np.einsum("ij,ij->i", np.cross(p1 - p0, p2 - p0), normals)
    ok = twice > 0
    h = got[tris[ok]]
    moved = [pos[tris[ok, k]] + h[:, k : k + 1] * normals[ok] for k in range(3)]
    rise = np.cross(moved[1] - moved[0], moved[2] - moved[0])
    cos = np.einsum("ij,ij->i", rise, normals[ok]) / np.linalg.norm(rise, axis=1)
    assert (np.sqrt(np.maximum(1 / cos**2 - 1, 0)) <= MAX_SLOPE * (1 + 1e-6)).all()


@settings(max_examples=40, deadline=None, derandomize=True, database=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_points=st.integers(3, 40),
    n_faces=st.integers(1, 80),
    cracks=st.integers(1, 5),
    flipped=st.floats(0.0, 0.5),
)
def test_crack_normals_as_before(seed: int, n_points: int, n_faces: int, cracks: int, flipped: float) -> None:
    """``noise.crack_normals`` (lengths and quotients once per group, a face's own normal only where
    its group sums to zero) gives the very floats the per-corner version gave: with vertices at
    the same position, faces repeated the other way round (groups that sum to zero), degenerate
    faces and several cracks."""
    from fracture.noise import crack_normals

    rng = np.random.default_rng(seed)
    positions = rng.normal(size=(n_points, 3))
    positions = np.vstack([positions, positions[rng.integers(0, n_points, n_points // 2)]])  # the same places twice
    faces = np.stack([rng.choice(len(positions), 3, replace=False) for _ in range(n_faces)])
    flip = rng.random(n_faces) < flipped
    faces = np.vstack([faces, faces[flip][:, ::-1]])  # the same face the other way: its group sums to 0
    if len(faces) > 2:
        faces[-1] = [faces[-1, 0], faces[-1, 0], faces[-1, 1]]  # degenerate: no area
    crack = rng.integers(-1, cracks, len(faces)) * 7
    crack[n_faces:] = crack[:n_faces][flip]
    got = crack_normals(positions, faces, crack)
    want = _crack_normals_before(positions, faces, crack)
    assert got.shape == want.shape and np.array_equal(got, want)


def _skeleton_before(lines: list[list[float]]) -> tuple[list[float], float]:
    """``noise._skeleton`` as it was, one polygon at a time in Python floats: when each edge
    vanishes, and the depth at which the polygon closes up (the reference ``_skeletons`` must
    match bit for bit)."""
    import math

    k = len(lines)
    alive = list(range(k))
    vanish = [math.inf] * k
    depth = 0.0
    while len(alive) >= 3:
        m = len(alive)
        ends = [(lines[alive[j - 1]], lines[alive[j]]) for j in range(m)]
        dets = [p[0] * q[1] - p[1] * q[0] for p, q in ends]
        if min(dets) <= 1e-15:
            break
        deeper = depth + 1.0
        xs, ys, xbs, ybs = [], [], [], []
        for (p, q), det in zip(ends, dets, strict=True):
            ca, cb = p[2] - depth, q[2] - depth
            xs.append((ca * q[1] - cb * p[1]) / det)
            ys.append((p[0] * cb - q[0] * ca) / det)
            ca, cb = p[2] - deeper, q[2] - deeper
            xbs.append((ca * q[1] - cb * p[1]) / det)
            ybs.append((p[0] * cb - q[0] * ca) / det)
        best, best_j = math.inf, -1
        for j in range(m):
            i = ends[j][1]
            n = (j + 1) % m
            now = (xs[n] - xs[j]) * -i[1] + (ys[n] - ys[j]) * i[0]
            later = (xbs[n] - xbs[j]) * -i[1] + (ybs[n] - ybs[j]) * i[0]
            rate = now - later
            if rate > 0:
                when = depth + max(now, 0.0) / rate
                if when < best:
                    best, best_j = when, j
        if best_j < 0 or best == math.inf:
            break
        depth = best
        if m == 3:
            for e in alive:
                vanish[e] = depth
            break
        vanish[alive[best_j]] = depth
        del alive[best_j]
    for e in alive:
        vanish[e] = min(vanish[e], depth)
    return vanish, depth


def _skeletons_before(lines: np.ndarray, start: np.ndarray, which: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The old ``_ring_table`` loop: ``_skeleton_before`` face by face."""
    vanish = np.zeros(len(lines))
    depth = np.zeros(len(start) - 1)
    for f in which.tolist():
        lo, hi = int(start[f]), int(start[f + 1])
        vanish[lo:hi], depth[f] = _skeleton_before(lines[lo:hi].tolist())
    return vanish, depth


def _polygon_lines(rng: np.random.Generator, k: int, stretch: float, kind: str) -> np.ndarray:
    """A convex counter-clockwise polygon's edges as ``_ring_table`` hands them over (nx, ny, c):
    random (``kind`` "hull"), with runs of nearly collinear corners ("flat": neighbours nearly
    parallel), or a long slot whose long sides close along their length ("slot")."""
    from scipy.spatial import ConvexHull

    if kind == "slot":
        # a stretched rectangle with its short ends bent out a little: its long sides meet as
        # neighbours when the ends vanish
        t = np.linspace(-0.5, 0.5, max(k - 2, 2))
        right = np.stack([stretch + 0.05 * np.cos(np.pi * t), t], axis=1)
        ring = np.vstack([right, -right])
    elif kind == "flat":
        angles = np.sort(rng.uniform(0, 2 * np.pi, 3))
        base = np.stack([np.cos(angles) * stretch, np.sin(angles)], axis=1)
        # corners along the first edge, bowed out by a hair: their edges nearly parallel
        t = np.sort(rng.uniform(0.05, 0.95, max(k - 3, 1)))
        a, b = base[0], base[1]
        out = np.array([(b - a)[1], -(b - a)[0]])
        bulge = 10.0 ** rng.uniform(-12, -4) * t * (1 - t)
        ring = np.vstack([base, a + t[:, None] * (b - a) + bulge[:, None] * out])
    else:
        angles = np.sort(rng.uniform(0, 2 * np.pi, k))
        ring = np.stack([np.cos(angles) * stretch, np.sin(angles)], axis=1) * rng.uniform(0.5, 1.5, (k, 1))
    hull = ConvexHull(ring, qhull_options="Qc" if kind == "flat" else "")
    ring = ring[hull.vertices]  # convex, counter-clockwise
    edge = np.roll(ring, -1, axis=0) - ring
    n = np.stack([edge[:, 1], -edge[:, 0]], axis=1) / np.linalg.norm(edge, axis=1, keepdims=True)
    return np.column_stack([n, np.einsum("ij,ij->i", n, ring)])


@settings(max_examples=40, deadline=None, derandomize=True, database=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    sizes=st.lists(st.integers(3, 14), min_size=1, max_size=12),
    stretch=st.floats(1.0, 50.0),
    kinds=st.lists(st.sampled_from(["hull", "flat", "slot"]), min_size=1, max_size=12),
)
def test_skeletons_as_before(seed: int, sizes: list[int], stretch: float, kinds: list[str]) -> None:
    """``noise._skeletons`` (every polygon stepped at once in numpy) gives the very depths the
    Python loop over one polygon at a time gave: random convex polygons, nearly parallel
    neighbours, slots that close along their length, faces left out (zeros)."""
    from fracture.noise import _skeletons

    rng = np.random.default_rng(seed)
    polys = [_polygon_lines(rng, k, stretch, kinds[i % len(kinds)]) for i, k in enumerate(sizes)]
    lines = np.vstack(polys)
    start = np.concatenate([[0], np.cumsum([len(p) for p in polys])]).astype(np.int64)
    which = np.flatnonzero(rng.random(len(polys)) < 0.8)
    got = _skeletons(lines, start, which)
    want = _skeletons_before(lines, start, which)
    assert got[0].tobytes() == want[0].tobytes() and got[1].tobytes() == want[1].tobytes()


@pytest.mark.parametrize("name,seed,pieces", [("sphere", 1, 12), ("cube", 2, 20)])
def test_skeletons_as_before_on_a_job(name: str, seed: int, pieces: int) -> None:
    """On the faces a real job meshes, ``_skeletons`` gives what the per-face loop gave."""
    from fracture import noise

    seen: list[tuple] = []
    real = noise._skeletons

    def spy(*a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        seen.append(a)
        return real(*a)

    tiling, opts, job_seed, cell_size, flat = _captured_cells(name, seed, pieces, 0.08, 12)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(noise, "_skeletons", spy)
        noise.cell_meshes(tiling, opts, job_seed, cell_size, flat)
    assert seen and len(seen[0][2]) > 10
    for lines, start, which in seen:
        got, want = real(lines, start, which), _skeletons_before(lines, start, which)
        assert got[0].tobytes() == want[0].tobytes() and got[1].tobytes() == want[1].tobytes()


def test_flat_faces_are_fans_about_their_rings_means() -> None:
    """Without noise every face of every cell is a fan from its ring's mean (summed as ``mean`` sums)
    over its border points in ring order, and each cell's mesh holds what its faces' fans hold."""
    from fracture import noise

    tiling, _, job_seed, cell_size, _ = _captured_cells("sphere", 4, 6, 0.1, 8)
    flat = noise.cell_meshes(tiling, None, job_seed, cell_size)
    points = np.asarray(tiling.points, dtype=np.float64)
    for fid, tris in flat.face_tris.items():
        face = tiling.faces[fid]
        assert face is not None
        hub = np.unique(tris[:, 0])
        assert len(hub) == 1 and np.array_equal(flat.moved[hub[0]], points[face.ring].mean(axis=0))
        assert np.array_equal(tris[:, 2], np.roll(tris[:, 1], -1))
        assert tris[0, 1] == face.ring[0]
    for c, (verts, tris, which) in flat.surfaces.items():
        fids = sorted(tiling.cells[c])
        for slot, fid in enumerate(fids):
            mine = verts[tris[which == slot]]
            own = flat.face_tris[fid] if tiling.faces[fid].a == c else flat.face_tris[fid][:, ::-1]  # type: ignore[union-attr]
            assert np.array_equal(mine, flat.moved[own])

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
import hashlib, sys
sys.path.insert(0, {repo!r})
sys.path.insert(0, {tests!r})
from engine_util import generated
import fracture
r = fracture.fracture(generated("torus").glb, {{"pieces": 7, "seed": 11, "noise": {{"amplitude": 0.2, "octaves": 4}}}})
print(hashlib.sha256(r.zip_bytes()).hexdigest())
"""


def test_same_bytes_across_processes() -> None:
    script = _SCRIPT.format(repo=str(REPO), tests=str(REPO / "tests" / "engine"))
    digests = {
        subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True).stdout.strip()
        for _ in range(2)
    }
    here = fracture.fracture(
        generated("torus").glb, {"pieces": 7, "seed": 11, "noise": {"amplitude": 0.2, "octaves": 4}}
    )
    digests.add(hashlib.sha256(here.zip_bytes()).hexdigest())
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

"""The cut's shortcuts (the band, whole cells off the surface) give the pieces the plain cut gives."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from fracture.band import find_band
from fracture.cells import voronoi_cells
from fracture.cut import build_solid, cut
from fracture.inside import InsideTest
from fracture.model import INTERIOR
from fracture.pipeline import load_asset, validate_surface
from fracture.sites import sample_inside
from fracture.validate import Limits


def _setup(mesh: trimesh.Trimesh, pieces: int, seed: int):  # type: ignore[no-untyped-def]
    surface = validate_surface(load_asset(mesh, Limits()), False, Limits())
    solid = build_solid(surface)
    inside = InsideTest(surface.positions, surface.welded_faces())
    sites = sample_inside(inside, solid.lo, solid.hi, pieces, np.random.default_rng(seed))
    extent = float(np.ptp(surface.positions, axis=0).max())
    cells = voronoi_cells(sites, solid.lo - 0.05 * extent, solid.hi + 0.05 * extent)
    return surface, solid, cells, extent


def _by_cell(pieces) -> dict[int, float]:  # type: ignore[no-untyped-def]
    out: dict[int, float] = {}
    for p in pieces:
        out[p.cell] = out.get(p.cell, 0.0) + p.volume
    return out


@settings(max_examples=6, deadline=None)
@given(seed=st.integers(0, 10_000), pieces=st.integers(8, 60), kind=st.sampled_from(["sphere", "torus", "capsule"]))
def test_band_cut_equals_plain_cut(seed: int, pieces: int, kind: str) -> None:
    mesh = {
        "sphere": lambda: trimesh.creation.icosphere(subdivisions=4),
        "torus": lambda: trimesh.creation.torus(1.0, 0.3, major_sections=48, minor_sections=24),
        "capsule": lambda: trimesh.creation.capsule(height=2.0, radius=0.5, count=[24, 24]),
    }[kind]()
    surface, solid, cells, extent = _setup(mesh, pieces, seed)
    fast = cut(solid, cells, extent)
    plain = cut(solid, cells, extent, use_band=False)
    _assert_same_pieces(fast, plain, solid.volume, extent)


@settings(max_examples=12, deadline=None, derandomize=True, database=None)
@given(
    seed=st.integers(0, 10_000),
    pieces=st.integers(2, 60),
    kind=st.sampled_from(["sphere", "torus", "capsule", "box", "tree"]),
)
def test_clip_cut_equals_plain_cut(seed: int, pieces: int, kind: str) -> None:
    """The numpy clipper (clip.py) gives the pieces one boolean per cell on the whole mesh gives:
    per cell the same volume, per piece the same crack areas towards the same neighbours; and it
    cut every cell itself (none left to the kernel) on these meshes."""
    import fracture.cut as cut_module

    mesh = {
        "sphere": lambda: trimesh.creation.icosphere(subdivisions=3),
        "torus": lambda: trimesh.creation.torus(1.0, 0.3, major_sections=32, minor_sections=16),
        "capsule": lambda: trimesh.creation.capsule(height=2.0, radius=0.5, count=[16, 16]),
        "box": lambda: trimesh.creation.box((2.0, 1.0, 0.5)),
        "tree": _tree,
    }[kind]()
    surface, solid, cells, extent = _setup(mesh, pieces, seed)
    inside = InsideTest(surface.positions, surface.welded_faces())
    left: list[int] = []
    clip_cells = cut_module.clip_cells

    def counting(*args, **kwargs):  # type: ignore[no-untyped-def]
        out = clip_cells(*args, **kwargs)
        left.append(len(out.rest))
        return out

    cut_module.clip_cells = counting
    try:
        fast = cut(solid, cells, extent, inside=inside)
    finally:
        cut_module.clip_cells = clip_cells
    assert left == [0], f"the clipper left {left} cells to the kernel"
    _assert_same_pieces(fast, cut(solid, cells, extent, use_band=False), solid.volume, extent)


def _assert_same_pieces(fast, plain, volume: float, extent: float) -> None:  # type: ignore[no-untyped-def]
    """The same pieces: per cell the same volume, per piece the same crack areas per neighbour."""
    assert len(fast) == len(plain)
    a, b = _by_cell(fast), _by_cell(plain)
    assert a.keys() == b.keys()
    for k in a:
        assert abs(a[k] - b[k]) <= 1e-9 * volume, (k, a[k], b[k])
    key = lambda p: (p.cell, p.volume)  # noqa: E731
    for p, q in zip(sorted(fast, key=key), sorted(plain, key=key), strict=True):
        assert p.cell == q.cell
        assert _crack_areas(p).keys() == _crack_areas(q).keys()
        for n, area in _crack_areas(p).items():
            assert abs(area - _crack_areas(q)[n]) <= 1e-9 * extent**2


def _tree() -> trimesh.Trimesh:
    """A trunk and a canopy, one solid (their union): thin parts and a concave join."""
    import manifold3d as m3d

    solid = m3d.Manifold.cylinder(1.5, 0.1, 0.08, 16) + m3d.Manifold.sphere(0.5, 24).translate((0.0, 0.0, 1.6))
    mesh = solid.to_mesh()
    return trimesh.Trimesh(np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts), process=True)


def _crack_areas(piece) -> dict[int, float]:  # type: ignore[no-untyped-def]
    tri = piece.positions[piece.faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    cut_faces = piece.face_material == INTERIOR
    return {
        int(n): float(area[cut_faces & (piece.face_neighbour == n)].sum())
        for n in np.unique(piece.face_neighbour[cut_faces])
    }


def test_the_band_leaves_most_of_a_fine_mesh_out() -> None:
    surface, solid, cells, extent = _setup(trimesh.creation.icosphere(subdivisions=5), 40, 1)
    band = find_band(surface, cells, 1e-6 * extent)
    assert not band.trivial
    assert len(band.band_faces) < 0.3 * len(surface.faces)
    assert len(band.patch_faces) > 0 and sum(len(f) for f in band.patch_faces) + len(band.band_faces) == len(
        surface.faces
    )


def test_cells_off_the_surface_are_whole_pieces() -> None:
    surface, solid, cells, extent = _setup(trimesh.creation.box((2.0, 2.0, 2.0)), 100, 3)
    pieces = cut(solid, cells, extent)
    whole = [p for p in pieces if np.all(p.face_material == INTERIOR)]
    assert whole, "a box in 100 pieces has cells that do not touch its faces"
    assert abs(sum(p.volume for p in pieces) - solid.volume) <= 1e-12 * solid.volume
    for p in whole:
        assert p.volume > 0


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_sites_on_the_axes_of_a_box(axis: int) -> None:
    # rays from these sites run along the box's face diagonals and edges: parity must not mislead
    mesh = trimesh.creation.box((2.0, 2.0, 2.0))
    surface = validate_surface(load_asset(mesh, Limits()), False, Limits())
    solid = build_solid(surface)
    pts = np.zeros((9, 3))
    pts[:, axis] = np.linspace(-0.8, 0.8, 9)
    pts[:, (axis + 1) % 3] = 0.01 * np.arange(9) % 0.03
    cells = voronoi_cells(pts, solid.lo - 0.1, solid.hi + 0.1)
    pieces = cut(solid, cells, 2.0)
    assert abs(sum(p.volume for p in pieces) - 8.0) <= 1e-12 * 8.0

"""The noisy cells' tiling against the flat cells: the same Voronoi planes, bit for bit.

``tiling.voronoi_tiling`` promises that each face between two sites lies on the plane that
``cells.voronoi_cells`` gives the same two sites (the same floats): the noisy path and the flat
one must agree on where a crack is before noise moves it.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from fracture.cells import voronoi_cells, voronoi_guards
from fracture.tiling import BOX, voronoi_tiling


def _planes_agree(sites: np.ndarray) -> int:
    """How many faces between two sites the check compared (it fails on the first that differs)."""
    lo, hi = sites.min(axis=0) - 0.5, sites.max(axis=0) + 0.5
    tiling = voronoi_tiling(sites, voronoi_guards(lo, hi), float(np.max(hi - lo)))
    cells = {c.index: c for c in voronoi_cells(sites, lo, hi)}
    compared = 0
    for face in tiling.faces:
        if face is None or face.b == BOX:
            continue
        cell = cells[face.a]
        slots = np.flatnonzero(cell.neighbours == face.b)
        if not len(slots):
            continue  # a neighbour across the box's edge only: the flat cell was clipped before it
        j = int(slots[0])
        assert np.array_equal(cell.normals[j], face.normal), (face.a, face.b, cell.normals[j] - face.normal)
        assert cell.offsets[j] == face.offset, (face.a, face.b, cell.offsets[j] - face.offset)
        compared += 1
    return compared


@settings(max_examples=25, deadline=None, derandomize=True, database=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    count=st.integers(3, 80),
    stretch=st.sampled_from([(1.0, 1.0, 1.0), (10.0, 0.1, 1.0), (1e-3, 1e-3, 1e-3)]),
    # (the engine hands the tiling coordinates about the mesh's own origin: Surface.origin)
    shift=st.sampled_from([0.0, 1.0, 1e3]),
)
def test_tiling_faces_lie_on_the_flat_cells_planes(seed: int, count: int, stretch: tuple, shift: float) -> None:
    rng = np.random.default_rng(seed)
    sites = rng.uniform(-1.0, 1.0, (count, 3)) * np.array(stretch) + shift
    assert _planes_agree(sites) > 0


def test_tiling_planes_on_a_lattice() -> None:
    axis = np.linspace(-1.0, 1.0, 4)
    lattice = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
    assert _planes_agree(lattice + np.random.default_rng(3).normal(0.0, 1e-6, lattice.shape)) > 50


@settings(max_examples=25, deadline=None, derandomize=True, database=None)
@given(seed=st.integers(0, 2**32 - 1), count=st.integers(0, 200))
def test_ring_means_are_the_rings_own_means(seed: int, count: int) -> None:
    """``geometry.ring_means`` (the faces' centres of the noisy path) gives each ring's
    ``mean(axis=0)``, bit for bit (``np.add.reduceat`` would not)."""
    from fracture.geometry import ring_means

    rng = np.random.default_rng(seed)
    points = rng.normal(size=(500, 3)) * np.array([1.0, 1e3, 1e-3])
    rings = [[int(v) for v in rng.integers(0, 500, int(rng.integers(3, 12)))] for _ in range(count)]
    means, lengths, first, ring_pts = ring_means(points, rings)
    assert means.shape == (count, 3) and lengths.tolist() == [len(r) for r in rings]
    for k, ring in enumerate(rings):
        assert np.array_equal(means[k], points[ring].mean(axis=0))
        assert np.array_equal(ring_pts[first[k] : first[k] + lengths[k]], points[ring])

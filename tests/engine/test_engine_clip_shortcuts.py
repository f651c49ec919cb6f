"""The clipper's shortcuts give what the plain ways give: the pruned nearest site the nearest among
all candidates (ties included), the column-wise exact classes the row-wise ones, each group's
vertex numbering with or without ids shared between groups, and cells that overlap (original
vertices used by two cells) still cut into closed pieces."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import trimesh

from fracture.band import _nearest_of, _nearest_pruned, nearest_site
from fracture.cells import voronoi_cells
from fracture.clip import _number_vertices, clip_cells
from fracture.geometry import exact_classes, exact_classes_of_columns
from fracture.inside import InsideTest
from fracture.pipeline import load_asset, validate_surface
from fracture.validate import Limits


def _point_sets(seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    kind = seed % 4
    if kind == 0:
        return rng.random((int(rng.integers(200, 5000)), 3)), rng.random((int(rng.integers(5, 200)), 3))
    if kind == 1:  # lattice points and lattice sites: exact ties everywhere
        ax = np.arange(int(rng.integers(4, 12)), dtype=float) * 0.5
        points = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), -1).reshape(-1, 3)
        sx = np.arange(int(rng.integers(2, 6)), dtype=float) * (ax[-1] / 3)
        sites = np.stack(np.meshgrid(sx, sx, sx, indexing="ij"), -1).reshape(-1, 3)
        return points, sites[rng.permutation(len(sites))]
    if kind == 2:  # far from the origin
        return 1e6 + rng.normal(size=(3000, 3)) * 1e-3, 1e6 + rng.normal(size=(60, 3)) * 1e-3
    points = rng.normal(size=(4000, 3))
    sites = rng.normal(size=(90, 3)) * 0.5
    sites[:30] = sites[30:60]  # duplicate sites: equal distances
    return points / np.linalg.norm(points, axis=1)[:, None], sites


@pytest.mark.parametrize("seed", range(16))
def test_pruned_nearest_is_the_first_nearest_of_all(seed: int) -> None:
    points, sites = _point_sets(seed)
    ids = np.arange(len(sites))[::-1].copy()
    assert np.array_equal(_nearest_pruned(points, sites, ids), _nearest_of(points, sites, ids))
    nearest_site(points, sites)  # the binned search runs on every kind


@pytest.mark.parametrize("seed", range(8))
def test_column_classes_are_the_row_classes(seed: int) -> None:
    rng = np.random.default_rng(seed)
    values = rng.integers(0, 4, (3000, 3)).astype(np.float64) * 0.25
    values[rng.random(values.shape) < 0.1] = -0.0  # -0.0 and 0.0 are one value
    cell = rng.integers(0, 3, 3000)
    first, inverse = exact_classes_of_columns([cell, values[:, 0], values[:, 1], values[:, 2]])
    ref_first, ref_inverse = exact_classes(np.column_stack([cell.astype(np.float64), values]))
    assert np.array_equal(np.sort(first), np.sort(ref_first))
    assert np.array_equal(first[inverse], ref_first[ref_inverse])


@pytest.mark.parametrize("shared", [False, True])
def test_vertex_numbering_of_groups(shared: bool) -> None:
    rng = np.random.default_rng(3)
    group_n = rng.integers(1, 40, 30)
    n_ids = 5000
    # each group's faces on ids of its own, or (shared) on ids any group may use
    if shared:
        corners = rng.integers(0, 300, (int(group_n.sum()), 3))
    else:
        own = rng.permutation(n_ids)
        ends = np.cumsum(3 * group_n)
        corners = np.concatenate([own[e - 3 * k : e] for k, e in zip(group_n, ends, strict=True)]).reshape(-1, 3)
    vertices, start, local = _number_vertices(corners, group_n, n_ids)
    group = np.repeat(np.arange(len(group_n)), group_n)
    for g in range(len(group_n)):
        mine = corners[group == g]
        ids = np.unique(mine)
        assert np.array_equal(vertices[start[g] : start[g + 1]], ids)
        assert np.array_equal(ids[local[group == g]], mine)


def test_overlapping_cells_cut_into_closed_pieces() -> None:
    surface = validate_surface(load_asset(trimesh.creation.icosphere(3), Limits()), False, Limits())
    rng = np.random.default_rng(5)
    lo, hi = surface.positions.min(axis=0), surface.positions.max(axis=0)
    box = (lo - 0.1, hi + 0.1)
    a = voronoi_cells(lo + (hi - lo) * rng.random((12, 3)), *box)
    b = voronoi_cells(lo + (hi - lo) * rng.random((12, 3)), *box)
    for j, c in enumerate(b):
        c.index = 12 + j
    twin = copy.deepcopy(a[0])
    twin.index = 99
    cells = a[::2] + b[1::2] + [twin]
    out = clip_cells(surface, cells, 1e-6, InsideTest(surface.positions, surface.welded_faces()))
    assert out.pieces
    for piece in out.pieces:
        f = piece.faces
        _, ids = np.unique(piece.positions, axis=0, return_inverse=True)
        w = ids.reshape(-1)[f]
        start, end = w.reshape(-1), w[:, [1, 2, 0]].reshape(-1)
        ahead = np.sort(start[start < end] * len(ids) + end[start < end])
        back = np.sort(end[start > end] * len(ids) + start[start > end])
        assert np.array_equal(ahead, back) and len(np.unique(ahead)) == len(ahead)

"""The Voronoi cells' soundness check over all cells at once against the one-cell reference.

``voronoi._sound_all`` decides, for every cell the dual hulls gave, whether it is its planes'
intersection (otherwise Qhull redoes the cell). It must decide exactly as the plain per-cell
check below does, on random sites, on lattices (co-spherical sites: facets merged, hulls that
fold) and on cells spoiled on purpose (a corner moved out, a plane dropped or added).
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from fracture import voronoi
from fracture.voronoi import BOX_NORMALS, _dual_cells, _sound_all, box_offsets


def sound_one(sites: np.ndarray, k: int, corners: np.ndarray, planes: np.ndarray, cand: np.ndarray) -> bool:
    """The reference: one cell, its (corners × planes) distances as a matrix."""
    lo, hi = sites.min(axis=0) - 1.0, sites.max(axis=0) + 1.0
    box_o = box_offsets(lo, hi)
    if len(corners) < 4:
        return False
    other = sites[cand]
    n = other - sites[k]
    normals = np.vstack([BOX_NORMALS, n])
    offsets = np.concatenate([box_o, np.einsum("ij,ij->i", n, 0.5 * (other + sites[k]))])
    ids = np.concatenate([-1 - np.arange(len(box_o)), cand])
    size = float(np.ptp(corners, axis=0).max()) or 1.0
    dist = (corners @ normals.T - offsets) / np.linalg.norm(normals, axis=1)
    tol = 1e-9 * size
    if dist.max() > tol:
        return False
    on = np.abs(dist) <= tol
    if np.any(on.sum(axis=1) < 3):
        return False
    return bool(np.array_equal(np.sort(ids[on.sum(axis=0) >= 3]), np.sort(planes)))


def spoil(cells: list[tuple[np.ndarray, np.ndarray]], how: int, rng: np.random.Generator, n_sites: int) -> list:
    out = []
    for corners, planes in cells:
        corners, planes = corners.copy(), planes.copy()
        pick = rng.integers(0, 4)
        if how == 1 and pick == 0 and len(corners):
            corners[rng.integers(len(corners))] += 0.3  # a corner off its planes
        elif how == 2 and pick == 0 and len(planes) > 1:
            planes = np.delete(planes, rng.integers(len(planes)))  # a face left out
        elif how == 3 and pick == 0:
            planes = np.sort(np.append(planes, -1 - (np.arange(6)[~np.isin(-1 - np.arange(6), planes)][:1])))
        elif how == 4 and pick == 0:
            corners = corners[: min(3, len(corners))]  # too few corners
        elif how == 5 and pick == 0 and len(planes) > 1:
            # as many planes, not the same: a listed one swapped for a site or box face it does not touch
            unlisted = np.setdiff1d(np.arange(-6, n_sites), planes)
            if len(unlisted):
                planes = np.sort(np.append(np.delete(planes, -1), unlisted[-1]))
        out.append((corners, planes))
    return out


@settings(max_examples=120, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(2, 40),
    lattice=st.booleans(),
    how=st.integers(0, 6),
)
def test_all_cells_at_once_decide_as_one_at_a_time(seed: int, n: int, lattice: bool, how: int) -> None:
    rng = np.random.default_rng(seed)
    if lattice:  # co-spherical sites: four or more sites on one sphere around most corners
        side = int(np.ceil(n ** (1 / 3))) + 1
        sites = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)[:n] * 0.5
        sites = sites.astype(np.float64)
    else:
        sites = rng.uniform(-1, 1, size=(n, 3))
    if len(np.unique(sites, axis=0)) < 2:
        return
    lo, hi = sites.min(axis=0) - 1.0, sites.max(axis=0) + 1.0
    box_o = box_offsets(lo, hi)
    d2 = np.sum((sites[:, None] - sites[None]) ** 2, axis=2)
    np.fill_diagonal(d2, np.inf)
    cand = [np.argsort(d2[k], kind="stable")[: n - 1] for k in range(n)]
    todo = np.arange(n)
    if how == 6:  # hulls of too few candidates: corners beyond a bisector the cell does not list
        cells = _dual_cells(sites, todo, [c[:3] for c in cand], BOX_NORMALS, box_o)
    else:
        cells = spoil(_dual_cells(sites, todo, cand, BOX_NORMALS, box_o), how, rng, n)
    got = _sound_all(sites, todo, cells, cand, box_o)
    want = [sound_one(sites, k, c, p, cand[k]) for k, (c, p) in enumerate(cells)]
    assert got.tolist() == want
    # in blocks of like cells (one cell each, or a few), as when one cell is far larger than the rest
    for block in (1, 2000):
        old, voronoi._SOUND_BLOCK = voronoi._SOUND_BLOCK, block
        try:
            assert _sound_all(sites, todo, cells, cand, box_o).tolist() == want
        finally:
            voronoi._SOUND_BLOCK = old
    if how == 0 and not lattice:
        assert all(want)  # random sites: every dual-hull cell is sound


def test_a_spoiled_cell_is_not_sound() -> None:
    rng = np.random.default_rng(3)
    sites = rng.uniform(-1, 1, size=(12, 3))
    lo, hi = sites.min(axis=0) - 1.0, sites.max(axis=0) + 1.0
    box_o = box_offsets(lo, hi)
    d2 = np.sum((sites[:, None] - sites[None]) ** 2, axis=2)
    np.fill_diagonal(d2, np.inf)
    cand = [np.argsort(d2[k], kind="stable")[:11] for k in range(12)]
    cells = _dual_cells(sites, np.arange(12), cand, BOX_NORMALS, box_o)
    assert _sound_all(sites, np.arange(12), cells, cand, box_o).all()
    corners, planes = cells[5]
    moved = corners.copy()
    moved[0] += 0.3
    dropped = planes[1:]
    bad = [cells[0], (moved, planes), (corners, dropped), cells[3]]
    assert _sound_all(sites, np.array([0, 5, 5, 3]), bad, [cand[0], cand[5], cand[5], cand[3]], box_o).tolist() == [
        True,
        False,
        False,
        True,
    ]

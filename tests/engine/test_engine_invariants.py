"""SPEC.md's invariants on generated meshes and closed Khronos assets, with hypothesis over
seeds and piece counts: closed manifold pieces, volume conservation, no overlap (sampled, and
the pieces' volumes adding up to their union's), pieces in
their cells, symmetric neighbours, flat interior normals, exterior UVs preserved."""

from __future__ import annotations

import numpy as np
import pytest
from engine_checks import (
    check_closed_pieces,
    check_contact_area_sum,
    check_exterior_uvs,
    check_interior_normals,
    check_neighbours,
    check_no_overlap,
    check_union_volume,
    check_volume_sum,
    check_within_cells,
)
from engine_util import CLOSED_KHRONOS, FAST_OUTPUT, GENERATED, reference, run
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

MESHES = GENERATED + CLOSED_KHRONOS
WITH_UVS = {"sphere", "BoxTextured", "Duck"}

common = settings(
    max_examples=10,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)


def check_all(name: str, seed: int, pieces: int) -> None:
    ref = reference(name)
    # the cut's own invariants: with the default min_piece_volume a speck merges into a neighbour and
    # its piece then spans two cells (the merge is held to its invariants in test_engine_options)
    result, unz = run(ref.source, pieces=pieces, seed=seed, output=FAST_OUTPUT, min_piece_volume=0)
    rng = np.random.default_rng(seed)
    check_closed_pieces(unz)
    check_volume_sum(unz, ref)
    check_within_cells(unz, ref.extent)
    check_neighbours(unz)
    check_contact_area_sum(unz)
    check_interior_normals(unz)
    check_no_overlap(unz, ref, rng)
    check_union_volume(result)
    if name in WITH_UVS:
        check_exterior_uvs(unz, ref, rng)
    # every site yields at least one piece: uniform sites lie inside the volume
    assert len({p["cell"] for p in unz.manifest["pieces"]}) == pieces


@pytest.mark.parametrize("name", MESHES)
@pytest.mark.timeout(300)
@common
@given(seed=st.integers(0, 2**32 - 1), pieces=st.integers(2, 24))
def test_invariants(name: str, seed: int, pieces: int) -> None:
    check_all(name, seed, pieces)


@pytest.mark.parametrize("name", ["cube", "sphere", "torus", "tree"])
def test_invariants_fixed_example(name: str) -> None:
    """One plain example per generated mesh, so a failure here is easy to reproduce by hand."""
    check_all(name, 7, 12)

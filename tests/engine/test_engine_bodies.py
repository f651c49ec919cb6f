"""Several closed bodies in one asset: overlapping ones are cut as their union, cavities stay hollow."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from engine_checks import check_closed_pieces, check_pieces_disjoint, check_union_volume
from engine_util import run


def _overlapping_boxes() -> trimesh.Trimesh:
    a = trimesh.creation.box((1.0, 1.0, 1.0))
    b = trimesh.creation.box((1.0, 1.0, 1.0)).apply_translation((0.5, 0.3, 0.2))
    return trimesh.util.concatenate([a, b])


@pytest.mark.parametrize("repair", [False, True])
def test_overlapping_closed_bodies_are_cut_as_their_union(repair: bool) -> None:
    mesh = _overlapping_boxes()
    union_volume = 2.0 - 0.5 * 0.7 * 0.8  # two unit boxes less their 0.5 × 0.7 × 0.8 overlap
    result, unz = run(mesh, pieces=6, seed=3, repair=repair)
    assert abs(result.manifest["input"]["volume"] - union_volume) < 1e-12
    assert abs(result.manifest["totals"]["volume"] - union_volume) < 1e-9
    assert any("united 2 closed bodies" in n for n in result.manifest["notes"])
    check_closed_pieces(unz)
    check_union_volume(result)
    assert check_pieces_disjoint(unz, np.random.default_rng(0), count=1000) > 0


@pytest.mark.parametrize("repair", [False, True])
def test_a_cavity_stays_hollow(repair: bool) -> None:
    outer = trimesh.creation.icosphere(3, radius=1.0)
    inner = trimesh.creation.icosphere(3, radius=0.5)
    inner.invert()  # an inward-facing shell: the ball is hollow
    expected = outer.volume + inner.volume
    result, unz = run(trimesh.util.concatenate([outer, inner]), pieces=6, seed=3, repair=repair)
    assert abs(result.manifest["input"]["volume"] - expected) < 1e-9
    assert abs(result.manifest["totals"]["volume"] - expected) < 1e-9
    assert not any("united" in n for n in result.manifest["notes"])
    check_closed_pieces(unz)
    check_union_volume(result)


def test_bodies_apart_are_left_as_they_are() -> None:
    a = trimesh.creation.box((1.0, 1.0, 1.0))
    b = trimesh.creation.box((1.0, 1.0, 1.0)).apply_translation((3.0, 0.0, 0.0))
    result, unz = run(trimesh.util.concatenate([a, b]), pieces=4, seed=1)
    assert abs(result.manifest["totals"]["volume"] - 2.0) < 1e-9
    assert not any("united" in n for n in result.manifest["notes"])
    check_closed_pieces(unz)
    check_union_volume(result)

"""Specks: by default pieces under a millionth of the volume merge into a neighbour (Duck into 24
with seed 7 used to give one of 5e-9 of the volume, 8 triangles), the manifest says so, and
``min_piece_volume = 0`` keeps every piece."""

from __future__ import annotations

import pytest
from engine_checks import check_closed_pieces, check_union_volume
from engine_util import FAST_OUTPUT, khronos, run

import fracture
from fracture.options import DEFAULT_MIN_PIECE_VOLUME, FractureOptions


def _shares(result: fracture.FractureResult) -> list[float]:
    m = result.manifest
    return sorted(p["volume"] / m["input"]["volume"] for p in m["pieces"])


def test_the_default_merges_duck_specks_and_says_so() -> None:
    assert FractureOptions().min_piece_volume == DEFAULT_MIN_PIECE_VOLUME == 1e-6
    result, unz = run(khronos("Duck"), pieces=24, seed=7, output=FAST_OUTPUT)
    shares = _shares(result)
    assert shares[0] >= DEFAULT_MIN_PIECE_VOLUME, shares[:3]
    merged = [n for n in result.manifest["notes"] if n.startswith("merged ")]
    assert len(merged) == 1 and "under min_piece_volume (1e-06 of the volume; the smallest held 5e-09)" in merged[0]
    totals = result.manifest["totals"]
    assert abs(totals["volume"] - result.manifest["input"]["volume"]) <= 1e-9 * totals["volume"]
    check_closed_pieces(unz)
    check_union_volume(result)


def test_zero_keeps_every_piece() -> None:
    merged, _ = run(khronos("Duck"), pieces=24, seed=7, output=FAST_OUTPUT)
    result, unz = run(khronos("Duck"), pieces=24, seed=7, output=FAST_OUTPUT, min_piece_volume=0)
    shares = _shares(result)
    assert shares[0] == pytest.approx(5.03e-9, rel=0.01)  # the speck is there
    assert len(shares) > len(_shares(merged))
    assert not any(n.startswith("merged ") for n in result.manifest["notes"])
    check_closed_pieces(unz)

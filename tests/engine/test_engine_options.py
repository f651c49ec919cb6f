"""Options: validation naming the field, gap, min_piece_volume, simplify, density, interior."""

from __future__ import annotations

import numpy as np
import pytest
from engine_checks import (
    check_closed_pieces,
    check_contact_area_sum,
    check_neighbours,
    check_no_internal_faces,
    check_no_overlap,
    check_pieces_disjoint,
    check_volume_sum,
    check_within_cells,
)
from engine_util import FAST_OUTPUT, make_glb, reference, run, uv_sphere, volume
from hypothesis import given, settings
from hypothesis import strategies as st

import fracture
from fracture.errors import OptionsError


def rejected(options: object, field: str) -> OptionsError:
    with pytest.raises(OptionsError) as info:
        fracture.parse_options(options)
    exc = info.value
    assert exc.code == "invalid-options"
    fields = [e["field"] for e in exc.details["errors"]]
    assert any(f == field or f.startswith(field + ".") for f in fields), (field, fields)
    assert field in exc.message
    # the same through fracture() itself, before any work
    with pytest.raises(OptionsError):
        fracture.fracture(b"not even a mesh", options)
    return exc


@pytest.mark.parametrize(
    "options, field",
    [
        ({"pieces": 4, "colour": "red"}, "colour"),
        ({"sites": {"mode": "uniform", "spread": 2}}, "sites.uniform.spread"),
        ({"interior": {"material": "x", "shininess": 1}}, "interior.shininess"),
        ({"output": {"scene": True, "zip": False}}, "output.zip"),
    ],
)
def test_unknown_fields(options: dict, field: str) -> None:
    rejected(options, field)


@pytest.mark.parametrize(
    "options, field",
    [
        ({"pieces": 1}, "pieces"),
        ({"pieces": 1001}, "pieces"),
        ({"pieces": -3}, "pieces"),
        ({"pieces": "many"}, "pieces"),
        ({"pieces": 2.5}, "pieces"),
        ({"seed": -1}, "seed"),
        ({"gap": -0.1}, "gap"),
        ({"gap": float("nan")}, "gap"),
        ({"gap": float("inf")}, "gap"),
        ({"min_piece_volume": 1.0}, "min_piece_volume"),
        ({"min_piece_volume": -0.01}, "min_piece_volume"),
        ({"simplify": {"ratio": 0}}, "simplify.ratio"),
        ({"simplify": {"ratio": 1.5}}, "simplify.ratio"),
        ({"density": 0}, "density"),
        ({"repair": "sometimes"}, "repair"),
        ({"interior": {"color": [2, 0, 0, 1]}}, "interior.color"),
        ({"interior": {"color": [1, 0, 0]}}, "interior.color"),
        ({"interior": {"uv_scale": 0}}, "interior.uv_scale"),
        ({"interior": {"material": ""}}, "interior.material"),
        ({"sites": {"mode": "impact", "point": [0, 0, 0], "radius": 0}}, "sites.impact.radius"),
        ({"sites": {"mode": "impact", "radius": 1}}, "sites.impact.point"),
        ({"sites": {"mode": "impact", "point": [0, 0], "radius": 1}}, "sites.impact.point"),
        ({"sites": {"mode": "impact", "point": [0, 0, float("nan")], "radius": 1}}, "sites.impact.point"),
        ({"sites": {"mode": "explicit", "points": [[0, 0, 0]]}}, "sites.explicit.points"),
        ({"sites": {"mode": "pattern", "name": "chunks", "scale": -1}}, "sites.pattern.scale"),
        ({"sites": {"mode": "pattern", "name": "chunks", "rotation": [0, 0, 0, 0]}}, "sites.pattern.rotation"),
        ({"sites": {"mode": "voronoi"}}, "sites"),
    ],
)
def test_out_of_range(options: dict, field: str) -> None:
    rejected(options, field)


def test_options_json_text() -> None:
    opts = fracture.parse_options('{"pieces": 3, "seed": 9}')
    assert (opts.pieces, opts.seed) == (3, 9)
    with pytest.raises(OptionsError) as info:
        fracture.parse_options('{"pieces": 3,')
    assert "json" in info.value.message.lower()
    with pytest.raises(OptionsError):
        fracture.parse_options("[1, 2]")


def test_canonical_json_is_stable() -> None:
    a = fracture.parse_options({"seed": 1, "pieces": 4}).canonical_json()
    b = fracture.parse_options('{"pieces":4,"seed":1,"gap":0}').canonical_json()
    assert a == b


def test_gap_separates_pieces() -> None:
    ref = reference("cube")
    gap = 0.05
    _, base = run(ref.source, pieces=8, seed=1, output=FAST_OUTPUT)
    _, unz = run(ref.source, pieces=8, seed=1, gap=gap, output=FAST_OUTPUT)
    check_closed_pieces(unz)
    assert unz.manifest["totals"]["volume"] < base.manifest["totals"]["volume"] - 1e-3
    assert unz.manifest["totals"]["volume"] < ref.volume
    # every piece lies in its cell shrunk by gap / 2 towards every other site: gaps are real
    check_within_cells(unz, ref.extent, gap=gap)
    lo, hi = ref.positions.min(axis=0), ref.positions.max(axis=0)
    for p in unz.manifest["pieces"]:
        b_lo, b_hi = np.asarray(p["bounds"])
        assert np.all(b_lo < b_hi)
        assert np.all(b_lo >= lo - 1e-9) and np.all(b_hi <= hi + 1e-9)
        c = np.asarray(p["centroid"])
        assert np.all(c > b_lo) and np.all(c < b_hi)


@pytest.mark.parametrize("gap", [1e308, 10.0])
def test_a_gap_wider_than_the_cells_is_an_options_error(gap: float) -> None:
    """It swallowed every cell: the job "succeeded" with no pieces at all."""
    ref = reference("cube")
    with pytest.raises(fracture.errors.OptionsError) as info:
        fracture.fracture(ref.source, {"pieces": 4, "seed": 1, "gap": gap, "output": FAST_OUTPUT})
    assert info.value.details["field"] == "gap" and "leaves no piece" in info.value.message


@pytest.mark.parametrize(
    ("sites", "words"),
    [
        ({"mode": "explicit", "points": [[1e300, 0, 0], [0.1, 0.1, 0.1]]}, ("sites.points[0]", "1e+300")),
        ({"mode": "explicit", "points": [[0.1, 0.1, 0.1], [0, -5e4, 0]]}, ("sites.points[1]", "5e+04")),
        ({"mode": "pattern", "name": "chunks", "scale": 1e7}, ("sites.point, sites.scale",)),
    ],
)
def test_sites_far_from_the_mesh_are_an_options_error(sites: dict, words: tuple[str, ...]) -> None:
    """At 1e300 Qhull overflowed and the job failed as a 500 engine error."""
    ref = reference("cube")
    with pytest.raises(fracture.errors.OptionsError) as info:
        fracture.fracture(ref.source, {"sites": sites, "output": FAST_OUTPUT})
    for w in words:
        assert w in info.value.message, info.value.message


def test_sites_outside_the_mesh_but_near_it_still_cut() -> None:
    ref = reference("cube")
    points = [[0.1, 0.2, 0.3], [30.0, 0.0, 0.0], [-0.4, -0.3, 0.2]]  # 30: 15 mesh sizes away
    _, unz = run(ref.source, sites={"mode": "explicit", "points": points}, output=FAST_OUTPUT)
    check_closed_pieces(unz)
    assert abs(unz.manifest["totals"]["volume"] - ref.volume) < 1e-9 * ref.volume


def _impact(**extra: object) -> dict:
    return {
        "pieces": 24,
        "seed": 2,
        "output": FAST_OUTPUT,
        "sites": {"mode": "impact", "point": [1.0, 1.0, 1.0], "radius": 0.8},
        **extra,
    }


def test_min_piece_volume_merges_without_losing_volume() -> None:
    ref = reference("cube")
    threshold = 0.01
    _, base = run(ref.source, **_impact())
    small = [p for p in base.manifest["pieces"] if p["volume"] < threshold * ref.volume]
    assert small, "the impact pattern should make some small pieces"
    result, unz = run(ref.source, **_impact(min_piece_volume=threshold))
    assert len(unz.manifest["pieces"]) < len(base.manifest["pieces"])
    assert abs(unz.manifest["totals"]["volume"] - ref.volume) <= 1e-6 * ref.volume
    for p in unz.manifest["pieces"]:
        assert p["volume"] >= threshold * ref.volume or not p["neighbours"], p
    assert any("merged" in n for n in unz.manifest["notes"])
    check_closed_pieces(unz)
    check_volume_sum(unz, ref)
    check_neighbours(unz)
    check_no_overlap(unz, ref, np.random.default_rng(1))


def test_min_piece_volume_keeps_isolated_small_bodies() -> None:
    """A small separate body touches nothing, so it stays, under the threshold."""
    big = reference("cube")
    small = big.positions * 0.1 + [5.0, 0.0, 0.0]
    v = np.vstack([big.positions, small])
    f = np.vstack([big.faces, big.faces + len(big.positions)])
    result = fracture.fracture(
        make_glb(v, f), {"pieces": 4, "seed": 1, "min_piece_volume": 0.05, "output": FAST_OUTPUT}
    )
    vols = sorted(p["volume"] for p in result.manifest["pieces"])
    v_small = volume(small.astype(np.float32).astype(float), big.faces)  # as stored in the GLB
    assert abs(vols[0] - v_small) < 1e-12
    assert vols[0] < 0.05 * (8 + v_small)
    assert abs(sum(vols) - (8 + v_small)) < 1e-9


def test_simplify_keeps_pieces_closed_and_reduces_triangles() -> None:
    v, f, uv = uv_sphere(n_u=96, n_v=48)
    data = make_glb(v, f, uvs=uv)
    _, base = run(data, pieces=4, seed=3, output=FAST_OUTPUT)
    _, unz = run(data, pieces=4, seed=3, simplify={"ratio": 0.25}, output=FAST_OUTPUT)
    check_closed_pieces(unz)
    before = base.manifest["totals"]["triangles"]
    after = unz.manifest["totals"]["triangles"]
    assert after < 0.6 * before, (before, after)
    v_in = volume(v.astype(np.float32).astype(float), f)
    assert abs(unz.manifest["totals"]["volume"] - v_in) < 0.02 * v_in
    # the cut faces are kept exactly: same interior area as without simplification
    a = sum(p["interior_area"] for p in base.manifest["pieces"])
    b = sum(p["interior_area"] for p in unz.manifest["pieces"])
    assert abs(a - b) <= 1e-9 * a


def test_density_scales_mass_and_inertia() -> None:
    ref = reference("cube")
    _, one = run(ref.source, pieces=5, seed=1, density=1.0, output=FAST_OUTPUT)
    _, three = run(ref.source, pieces=5, seed=1, density=3.0, output=FAST_OUTPUT)
    for p, q in zip(one.manifest["pieces"], three.manifest["pieces"], strict=True):
        assert q["volume"] == p["volume"]
        assert abs(q["mass"] - 3 * p["mass"]) <= 1e-12 * q["mass"]
        assert np.allclose(q["inertia"], 3 * np.asarray(p["inertia"]), rtol=1e-9, atol=1e-15)


def test_density_defaults_to_water_in_kg_per_cubic_metre() -> None:
    ref = reference("cube")
    _, result = run(ref.source, pieces=5, seed=1, output=FAST_OUTPUT)
    assert result.manifest["options"]["density"] == 1000.0
    for p in result.manifest["pieces"]:
        assert abs(p["mass"] - 1000.0 * p["volume"]) <= 1e-12 * p["mass"]


def test_interior_material_name_and_colour() -> None:
    ref = reference("cube")
    _, unz = run(
        ref.source, pieces=3, seed=1, output=FAST_OUTPUT, interior={"material": "stone", "color": [0.1, 0.2, 0.3, 1.0]}
    )
    for piece in unz.pieces:
        mats = {m["name"]: m for m in piece.doc["materials"]}
        assert "stone" in mats and "interior" not in mats
        assert mats["stone"]["pbrMetallicRoughness"]["baseColorFactor"] == [0.1, 0.2, 0.3, 1.0]
        assert {p.material for p in piece.prims} >= {"stone"}


def test_output_flags() -> None:
    ref = reference("cube")
    _, unz = run(ref.source, pieces=3, output={"scene": False, "preview": False})
    assert "scene.glb" not in unz.files and "preview.png" not in unz.files
    _, unz = run(ref.source, pieces=3)
    assert unz.files["preview.png"].startswith(b"\x89PNG")
    assert unz.files["scene.glb"][:4] == b"glTF"
    assert unz.manifest["files"] == {"scene": "scene.glb", "preview": "preview.png"}


@pytest.mark.parametrize("name", ["cube", "sphere", "torus"])
@settings(max_examples=8, deadline=None, derandomize=True, database=None)
@given(seed=st.integers(0, 2**32 - 1), threshold=st.sampled_from([0.005, 0.01, 0.03]))
def test_min_piece_volume_over_seeds(name: str, seed: int, threshold: float) -> None:
    """Merging never fails and never loses volume (it used to leave zero-volume slivers and raise)."""
    ref = reference(name)
    point = [1.0, 1.0, 1.0] if name == "cube" else [1.0, 0.0, 0.0]
    result, unz = run(
        ref.source,
        pieces=24,
        seed=seed,
        output=FAST_OUTPUT,
        min_piece_volume=threshold,
        sites={"mode": "impact", "point": point, "radius": 0.8},
    )
    check_closed_pieces(unz)
    check_volume_sum(unz, ref)
    check_neighbours(unz)
    # merged pieces are re-cut, not united: no internal double walls where the crack was
    check_no_internal_faces(unz)
    for p in unz.manifest["pieces"]:
        assert p["volume"] >= threshold * ref.volume or not p["neighbours"], p


def _icosphere(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    return np.asarray(m.vertices, dtype=np.float32).astype(np.float64), np.asarray(m.faces, dtype=np.int64)


@settings(max_examples=6, deadline=None, derandomize=True, database=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    pieces=st.integers(24, 48),
    threshold=st.sampled_from([0.01, 0.02, 0.04]),
    subdivisions=st.sampled_from([2, 3]),
)
def test_min_piece_volume_icosphere_many_merges(seed: int, pieces: int, threshold: float, subdivisions: int) -> None:
    """A curved, finely triangulated input with many pieces and a threshold that forces many merges."""
    v, f = _icosphere(subdivisions)
    v_in = volume(v, f)
    data = make_glb(v, f)
    _, base = run(data, pieces=pieces, seed=seed, output=FAST_OUTPUT)
    _, unz = run(data, pieces=pieces, seed=seed, output=FAST_OUTPUT, min_piece_volume=threshold)
    merged = len(base.manifest["pieces"]) - len(unz.manifest["pieces"])
    small = sum(p["volume"] < threshold * v_in for p in base.manifest["pieces"])
    assert merged >= min(small, 1), (merged, small)
    check_closed_pieces(unz)
    assert abs(unz.manifest["totals"]["volume"] - v_in) <= 1e-6 * v_in
    assert abs(sum(p["volume"] for p in unz.manifest["pieces"]) - v_in) <= 1e-6 * v_in
    glb_total = sum(volume(*p.soup()) for p in unz.pieces)
    assert abs(glb_total - v_in) <= 1e-5 * v_in, (glb_total, v_in)
    check_neighbours(unz)
    check_contact_area_sum(unz)  # every cut face still faces a neighbour: none is left inside a piece
    check_no_internal_faces(unz)
    check_pieces_disjoint(unz, np.random.default_rng(seed % 1000), count=600)
    # the cut area of the merged result is the unmerged cut area less the cracks that were merged away
    a = sum(p["interior_area"] for p in base.manifest["pieces"])
    b = sum(p["interior_area"] for p in unz.manifest["pieces"])
    assert b < a or merged == 0
    for p in unz.manifest["pieces"]:
        assert p["volume"] >= threshold * v_in or not p["neighbours"], p

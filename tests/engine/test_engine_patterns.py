"""The fracture types: radial and clustered (Voronoi sites), slice and brick (cells built directly).

Each holds the invariants on generated meshes, with hypothesis over seeds, placement and
parameters: closed pieces, volumes summing to the input's (mortar 0), no overlap, symmetric
neighbours whose contact areas add up to each piece's interior area. Each combines with noise,
gives the same bytes in another process, and writes GLBs the Khronos glTF Validator passes.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
import zipfile
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from engine_checks import (
    check_closed_pieces,
    check_contact_area_sum,
    check_neighbours,
    check_no_overlap,
    check_volume_sum,
)
from engine_util import FAST_OUTPUT, REPO, VALIDATOR, VALIDATOR_MODULES, generated, reference, run
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

import fracture
from fracture.errors import OptionsError

TYPES = ["radial", "clustered", "slice", "brick"]

few = settings(
    max_examples=3, deadline=None, derandomize=True, database=None, suppress_health_check=[HealthCheck.too_slow]
)

PARAMS: dict[str, st.SearchStrategy[dict[str, Any]]] = {
    "radial": st.fixed_dictionaries(
        {
            "rays": st.integers(3, 14),
            "rings": st.integers(1, 5),
            "growth": st.floats(1.0, 2.5),
            "jitter": st.floats(0, 1),
        }
    ),
    "clustered": st.fixed_dictionaries(
        {
            "clusters": st.integers(1, 5),
            "per_cluster": st.integers(1, 6),
            "spread": st.floats(0.05, 0.6),
            "background": st.integers(0, 8),
        }
    ),
    "slice": st.fixed_dictionaries(
        {
            "counts": st.lists(st.integers(1, 4), min_size=3, max_size=3).filter(lambda c: c[0] * c[1] * c[2] >= 2),
            "angle_jitter": st.floats(0, 30),
            "offset_jitter": st.floats(0, 0.45),
        }
    ),
    "brick": st.fixed_dictionaries(
        {
            "size": st.lists(st.floats(0.4, 1.2), min_size=3, max_size=3),
            "bond": st.floats(0, 0.9),
        }
    ),
}


def sites(name: str, params: dict[str, Any] | None = None, **placement: Any) -> dict[str, Any]:
    out: dict[str, Any] = {"mode": "pattern", "name": name, **placement}
    if params is not None:
        out["params"] = params
    return out


def check_pattern(mesh: str, spec: dict[str, Any], seed: int, noise: dict[str, Any] | None = None) -> Any:
    ref = reference(mesh)
    result, unz = run(ref.source, seed=seed, sites=spec, output=FAST_OUTPUT, min_piece_volume=0, noise=noise)
    check_closed_pieces(unz)
    check_volume_sum(unz, ref)
    fr = result.fracture
    assert fr is not None
    assert abs(sum(p.volume for p in fr.pieces) - fr.solid.volume) <= 1e-9 * fr.solid.volume
    check_neighbours(unz)
    check_contact_area_sum(unz)
    check_no_overlap(unz, ref, np.random.default_rng(seed), count=150)
    assert len(unz.pieces) >= 2
    return result, unz


placement = st.fixed_dictionaries(
    {
        "point": st.lists(st.floats(-0.3, 0.3), min_size=3, max_size=3),
        "scale": st.floats(0.7, 1.3),
        "rotation": st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda q: sum(x * x for x in q) > 0.1),
    }
)


@pytest.mark.parametrize("name", TYPES)
@pytest.mark.parametrize("mesh", ["cube", "sphere", "torus"])
@pytest.mark.timeout(600)
@few
@given(data=st.data(), seed=st.integers(0, 2**32 - 1), where=placement)
def test_pattern_invariants(name: str, mesh: str, data: st.DataObject, seed: int, where: dict[str, Any]) -> None:
    params = data.draw(PARAMS[name])
    check_pattern(mesh, sites(name, params, **where), seed)


@pytest.mark.parametrize("name", TYPES)
@pytest.mark.timeout(600)
def test_pattern_with_noise(name: str) -> None:
    params = {"size": [0.7, 0.5, 0.9]} if name == "brick" else {"counts": [3, 2, 1]} if name == "slice" else None
    result, _ = check_pattern("sphere", sites(name, params), 4, noise={"amplitude": 0.15, "detail": 10})
    assert any(c.noisy for c in result.fracture.cells)


def test_pattern_on_a_khronos_asset() -> None:
    ref = reference("Duck")  # skips without ../shared/assets/khronos
    extent = ref.extent
    centre = (ref.positions.min(axis=0) + ref.positions.max(axis=0)) / 2
    spec = sites("brick", {"size": [0.3, 0.2, 0.4]}, point=centre.tolist(), scale=extent / 2)
    check_pattern("Duck", spec, 1)
    check_pattern("Duck", sites("radial", None, point=centre.tolist(), scale=extent / 2), 1)


def test_bricks_are_the_bricks() -> None:
    """A 2 × 2 × 2 cube in bricks of 0.5 × 0.5 × 1 in running bond: whole bricks and half bricks at
    the courses' ends, each brick bonded to the two bricks above and the two below it."""
    result, unz = run(
        generated("cube").glb,
        sites=sites("brick", {"size": [0.5, 0.5, 1.0], "bond": 0.5}, point=[-1.0, -1.0, -1.0]),
        output=FAST_OUTPUT,
        min_piece_volume=0,
    )
    infos = unz.manifest["pieces"]
    volumes = sorted(round(p["volume"], 9) for p in infos)
    # courses 0 and 2: 4 whole bricks; courses 1 and 3: 3 whole and 2 halves; two wythes
    assert volumes == sorted([0.25] * (2 * (4 + 4 + 3 + 3)) + [0.125] * (2 * 4)), volumes
    by_id = {p["id"]: p for p in infos}
    middle = [p for p in infos if abs(p["centroid"][1] + 0.25) < 1e-9 and abs(p["volume"] - 0.25) < 1e-9]
    assert middle
    for p in middle:  # course 1 (y from -0.5 to 0): two bricks above and two below, half a top each
        up = [n for n in p["neighbours"] if by_id[n["id"]]["centroid"][1] > p["centroid"][1] + 0.1]
        down = [n for n in p["neighbours"] if by_id[n["id"]]["centroid"][1] < p["centroid"][1] - 0.1]
        if abs(p["centroid"][0]) < 0.5:  # away from the ends
            assert sorted(round(n["area"], 9) for n in up) == [0.25, 0.25]
            assert sorted(round(n["area"], 9) for n in down) == [0.25, 0.25]
    check_closed_pieces(unz)
    check_volume_sum(unz, reference("cube"))


def test_brick_mortar_leaves_joints() -> None:
    """With mortar each piece is its brick shrunk by half the mortar, and the joints stay empty."""
    mortar = 0.04
    result, unz = run(
        generated("cube").glb,
        sites=sites("brick", {"size": [0.5, 0.5, 1.0], "mortar": mortar}, point=[-1.0, -1.0, -1.0]),
        output=FAST_OUTPUT,
        min_piece_volume=0,
    )
    check_closed_pieces(unz)
    fr = result.fracture
    assert fr is not None
    total = sum(p.volume for p in fr.pieces)
    whole = (0.5 - mortar) * (0.5 - mortar) * (1.0 - mortar)
    assert any(abs(p.volume - whole) < 1e-9 for p in fr.pieces)
    assert total < fr.solid.volume
    # no two pieces come closer than the mortar: their boxes keep a joint between them
    boxes = [(p.positions.min(axis=0), p.positions.max(axis=0)) for p in fr.pieces]
    for i, (lo_a, hi_a) in enumerate(boxes):
        for lo_b, hi_b in boxes[i + 1 :]:
            gap = np.maximum(lo_b - hi_a, lo_a - hi_b).max()
            assert gap >= mortar - 1e-9, gap


def test_slice_without_jitter_cuts_slabs() -> None:
    result, unz = run(
        generated("cube").glb,
        sites=sites("slice", {"counts": [4, 1, 1], "angle_jitter": 0, "offset_jitter": 0}),
        output=FAST_OUTPUT,
        min_piece_volume=0,
    )
    volumes = sorted(p["volume"] for p in unz.manifest["pieces"])
    # planes at x = -0.5, 0, 0.5 of the unit frame: four slabs of the cube
    assert np.allclose(volumes, [2.0, 2.0, 2.0, 2.0])
    for p in unz.manifest["pieces"]:
        assert len(p["neighbours"]) in (1, 2)


def test_slice_every_facet_between_two_cells() -> None:
    """Tilted planes that cross inside the mesh: the cells are their arrangement, not Voronoi cells;
    each face of a cell has one cell across it (its neighbour's face is the same polygon)."""
    result, unz = run(
        generated("sphere").glb,
        seed=3,
        sites=sites("slice", {"counts": [3, 3, 2], "angle_jitter": 40, "offset_jitter": 0.45}),
        output=FAST_OUTPUT,
        min_piece_volume=0,
    )
    fr = result.fracture
    assert fr is not None
    by_index = {c.index: c for c in fr.cells}
    for c in fr.cells:
        assert c.polygons is not None
        for k, nb in enumerate(c.neighbours.tolist()):
            if nb < 0:
                continue
            other = by_index[nb]
            back = np.flatnonzero(other.neighbours == c.index)
            assert len(back) == 1, (c.index, nb)
            mine = {tuple(v) for v in c.polygons[k].tolist()}
            theirs = {tuple(v) for v in other.polygons[int(back[0])].tolist()}
            assert mine == theirs
    check_neighbours(unz)
    check_contact_area_sum(unz)


def test_radial_pieces_are_smaller_near_the_point() -> None:
    point = np.array([0.2, 0.1, 0.0])
    result, unz = run(
        generated("cube").glb,
        seed=2,
        sites=sites("radial", {"rays": 8, "rings": 4}, point=point.tolist(), scale=1.2),
        output=FAST_OUTPUT,
        min_piece_volume=0,
    )
    infos = unz.manifest["pieces"]
    dist = np.array([np.linalg.norm(np.asarray(p["site"])[:2] - point[:2]) for p in infos])
    vol = np.array([p["volume"] for p in infos])
    near, far = vol[dist < np.median(dist)], vol[dist >= np.median(dist)]
    assert np.median(near) < np.median(far) / 3, (np.median(near), np.median(far))
    # glass: the sites lie in the pattern's xy plane, the cracks run through the pane along z
    sites_z = np.array([p["site"][2] for p in infos])
    assert np.allclose(sites_z, 0.0)


def test_clustered_sites_gather_around_centres() -> None:
    spec = sites("clustered", {"clusters": 3, "per_cluster": 12, "spread": 0.15, "background": 4})
    result, _ = run(generated("cube").glb, seed=6, sites=spec, output=FAST_OUTPUT, min_piece_volume=0)
    pts = result.fracture.sites
    assert len(pts) == 3 * 12 + 4
    from scipy.spatial import cKDTree

    near = cKDTree(pts).query(pts, k=2)[0][:, 1]
    assert np.median(near) < 0.15  # uniform sites this many in the cube would be ~0.5 apart


@pytest.mark.parametrize("name", TYPES)
def test_pattern_uses_the_seed_and_its_params(name: str) -> None:
    src = generated("cube").glb
    spec = sites(
        name, {"counts": [3, 2, 1]} if name == "slice" else {"size": [0.7, 0.5, 0.8]} if name == "brick" else None
    )
    a = fracture.fracture(src, {"seed": 1, "sites": spec, "output": FAST_OUTPUT}).fracture
    b = fracture.fracture(src, {"seed": 1, "sites": spec, "output": FAST_OUTPUT}).fracture
    c = fracture.fracture(src, {"seed": 2, "sites": spec, "output": FAST_OUTPUT}).fracture
    assert a is not None and b is not None and c is not None
    assert np.array_equal(a.sites, b.sites)
    if name != "brick":  # bricks are not jittered: the seed changes nothing
        assert a.sites.shape != c.sites.shape or not np.allclose(a.sites, c.sites)


def test_patterns_are_listed_with_their_parameters() -> None:
    from fracture.options import PATTERN_PARAMS

    for name in TYPES:
        pattern = fracture.PATTERNS[name]
        assert pattern.parametric
        described = pattern.describe()
        assert described["params"] == PATTERN_PARAMS[name]().model_dump(mode="json")
        assert described["cells"] == ("direct" if name in ("slice", "brick") else "voronoi")
        assert isinstance(described["sites"], int) and described["sites"] >= 2
    for name in ("shatter", "splinter", "chunks", "slabs"):
        assert not fracture.PATTERNS[name].parametric


def test_bricks_too_small_is_invalid_options() -> None:
    with pytest.raises(OptionsError) as info:
        fracture.fracture(generated("cube").glb, {"sites": sites("brick", {"size": [0.02, 0.02, 0.02]})})
    assert info.value.code == "invalid-options"
    assert "sites.pattern.params.size" in info.value.message


def test_bad_params_name_the_field() -> None:
    with pytest.raises(OptionsError) as info:
        fracture.fracture(generated("cube").glb, {"sites": sites("radial", {"rays": 1})})
    assert "sites.pattern.params.rays" in info.value.message


_SCRIPT = """
import hashlib, json, sys
sys.path.insert(0, {repo!r})
sys.path.insert(0, {tests!r})
from engine_util import generated
import fracture
out = {{}}
for name, options in json.loads({cases!r}):
    out[name] = hashlib.sha256(fracture.fracture(generated("torus").glb, options).zip_bytes()).hexdigest()
print(json.dumps(out, sort_keys=True))
"""

_CASES = [
    ("radial", {"seed": 3, "sites": sites("radial", {"rays": 7})}),
    ("clustered", {"seed": 3, "sites": sites("clustered")}),
    ("slice", {"seed": 3, "sites": sites("slice", {"counts": [3, 2, 2], "angle_jitter": 20})}),
    ("brick", {"seed": 3, "sites": sites("brick", {"size": [0.6, 0.4, 0.7], "mortar": 0.02})}),
    ("brick-noise", {"seed": 3, "sites": sites("brick", {"size": [0.8, 0.5, 0.9]}), "noise": {"amplitude": 0.1}}),
]


def test_same_bytes_across_processes() -> None:
    script = _SCRIPT.format(repo=str(REPO), tests=str(REPO / "tests" / "engine"), cases=json.dumps(_CASES))
    runs = [
        json.loads(subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True).stdout)
        for _ in range(2)
    ]
    here = {
        name: hashlib.sha256(fracture.fracture(generated("torus").glb, options).zip_bytes()).hexdigest()
        for name, options in _CASES
    }
    assert runs[0] == runs[1] == here


@pytest.mark.timeout(300)
@pytest.mark.parametrize("name", TYPES)
def test_glbs_pass_the_khronos_validator(name: str, tmp_path: Path) -> None:
    if shutil.which("node") is None or not VALIDATOR_MODULES.is_dir():
        pytest.skip("node or tests/tools/node_modules/gltf-validator missing (make node-tools)")
    q = Rotation.from_euler("xyz", [10, 20, 30], degrees=True).as_quat().tolist()
    options = {"seed": 1, "sites": sites(name, None, rotation=q), "noise": {"amplitude": 0.1, "detail": 8}}
    if name == "brick":
        options["sites"]["params"] = {"size": [0.7, 0.5, 0.9], "mortar": 0.02}
    result = fracture.fracture(generated("sphere").glb, options)
    with zipfile.ZipFile(BytesIO(result.zip_bytes())) as zf:
        zf.extractall(tmp_path)
    files = sorted(str(p) for p in tmp_path.rglob("*.glb"))
    assert len(files) >= 3
    proc = subprocess.run(["node", str(VALIDATOR), *files], capture_output=True, text=True, timeout=300)
    reports = [json.loads(line) for line in proc.stdout.splitlines() if line.strip()]
    assert len(reports) == len(files), proc.stderr
    bad = [r for r in reports if r["errors"]]
    assert not bad, json.dumps(bad[:3], indent=1)

"""Sweep over every Khronos sample asset: with repair on, each either fractures into closed
pieces that conserve volume, or is rejected with an ``InputError`` that says why (no xfails: the
docs/inputs.md lists the outcomes, the rejected ones too)."""

from __future__ import annotations

import numpy as np
import pytest
from engine_checks import check_closed_pieces, check_pieces_disjoint, check_union_volume
from engine_util import FAST_OUTPUT, KHRONOS, unzip_result, volume

import fracture
from fracture.errors import InputError, SelfIntersectingError


def _assets() -> list[str]:
    if not KHRONOS.is_dir():
        return []
    found = [*KHRONOS.glob("*.glb"), *KHRONOS.glob("*.gltf"), *KHRONOS.glob("*/*.gltf")]
    return sorted(str(p.relative_to(KHRONOS)) for p in found)


SLOW = {"MetalRoughSpheresNoTextures.glb"}  # ~1M triangles, ~35 s alone on 2 cores
#: repaired multi-body assets whose closed bodies overlap (WaterBottle's overlap is 42 % of its
#: union's volume, BrainStem's 15 %): repair replaces them by their exact union, so the input is one
#: solid that does not intersect itself and the pieces sum to the union's volume. The union's seams
#: are slivers (WaterBottle's edges down to ~1e-9 of the extent): the cut through them leaves faces
#: whose corners float32 welds, which the engine collapses before export (``cleanup.collapse_slivers``).
#: DamagedHelmet and BrainStem also have holes whose fan from the rim's centroid crosses their own
#: surface: repair fills those in the rim's plane where that crosses nothing (4 of DamagedHelmet's)
#: and leaves out the bodies that still cross (DamagedHelmet 6 holding 2 % of the volume, BrainStem 2
#: holding 2 %; at most 5 % may go). Before, both were cut as self-intersecting solids: DamagedHelmet's
#: union failed and its bodies were cut overlapping, BrainStem's volumes missed by 1.4e-5.
OVERLAPPING_BODIES = {"WaterBottle/WaterBottle.gltf", "GlassVaseFlowers.glb", "BrainStem.glb"}
#: what the sweep expects to be rejected, and with what. ToyCar: its own surface passes through some
#: holes of its main bodies, so repair's fills cross it (8 of 65 filled holes, 1118 intersecting
#: triangle pairs, in bodies holding 99 % of the volume; no fill in the rim's plane avoids it). The
#: self-intersecting solid could not be cut exactly (volumes missed by 2e-5 relative, some pieces not
#: closed), so repair rejects it with the counts.
#: DamagedHelmet and GlamVelvetSofa: closed (after repair), but their main body passes through
#: itself (9 and 37 intersecting triangle pairs, in bodies holding 81 % and 100 % of the volume);
#: neither the kernel's union of the body with itself nor a local refill makes it a solid that
#: crosses nowhere, so they are refused rather than cut into pieces that overlap there. (Duck's
#: 2 and SheenChair's 1 are resolved: by the union, and by a refill moving 6e-7 of the volume.)
REJECTED = {
    "BoxAnimated.glb": "NotClosedError",
    "DamagedHelmet.glb": "SelfIntersectingError",
    "GlamVelvetSofa.glb": "SelfIntersectingError",
    "MeshPrimitiveModes.gltf": "ZeroVolumeError",
    "ToyCar/ToyCar.gltf": "SelfIntersectingError",
    "Triangle.gltf": "ZeroVolumeError",
    "TriangleWithoutIndices.gltf": "ZeroVolumeError",
    "TwoSidedPlane/TwoSidedPlane.gltf": "ZeroVolumeError",
}


def _param(name: str) -> object:
    marks = []
    if name in SLOW:
        marks.append(pytest.mark.slow)
    return pytest.param(name, marks=marks, id=name)


ASSETS = _assets()


@pytest.mark.skipif(not ASSETS, reason="no ../shared/assets/khronos")
@pytest.mark.timeout(600)
@pytest.mark.parametrize("name", [_param(n) for n in ASSETS])
def test_khronos_asset_fractures_or_is_rejected(name: str) -> None:
    path = KHRONOS / name
    try:
        result = fracture.fracture(path, {"pieces": 4, "seed": 1, "repair": True, "output": FAST_OUTPUT})
    except InputError as exc:
        assert exc.message.strip(), type(exc)
        assert exc.code != InputError.code
        assert name in REJECTED, f"{name} rejected: {type(exc).__name__}: {exc.message}"
        assert type(exc).__name__ == REJECTED[name], exc.message
        if isinstance(exc, SelfIntersectingError):
            d = exc.details
            assert d["intersecting_pairs"] > 0, d
            if "crossing_holes" in d:  # repair's fills cross the surface (else the surface itself does)
                assert 0 < d["crossing_holes"] <= d["filled_holes"], d
            assert f"{d['intersecting_pairs']} intersecting triangle pair" in exc.message
        return
    assert name not in REJECTED, f"{name} used to be rejected with {REJECTED[name]}"
    unz = unzip_result(result.zip_bytes())
    check_closed_pieces(unz)
    check_union_volume(result)
    m = result.manifest
    v_in = m["input"]["volume"]
    assert v_in > 0
    assert abs(m["totals"]["volume"] - v_in) <= 1e-6 * v_in, m["totals"]["volume_relative_error"]
    assert abs(m["totals"]["volume_relative_error"]) <= 1e-6
    glb_total = sum(volume(*p.soup()) for p in unz.pieces)
    assert abs(glb_total - v_in) <= 1e-5 * v_in, (glb_total, v_in)
    if name in OVERLAPPING_BODIES:
        assert any(n.startswith("united ") for n in m["notes"]), m["notes"]
        # the overlap is cut once: no point lies in two pieces
        assert check_pieces_disjoint(unz, np.random.default_rng(0), count=1500) > 0

"""Sweep over every Khronos sample asset: with repair on, each either fractures into closed
pieces that conserve volume, or is rejected with an ``InputError`` that says why."""

from __future__ import annotations

import numpy as np
import pytest
from engine_checks import check_closed_pieces, check_pieces_disjoint
from engine_util import FAST_OUTPUT, KHRONOS, unzip_result, volume

import fracture
from fracture.errors import InputError


def _assets() -> list[str]:
    if not KHRONOS.is_dir():
        return []
    found = [*KHRONOS.glob("*.glb"), *KHRONOS.glob("*.gltf"), *KHRONOS.glob("*/*.gltf")]
    return sorted(str(p.relative_to(KHRONOS)) for p in found)


SLOW = {"MetalRoughSpheresNoTextures.glb"}  # ~1M triangles, ~35 s alone on 2 cores
#: repaired multi-body assets whose closed bodies overlap (pairwise intersections 30 %, 0.03 % and
#: 0.6 % of the volume): repair replaces them by their exact union, so the input is one solid that
#: does not intersect itself and the pieces sum to the union's volume. The union's seams are slivers
#: (WaterBottle's edges down to ~1e-9 of the extent): the cut through them leaves faces whose corners
#: float32 welds, which the engine collapses before export (``cleanup.collapse_slivers``)
OVERLAPPING_BODIES = {"WaterBottle/WaterBottle.gltf", "GlassVaseFlowers.glb", "ToyCar/ToyCar.gltf", "BrainStem.glb"}
#: overlapping bodies that are still cut as they are
#: (BrainStem's 376 closed bodies overlap by 15 % of their volume: it passed before only because
#: the sweep compared the pieces with the self-intersecting input's double-counted volume)
SELF_CROSSING = {"ToyCar/ToyCar.gltf", "BrainStem.glb"}
#: what the sweep expects to be rejected, and with what
REJECTED = {
    "BoxAnimated.glb": "NotClosedError",
    "MeshPrimitiveModes.gltf": "ZeroVolumeError",
    "Triangle.gltf": "ZeroVolumeError",
    "TriangleWithoutIndices.gltf": "ZeroVolumeError",
    "TwoSidedPlane/TwoSidedPlane.gltf": "ZeroVolumeError",
}


def _param(name: str) -> object:
    marks = []
    if name in SLOW:
        marks.append(pytest.mark.slow)
    if name in SELF_CROSSING:
        marks.append(
            pytest.mark.xfail(
                strict=True,
                reason="engine limit: repair's hole fills of a main body cross its own surface (a self-intersecting "
                "solid, kept with a note); ToyCar's union is then not clean and the bodies are cut as they are, "
                "BrainStem's union leaves slivers: volumes miss by ~1e-5..2e-5 relative, some pieces not closed",
            )
        )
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
        return
    assert name not in REJECTED, f"{name} used to be rejected with {REJECTED[name]}"
    unz = unzip_result(result.zip_bytes())
    check_closed_pieces(unz)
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

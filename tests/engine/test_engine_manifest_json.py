"""The manifest's text: ``export._manifest_json`` writes each bond's neighbour entries once for
both pieces; it must give ``json.dumps(sort_keys=True)``'s bytes on every manifest."""

from __future__ import annotations

import copy
import json
import math
from functools import cache
from typing import Any

import pytest
from engine_util import generated

import fracture
from fracture import export

FAST = {"scene": False, "preview": False}


def plain(manifest: dict[str, Any]) -> str:
    return json.dumps(manifest, sort_keys=True, separators=(",", ":"))


@cache
def manifest_of(name: str, options: str) -> dict[str, Any]:
    return fracture.fracture(generated(name).glb, {**json.loads(options), "output": FAST}).manifest


JOBS = [
    ("cube", {"pieces": 12, "seed": 1}),
    ("torus", {"pieces": 9, "seed": 2}),
    ("sphere", {"pieces": 8, "seed": 4, "levels": [{"pieces": 3}]}),
]


@pytest.mark.parametrize(("name", "options"), JOBS)
def test_manifest_text_is_json_dumps(name: str, options: dict[str, Any]) -> None:
    manifest = manifest_of(name, json.dumps(options))
    assert any(p["neighbours"] for p in manifest["pieces"])
    assert export._manifest_json(manifest) == plain(manifest)


def test_manifest_text_of_odd_entries() -> None:
    """Entries the bond writer does not make (copies that share no floats, zero and NaN normals,
    ints for floats, a string holding the mark, no pieces) are written as json writes them."""
    manifest = manifest_of("cube", json.dumps(JOBS[0][1]))
    assert export._manifest_json(copy.deepcopy(manifest)) == plain(manifest)
    for spoil in range(6):
        odd = copy.deepcopy(manifest)
        entry = next(p for p in odd["pieces"] if p["neighbours"])["neighbours"][0]
        if spoil == 0:  # both sides of a bond: zeros of either sign, opposite but for their signs
            owner = next(p for p in odd["pieces"] if p["neighbours"])
            other = next(e for e in odd["pieces"][entry["id"]]["neighbours"] if e["id"] == owner["id"])
            entry["normal"], other["normal"] = [0.0, -0.0, 1.0], [0.0, 0.0, -1.0]
        elif spoil == 1:
            entry["area"] = math.nan
        elif spoil == 2:
            entry["centroid"][1] = math.inf
        elif spoil == 3:
            entry["id"] = True
        elif spoil == 4:
            odd["notes"] = odd["notes"] + [export._MARK]
        else:
            odd["pieces"] = []
        assert export._manifest_json(odd) == plain(odd), spoil
    # the other side of a bond with a normal that is not the exact opposite
    odd = manifest_of("cube", json.dumps(JOBS[0][1]))
    odd = {**odd, "pieces": [{**p, "neighbours": [dict(e) for e in p["neighbours"]]} for p in odd["pieces"]]}
    for p in odd["pieces"]:
        for e in p["neighbours"]:
            e["normal"] = [e["normal"][0], e["normal"][1], math.nextafter(e["normal"][2], 2.0)]
    assert export._manifest_json(odd) == plain(odd)

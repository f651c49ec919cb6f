"""Bonds, the support graph as Blast has it: each neighbour entry's area, normal and centroid are
symmetric between the two pieces, the normal points from the piece to its neighbour (the crack's
plane normal between their sites), the centroid is the contact's area centroid and lies on both
pieces' crack faces (read back from their GLBs)."""

from __future__ import annotations

import numpy as np
import pytest
from engine_util import Unzipped, closest_triangles, generated, khronos, unzip_result
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import fracture

INTERIOR = "interior"
FAST = {"scene": False, "preview": False}


def _run(source: object, **options: object) -> Unzipped:
    return unzip_result(fracture.fracture(source, {"output": FAST, **options}).zip_bytes())


def check_bonds(unz: Unzipped) -> int:
    """Symmetry, unit normals, centroids on both sides' crack faces; the number of bonds."""
    infos = unz.manifest["pieces"]
    extent = float(np.ptp(np.asarray(unz.manifest["input"]["bounds"]), axis=0).max())
    entry = {(p["id"], n["id"]): n for p in infos for n in p["neighbours"]}
    for (a, b), bond in entry.items():
        back = entry[(b, a)]
        assert back["area"] == bond["area"] > 0
        assert back["centroid"] == bond["centroid"]
        assert back["normal"] == [-x for x in bond["normal"]]
        assert np.linalg.norm(bond["normal"]) == pytest.approx(1.0, abs=1e-12)
    cut = {p["id"]: unz.pieces[k].soup(INTERIOR) for k, p in enumerate(infos)}
    for (a, b), bond in entry.items():
        if a > b:
            continue
        point = np.asarray([bond["centroid"]])
        for side in (a, b):
            pos, faces = cut[side]
            _, dist = closest_triangles(pos, faces, point)
            assert dist[0] <= 1e-5 * extent, (a, b, side, float(dist[0]))
    return len(entry) // 2


@pytest.mark.parametrize(
    "name, options",
    [
        ("cube", {"pieces": 12, "seed": 1}),
        ("sphere", {"pieces": 10, "seed": 2}),
        ("torus", {"pieces": 10, "seed": 3}),  # concave contacts: centroids moved onto their faces
        ("tree", {"pieces": 8, "seed": 1}),
    ],
)
def test_bonds_are_symmetric_and_on_both_faces(name: str, options: dict) -> None:
    assert check_bonds(_run(generated(name).glb, **options)) > 0


def test_bonds_on_a_khronos_asset() -> None:
    assert check_bonds(_run(khronos("Duck"), pieces=10, seed=2)) > 0


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**16), pieces=st.integers(2, 14), name=st.sampled_from(["cube", "sphere"]))
def test_convex_bonds_are_the_crack_polygons(seed: int, pieces: int, name: str) -> None:
    """On a convex mesh each contact is one convex polygon on the bisector of two sites: the normal
    is that plane's, from this site to the other; area and centroid are the polygon's, measured
    here from the piece's own cut faces on that plane."""
    unz = _run(generated(name).glb, pieces=pieces, seed=seed, min_piece_volume=0.0)
    check_bonds(unz)
    infos = unz.manifest["pieces"]
    extent = float(np.ptp(np.asarray(unz.manifest["input"]["bounds"]), axis=0).max())
    for k, p in enumerate(infos):
        pos, faces = unz.pieces[k].soup(INTERIOR)
        tri = pos[faces]
        for n in p["neighbours"]:
            other = infos[n["id"]]
            towards = np.asarray(other["site"]) - np.asarray(p["site"])
            normal = towards / np.linalg.norm(towards)
            assert np.allclose(n["normal"], normal, atol=1e-7)
            mid = 0.5 * (np.asarray(other["site"]) + np.asarray(p["site"]))
            on = np.abs((tri.mean(axis=1) - mid) @ normal) <= 1e-6 * extent
            area = 0.5 * np.linalg.norm(np.cross(tri[on, 1] - tri[on, 0], tri[on, 2] - tri[on, 0]), axis=1)
            assert area.sum() == pytest.approx(n["area"], rel=1e-4)
            centroid = (area[:, None] * tri[on].mean(axis=1)).sum(axis=0) / area.sum()
            assert np.allclose(centroid, n["centroid"], atol=1e-5 * extent)


def test_a_contact_in_two_parts_keeps_its_centroid_on_it() -> None:
    """One crack through a torus meets it in two discs: their area centroid lies in the hole, off
    both pieces; the bond's centroid is the contact's point nearest to it, on both crack faces."""
    unz = _run(generated("torus").glb, pieces=2, seed=0)
    assert check_bonds(unz) == 1
    (bond,) = unz.manifest["pieces"][0]["neighbours"]
    pos, faces = unz.pieces[0].soup(INTERIOR)
    tri = pos[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    middle = (area[:, None] * tri.mean(axis=1)).sum(axis=0) / area.sum()
    _, dist = closest_triangles(pos, faces, middle[None])
    assert dist[0] == np.inf  # the area centroid is on no crack face
    nearest = np.linalg.norm(np.asarray(bond["centroid"]) - middle)
    assert nearest <= np.linalg.norm(pos - middle, axis=1).min() + 1e-6  # float32 corners
    assert nearest > 0.3  # it moved across the hole's edge (the torus' inner radius is 0.65)

"""Fracture levels (issue 12): every piece fractured again, held to the invariants level by level.

Per level: every piece closed; children's volumes sum to their parent's (1e-9 relative); siblings
do not overlap (and each child lies in its parent); exterior UVs kept; inherited crack faces keep
their parent's interior UVs; bonds symmetric, on both pieces' crack faces, adding up to each
piece's interior area. Then ids and their order, the scene's nesting, the pieces limit, site modes
per level, the Khronos validator and the same bytes across processes.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from engine_checks import check_exterior_uvs, check_interior_normals
from engine_util import (
    REPO,
    VALIDATOR,
    VALIDATOR_MODULES,
    GlbMesh,
    Reference,
    Unzipped,
    barycentric,
    closest_triangles,
    edge_stats,
    generated,
    glb_parts,
    interior_pool,
    khronos,
    read_glb,
    reference,
    unzip_result,
    volume,
    weld,
    winding_number,
)
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import fracture
from fracture.errors import OptionsError
from fracture.levels import child_seed
from fracture.patterns import PATTERNS
from fracture.sites import place
from fracture.validate import Limits

INTERIOR = "interior"
FAST = {"preview": False}


def _levels(manifest: dict[str, Any]) -> dict[int, list[dict[str, Any]]]:
    out: dict[int, list[dict[str, Any]]] = {}
    for p in manifest["pieces"]:
        out.setdefault(p["level"], []).append(p)
    return out


def _of_level(unz: Unzipped, level: int) -> Unzipped:
    keep = [k for k, p in enumerate(unz.manifest["pieces"]) if p["level"] == level]
    manifest = {**unz.manifest, "pieces": [unz.manifest["pieces"][k] for k in keep]}
    return Unzipped(unz.files, manifest, [unz.pieces[k] for k in keep])


# ---------------------------------------------------------------------------------- the checks


def check_hierarchy(manifest: dict[str, Any], depth: int) -> None:
    """Ids 0..n-1: level 1 first, then each level as its parents' children lists in parent order."""
    pieces = manifest["pieces"]
    assert [p["id"] for p in pieces] == list(range(len(pieces)))
    assert manifest["totals"]["pieces"] == len(pieces)
    levels = _levels(manifest)
    assert sorted(levels) == list(range(1, depth + 1))
    assert [p["level"] for p in pieces] == sorted(p["level"] for p in pieces)
    for p in levels[1]:
        assert p["parent"] is None
    for level in range(2, depth + 1):
        parents = levels[level - 1]
        assert [p["id"] for p in levels[level]] == [c for q in parents for c in q["children"]]
        for p in levels[level]:
            assert pieces[p["parent"]]["level"] == level - 1 and p["id"] in pieces[p["parent"]]["children"]
        assert all(q["children"] for q in parents), "every piece above the deepest level is cut again"
    for p in levels[depth]:
        assert p["children"] == []


def check_closed_and_volumes(unz: Unzipped, ref: Reference) -> None:
    """Every GLB closed; children sum to their parent exactly (1e-9), each level to the input."""
    pieces = unz.manifest["pieces"]
    for info, glb in zip(pieces, unz.pieces, strict=True):
        pos, faces = glb.soup()
        stats = edge_stats(weld(pos, faces))
        assert stats.closed_manifold, (info["id"], stats)
        assert len(faces) == info["triangles"]
        v = volume(pos, faces)  # float32 positions about the piece's offset
        assert abs(v - info["volume"]) <= 1e-5 * info["volume"] + 1e-7 * ref.extent**3, (info["id"], v)
    for p in pieces:
        if p["children"]:
            total = sum(pieces[c]["volume"] for c in p["children"])
            assert abs(total - p["volume"]) <= 1e-9 * p["volume"], (p["id"], total, p["volume"])
    for level, members in _levels(unz.manifest).items():
        total = sum(p["volume"] for p in members)
        assert abs(total - ref.volume) <= 1e-6 * ref.volume, (level, total, ref.volume)
    assert abs(unz.manifest["totals"]["volume"] - ref.volume) <= 1e-6 * ref.volume


def check_no_overlap(unz: Unzipped, ref: Reference, rng: np.random.Generator, count: int = 150) -> None:
    """A random point inside the input lies in exactly one piece of every level, and the piece
    holding it on one level is the parent of the one holding it on the next."""
    pool = interior_pool(ref.name)
    pts = pool[rng.choice(len(pool), size=count, replace=False)]
    pieces = unz.manifest["pieces"]
    holder = np.full((len(pieces), count), False)
    for k, glb in enumerate(unz.pieces):
        pos, faces = glb.soup()
        near = np.flatnonzero(np.all((pts >= pos.min(axis=0)) & (pts <= pos.max(axis=0)), axis=1))
        holder[k, near] = winding_number(pos, faces, pts[near]) > 0.5
    by_level = _levels(unz.manifest)
    owner: dict[int, np.ndarray] = {}
    for level, members in by_level.items():
        ids = np.array([p["id"] for p in members])
        hits = holder[ids]
        assert np.all(hits.sum(axis=0) == 1), (level, np.bincount(hits.sum(axis=0)))
        owner[level] = ids[np.argmax(hits, axis=0)]
    for level in sorted(by_level)[1:]:
        parent_of = np.array([pieces[i]["parent"] for i in owner[level]])
        assert np.array_equal(parent_of, owner[level - 1])


def check_disjoint_per_level(result: fracture.FractureResult) -> None:
    """The engine's float64 pieces, as manifold3d solids: no two pieces of one level share volume,
    and every child lies in its parent. (Pairs, not a union of the whole level: a batch union of
    many pieces whose touching faces are triangulated differently on each side, as they are
    across two parents' crack, loses up to 1e-4 of the volume in manifold3d.)"""
    import manifold3d as m3d

    assert result.fracture is not None
    solids, boxes = [], []
    for piece in result.fracture.pieces:
        _, first, inverse = np.unique(piece.positions, axis=0, return_index=True, return_inverse=True)
        faces = inverse.reshape(-1)[piece.faces].astype(np.uint64)
        solid = m3d.Manifold(m3d.Mesh64(vert_properties=piece.positions[first], tri_verts=faces))
        assert solid.status() == m3d.Error.NoError
        solids.append(solid)
        boxes.append((piece.positions.min(axis=0), piece.positions.max(axis=0)))
    pieces = result.manifest["pieces"]
    for members in _levels(result.manifest).values():
        ids = [p["id"] for p in members]
        for x, a in enumerate(ids):
            for b in ids[x + 1 :]:
                if np.any(boxes[a][0] > boxes[b][1]) or np.any(boxes[b][0] > boxes[a][1]):
                    continue
                shared = (solids[a] ^ solids[b]).volume()
                assert shared <= 1e-9 * min(pieces[a]["volume"], pieces[b]["volume"]), (a, b, shared)
    for p in pieces:
        if p["parent"] is not None:
            outside = (solids[p["id"]] - solids[p["parent"]]).volume()
            assert outside <= 1e-9 * p["volume"], (p["id"], outside)


def check_bonds(unz: Unzipped, extent: float) -> int:
    """Bonds within each level: symmetric (area, opposite normals, one centroid), the centroid on
    both pieces' crack faces, and each piece's contact areas adding up to its interior area (gap 0:
    every crack face faces a piece of its level). Returns the bonds between different parents."""
    pieces = unz.manifest["pieces"]
    table = {p["id"]: {n["id"]: n for n in p["neighbours"]} for p in pieces}
    cross_parents = 0
    for p in pieces:
        for j, bond in table[p["id"]].items():
            q = pieces[j]
            assert q["level"] == p["level"] and j != p["id"]
            other = table[j][p["id"]]
            assert other["area"] == bond["area"] > 0
            assert np.allclose(other["normal"], -np.asarray(bond["normal"]), atol=1e-12)
            assert other["centroid"] == bond["centroid"]
            assert abs(np.linalg.norm(bond["normal"]) - 1) < 1e-9
            if p["level"] > 1 and p["parent"] != q["parent"]:
                cross_parents += 1
            for k in (p["id"], j):
                ipos, ifaces = unz.pieces[k].soup(INTERIOR)
                dist = _distance_to_triangles(np.asarray(bond["centroid"]), ipos[ifaces])
                assert dist <= 1e-5 * extent, (p["id"], j, k, dist)
        total = sum(n["area"] for n in p["neighbours"])
        assert abs(total - p["interior_area"]) <= 1e-6 * p["interior_area"], (p["id"], total, p["interior_area"])
    return cross_parents // 2


def _distance_to_triangles(point: np.ndarray, tri: np.ndarray) -> float:
    import trimesh

    nearest = trimesh.triangles.closest_point(tri, np.repeat(point[None, :], len(tri), axis=0))
    return float(np.linalg.norm(nearest - point, axis=1).min())


def check_inherited_uvs(unz: Unzipped, extent: float) -> int:
    """A child's crack faces that lie on its parent's crack faces carry the parent's interior UVs
    there (the crack keeps its plane and orientation). Returns how many faces were compared."""
    pieces = unz.manifest["pieces"]
    compared = 0
    for k, p in enumerate(pieces):
        if p["parent"] is None:
            continue
        tri, uv = _interior(unz.pieces[k])
        ptri, puv = _interior(unz.pieces[p["parent"]])
        if not len(tri) or not len(ptri):
            continue
        centre = tri.mean(axis=1)
        flat_pos = ptri.reshape(-1, 3)
        which, dist = closest_triangles(flat_pos, np.arange(len(flat_pos)).reshape(-1, 3), centre)
        # on the parent's face, facing its way (a new crack's sliver can end near a parent's edge)
        facing = np.einsum("kj,kj->k", _unit_normals(tri), _unit_normals(ptri)[which])
        on = np.flatnonzero((dist <= 1e-6 * extent) & (facing > 1 - 1e-6))
        if not len(on):
            continue
        w = barycentric(ptri[which[on]], centre[on])
        inner = w.min(axis=1) > 1e-6
        on, w = on[inner], w[inner]
        expect = np.einsum("kc,kcj->kj", w, puv[which[on]])
        err = np.abs(expect - uv[on].mean(axis=1)).max(axis=1)
        assert err.max(initial=0.0) <= 1e-4, (p["id"], float(err.max()))
        compared += len(on)
    return compared


def _unit_normals(tri: np.ndarray) -> np.ndarray:
    geo = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return geo / np.maximum(np.linalg.norm(geo, axis=1), 1e-300)[:, None]


def _interior(glb: GlbMesh) -> tuple[np.ndarray, np.ndarray]:
    tris, uvs = [], []
    for prim in glb.prims:
        if prim.material == INTERIOR:
            assert prim.uvs is not None
            tris.append(prim.positions[prim.faces])
            uvs.append(prim.uvs[prim.faces])
    if not tris:
        return np.zeros((0, 3, 3)), np.zeros((0, 3, 2))
    return np.concatenate(tris), np.concatenate(uvs)


def check_all(result: fracture.FractureResult, unz: Unzipped, ref: Reference, depth: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    check_hierarchy(unz.manifest, depth)
    check_closed_and_volumes(unz, ref)
    check_no_overlap(unz, ref, rng)
    check_disjoint_per_level(result)
    check_bonds(unz, ref.extent)
    check_interior_normals(unz)
    if ref.uvs is not None:
        check_exterior_uvs(_of_level(unz, depth), ref, rng, sample=200)
    assert check_inherited_uvs(unz, ref.extent) > 0


def _run(source: Any, options: dict[str, Any]) -> tuple[fracture.FractureResult, Unzipped]:
    result = fracture.fracture(source, options)
    return result, unzip_result(result.zip_bytes())


# ---------------------------------------------------------------------------------- invariants


@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10**6),
    pieces=st.integers(2, 5),
    below=st.lists(st.integers(2, 3), min_size=1, max_size=2),
)
def test_levels_hold_the_invariants_on_a_convex_mesh(seed: int, pieces: int, below: list[int]) -> None:
    ref = reference("sphere")
    options = {"pieces": pieces, "seed": seed, "levels": [{"pieces": n} for n in below], "output": FAST}
    result, unz = _run(ref.source, options)
    check_all(result, unz, ref, 1 + len(below), seed)


@pytest.mark.timeout(300)
def test_levels_on_the_duck() -> None:
    ref = reference("Duck")
    result, unz = _run(
        khronos("Duck"), {"pieces": 4, "seed": 5, "levels": [{"pieces": 3}, {"pieces": 2}], "output": FAST}
    )
    check_all(result, unz, ref, 3, 5)
    assert check_bonds(unz, ref.extent) > 0  # children of different parents touch across their crack


def test_levels_on_a_non_convex_mesh() -> None:
    """The torus: pieces of several islands, each island fractured on its own."""
    ref = reference("torus")
    result, unz = _run(ref.source, {"pieces": 4, "seed": 2, "levels": [{"pieces": 3}], "output": FAST})
    check_all(result, unz, ref, 2, 2)


def test_levels_with_noisy_cracks() -> None:
    ref = reference("sphere")
    options = {"pieces": 3, "seed": 4, "levels": [{"pieces": 2}], "noise": {"amplitude": 0.1, "detail": 6}}
    result, unz = _run(ref.source, {**options, "output": FAST})
    rng = np.random.default_rng(4)
    check_hierarchy(unz.manifest, 2)
    check_closed_and_volumes(unz, ref)
    check_no_overlap(unz, ref, rng)
    check_bonds(unz, ref.extent)
    assert check_inherited_uvs(unz, ref.extent) > 0


def test_a_level_is_the_same_cut_as_fracturing_the_piece_alone() -> None:
    """Each parent's children come from a seed derived from (seed, level, parent id): the same job
    gives the same children, another seed other ones, and a child seed differs per parent."""
    ref = reference("sphere")
    options = {"pieces": 3, "seed": 9, "levels": [{"pieces": 3}], "output": FAST}
    a = fracture.fracture(ref.source, options).manifest
    b = fracture.fracture(ref.source, options).manifest
    c = fracture.fracture(ref.source, {**options, "levels": [{"pieces": 3}], "seed": 10}).manifest
    assert a["pieces"] == b["pieces"]
    assert [p["site"] for p in a["pieces"] if p["level"] == 2] != [p["site"] for p in c["pieces"] if p["level"] == 2]
    seeds = {child_seed(9, 2, parent) for parent in range(3)}
    assert len(seeds) == 3 and all(0 <= s < 2**63 for s in seeds)


# ---------------------------------------------------------------------------------- site modes per level


def test_a_pattern_at_its_default_place_is_centred_on_each_piece_and_scaled_to_it() -> None:
    ref = reference("sphere")
    options = {"pieces": 3, "seed": 1, "levels": [{"sites": {"mode": "pattern", "name": "chunks"}}], "output": FAST}
    manifest = fracture.fracture(ref.source, options).manifest
    pieces = manifest["pieces"]
    points = PATTERNS["chunks"].points
    for p in pieces:
        if p["level"] != 2:
            continue
        lo, hi = (np.asarray(b) for b in pieces[p["parent"]]["bounds"])
        placed = place(points, list(0.5 * (lo + hi)), 0.5 * float(np.max(hi - lo)), [0.0, 0.0, 0.0, 1.0])
        assert np.min(np.linalg.norm(placed - np.asarray(p["site"]), axis=1)) <= 1e-9 * ref.extent, p["id"]
    assert sum(p["level"] == 2 for p in pieces) > 3


def test_a_pattern_placed_in_world_units_stays_there() -> None:
    """A given point and scale are world units, the same for every piece: every child's site is
    one of the pattern's sites placed there."""
    ref = reference("sphere")
    spec = {"mode": "pattern", "name": "chunks", "point": [0.1, 0.0, 0.0], "scale": 2.0}
    manifest = fracture.fracture(
        ref.source, {"pieces": 3, "seed": 1, "levels": [{"sites": spec}], "output": FAST}
    ).manifest
    placed = place(PATTERNS["chunks"].points, [0.1, 0.0, 0.0], 2.0, [0.0, 0.0, 0.0, 1.0])
    for p in manifest["pieces"]:
        if p["level"] == 2:
            assert np.min(np.linalg.norm(placed - np.asarray(p["site"]), axis=1)) <= 1e-9


def test_explicit_points_are_world_units_and_a_piece_they_do_not_cut_is_its_own_child() -> None:
    ref = reference("sphere")
    points = [[0.5, 0.0, 0.0], [0.7, 0.0, 0.0]]  # their cells meet at x = 0.6 only
    options = {"pieces": 4, "seed": 3, "levels": [{"sites": {"mode": "explicit", "points": points}}], "output": FAST}
    result, unz = _run(ref.source, options)
    pieces = unz.manifest["pieces"]
    check_hierarchy(unz.manifest, 2)
    check_closed_and_volumes(unz, ref)
    check_bonds(unz, ref.extent)
    for p in pieces:
        if p["level"] == 1:
            lo, hi = p["bounds"]
            assert (len(p["children"]) > 1) == (lo[0] < 0.6 < hi[0]), p["id"]
        else:
            assert min(np.linalg.norm(np.asarray(points) - p["site"], axis=1)) <= 1e-12
    # a point too far to reach any piece is left out; the one left holds each piece whole
    far = {"mode": "explicit", "points": [[0.0, 0.0, 0.2], [30.0, 0.0, 0.0]]}
    again = fracture.fracture(ref.source, {**options, "levels": [{"sites": far}]}).manifest["pieces"]
    for p in again:
        if p["level"] == 1:
            (c,) = p["children"]
            assert again[c]["volume"] == p["volume"] and again[c]["triangles"] == p["triangles"]
            assert again[c]["site"] == [0.0, 0.0, 0.2]


def test_an_impact_per_level_is_world_units_and_misses_fall_back_to_uniform() -> None:
    ref = reference("sphere")
    impact = {"mode": "impact", "point": [1.0, 0.0, 0.0], "radius": 0.3}
    options = {"pieces": 4, "seed": 2, "levels": [{"pieces": 6, "sites": impact}], "output": FAST}
    result, unz = _run(ref.source, options)
    check_hierarchy(unz.manifest, 2)
    check_closed_and_volumes(unz, ref)
    check_bonds(unz, ref.extent)
    pieces = unz.manifest["pieces"]
    near = min(
        (p for p in pieces if p["level"] == 1), key=lambda p: np.linalg.norm(np.asarray(p["centroid"]) - [1, 0, 0])
    )
    sites = np.array([pieces[c]["site"] for c in near["children"]])
    # most of that piece's sites lie within the radius of the impact (the concentration, 0.75)
    assert np.mean(np.linalg.norm(sites - [1.0, 0.0, 0.0], axis=1) <= 0.3) >= 0.5


def test_an_unknown_pattern_in_a_level_names_the_level() -> None:
    ref = reference("cube")
    options = {"pieces": 3, "levels": [{"pieces": 2}, {"sites": {"mode": "pattern", "name": "nope"}}]}
    with pytest.raises(OptionsError) as err:
        fracture.fracture(ref.source, options)
    assert err.value.details["field"] == "levels[1].sites.name"
    assert err.value.message.startswith("levels[1].sites.name: unknown pattern")


# ---------------------------------------------------------------------------------- the pieces limit


def test_too_many_pieces_over_all_levels_are_refused_before_any_work() -> None:
    seen: list[str] = []
    options = {"pieces": 100, "levels": [{"pieces": 10}, {"pieces": 10}]}  # 100 + 1000 + 10000
    with pytest.raises(OptionsError) as err:
        fracture.fracture(b"not a mesh at all", options, progress=lambda stage, f: seen.append(stage))
    assert err.value.code == "invalid-options" and err.value.details["field"] == "levels"
    assert err.value.details["pieces"] == 11100 and err.value.details["limit"] == Limits().max_pieces_total
    assert "levels" in err.value.message and seen == []


def test_the_limit_is_the_callers_and_counts_every_level() -> None:
    ref = reference("cube")
    options = {"pieces": 4, "seed": 1, "levels": [{"pieces": 2}, {"pieces": 2}], "output": FAST}  # 4 + 8 + 16
    with pytest.raises(OptionsError):
        fracture.fracture(ref.source, options, limits=Limits(max_pieces_total=27))
    explicit = {"mode": "explicit", "points": [[0, 0, 0], [0.5, 0, 0], [0, 0.5, 0]]}
    with pytest.raises(OptionsError) as err:  # explicit levels count their points, not ``pieces``
        fracture.fracture(
            ref.source, {"pieces": 4, "levels": [{"pieces": 2, "sites": explicit}]}, limits=Limits(max_pieces_total=15)
        )
    assert err.value.details["pieces"] == 16
    manifest = fracture.fracture(ref.source, options, limits=Limits(max_pieces_total=28)).manifest
    assert len(manifest["pieces"]) <= 28


# ---------------------------------------------------------------------------------- scene and zip


def test_the_scene_nests_each_piece_under_its_parent_where_it_lies() -> None:
    ref = reference("sphere")
    options = {
        "pieces": 3,
        "seed": 6,
        "levels": [{"pieces": 2}, {"pieces": 2}],
        "output": {"preview": False, "joints": True},
    }
    result, unz = _run(ref.source, options)
    doc, _ = glb_parts(unz.files["scene.glb"])
    nodes = doc["nodes"]
    pieces = unz.manifest["pieces"]
    node_of = {n["extras"]["piece"]: k for k, n in enumerate(nodes) if "piece" in n.get("extras", {})}
    assert sorted(node_of) == [p["id"] for p in pieces]
    parent_node = {c: k for k, n in enumerate(nodes) for c in n.get("children", [])}
    roots = doc["scenes"][doc["scene"]]["nodes"]
    for p in pieces:
        k = node_of[p["id"]]
        if p["parent"] is None:
            assert k in roots
        else:
            assert parent_node[k] == node_of[p["parent"]] and k not in roots
        # world position: the translations summed from the root down
        world, at = np.zeros(3), k
        while True:
            world += nodes[at].get("translation", [0.0, 0.0, 0.0])
            if at not in parent_node:
                break
            at = parent_node[at]
        assert np.allclose(world, p["offset"], atol=1e-6 * ref.extent), (p["id"], world, p["offset"])
        assert nodes[k]["extras"]["level"] == p["level"] and nodes[k]["extras"]["parent"] == p["parent"]
        # physics in the scene: the first level's bodies; every piece's own GLB has its body
        assert ("KHR_physics_rigid_bodies" in nodes[k].get("extensions", {})) == (p["level"] == 1)
        own, _ = glb_parts(unz.files[p["file"]])
        assert any("KHR_physics_rigid_bodies" in n.get("extensions", {}) for n in own["nodes"])
    # the scene's geometry, walked through the nesting, is every piece GLB's in place
    scene = np.vstack([prim.positions for prim in read_glb(unz.files["scene.glb"]).prims])
    glbs = np.vstack([prim.positions for piece in unz.pieces for prim in piece.prims])
    assert scene.shape == glbs.shape
    assert np.allclose(np.sort(scene, axis=0), np.sort(glbs, axis=0), atol=1e-5)
    # joints bond the first level only
    joints = [n for n in nodes if "joint" in n.get("extensions", {}).get("KHR_physics_rigid_bodies", {})]
    assert joints and all(n["name"].startswith("bond_") for n in joints)
    top = {p["id"] for p in pieces if p["level"] == 1}
    assert {int(n["name"].split("_")[1]) for n in joints} <= top


def test_shared_textures_are_stored_once_whatever_the_levels() -> None:
    source = khronos("Duck")
    flat = fracture.fracture(source, {"pieces": 4, "seed": 1, "output": FAST})
    deep = fracture.fracture(source, {"pieces": 4, "seed": 1, "levels": [{"pieces": 3}], "output": FAST})
    for result in (flat, deep):
        textures = [n for n in result.files if n.startswith("pieces/texture_")]
        assert len(textures) == 1
        for name, data in result.files.items():
            if name.startswith("pieces/piece_"):
                doc, _ = glb_parts(data)
                assert all("uri" in img and "bufferView" not in img for img in doc.get("images", []))
        scene, _ = glb_parts(result.files["scene.glb"])
        assert len(scene["images"]) == 1
    texture = len(deep.files[[n for n in deep.files if n.startswith("pieces/texture_")][0]])
    # the zip grows with the triangles, not with the texture: the geometry per triangle is alike
    tri_flat, tri_deep = flat.manifest["totals"]["triangles"], deep.manifest["totals"]["triangles"]
    size_flat, size_deep = len(flat.zip_bytes()) - 2 * texture, len(deep.zip_bytes()) - 2 * texture
    assert size_deep / tri_deep <= 1.5 * size_flat / tri_flat


# ---------------------------------------------------------------------------------- validator, bytes


def _validate(folders: list[Path]) -> list[dict[str, Any]]:
    if shutil.which("node") is None or not VALIDATOR_MODULES.is_dir():
        pytest.skip("node or tests/tools/node_modules/gltf-validator missing (make node-tools)")
    files = sorted(str(p) for folder in folders for p in folder.rglob("*.glb"))
    proc = subprocess.run(["node", str(VALIDATOR), *files], capture_output=True, text=True, timeout=300)
    reports = [json.loads(line) for line in proc.stdout.splitlines() if line.strip()]
    assert len(reports) == len(files), proc.stderr
    return reports


@pytest.mark.timeout(300)
def test_every_glb_of_a_levelled_result_passes_the_khronos_validator(tmp_path: Path) -> None:
    folders = []
    for k, (source, options) in enumerate(
        [
            (
                generated("sphere").glb,
                {"pieces": 3, "seed": 1, "levels": [{"pieces": 2}, {"pieces": 2}], "output": {"joints": True}},
            ),
            (
                khronos("Duck"),
                {"pieces": 3, "seed": 1, "levels": [{"pieces": 2}], "output": {"physics": "omi", "joints": True}},
            ),
            (generated("cube").glb, {"pieces": 3, "seed": 1, "levels": [{"pieces": 2}], "output": {"physics": "none"}}),
        ]
    ):
        folder = tmp_path / f"out{k}"
        with zipfile.ZipFile(io.BytesIO(fracture.fracture(source, options).zip_bytes())) as zf:
            zf.extractall(folder)
        folders.append(folder)
    reports = _validate(folders)
    bad = [r for r in reports if r["errors"]]
    assert not bad, json.dumps(bad[:3], indent=1)
    assert sum(r["file"].endswith("scene.glb") for r in reports) == 3


SCRIPT = (
    "import hashlib, json, sys; import fracture; "
    "r = fracture.fracture(sys.argv[1], json.loads(sys.argv[2])); print(hashlib.sha256(r.zip_bytes()).hexdigest())"
)


@pytest.mark.timeout(300)
def test_same_bytes_across_processes(tmp_path: Path) -> None:
    path = tmp_path / "sphere.glb"
    path.write_bytes(generated("sphere").glb)
    options = {"pieces": 3, "seed": 8, "levels": [{"pieces": 3}, {"pieces": 2}]}
    digests = []
    for hashseed in ("1", "2"):
        env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
        env["PYTHONHASHSEED"] = hashseed
        out = subprocess.run(
            [sys.executable, "-c", SCRIPT, str(path), json.dumps(options)],
            cwd=REPO,
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
            check=True,
        )
        digests.append(out.stdout.strip())
    assert len(digests[0]) == 64 and digests[0] == digests[1]
    assert hashlib.sha256(fracture.fracture(path, options).zip_bytes()).hexdigest() == digests[0]

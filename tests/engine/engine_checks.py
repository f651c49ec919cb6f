"""The invariants every fracture result is held to, as reusable assertion helpers."""

from __future__ import annotations

import numpy as np
from engine_util import (
    Reference,
    Unzipped,
    barycentric,
    closest_triangles,
    edge_stats,
    interior_pool,
    volume,
    weld,
    winding_number,
)

import fracture

INTERIOR = "interior"


def check_union_volume(result: fracture.FractureResult) -> None:
    """The pieces do not overlap: the sum of their volumes equals the volume of their union, both as
    the geometry kernel (manifold3d) computes them, to 1e-9. (The engine's float64 pieces: the
    float32 GLBs round each piece about its own centroid, so neighbours' shared faces part by ~1e-8.
    The kernel's volumes: it collapses slivers as it reads a mesh, which moved SheenChair's largest
    piece by 2e-6 of its volume.)"""
    import manifold3d as m3d

    assert result.fracture is not None
    solids, total = [], 0.0
    for piece in result.fracture.pieces:
        # seam copies welded by exact position (the pieces' topology, as an importer sees it)
        _, first, inverse = np.unique(piece.positions, axis=0, return_index=True, return_inverse=True)
        positions, faces = piece.positions[first], inverse.reshape(-1)[piece.faces]
        solid = m3d.Manifold(m3d.Mesh64(vert_properties=positions, tri_verts=faces.astype(np.uint64)))
        assert solid.status() == m3d.Error.NoError, (piece.cell, solid.status())
        assert abs(solid.volume() - volume(positions, faces)) <= 1e-5 * abs(solid.volume()), piece.cell
        total += solid.volume()
        solids.append(solid)
    union = m3d.Manifold.batch_boolean(solids, m3d.OpType.Add).volume()
    assert abs(total - union) <= 1e-9 * abs(total), (total, union, (total - union) / total)


def check_closed_pieces(unz: Unzipped) -> None:
    """Every piece GLB, welded by position, is closed, manifold, consistently wound, positive."""
    assert unz.manifest["totals"]["pieces"] == len(unz.pieces) == len(unz.manifest["pieces"]) > 0
    for info, piece in zip(unz.manifest["pieces"], unz.pieces, strict=True):
        pos, faces = piece.soup()
        assert len(faces) == info["triangles"], info["id"]
        stats = edge_stats(weld(pos, faces))
        assert stats.closed_manifold, (info["id"], stats)
        v = volume(pos, faces)
        assert v > 0, (info["id"], v)
        assert info["volume"] > 0
        assert abs(v - info["volume"]) <= 1e-5 * info["volume"] + 1e-7 * abs(np.ptp(pos, axis=0).max()) ** 3, (
            info["id"],
            v,
            info["volume"],
        )
        lo, hi = np.asarray(info["bounds"])
        tol = 1e-6 * max(1.0, float(np.abs(pos).max()))
        assert np.all(pos.min(axis=0) >= lo - tol) and np.all(pos.max(axis=0) <= hi + tol), info["id"]


def check_volume_sum(unz: Unzipped, ref: Reference) -> None:
    """Piece volumes sum to the input's: manifest to 1e-6, recomputed from float32 GLBs to 1e-5."""
    v_in = ref.volume
    m = unz.manifest
    assert abs(m["input"]["volume"] - v_in) <= 1e-6 * abs(v_in)
    assert abs(m["totals"]["volume"] - v_in) <= 1e-6 * abs(v_in), (m["totals"]["volume"], v_in)
    assert abs(sum(p["volume"] for p in m["pieces"]) - v_in) <= 1e-6 * abs(v_in)
    glb_total = sum(volume(*p.soup()) for p in unz.pieces)
    assert abs(glb_total - v_in) <= 1e-5 * abs(v_in), (glb_total, v_in)


def check_no_overlap(unz: Unzipped, ref: Reference, rng: np.random.Generator, count: int = 200) -> None:
    """Random points inside the input lie in exactly one piece (generalized winding numbers)."""
    pool = interior_pool(ref.name)
    pts = pool[rng.choice(len(pool), size=count, replace=False)]
    assert len(pts) == count
    inside = np.zeros(len(pts), dtype=np.int64)
    for piece in unz.pieces:
        pos, faces = piece.soup()
        # outside its bounding box a closed piece's winding number is exactly 0
        near = np.flatnonzero(np.all((pts >= pos.min(axis=0)) & (pts <= pos.max(axis=0)), axis=1))
        inside[near] += winding_number(pos, faces, pts[near]) > 0.5
    bad = np.flatnonzero(inside != 1)
    assert len(bad) == 0, f"{len(bad)} of {count} points lie in {inside[bad][:10].tolist()} pieces"


def check_within_cells(unz: Unzipped, extent: float, gap: float = 0.0) -> None:
    """Each piece lies in its site's Voronoi cell (shrunk by gap / 2) w.r.t. every other site."""
    infos = unz.manifest["pieces"]
    sites = {p["cell"]: np.asarray(p["site"]) for p in infos}
    tol = 1e-6 * extent
    for info, piece in zip(infos, unz.pieces, strict=True):
        pos, _ = piece.soup()
        s = sites[info["cell"]]
        for cell, o in sites.items():
            if cell == info["cell"]:
                continue
            n = (o - s) / np.linalg.norm(o - s)
            c = float(n @ (s + o) / 2)
            worst = float((pos @ n).max() - (c - gap / 2))
            assert worst <= tol, (info["id"], cell, worst)


def check_neighbours(unz: Unzipped) -> None:
    """Neighbours are symmetric, with equal, positive contact areas that add up to the interior area."""
    infos = unz.manifest["pieces"]
    ids = {p["id"] for p in infos}
    table = {p["id"]: {n["id"]: n["area"] for n in p["neighbours"]} for p in infos}
    for p in infos:
        for j, area in table[p["id"]].items():
            assert j in ids and j != p["id"]
            assert area > 0, (p["id"], j, area)
            assert table[j].get(p["id"]) == area, (p["id"], j, area, table[j].get(p["id"]))


def check_contact_area_sum(unz: Unzipped) -> None:
    """With gap 0 every cut face touches a neighbour: contact areas add up to the interior area."""
    for p in unz.manifest["pieces"]:
        total = sum(n["area"] for n in p["neighbours"])
        assert abs(total - p["interior_area"]) <= 1e-6 * max(p["interior_area"], 1e-300), (
            p["id"],
            total,
            p["interior_area"],
        )


def check_interior_normals(unz: Unzipped) -> None:
    """Interior faces have flat normals equal to their geometric face normals."""
    seen = 0
    for info, piece in zip(unz.manifest["pieces"], unz.pieces, strict=True):
        for prim in piece.prims:
            if prim.material != INTERIOR:
                continue
            tri = prim.positions[prim.faces]
            geo = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            length = np.linalg.norm(geo, axis=1)
            size = float(np.ptp(prim.positions, axis=0).max())
            longest = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1)
            # positions went through float32: skip slivers whose geometric normal that noise can tilt
            ok = 1e-6 * size * longest < 1e-4 * length
            geo = geo[ok] / length[ok, None]
            assert prim.normals is not None
            corner = prim.normals[prim.faces[ok]]  # (k, 3, 3)
            assert np.allclose(np.linalg.norm(corner, axis=2), 1.0, atol=1e-5)
            dots = np.einsum("kcj,kj->kc", corner, geo)
            assert dots.min() > 1 - 1e-3, (info["id"], float(dots.min()))
            # flat: all three corners carry the same normal
            assert np.abs(corner - corner[:, :1]).max() < 1e-6
            seen += int(ok.sum())
    assert seen > 0, "no interior faces at all"


def check_exterior_uvs(unz: Unzipped, ref: Reference, rng: np.random.Generator, sample: int = 300) -> int:
    """Exterior UVs equal the input's, interpolated at the same surface point. Returns the count checked."""
    assert ref.uvs is not None
    tris, uvs = [], []
    for piece in unz.pieces:
        for prim in piece.prims:
            if prim.material == INTERIOR:
                continue
            assert prim.uvs is not None, "exterior primitive lost its TEXCOORD_0"
            tris.append(prim.positions[prim.faces])
            uvs.append(prim.uvs[prim.faces])
    tri = np.concatenate(tris)
    uv = np.concatenate(uvs)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    keep = np.flatnonzero(area > 1e-10 * ref.extent**2)
    pick = rng.choice(keep, size=min(sample, len(keep)), replace=False)
    tri, uv = tri[pick], uv[pick]
    centroid = tri.mean(axis=1)
    which, dist = closest_triangles(ref.positions, ref.faces, centroid)
    assert dist.max() <= 1e-5 * ref.extent, float(dist.max())
    rt = ref.positions[ref.faces[which]]  # (k, 3, 3)
    # skip centroids that sit (numerically) on an input edge: the nearest triangle is then ambiguous
    inner = barycentric(rt, centroid).min(axis=1) > 1e-4
    checked = 0
    for c in range(3):
        w = barycentric(rt[inner], tri[inner, c])
        expect = np.einsum("kc,kcj->kj", w, ref.uvs[ref.faces[which[inner]]])
        err = np.abs(expect - uv[inner, c]).max(axis=1)
        assert err.max() <= 1e-4, (float(err.max()), int(np.argmax(err)))
        checked = int(inner.sum())
    assert checked > 0.5 * len(pick)
    return checked


def check_no_internal_faces(unz: Unzipped, per_piece: int = 48) -> None:
    """No piece holds a wall inside itself.

    No two faces of a piece use the same three corners (a double wall welded
    shut), and a point just in front of a cut face lies outside its piece (an
    internal wall, however triangulated, has the piece on both sides).
    """
    for info, piece in zip(unz.manifest["pieces"], unz.pieces, strict=True):
        pos, faces = piece.soup()
        key = np.sort(weld(pos, faces), axis=1)
        assert len(np.unique(key, axis=0)) == len(key), (info["id"], "coincident faces")
        ipos, ifaces = piece.soup(INTERIOR)
        if len(ifaces) == 0:
            continue
        tri = ipos[ifaces]
        geo = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        area = np.linalg.norm(geo, axis=1)
        pick = np.argsort(-area, kind="stable")[:per_piece]
        pick = pick[area[pick] > 0]
        size = float(np.ptp(pos, axis=0).max())
        # step out by a little of the centroid's distance to the face's edges, so that a
        # concave crease of a merged piece (two cells' parts meeting at an angle) is not crossed
        longest = np.linalg.norm(tri[pick] - np.roll(tri[pick], 1, axis=1), axis=2).max(axis=1)
        height = area[pick] / longest
        pick, height = pick[height > 1e-4 * size], height[height > 1e-4 * size]
        front = tri[pick].mean(axis=1) + geo[pick] / area[pick, None] * (0.01 * height / 3)[:, None]
        w = winding_number(pos, faces, front)
        assert np.all(w < 0.5), (info["id"], int((w >= 0.5).sum()), len(pick))


def check_pieces_disjoint(unz: Unzipped, rng: np.random.Generator, count: int = 2000) -> int:
    """Random points in the pieces' bounding box lie in at most one piece. Returns how many lie in one."""
    lo = np.min([p["bounds"][0] for p in unz.manifest["pieces"]], axis=0)
    hi = np.max([p["bounds"][1] for p in unz.manifest["pieces"]], axis=0)
    pts = rng.uniform(lo, hi, size=(count, 3))
    inside = np.zeros(count, dtype=np.int64)
    for piece in unz.pieces:
        pos, faces = piece.soup()
        near = np.flatnonzero(np.all((pts >= pos.min(axis=0)) & (pts <= pos.max(axis=0)), axis=1))
        inside[near] += winding_number(pos, faces, pts[near]) > 0.5
    assert inside.max() <= 1, f"{int((inside > 1).sum())} of {count} points lie in several pieces"
    return int((inside == 1).sum())

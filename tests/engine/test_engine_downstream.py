"""The stages after the cut, done for all pieces at once, against straightforward references:
GLB encoding of many primitives, every piece's parts, principal axes, collision hulls without
Qhull (the kernel's hull checked, folds recovered), dual-hull corners, corner and vertex classes,
bond centroids, the convexity pre-test."""

from __future__ import annotations

import sys
from functools import cache
from typing import Any

import numpy as np
import pytest
from engine_util import generated, khronos
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull, HalfspaceIntersection

import fracture
from fracture import collision, export, kernel, metadata, physics
from fracture.interior import interior_all, interior_corners
from fracture.io.glb import MeshPart, encode_part, encode_parts, encode_shape, encode_shapes
from fracture.model import INTERIOR, Piece
from fracture.options import CollisionOptions, FractureOptions

FAST = {"scene": False, "preview": False}


@cache
def pieces_of(name: str, pieces: int, noisy: bool = False) -> tuple[list[Piece], Any]:
    """The pieces of a generated mesh (and the surface they came from), interior stage done."""
    options: dict[str, Any] = {"pieces": pieces, "seed": 3, "output": FAST, "collision": {"mode": "none"}}
    if noisy:
        options["noise"] = {"amplitude": 0.05, "detail": 8}
    result = fracture.fracture(generated(name).glb, options)
    assert result.fracture is not None
    return result.fracture.pieces, result.fracture.surface


# ------------------------------------------------------------------------------ GLB encoding


def _f32(data: Any, width: int) -> np.ndarray:
    return np.frombuffer(bytes(data), dtype="<f4").reshape(-1, width)


@settings(max_examples=25, deadline=None)
@given(
    st.lists(st.integers(1, 40), min_size=1, max_size=6),
    st.booleans(),
    st.booleans(),
    st.integers(0, 2**32 - 1),
)
def test_encode_parts_is_each_part_encoded_alone(counts: list[int], uvs: bool, colors: bool, seed: int) -> None:
    rng = np.random.default_rng(seed)
    parts = []
    for k, n in enumerate(counts):
        faces = rng.integers(0, n, size=(rng.integers(1, 30), 3))
        faces[0] = np.arange(3) % n  # every part has faces
        parts.append(
            MeshPart(
                rng.normal(size=(n, 3)) * 10,
                faces,
                rng.normal(size=(n, 3)),
                k,
                rng.random((n, 2)) if uvs else None,
                rng.random((n, 4)) if colors else None,
            )
        )
    together = encode_parts(
        [p.material for p in parts],
        np.array(counts),
        np.array([len(p.faces) for p in parts]),
        np.vstack([p.positions for p in parts]),
        np.vstack([p.normals for p in parts]),
        np.vstack([p.uvs for p in parts if p.uvs is not None]) if uvs else None,
        np.vstack([p.colors for p in parts if p.colors is not None]) if colors else None,
        np.vstack([p.faces for p in parts]),
    )
    for part, data in zip(parts, together, strict=True):
        alone = encode_part(part)
        assert data == alone or _same_part(data, alone)
        # and what a GLB needs, from first principles
        pos32 = part.positions.astype("<f4")
        assert bytes(data.positions) == pos32.tobytes()
        assert data.lo == pos32.min(axis=0).astype(np.float64).tolist()
        assert data.hi == pos32.max(axis=0).astype(np.float64).tolist()
        assert bytes(data.indices) == part.faces.reshape(-1).astype("<u2").tobytes()
        assert (data.index_type, data.index_count, data.count) == (5123, 3 * len(part.faces), len(part.positions))


def _same_part(a: Any, b: Any) -> bool:
    fields = ("positions", "normals", "uvs", "colors", "indices")
    same_bytes = all((getattr(a, f) is None) == (getattr(b, f) is None) for f in fields) and all(
        bytes(getattr(a, f)) == bytes(getattr(b, f)) for f in fields if getattr(a, f) is not None
    )
    scalars = ("material", "count", "lo", "hi", "index_count", "index_type")
    return same_bytes and all(getattr(a, f) == getattr(b, f) for f in scalars)


def test_indices_go_to_32_bits_past_65536_vertices() -> None:
    rng = np.random.default_rng(1)
    small, big = 10, 70_000
    faces = np.vstack([rng.integers(0, small, (4, 3)), rng.integers(0, big, (5, 3))])
    faces[4] = [0, 1, big - 1]
    out = encode_parts(
        [0, 1],
        np.array([small, big]),
        np.array([4, 5]),
        rng.normal(size=(small + big, 3)),
        rng.normal(size=(small + big, 3)),
        None,
        None,
        faces,
    )
    assert [p.index_type for p in out] == [5123, 5125]
    assert np.array_equal(np.frombuffer(bytes(out[1].indices), "<u4").reshape(-1, 3), faces[4:])
    assert np.array_equal(np.frombuffer(bytes(out[0].indices), "<u2").reshape(-1, 3), faces[:4])
    shapes = encode_shapes(rng.normal(size=(small + big, 3)), faces, np.array([small, big]), np.array([4, 5]))
    assert [s.index_type for s in shapes] == [5123, 5125]
    alone = encode_shape(rng.normal(size=(small, 3)), faces[:4])
    assert alone.index_type == 5123 and bytes(alone.indices) == faces[:4].reshape(-1).astype("<u2").tobytes()


# ------------------------------------------------------------------------------ pieces' parts


def _reference_parts(piece: Piece, n_materials: int, has_uvs: bool, origin: np.ndarray) -> list[dict[str, Any]]:
    """The parts of one piece as the per-piece exporter built them: per exterior material its
    used vertices (np.unique of its faces), the cut faces' vertices np.unique(axis=0) of
    (position, normal)."""
    out = []
    for m in sorted(set(piece.face_material.tolist()) - {INTERIOR}):
        sel = piece.faces[piece.face_material == m]
        used, local = np.unique(sel, return_inverse=True)
        n = piece.normals[used]
        length = np.linalg.norm(n, axis=1, keepdims=True)
        unit = np.divide(n, length, out=np.zeros_like(n), where=length > 1e-12)
        unit[length[:, 0] <= 1e-12] = (0.0, 1.0, 0.0)
        out.append(
            {
                "material": m if m >= 0 else n_materials,
                "positions": piece.positions[used] - origin,
                "normals": unit,
                "uvs": piece.uvs[used] if has_uvs else None,
                "faces": local.reshape(-1, 3),
            }
        )
    inner = piece.face_material == INTERIOR
    if inner.any():
        assert piece.interior_normals is not None and piece.interior_uvs is not None
        normals = piece.interior_normals.reshape(-1, 3)
        pos = piece.positions[piece.faces[inner].reshape(-1)] - origin
        uniq, first, inverse = np.unique(np.hstack([pos, normals]), axis=0, return_index=True, return_inverse=True)
        out.append(
            {
                "material": n_materials + 1,
                "positions": uniq[:, :3],
                "normals": normals[first],
                "uvs": piece.interior_uvs.reshape(-1, 2)[first],
                "faces": inverse.reshape(-1, 3),
            }
        )
    return out


@pytest.mark.parametrize(("name", "count", "noisy"), [("sphere", 12, False), ("torus", 10, False), ("cube", 8, True)])
def test_piece_parts_are_the_per_piece_parts(name: str, count: int, noisy: bool) -> None:
    pieces, surface = pieces_of(name, count, noisy)
    origins = np.array([p.positions.mean(axis=0) for p in pieces])
    options = FractureOptions()
    every = export._piece_parts(pieces, origins, len(surface.materials), options, surface)
    assert len(every) == len(pieces)
    for piece, origin, parts in zip(pieces, origins, every, strict=True):
        want = _reference_parts(piece, len(surface.materials), surface.has_uvs, origin)
        assert [p.material for p in parts] == [w["material"] for w in want]
        for got, ref in zip(parts, want, strict=True):
            faces = np.frombuffer(bytes(got.indices), "<u2" if got.index_type == 5123 else "<u4").reshape(-1, 3)
            assert got.count == len(ref["positions"])
            pos, nrm = _f32(got.positions, 3), _f32(got.normals, 3)
            # the same triangles with the same attributes at every corner (exterior: the same order too)
            assert np.array_equal(pos[faces], ref["positions"][ref["faces"]].astype("<f4"))
            assert np.array_equal(nrm[faces], ref["normals"][ref["faces"]].astype("<f4"))
            if ref["uvs"] is not None:
                assert got.uvs is not None
                assert np.array_equal(_f32(got.uvs, 2)[faces], ref["uvs"][ref["faces"]].astype("<f4"))
            if ref["material"] != len(surface.materials) + 1:
                assert np.array_equal(faces, ref["faces"])
            else:
                assert len(np.unique(faces)) == got.count  # every vertex used, none twice at one corner key


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 60), st.integers(1, 8), st.integers(0, 2**32 - 1))
def test_corner_classes_are_those_of_their_rows(n: int, kinds: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    spot = rng.integers(0, max(1, n // 3), n)
    palette = rng.normal(size=(kinds, 3))
    palette[0] = (0.0, -0.0, 1.0)
    normal = palette[rng.integers(0, kinds, n)]
    zero = rng.random(n) < 0.3
    normal[zero, 1] = np.where(rng.random(zero.sum()) < 0.5, 0.0, -0.0)  # -0.0 and 0.0 are one value
    first, cls = export._corner_classes(spot, normal)
    _, ref_first, ref_cls = np.unique(
        np.column_stack([spot.astype(np.float64), normal + 0.0]), axis=0, return_index=True, return_inverse=True
    )
    ref_cls = ref_cls.reshape(-1)
    # the same partition, each class's first corner its least
    assert len(np.unique(cls)) == len(ref_first)
    pairs = np.unique(np.column_stack([cls, ref_cls]), axis=0)
    assert len(pairs) == len(ref_first)
    assert sorted(first[np.unique(cls)].tolist()) == sorted(ref_first.tolist())


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 200), st.integers(1, 5), st.integers(0, 2**32 - 1))
def test_weld_by_piece_joins_bit_equal_positions_of_one_piece(n: int, n_pieces: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    palette = rng.normal(size=(max(1, n // 4), 3))
    positions = palette[rng.integers(0, len(palette), n)]
    positions[rng.random(n) < 0.2, 0] = -0.0
    positions[rng.random(n) < 0.2, 0] = 0.0
    owner = np.sort(rng.integers(0, n_pieces, n))
    weld = collision.weld_by_piece(positions, owner)
    for i in range(n):
        same = np.flatnonzero((owner == owner[i]) & np.all(positions == positions[i], axis=1))
        assert weld[i] == same.min()


# ------------------------------------------------------------------------------ principal axes


def _principal_one(inertia: np.ndarray) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The per-tensor algorithm (eigh, canonical signs, right-handed, Shepperd's quaternion)."""
    tensor = 0.5 * (inertia + inertia.T)
    moments, axes = np.linalg.eigh(tensor)
    for k in range(3):
        if axes[int(np.argmax(np.abs(axes[:, k]))), k] < 0:
            axes[:, k] = -axes[:, k]
    if np.linalg.det(axes) < 0:
        axes[:, 2] = -axes[:, 2]
    top = float(max(moments.max(), 0.0))
    moments = np.maximum(moments, top * physics.MIN_MOMENT_RATIO if top > 0 else np.finfo(np.float64).tiny)
    m = axes
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = np.array([(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array([0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s])
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array([(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array([(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s])
    q /= np.linalg.norm(q)
    if q[3] < 0:
        q = -q
    return tuple(float(x) for x in moments), tuple(float(x) for x in q)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(1, 40), st.integers(0, 2**32 - 1))
def test_principal_many_is_principal_tensor_by_tensor(count: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    tensors = []
    for k in range(count):
        a = rng.normal(size=(3, 3))
        kind = k % 4
        if kind == 0:
            t = a @ a.T  # positive definite
        elif kind == 1:
            t = np.diag(rng.random(3))  # axis-aligned: w from the trace case or a diagonal one
        elif kind == 2:
            r, _ = np.linalg.qr(a)
            t = r @ np.diag([1.0, 1.0, 2.0]) @ r.T  # repeated moments
        else:
            t = -np.diag(rng.random(3))  # (not physical) every moment raised to the floor
        tensors.append(t * 10.0 ** rng.integers(-6, 6))
    stack = np.array(tensors)
    got = physics.principal_many(stack)
    for t, p in zip(tensors, got, strict=True):
        moments, q = _principal_one(t.copy())
        assert p.moments == moments and p.orientation == q
        assert p == physics.principal(t)
        r = physics.rotation(p.orientation)
        assert np.allclose(r @ r.T, np.eye(3), atol=1e-12) and np.linalg.det(r) > 0 and p.orientation[3] >= 0


# ------------------------------------------------------------------------------ collision hulls


def _kernel_hull_fails(points: np.ndarray) -> bool:
    pos, faces = kernel.positions_and_faces(kernel.hull(points))
    extent = float(np.ptp(points, axis=0).max())
    return len(faces) < 4 or collision._holds(points, pos, faces, extent, None) is not None


def test_convex_hull_survives_the_kernels_folds(monkeypatch: pytest.MonkeyPatch) -> None:
    """Noisy pieces (nearly flat bumpy sheets) make the kernel's hull fold or miss points: each is
    hulled again, pushed, and the result is the exact hull (Qhull's volume), holding every point;
    Qhull itself is never needed."""
    sets = [p.positions for p in pieces_of("sphere", 16, noisy=True)[0]]
    sets += [p.positions for p in pieces_of("torus", 16)[0]]
    folded = sum(_kernel_hull_fails(points) for points in sets)
    assert folded >= 3  # the case this handles does occur here

    def no_qhull(points: np.ndarray) -> collision.Hull:
        raise AssertionError("Qhull was needed")

    monkeypatch.setattr(collision, "_qhull", no_qhull)
    for points in sets:
        hull = collision.convex_hull(points, strict=True)
        extent = float(np.ptp(points, axis=0).max())
        assert collision._outside(points, hull.positions, hull.faces).max() <= collision._FOLD * extent
        assert collision._convex_surface(hull.positions, hull.faces)
        # (points within the fold tolerance, 1e-7 of the extent, may lie outside: ~1e-6 of the volume)
        assert abs(hull.volume / ConvexHull(points).volume - 1.0) <= 1e-6
        # its corners are points of the set
        assert all(np.any(np.all(points == c, axis=1)) for c in hull.positions)


def test_collision_imports_no_scipy(monkeypatch: pytest.MonkeyPatch) -> None:
    sets = [pieces_of("torus", 20)[0], pieces_of("tree", 24)[0], pieces_of("sphere", 16, noisy=True)[0]]
    monkeypatch.setitem(sys.modules, "scipy.spatial", None)  # importing it raises
    for pieces in sets:
        for max_vertices in (8, 64):
            colliders, _ = collision.collision_shapes(pieces, CollisionOptions(max_vertices=max_vertices))
            assert len(colliders) == len(pieces)
            assert all(len(c.hulls[0].positions) <= max_vertices for c in colliders)


def test_collision_imports_no_scipy_on_khronos(monkeypatch: pytest.MonkeyPatch) -> None:
    result = fracture.fracture(
        khronos("Duck").read_bytes(), {"pieces": 24, "output": FAST, "collision": {"mode": "none"}}
    )
    assert result.fracture is not None
    monkeypatch.setitem(sys.modules, "scipy.spatial", None)
    colliders, _ = collision.collision_shapes(result.fracture.pieces, CollisionOptions())
    assert len(colliders) == len(result.fracture.pieces)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(8, 200), st.integers(4, 30), st.integers(0, 2**32 - 1))
def test_dual_hull_corners_are_the_half_space_intersection(n: int, k: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    points = rng.normal(size=(n, 3)) * rng.uniform(0.1, 10.0, 3) + rng.normal(size=3) * 5
    directions = np.vstack([collision._TETRAHEDRON, rng.normal(size=(k, 3))])
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    centre = points.mean(axis=0)
    extent = float(np.ptp(points, axis=0).max())
    hull = collision._intersect(points, directions, centre, extent)
    assert hull is not None
    support = (points @ directions.T).max(axis=0)
    reference = HalfspaceIntersection(np.hstack([directions, -support[:, None]]), centre).intersections
    # every corner is one of Qhull's, and every one of Qhull's is near a corner
    for a, b in ((hull.positions, reference), (reference, hull.positions)):
        gap = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2).min(axis=1)
        assert gap.max() <= 1e-7 * extent
    assert abs(hull.volume / ConvexHull(reference).volume - 1.0) <= 1e-9
    assert (hull.positions @ directions.T - support).max() <= 1e-9 * extent
    assert collision._outside(points, hull.positions, hull.faces).max() <= 1e-9 * extent


@pytest.mark.parametrize(("name", "count", "noisy"), [("cube", 20, False), ("sphere", 16, False), ("sphere", 12, True)])
def test_the_convexity_pretest_never_rejects_a_convex_piece(name: str, count: int, noisy: bool) -> None:
    pieces, _ = pieces_of(name, count, noisy)
    shapes = collision.piece_shapes(pieces)
    n_verts = np.array([len(p.positions) for p in pieces])
    starts = np.cumsum(n_verts) - n_verts
    every = np.concatenate([p.faces + off for p, off in zip(pieces, starts, strict=True)])
    positions = np.concatenate([p.positions for p in pieces])
    n_faces = np.array([len(p.faces) for p in pieces])
    face_piece = np.repeat(np.arange(len(pieces)), n_faces)
    owner = np.repeat(np.arange(len(pieces)), n_verts)
    tri = positions[every]
    doubled = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(doubled, axis=1)
    unit = doubled / np.maximum(length, 1e-300)[:, None]
    columns = (positions[:, 0].copy(), positions[:, 1].copy(), positions[:, 2].copy())
    cut = np.concatenate([p.face_material == INTERIOR for p in pieces])
    maybe = collision._maybe_convex(columns, every, unit, cut, n_verts, np.cumsum(n_faces) - n_faces, face_piece)
    weld = collision.weld_by_piece(positions, owner)
    by_edges = collision._convex(columns, every, weld, unit, starts, n_verts, n_faces, face_piece)
    assert np.all(maybe[by_edges])  # a necessary condition
    assert [s.welded is not None for s in shapes] == (by_edges & maybe).tolist()
    if noisy:
        assert not maybe.all()  # noisy cracks show concave at once
    if name == "cube":
        assert by_edges.all()  # pieces of a convex mesh are convex (the float32 sphere's quads are not flat)


# ------------------------------------------------------------------------------ bonds


def test_bond_centroids_are_the_brute_force_ones() -> None:
    """Each bond's centroid moved onto its contact where it falls off (a ring cut in two):
    the same floats as measuring every contact face."""
    for name, count in (("torus", 2), ("torus", 24), ("tree", 20), ("cube", 12)):
        pieces, _ = pieces_of(name, count)
        extent = 3.0
        c = metadata._contacts(pieces)
        got = metadata.bonds(pieces, extent)
        pair_area = np.bincount(c.face_pair, weights=c.face_area, minlength=len(c.area))
        centroid = metadata._sums(c.face_pair, c.face_area[:, None] * c.face_centre, len(c.area))
        centroid /= np.maximum(pair_area, 1e-300)[:, None]
        near = metadata._closest_on_triangles(centroid[c.face_pair], c.face_triangles)
        dist = np.linalg.norm(near - centroid[c.face_pair], axis=1)
        order = np.lexsort((dist, c.face_pair))
        first = order[np.concatenate([[True], c.face_pair[order][1:] != c.face_pair[order][:-1]])]
        off = dist[first] > metadata.TOL.on_plane * extent
        centroid[c.face_pair[first[off]]] = near[first[off]]
        assert len(got) == len(c.index)
        for (key, k), bond in zip(c.index.items(), got.values(), strict=True):
            assert got[key] is bond and bond.centroid == tuple(centroid[k].tolist())
        if (name, count) == ("torus", 2):
            assert off.any()  # two halves of a ring touch in two places: their centroid falls between


# ------------------------------------------------------------------------------ interior


@pytest.mark.parametrize(("name", "count", "noisy"), [("sphere", 12, False), ("torus", 9, True), ("cube", 8, True)])
def test_interior_of_all_pieces_is_each_pieces(name: str, count: int, noisy: bool) -> None:
    pieces, _ = pieces_of(name, count, noisy)
    together = interior_all(pieces, 2.5, noisy)
    assert len(together) == len(pieces)
    for piece, (normals, uvs) in zip(pieces, together, strict=True):
        one_normals, one_uvs = interior_corners(piece, 2.5, noisy)
        assert normals.shape == one_normals.shape and uvs.shape == one_uvs.shape
        assert np.array_equal(normals, one_normals) and np.array_equal(uvs, one_uvs)
    assert interior_all([], 1.0) == []


@pytest.mark.parametrize(("n", "k"), [(5, 7), (40_000, 3), (30_000, 34), (3, 40_000), (12, 9000)])
def test_sliced_products_are_the_products(n: int, k: int) -> None:
    """The products collision takes in one-thread slices give the very floats of the whole ones."""
    rng = np.random.default_rng(n + k)
    a, b = rng.normal(size=(n, 3)), rng.normal(size=(k, 3))
    assert np.array_equal(collision._times(a, b), a @ b.T)
    stack = rng.normal(size=(3, n, 3))
    direction = rng.normal(size=(3, 3))
    assert np.array_equal(collision._along(stack, direction), np.matmul(stack, direction[:, :, None])[..., 0])

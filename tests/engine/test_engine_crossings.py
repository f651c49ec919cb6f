"""Self-crossing solids: the check finds every crossing pair (against a brute force over all pairs),
and what goes into the cut never crosses itself, so the pieces never overlap: each generated
case is fractured into pieces whose volumes add up to their union's, or refused with the counts."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
import trimesh
from engine_checks import check_closed_pieces, check_pieces_disjoint, check_union_volume
from engine_util import run
from hypothesis import given, settings
from hypothesis import strategies as st

from fracture.crossings import crossing_pairs
from fracture.errors import SelfIntersectingError

# -- an independent brute force: every pair of triangles whose boxes meet -------------------------


def _sign(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> int:
    """Exact sign of det[a - d, b - d, c - d] (rationals)."""
    (ax, ay, az), (bx, by, bz), (cx, cy, cz), (dx, dy, dz) = ([Fraction(float(x)) for x in p] for p in (a, b, c, d))
    m = [[ax - dx, ay - dy, az - dz], [bx - dx, by - dy, bz - dz], [cx - dx, cy - dy, cz - dz]]
    det = (
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    )
    return (det > 0) - (det < 0)


def _orients(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Signs of det[a - d, b - d, c - d] for rows (k, 3): floats, exact where they are close to 0."""
    det = np.einsum("ij,ij->i", a - d, np.cross(b - d, c - d))
    scale = np.abs(a - d).sum(axis=1) * np.abs(b - d).sum(axis=1) * np.abs(c - d).sum(axis=1)
    out = np.sign(det).astype(int)
    for k in np.flatnonzero(np.abs(det) <= 1e-12 * scale):
        out[k] = _sign(a[k], b[k], c[k], d[k])
    return out


def brute_force_pairs(positions: np.ndarray, faces: np.ndarray) -> set[tuple[int, int]]:
    """Pairs of triangles sharing no vertex of which an edge of one passes through the other."""
    tri = positions[faces]
    lo, hi = tri.min(axis=1), tri.max(axis=1)
    a, b = np.triu_indices(len(faces), 1)
    meet = np.all((lo[a] <= hi[b]) & (lo[b] <= hi[a]), axis=1)
    a, b = a[meet], b[meet]
    apart = ~(faces[a][:, :, None] == faces[b][:, None, :]).any(axis=(1, 2))
    a, b = a[apart], b[apart]
    ta, tb = tri[a], tri[b]
    found = np.zeros(len(a), dtype=bool)
    for one, other in ((ta, tb), (tb, ta)):
        side = np.stack([_orients(other[:, 0], other[:, 1], other[:, 2], one[:, k]) for k in range(3)], axis=1)
        for e in range(3):
            p, q = one[:, e], one[:, (e + 1) % 3]
            straddle = side[:, e] * side[:, (e + 1) % 3] < 0
            s = [_orients(p, q, other[:, i], other[:, (i + 1) % 3]) for i in range(3)]
            inside = ((s[0] > 0) & (s[1] > 0) & (s[2] > 0)) | ((s[0] < 0) & (s[1] < 0) & (s[2] < 0))
            found |= straddle & inside
    return {(int(x), int(y)) for x, y in zip(a[found], b[found], strict=True)}


def _as_set(pairs: np.ndarray) -> set[tuple[int, int]]:
    return {(int(x), int(y)) for x, y in pairs}


def _mesh(kind: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    if kind == 0:  # a bumpy sphere: folds wherever the noise pushes a vertex past its neighbours
        s = trimesh.creation.icosphere(3)
        return s.vertices + rng.normal(0, rng.uniform(0.01, 0.1), s.vertices.shape), s.faces
    if kind == 1:  # vertices pulled through to the far side
        s = trimesh.creation.icosphere(2)
        v = s.vertices.copy()
        v[rng.integers(0, len(v), 3)] *= -1.5
        return v, s.faces
    if kind == 2:  # a squashed, noisy torus
        t = trimesh.creation.torus(1, 0.3, 32, 16)
        return t.vertices * rng.uniform(0.5, 2, 3) + rng.normal(0, 0.03, t.vertices.shape), t.faces
    # overlapping spheres and boxes (axis-aligned faces: exactly coplanar contacts)
    parts = [trimesh.creation.icosphere(2, radius=rng.uniform(0.3, 1)).apply_translation(rng.uniform(-1, 1, 3))]
    parts += [trimesh.creation.box(rng.uniform(0.5, 1.5, 3)).apply_translation(np.round(rng.uniform(-1, 1, 3), 1))]
    parts += [trimesh.creation.box((1.0, 1.0, 1.0)).apply_translation((0.5, 0.0, 0.0))]
    mesh = trimesh.util.concatenate(parts)
    return mesh.vertices, mesh.faces


@settings(max_examples=16, deadline=None, derandomize=True, database=None)
@given(kind=st.integers(0, 3), seed=st.integers(0, 2**31))
def test_crossing_pairs_are_those_of_a_brute_force_over_all_pairs(kind: int, seed: int) -> None:
    positions, faces = _mesh(kind, seed)
    faces = np.asarray(faces, dtype=np.int64)
    assert _as_set(crossing_pairs(np.asarray(positions, dtype=np.float64), faces)) == brute_force_pairs(
        np.asarray(positions, dtype=np.float64), faces
    )


@settings(max_examples=30, deadline=None, derandomize=True, database=None)
@given(kind=st.integers(0, 3), seed=st.integers(0, 2**31), collapse=st.integers(0, 8), extra=st.integers(0, 3))
def test_the_topologys_twins_are_the_crossing_checks_own(kind: int, seed: int, collapse: int, extra: int) -> None:
    """The check takes the half-edge twins from the topology's edge sort: the same as it finds
    itself, also with collapsed (degenerate) edges, edges used three times and open edges."""
    from fracture.crossings import _twins
    from fracture.validate import topology

    positions, faces = _mesh(kind, seed)
    faces = np.asarray(faces, dtype=np.int64).copy()
    rng = np.random.default_rng(seed)
    for f in rng.integers(0, len(faces), collapse):  # a corner welded onto the next: a degenerate edge
        faces[f, 1] = faces[f, 0]
    faces = np.concatenate([faces, faces[rng.integers(0, len(faces), extra)]])  # edges used 3 or 4 times
    faces = faces[rng.permutation(len(faces))[: len(faces) - extra]]  # and some open ones
    positions = np.asarray(positions, dtype=np.float64)
    twins = topology(positions, faces).twins
    assert np.array_equal(twins, _twins(faces))
    assert _as_set(crossing_pairs(positions, faces, twins)) == _as_set(crossing_pairs(positions, faces))


def test_a_smooth_closed_surface_has_no_crossing_and_a_poked_one_has() -> None:
    sphere = trimesh.creation.icosphere(5)  # 20k triangles, certified in a few patches
    faces = np.asarray(sphere.faces, dtype=np.int64)
    assert len(crossing_pairs(sphere.vertices, faces)) == 0
    poked = sphere.vertices.copy()
    poked[7] *= -1.2  # one vertex through the far side: its fan crosses the sphere there
    found = crossing_pairs(poked, faces)
    assert len(found) > 0 and (faces[found] == 7).any(axis=(1, 2)).all()


# -- generated self-crossing solids through the whole pipeline ------------------------------------


def _tube(path: np.ndarray, radius: float, sides: int = 16) -> trimesh.Trimesh:
    """A closed tube of ``sides`` around the closed polyline ``path`` (k, 3) in the xy plane."""
    k = len(path)
    tangent = np.roll(path, -1, 0) - np.roll(path, 1, 0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    across = np.cross(tangent, [0.0, 0.0, 1.0])
    across /= np.linalg.norm(across, axis=1, keepdims=True)
    up = np.cross(tangent, across)
    angle = 2 * np.pi * np.arange(sides) / sides
    ring = np.cos(angle)[None, :, None] * across[:, None] + np.sin(angle)[None, :, None] * up[:, None]
    vertices = (path[:, None] + radius * ring).reshape(-1, 3)
    i, j = np.arange(k)[:, None], np.arange(sides)[None, :]
    a, b = i * sides + j, i * sides + (j + 1) % sides
    c, d = ((i + 1) % k) * sides + j, ((i + 1) % k) * sides + (j + 1) % sides
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([b, d, c], -1).reshape(-1, 3)])
    return trimesh.Trimesh(vertices, faces, process=False)


def figure_eight_tube() -> trimesh.Trimesh:
    t = 2 * np.pi * np.arange(96) / 96
    return _tube(np.stack([np.sin(t), np.sin(t) * np.cos(t), 0 * t], axis=1), 0.15)


def shells_fused_at_vertices() -> trimesh.Trimesh:
    """Two overlapping spheres, three vertices of the second moved onto vertices of the first: after
    welding one non-manifold body (shells joined at vertices), which crosses itself."""
    a = trimesh.creation.icosphere(2)
    b = trimesh.creation.icosphere(2).apply_translation((1.2, 0.3, 0.1))
    vb = b.vertices.copy()
    for _ in range(3):
        d = np.linalg.norm(vb[:, None] - a.vertices[None], axis=2)
        i, j = np.unravel_index(np.argmin(d), d.shape)
        vb[i] = a.vertices[j]
    return trimesh.Trimesh(np.vstack([a.vertices, vb]), np.vstack([a.faces, b.faces + len(a.vertices)]), process=False)


def box_with_inner_shell(cavity: bool) -> trimesh.Trimesh:
    """A 2-unit box and a sphere inside it that pokes out through its +x wall; facing in, the sphere
    is a cavity (the box less the sphere), facing out it is solid (the box and the sphere)."""
    inner = trimesh.creation.icosphere(2, radius=0.6).apply_translation((0.8, 0.1, 0.2))
    if cavity:
        inner.invert()
    return trimesh.util.concatenate([trimesh.creation.box((2.0, 2.0, 2.0)), inner])


def folded_sphere() -> trimesh.Trimesh:
    """A sphere one of whose vertices is dragged past its neighbours: its fan folds over them."""
    s = trimesh.creation.icosphere(4)
    v = s.vertices.copy()
    v[10] += 2.2 * (v[s.vertex_neighbors[10][0]] - v[10])
    return trimesh.Trimesh(v, s.faces, process=False)


CASES = {
    "figure-eight tube": figure_eight_tube,
    "shells fused at vertices": shells_fused_at_vertices,
    "box with a solid inner shell poking out": lambda: box_with_inner_shell(cavity=False),
    "box with a cavity poking out": lambda: box_with_inner_shell(cavity=True),
    "folded sphere": folded_sphere,
}


@pytest.mark.parametrize("repair", [False, True])
@pytest.mark.parametrize("name", list(CASES))
def test_a_self_crossing_solid_is_fractured_without_overlap_or_refused(name: str, repair: bool) -> None:
    mesh = CASES[name]()
    assert len(crossing_pairs(mesh.vertices, np.asarray(mesh.faces, dtype=np.int64))) > 0  # the case crosses
    try:
        result, unz = run(mesh, pieces=8, seed=1, repair=repair, output={"scene": False, "preview": False})
    except SelfIntersectingError as exc:
        d = exc.details
        assert d["intersecting_pairs"] > 0 and d["bodies"] >= 1 and 0 < d["volume_share"] <= 1, d
        assert f"{d['intersecting_pairs']} intersecting triangle pair" in exc.message
        return
    m = result.manifest
    assert any("cross" in n or "united" in n for n in m["notes"]), m["notes"]  # what was done is said
    check_closed_pieces(unz)
    check_union_volume(result)
    assert abs(m["totals"]["volume"] - m["input"]["volume"]) <= 1e-9 * m["input"]["volume"]
    assert check_pieces_disjoint(unz, np.random.default_rng(0), count=1000) > 0


def test_the_outcomes_of_the_generated_cases() -> None:
    """What each case comes to: the tube is refused (its crossing is no small share), the others
    are resolved, each with what it is expected to weigh."""
    with pytest.raises(SelfIntersectingError):
        run(figure_eight_tube(), pieces=4, seed=1)
    box = 8.0
    sphere = trimesh.creation.icosphere(2, radius=0.6)
    result, _ = run(box_with_inner_shell(cavity=True), pieces=4, seed=1)
    cavity_in_box = _volume_inside_box(sphere)
    assert abs(result.manifest["input"]["volume"] - (box - cavity_in_box)) <= 1e-9 * box
    result, _ = run(box_with_inner_shell(cavity=False), pieces=4, seed=1)
    assert abs(result.manifest["input"]["volume"] - (box + sphere.volume - cavity_in_box)) <= 1e-9 * box
    result, _ = run(folded_sphere(), pieces=4, seed=1)
    assert any("refilled where it folds" in n or "union with itself" in n for n in result.manifest["notes"])


def _volume_inside_box(sphere: trimesh.Trimesh) -> float:
    """The part of the inner sphere (at (0.8, 0.1, 0.2)) inside the box |x|, |y|, |z| <= 1, by the kernel."""
    import manifold3d as m3d

    s = m3d.Manifold(
        m3d.Mesh64(
            vert_properties=np.asarray(sphere.vertices + [0.8, 0.1, 0.2], dtype=np.float64),
            tri_verts=np.asarray(sphere.faces, dtype=np.uint64),
        )
    )
    box = m3d.Manifold.cube([2.0, 2.0, 2.0], center=True)
    return float((s ^ box).volume())


def test_a_solid_inside_the_wall_of_a_hollow_box_is_counted_once() -> None:
    """No triangle crosses, but the ball lies in solid material next to a cavity: ``unite_bodies``
    leaves bodies with a cavity among them as they are, and the ball's region would count twice."""
    box = trimesh.creation.box((4.0, 4.0, 4.0))
    cavity = trimesh.creation.icosphere(2, radius=0.8).apply_translation((-1.0, 0.0, 0.0))
    cavity.invert()
    ball = trimesh.creation.icosphere(2, radius=0.6).apply_translation((1.2, 0.5, 0.3))
    result, unz = run(trimesh.util.concatenate([box, cavity, ball]), pieces=6, seed=1)
    m = result.manifest
    assert abs(m["input"]["volume"] - (box.volume + cavity.volume)) <= 1e-9 * box.volume  # the ball adds nothing
    assert any("add nothing to the solid" in n for n in m["notes"]), m["notes"]
    check_closed_pieces(unz)
    check_union_volume(result)

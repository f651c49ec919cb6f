"""The validation stage's faster algorithms give exactly what the ones they replaced gave: the
topology (counts, volume and twins), the weld by position, near pairs, vertex normals, and the
star-shaped certificate that ends the self-crossing check (it may only say yes where the check
would find nothing and there is one body).

The references below are the replaced code, kept here as the definition."""

from __future__ import annotations

import numpy as np
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from test_engine_crossings import brute_force_pairs

from fracture.crossings import crossing_pairs, star_shaped
from fracture.geometry import components, near_pairs, near_pairs_grid, stable_order, volume
from fracture.tolerances import TOL
from fracture.validate import same_position, topology, vertex_normals, weld_by_position

# -- the replaced code ----------------------------------------------------------------------------


def reference_topology(positions: np.ndarray, f: np.ndarray) -> dict[str, object]:
    """``validate.topology`` before: a row stack, a stable argsort, bincounts and numbered components."""
    m = len(f)
    n = max(len(positions), int(f.max()) + 1 if m else 0, 1)
    directed = np.stack([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]], axis=1).reshape(-1, 2)
    keep = directed[:, 0] != directed[:, 1]
    directed = directed[keep]
    lo, hi = np.minimum(directed[:, 0], directed[:, 1]), np.maximum(directed[:, 0], directed[:, 1])
    order = np.argsort(lo * n + hi, kind="stable")
    ks = (lo * n + hi)[order]
    new_run = np.concatenate([[True], ks[1:] != ks[:-1]]) if len(ks) else np.zeros(0, dtype=bool)
    run_sorted, starts = np.cumsum(new_run) - 1, np.flatnonzero(new_run)
    counts = np.diff(np.append(starts, len(order)))
    inverse = np.empty(len(order), dtype=np.int64)
    inverse[order] = run_sorted
    open_runs = order[starts[counts == 1]]
    boundary = np.stack([lo[open_runs], hi[open_runs]], axis=1)
    forward = (directed[:, 0] < directed[:, 1]).astype(np.int64)
    fwd_count = np.bincount(inverse, weights=forward, minlength=len(starts))
    holes = 0
    if len(boundary):
        nodes, local = np.unique(boundary.ravel(), return_inverse=True)
        local = local.reshape(-1, 2)
        holes = components(len(nodes), local[:, 0], local[:, 1])[0]
    bodies = 0
    if m:
        face_of_edge = np.repeat(np.arange(m), 3)[keep]
        same = run_sorted[1:] == run_sorted[:-1]
        bodies = components(m, face_of_edge[order][:-1][same], face_of_edge[order][1:][same])[0]
    pair = starts[(counts == 2) & (fwd_count == 1)]
    h0, h1 = order[pair], order[pair + 1]
    if not keep.all():
        kept = np.flatnonzero(keep)
        h0, h1 = kept[h0], kept[h1]
    twins = np.full(3 * m, -1, dtype=np.int64)
    twins[h0] = h1
    twins[h1] = h0
    return {
        "boundary_edges": len(boundary),
        "holes": holes,
        "nonmanifold_edges": int((counts > 2).sum()),
        "misoriented_edges": int(((counts == 2) & (fwd_count != 1)).sum()),
        "bodies": bodies,
        "volume": volume(positions, f),
        "twins": twins,
    }


def reference_weld(positions: np.ndarray) -> np.ndarray:
    """``validate.weld_by_position`` before: the 24-byte row classes and the grid's near pairs."""
    n = len(positions)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    scale = float(np.ptp(positions, axis=0).max()) or 1.0
    first, inverse = same_position(positions)
    uniq = positions[first]
    pairs = near_pairs_grid(uniq, TOL.weld * scale)
    if len(pairs):
        _, label = components(len(uniq), pairs[:, 0], pairs[:, 1])
        rep_of_label = np.full(label.max() + 1, n, dtype=np.int64)
        np.minimum.at(rep_of_label, label, first)
        return rep_of_label[label[inverse]]
    return first[inverse].astype(np.int64)


def reference_normals(positions: np.ndarray, welded_faces: np.ndarray, weld: np.ndarray) -> np.ndarray:
    tri = positions[welded_faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    corner = welded_faces.T.reshape(-1)
    acc = np.stack(
        [np.bincount(corner, weights=np.tile(fn[:, c], 3), minlength=len(positions)) for c in range(3)], axis=1
    )
    acc = acc[weld]
    length = np.linalg.norm(acc, axis=1, keepdims=True)
    return np.divide(acc, length, out=np.zeros_like(acc), where=length > 0)


# -- generated meshes -----------------------------------------------------------------------------


def _surface(kind: int, rng: np.random.Generator, big: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """A generated surface; ``big``: spheres past ``validate._STAR_BODIES`` faces, where the
    topology counts bodies by the star-shaped certificate."""
    if kind == 0:  # a sphere, smooth or bumpy (star-shaped or folded)
        s = trimesh.creation.icosphere(4 if big else int(rng.integers(1, 4)))
        noise = rng.choice([0.0, 0.01, 0.05, 0.3])
        return s.vertices * (1 + rng.normal(0, noise, (len(s.vertices), 1))), s.faces
    if kind == 1:  # a torus (not star-shaped about its centre)
        t = trimesh.creation.torus(1, 0.3, 24, 12)
        return t.vertices * rng.uniform(0.5, 2, 3), t.faces
    if kind == 2:  # two spheres about one point, nested or crossing: winding 2 there
        a = trimesh.creation.icosphere(4 if big else 2)
        b = trimesh.creation.icosphere(3 if big else 2, radius=rng.uniform(0.5, 1.5))
        b.apply_translation(rng.uniform(-0.3, 0.3, 3))
        mesh = trimesh.util.concatenate([a, b])
        return mesh.vertices, mesh.faces
    if kind == 3:  # a box and boxes, touching and overlapping (exactly equal coordinates)
        parts = [trimesh.creation.box(np.round(rng.uniform(0.5, 1.5, 3), 1)) for _ in range(int(rng.integers(1, 3)))]
        for p in parts[1:]:
            p.apply_translation(np.round(rng.uniform(-1, 1, 3), 1))
        mesh = trimesh.util.concatenate(parts)
        return mesh.vertices, mesh.faces
    # a sphere with vertices pulled through the far side
    s = trimesh.creation.icosphere(4 if big else 2)
    v = s.vertices.copy()
    v[rng.integers(0, len(v), 2)] *= -1.5
    return v, s.faces


def _damaged(positions: np.ndarray, faces: np.ndarray, rng: np.random.Generator, how: int) -> np.ndarray:
    """The faces with some damage: collapsed corners, repeated faces (edges used 3 or 4 times),
    dropped faces (open edges), flipped faces, or none."""
    f = np.asarray(faces, dtype=np.int64).copy()
    if how & 1:
        for i in rng.integers(0, len(f), int(rng.integers(1, 5))):
            f[i, 1] = f[i, 0]
    if how & 2:
        f = np.concatenate([f, f[rng.integers(0, len(f), int(rng.integers(1, 4)))]])
    if how & 4:
        f = f[np.sort(rng.permutation(len(f))[: len(f) - int(rng.integers(1, 4))])]
    if how & 8:
        flip = rng.integers(0, len(f), int(rng.integers(1, 4)))
        f[flip] = f[flip][:, ::-1]
    return f


@settings(max_examples=100, deadline=None, derandomize=True, database=None)
@given(
    kind=st.integers(0, 4),
    seed=st.integers(0, 2**31),
    how=st.just(0) | st.integers(0, 15),  # undamaged half the time: closed, where the certificate counts
    big=st.booleans(),
)
def test_topology_is_the_reference_topology(kind: int, seed: int, how: int, big: bool) -> None:
    rng = np.random.default_rng(seed)
    positions, faces = _surface(kind, rng, big)
    positions = np.asarray(positions, dtype=np.float64)
    f = _damaged(positions, faces, rng, how)
    got = topology(positions, f)
    want = reference_topology(positions, f)
    for name, value in want.items():
        if name == "twins":
            assert np.array_equal(got.twins, value)
        else:
            assert getattr(got, name) == value, name
    assert repr(got.volume) == repr(want["volume"])


@settings(max_examples=80, deadline=None, derandomize=True, database=None)
@given(n=st.integers(1, 400), seed=st.integers(0, 2**31), near=st.sampled_from([0.0, 0.2, 0.9, 1.1, 3.0]))
def test_the_weld_is_the_reference_weld(n: int, seed: int, near: float) -> None:
    """Exact duplicates (-0.0 with 0.0), near ones at about ``near`` weld radii, and lattices."""
    rng = np.random.default_rng(seed)
    base = rng.choice([-1.0, -0.0, 0.0, 0.5, 1e-300, 3.0], size=(max(1, n // 3), 3))
    if rng.random() < 0.5:
        base = rng.normal(size=(max(1, n // 2), 3))
    positions = base[rng.integers(0, len(base), n)]
    scale = float(np.ptp(positions, axis=0).max()) or 1.0
    nudge = rng.random(n) < 0.3
    positions[nudge] += rng.normal(0, near * TOL.weld * scale / np.sqrt(3), (int(nudge.sum()), 3))
    assert np.array_equal(weld_by_position(positions), reference_weld(positions))


@settings(max_examples=150, deadline=None, derandomize=True, database=None)
@given(
    n=st.integers(2, 300),
    seed=st.integers(0, 2**31),
    radius=st.sampled_from([1e-9, 1e-6, 1e-3, 0.05, 0.3]),
    lattice=st.booleans(),
)
def test_near_pairs_are_the_grids(n: int, seed: int, radius: float, lattice: bool) -> None:
    """Clusters closer and farther than the radius, points on a lattice of the radius (on the
    grid's cube faces), and points far from the origin."""
    rng = np.random.default_rng(seed)
    base = rng.random((max(1, n // 3), 3)) * rng.choice([1.0, 1e-6, 1e3]) + rng.choice([0.0, 1e6])
    points = base[rng.integers(0, len(base), n)] + rng.normal(0, 1, (n, 3)) * radius * rng.choice([0.0, 0.3, 1, 3])
    if lattice:
        points = np.round(points / radius) * radius
    assert np.array_equal(near_pairs(points, radius), near_pairs_grid(points, radius))


@settings(max_examples=40, deadline=None, derandomize=True, database=None)
@given(kind=st.integers(0, 4), seed=st.integers(0, 2**31))
def test_vertex_normals_are_the_reference_normals(kind: int, seed: int) -> None:
    """Bit for bit, with seam copies (every vertex split per face) and collapsed corners."""
    rng = np.random.default_rng(seed)
    positions, faces = _surface(kind, rng)
    faces = _damaged(np.asarray(positions), faces, rng, int(rng.integers(0, 2)))
    split = np.asarray(positions, dtype=np.float64)[faces.reshape(-1)]  # glTF seams: a copy per corner
    own = np.arange(len(split)).reshape(-1, 3)
    weld = weld_by_position(split)
    assert np.array_equal(vertex_normals(split, weld[own], weld), reference_normals(split, weld[own], weld))


@settings(max_examples=40, deadline=None, derandomize=True, database=None)
@given(kind=st.integers(0, 4), seed=st.integers(0, 2**31))
def test_a_star_shaped_surface_crosses_nowhere_and_is_one_body(kind: int, seed: int) -> None:
    """Wherever the certificate holds, a brute force over all pairs finds no crossing and the
    reference counts one body; the check gives what its patches give without the certificate."""
    rng = np.random.default_rng(seed)
    positions, faces = _surface(kind, rng)
    positions = np.asarray(positions, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    twins = topology(positions, f).twins
    if star_shaped(positions, f, twins):
        assert not brute_force_pairs(positions, f)
        assert reference_topology(positions, f)["bodies"] == 1
    assert np.array_equal(crossing_pairs(positions, f, twins), _without_certificate(positions, f, twins))


def _without_certificate(positions: np.ndarray, faces: np.ndarray, twins: np.ndarray) -> np.ndarray:
    import fracture.crossings as crossings

    keep = crossings.star_shaped
    crossings.star_shaped = lambda *_: False  # type: ignore[assignment]
    try:
        return crossings.crossing_pairs(positions, faces, twins)
    finally:
        crossings.star_shaped = keep  # type: ignore[assignment]


def test_the_certificate_says_yes_to_a_sphere_and_no_where_the_surface_winds_twice() -> None:
    sphere = trimesh.creation.icosphere(4)
    v, f = np.asarray(sphere.vertices), np.asarray(sphere.faces, dtype=np.int64)
    assert star_shaped(v, f, topology(v, f).twins)
    assert topology(v, f).bodies == 1 and topology(v, f).crossing_free  # 5,120 faces: the topology tries it
    # two spheres about the same point, one through the other: every face faces the centre, but
    # the surface winds twice about it (and crosses itself)
    other = trimesh.creation.icosphere(3, radius=1.05).apply_translation((0.2, 0.0, 0.0))
    mesh = trimesh.util.concatenate([sphere, other])
    v2, f2 = np.asarray(mesh.vertices), np.asarray(mesh.faces, dtype=np.int64)
    t = topology(v2, f2)
    assert t.bodies == 2 and not t.crossing_free
    assert not star_shaped(v2, f2, t.twins)
    assert len(crossing_pairs(v2, f2, t.twins)) > 0
    # nested: no crossing, two bodies
    inner = trimesh.creation.icosphere(3, radius=0.5)
    mesh = trimesh.util.concatenate([sphere, inner])
    v3, f3 = np.asarray(mesh.vertices), np.asarray(mesh.faces, dtype=np.int64)
    t = topology(v3, f3)
    assert t.bodies == 2 and not star_shaped(v3, f3, t.twins)
    # a sphere with one vertex pushed through its far side faces the centre wrongly there
    poked = v.copy()
    poked[0] *= -1.5
    assert not star_shaped(poked, f, topology(poked, f).twins)


@settings(max_examples=100, deadline=None, derandomize=True, database=None)
@given(n=st.integers(0, 3000), top=st.sampled_from([1, 5, 2**20, 2**40]), seed=st.integers(0, 2**31))
def test_stable_order_in_place_is_the_stable_argsort(n: int, top: int, seed: int) -> None:
    """``consume=True`` packs and sorts the key in its own buffer: the same order and keys."""
    key = np.random.default_rng(seed).integers(-top, top, n)
    want = np.argsort(key, kind="stable")
    order, keys = stable_order(key.copy(), consume=True)
    assert np.array_equal(order, want) and np.array_equal(keys, key[want])

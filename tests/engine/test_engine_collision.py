"""Collision shapes, read back from the GLBs alone: each hull has at most ``max_vertices`` vertices,
holds every vertex of its piece to the stated tolerance, is at least the piece's volume, and the
colliders of different pieces overlap by at most 1e-3 of their volume; concave pieces are
decomposed into at most ``max_hulls`` hulls, within a time budget; the manifest says the same."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from engine_util import REPO, Unzipped, generated, khronos, reference, unzip_result
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from physics_util import bodies, convex_solid, hull_volume, outside
from scipy.spatial import ConvexHull

import fracture
from fracture import collision, geometry
from fracture.collision import CONVEX_ENOUGH
from fracture.geometry import exact_classes, unique_ints
from fracture.tolerances import TOL

NO_PREVIEW = {"preview": False}


def check_colliders(unz: Unzipped, max_vertices: int = 64, max_hulls: int = 1) -> list[int]:
    """Every collider invariant on one result; the number of hulls of each piece."""
    found = bodies(unz.files["scene.glb"])
    infos = unz.manifest["pieces"]
    assert len(found) == len(infos) == len(unz.pieces)
    assert unz.manifest["collision"] == {"tolerance": TOL.collider}
    counts = []
    for body, piece, info in zip(found, unz.pieces, infos, strict=True):
        assert body.name == f"piece_{info['id']:04d}"
        summary = info["collision"]
        assert 1 <= len(body.hulls) <= max_hulls and len(summary["hulls"]) == len(body.hulls)
        for hull, stated in zip(body.hulls, summary["hulls"], strict=True):
            assert len(hull[0]) == stated["vertices"] <= max_vertices
            assert abs(hull_volume(hull) - stated["volume"]) <= 1e-4 * stated["volume"]
        # the same body in the piece's own GLB
        (own,) = bodies(unz.files[info["file"]])
        assert [len(h[0]) for h in own.hulls] == [len(h[0]) for h in body.hulls]
        assert all(np.allclose(a[0], b[0]) for a, b in zip(own.hulls, body.hulls, strict=True))
        # every vertex of the piece (read from its GLB) inside one of its hulls
        pos, _ = piece.soup()
        extent = float(np.ptp(pos, axis=0).max())
        worst = np.min([outside(pos, h) for h in body.world_hulls], axis=0).max()
        assert worst <= TOL.collider * extent, (info["id"], worst / extent)
        assert sum(h["volume"] for h in summary["hulls"]) >= info["volume"] * (1 - 1e-9)
        # convexity: piece volume over its exact hull's, measured here with Qhull
        expected = info["volume"] / ConvexHull(pos).volume
        assert 0 < summary["convexity"] <= 1.0
        assert abs(summary["convexity"] - min(expected, 1.0)) <= 1e-4, (info["id"], summary["convexity"], expected)
        counts.append(len(body.hulls))
    check_no_collider_overlap(unz)
    return counts


def check_no_collider_overlap(unz: Unzipped, share: float = 1e-3) -> float:
    """The colliders of two pieces overlap by at most ``share`` of the smaller one's volume more than
    the pieces' exact convex hulls do (on a convex mesh those are disjoint; a concave piece's hull
    can hold another piece whatever a collider does); the largest excess share seen."""
    solids = []
    for body, piece in zip(bodies(unz.files["scene.glb"]), unz.pieces, strict=True):
        parts = [convex_solid(p) for p, _ in body.world_hulls]
        corners = np.vstack([p for p, _ in body.world_hulls])
        solids.append((parts, corners.min(axis=0), corners.max(axis=0), sum(s.volume() for s in parts), piece))
    worst = 0.0
    for i, (a, alo, ahi, va, pa) in enumerate(solids):
        for j in range(i + 1, len(solids)):
            b, blo, bhi, vb, pb = solids[j]
            if np.any(alo > bhi) or np.any(blo > ahi):
                continue
            common = sum((x ^ y).volume() for x in a for y in b)
            if common <= share * min(va, vb):
                continue
            exact = (convex_solid(pa.soup()[0]) ^ convex_solid(pb.soup()[0])).volume()
            excess = (common - exact) / min(va, vb)
            worst = max(worst, excess)
            assert excess <= share, (i, j, common / min(va, vb), exact / min(va, vb))
    return worst


def _run(source: object, **options: object) -> Unzipped:
    return unzip_result(fracture.fracture(source, {"output": NO_PREVIEW, **options}).zip_bytes())


@pytest.mark.timeout(300)
@pytest.mark.parametrize(
    "name, options",
    [
        ("sphere", {"pieces": 12, "seed": 1}),
        ("cube", {"pieces": 10, "seed": 2}),
        ("torus", {"pieces": 12, "seed": 1}),  # concave pieces: their hull, and islands of one cell
        ("tree", {"pieces": 8, "seed": 1}),
        ("sphere", {"pieces": 6, "seed": 3, "gap": 0.05}),
        ("Duck", {"pieces": 8, "seed": 4}),
    ],
)
def test_hulls_hold_their_pieces(name: str, options: dict) -> None:
    counts = check_colliders(_run(reference(name).source, **options))
    assert set(counts) == {1}


def test_a_smooth_piece_is_reduced_not_copied() -> None:
    """A 20k-triangle sphere's pieces have hundreds of hull vertices: the colliders have at most 64,
    and still hold them; the cut's own crack planes bound them (a collider is in its cell)."""
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=5, radius=1.0)
    unz = _run(sphere, pieces=24, seed=5)
    check_colliders(unz)
    assert max(len(np.unique(piece.soup()[0], axis=0)) for piece in unz.pieces) > 64
    # reduction costs little volume: the collider is within 3 % of the piece (a convex piece)
    for info in unz.manifest["pieces"]:
        assert info["collision"]["convexity"] == pytest.approx(1.0, abs=1e-6)
        assert info["collision"]["hulls"][0]["volume"] <= 1.03 * info["volume"]


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**16),
    pieces=st.integers(2, 9),
    max_vertices=st.sampled_from([4, 5, 8, 12, 20, 64, 255]),
    name=st.sampled_from(["sphere", "torus"]),
)
def test_hulls_for_any_vertex_budget(seed: int, pieces: int, max_vertices: int, name: str) -> None:
    unz = _run(generated(name).glb, pieces=pieces, seed=seed, collision={"max_vertices": max_vertices})
    found = bodies(unz.files["scene.glb"])
    for body, piece, info in zip(found, unz.pieces, unz.manifest["pieces"], strict=True):
        (hull,) = body.world_hulls
        assert len(hull[0]) <= max_vertices
        pos, _ = piece.soup()
        assert outside(pos, hull).max() <= TOL.collider * float(np.ptp(pos, axis=0).max())
        assert hull_volume(hull) >= info["volume"] * (1 - 1e-6)
    if max_vertices >= 20:  # small budgets give up crack planes: their colliders may overlap
        check_no_collider_overlap(unz)


@pytest.mark.timeout(600)
def test_concave_pieces_are_decomposed() -> None:
    unz = _run(generated("torus").glb, pieces=6, seed=1, collision={"mode": "decompose", "max_hulls": 5})
    counts = check_colliders(unz, max_hulls=5)
    convexity = [p["collision"]["convexity"] for p in unz.manifest["pieces"]]
    assert any(c < CONVEX_ENOUGH for c in convexity)
    for c, n in zip(convexity, counts, strict=True):
        assert n == 1 if c >= CONVEX_ENOUGH else n >= 1
    assert max(counts) > 1
    # the decomposition fits the piece better than its single hull
    single = _run(generated("torus").glb, pieces=6, seed=1)
    for one, many in zip(single.manifest["pieces"], unz.manifest["pieces"], strict=True):
        if len(many["collision"]["hulls"]) > 1:
            assert sum(h["volume"] for h in many["collision"]["hulls"]) < one["collision"]["hulls"][0]["volume"]


@pytest.mark.timeout(600)
def test_decomposition_is_the_same_bytes_across_processes(tmp_path) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "torus.glb"
    path.write_bytes(generated("torus").glb)
    options = {"pieces": 4, "seed": 2, "collision": {"mode": "decompose"}, "output": NO_PREVIEW}
    script = (
        "import hashlib, json, sys; import fracture; "
        "print(hashlib.sha256(fracture.fracture(sys.argv[1], json.loads(sys.argv[2])).zip_bytes()).hexdigest())"
    )
    digests = {
        subprocess.run(
            [sys.executable, "-c", script, str(path), json.dumps(options)],
            cwd=REPO,
            capture_output=True,
            text=True,
            check=True,
            timeout=300,
            env={**os.environ, "PYTHONHASHSEED": seed, "PYTHONPATH": str(REPO)},
        ).stdout.strip()
        for seed in ("1", "2")
    }
    assert len(digests) == 1
    assert hashlib.sha256(fracture.fracture(path, options).zip_bytes()).hexdigest() in digests


def test_the_time_budget_keeps_single_hulls() -> None:
    result = fracture.fracture(
        generated("torus").glb,
        {"pieces": 6, "seed": 1, "collision": {"mode": "decompose"}, "output": NO_PREVIEW},
        limits=fracture.Limits(collision_seconds=0.0),
    )
    pieces = result.manifest["pieces"]
    concave = sum(p["collision"]["convexity"] < CONVEX_ENOUGH for p in pieces)
    assert concave > 0
    assert all(len(p["collision"]["hulls"]) == 1 for p in pieces)
    (note,) = [n for n in result.manifest["notes"] if n.startswith("collision:")]
    assert f"after decomposing 0 of {concave} concave pieces" in note


def test_no_collision_shapes() -> None:
    unz = _run(generated("cube").glb, pieces=4, seed=1, collision={"mode": "none"})
    assert unz.manifest["collision"] is None
    assert all(p["collision"] is None for p in unz.manifest["pieces"])
    found = bodies(unz.files["scene.glb"])
    assert len(found) == 4 and all(not b.hulls and b.motion["mass"] > 0 for b in found)


def test_khronos_asset_decomposed() -> None:
    """A real asset: the Duck's concave pieces under decompose keep every invariant."""
    unz = _run(khronos("Duck"), pieces=4, seed=2, collision={"mode": "decompose", "max_hulls": 4})
    check_colliders(unz, max_hulls=4)


# ------------------------------------------------------------------------------ exact hulls, many at once


def _job_pieces(name: str, pieces: int, noisy: bool) -> list:  # type: ignore[type-arg]
    options: dict = {"pieces": pieces, "seed": 2, "output": {"scene": False, "preview": False}}
    options["collision"] = {"mode": "none"}
    if noisy:
        options["noise"] = {"amplitude": 0.05, "detail": 8}
    result = fracture.fracture(generated(name).glb, options)
    assert result.fracture is not None
    return result.fracture.pieces


def _same_hull(a: collision.Hull, b: collision.Hull) -> bool:
    return bool(np.array_equal(a.positions, b.positions) and np.array_equal(a.faces, b.faces) and a.volume == b.volume)


def _exact(points: np.ndarray, hull: collision.Hull, strict: bool) -> None:
    """Every point inside (to the fold tolerance where ``strict``, else to what a check of the
    points extreme along the probes alone is known to catch, ``PROBED_MISS``: a noisy set's kernel
    hull missed a point by 7.9e-5 of the extent, over the colliders' 1e-5), a convex surface,
    corners among the points, and Qhull's volume."""
    extent = float(np.ptp(points, axis=0).max())
    within = collision._FOLD if strict else collision.PROBED_MISS
    assert collision._outside(points, hull.positions, hull.faces).max() <= within * extent
    assert collision._convex_surface(hull.positions, hull.faces)
    assert all(np.any(np.all(points == c, axis=1)) for c in hull.positions)
    assert abs(hull.volume / ConvexHull(points).volume - 1.0) <= 1e-6


def test_hulls_checked_together_are_the_hulls_one_at_a_time(monkeypatch: pytest.MonkeyPatch) -> None:
    """``convex_hulls`` checks every kernel hull (and every pushed retry) in one pass: the same
    hulls, bit for bit, as ``convex_hull`` of each set, strict or not, retries included."""
    sets = [p.positions for p in _job_pieces("sphere", 12, noisy=True)] + [
        p.positions for p in _job_pieces("torus", 10, noisy=False)
    ]
    pushed = []
    one_by_one = collision._pushed_hulls

    def counted(point_sets, extents, tested):  # type: ignore[no-untyped-def]
        pushed.extend(point_sets)
        return one_by_one(point_sets, extents, tested)

    monkeypatch.setattr(collision, "_pushed_hulls", counted)
    for strict in (False, True):
        together = collision.convex_hulls(sets, [None] * len(sets), strict=strict)
        assert len(pushed) >= 3  # some kernel hulls failed their check: the retries are in it
        pushed.clear()
        alone = [collision.convex_hull(p, strict=strict) for p in sets]
        assert all(_same_hull(a, b) for a, b in zip(together, alone, strict=True))
        for points, hull in zip(sets, together, strict=True):
            _exact(points, hull, strict)


# ``convex_hull`` as it was before its checks were batched (one set at a time), to hold the batched
# one to: the same hulls, bit for bit, where a set is not hulled pushed first.


def _convex_hull_before(points: np.ndarray, strict: bool) -> collision.Hull:
    from fracture import kernel
    from fracture.geometry import exact_classes, volume

    extent = float(np.ptp(points, axis=0).max()) if len(points) else 0.0
    # the kernel's hull in its fixed face order, its volume summed in that order (since the kernel's
    # own face order was seen to change from one process to the next)
    positions, faces = kernel.hull_mesh(points)
    tested = None if strict else collision._extreme(points)
    if len(faces) >= 4 and collision._holds(points, positions, faces, extent, tested) is None:
        return collision.Hull(positions, faces, volume(positions, faces))
    rng = np.random.default_rng(collision._PUSH_SEED)
    centre = points.mean(axis=0)
    for _ in range(collision._PUSH_TRIES):
        subset = np.arange(len(points))
        for _ in range(collision._REPAIRS + 1):
            away = points[subset] - centre
            length = np.linalg.norm(away, axis=1, keepdims=True)
            push = collision._PUSH * extent * rng.uniform(0.5, 1.0, (len(away), 1))
            moved = away + away / np.maximum(length, 1e-300) * push
            positions, faces = kernel.hull_mesh(moved)
            if len(faces) < 4:
                break
            first, inverse = exact_classes(np.vstack([moved, positions]))
            corners = first[inverse[len(moved) :]]
            if np.any(corners >= len(moved)):
                break
            positions = points[subset][corners]
            outside = collision._holds(points, positions, faces, extent, tested)
            if outside is None:
                return collision.Hull(positions, faces, volume(positions, faces))
            if not len(outside):
                break
            subset = np.union1d(subset[corners], outside)
    return collision._qhull(points)


def test_batched_hulls_are_the_hulls_of_before() -> None:
    sets = [p.positions for p in _job_pieces("sphere", 12, noisy=True)] + [
        p.positions for p in _job_pieces("torus", 10, noisy=False)
    ]
    for strict in (False, True):
        now = collision.convex_hulls(sets, [None] * len(sets), strict=strict)
        assert all(_same_hull(a, _convex_hull_before(p, strict)) for a, p in zip(now, sets, strict=True))


def test_noisy_pieces_are_hulled_pushed_first() -> None:
    """A noisy crack's piece (its kernel hull folds one time in two) skips the kernel's hull of its
    own points: its hull is the pushed one, exact; a flat job's concave pieces (a torus', and a merged
    piece's, that lies in no one cell) keep the kernel's."""
    noisy = _job_pieces("sphere", 10, noisy=True)
    shapes = collision.piece_shapes(noisy)
    concave = [k for k, s in enumerate(shapes) if s.welded is None]
    assert len(concave) >= 5
    for k in concave:
        points = noisy[k].positions
        extent = float(np.ptp(points, axis=0).max())
        # of its distinct positions, in order (a copy of a point would be pushed its own way)
        distinct = points[np.sort(np.unique(points, axis=0, return_index=True)[1])]
        pushed = collision._pushed_hull(distinct, extent, collision._extreme(distinct))
        assert pushed is not None and _same_hull(shapes[k].hull(), pushed)
        _exact(points, shapes[k].hull(), strict=False)
    flat = _job_pieces("torus", 8, noisy=False)
    shapes = collision.piece_shapes(flat)
    concave = [k for k, s in enumerate(shapes) if s.welded is None]
    assert concave
    for k in concave:
        assert _same_hull(shapes[k].hull(), collision.convex_hull(flat[k].positions))


def test_which_points_finds_each_corner_or_none() -> None:
    rng = np.random.default_rng(7)
    sets = [rng.normal(size=(n, 3)) for n in (5, 1, 9)]
    picks = [np.array([4, 0, 2]), np.array([0]), np.array([8, 8, 1])]
    found = collision._which_points(sets, [s[p] for s, p in zip(sets, picks, strict=True)])
    assert all(f is not None and np.array_equal(f, p) for f, p in zip(found, picks, strict=True))
    # a corner of the second set that is a point of the first only: none of its own
    (missing,) = collision._which_points([sets[1]], [sets[0][:1]])
    assert missing is None
    first, second = collision._which_points(sets[:2], [sets[1], sets[0][:1]])
    assert first is None and second is None
    # points sharing their x (the search by x cannot tell them apart): the exact classes do
    level = np.array([[0.0, 1.0, 2.0], [0.0, 1.0, 3.0], [-0.0, 5.0, 2.0], [1.0, 1.0, 2.0]])
    (found,) = collision._which_points([level], [level[[2, 1, 3]] + 0.0])
    assert found is not None and found.tolist() == [2, 1, 3]


def test_kernel_hulls_come_in_one_face_order() -> None:
    """``kernel.hull_mesh``: the same points give the same faces, call after call (manifold3d
    orders a large hull's faces differently from one call to the next: 5 orders in 8 calls on these
    points), each face from its lowest vertex id with its winding kept, the kernel's faces all there."""
    from fracture import kernel

    rng = np.random.default_rng(1)
    points = rng.normal(size=(5000, 3))
    points /= np.linalg.norm(points, axis=1, keepdims=True)
    got = [kernel.hull_mesh(points) for _ in range(8)]
    positions, faces = got[0]
    assert all(np.array_equal(p, positions) and np.array_equal(f, faces) for p, f in got[1:])
    assert np.all(faces[:, 0] < faces[:, 1]) and np.all(faces[:, 0] < faces[:, 2])
    assert np.all(np.diff(faces[:, 0]) >= 0)
    raw_positions, raw = kernel.positions_and_faces(kernel.hull(points))
    assert np.array_equal(raw_positions, positions)
    turned = [tuple(np.roll(f, -int(np.argmin(f)))) for f in raw.tolist()]
    assert sorted(turned) == [tuple(f) for f in faces.tolist()]


# ``_pushed_hulls`` as it was before its pushes were batched: a generator per set, one set's pushes
# and corner search at a time, each hull's volume by ``geometry.volume``. The batched one must give
# the same hulls, facets and volumes, bit for bit, retries and repairs included.


def _pushed_before(points: np.ndarray, centre: np.ndarray, extent: float, rng: np.random.Generator) -> np.ndarray:
    away = points - centre
    length = np.linalg.norm(away, axis=1, keepdims=True)
    push = collision._PUSH * extent * rng.uniform(0.5, 1.0, (len(points), 1))
    return np.asarray(away + away / np.maximum(length, 1e-300) * push, dtype=np.float64)


def _which_points_before(point_sets: list, corner_sets: list) -> list:  # type: ignore[type-arg]
    out: list = []  # type: ignore[type-arg]
    rest = []
    for k, (points, corners) in enumerate(zip(point_sets, corner_sets, strict=True)):
        x = points[:, 0]
        order = np.argsort(x)
        sorted_x = x[order]
        at = order[np.minimum(np.searchsorted(sorted_x, corners[:, 0]), max(len(x) - 1, 0))]
        if len(x) and np.all(sorted_x[1:] != sorted_x[:-1]) and np.array_equal(points[at], corners):
            out.append(at)
        else:
            out.append(None)
            rest.append(k)
    found = collision._which_rows([point_sets[k] for k in rest], [corner_sets[k] for k in rest])
    for k, f in zip(rest, found, strict=True):
        out[k] = f
    return out


def _pushed_hulls_before(point_sets: list, extents: list, tested: list) -> list:  # type: ignore[type-arg]
    from fracture import kernel
    from fracture.geometry import volume

    count = len(point_sets)
    out: list = [None] * count  # type: ignore[type-arg]
    rngs = [np.random.default_rng(collision._PUSH_SEED) for _ in range(count)]
    centres = [p.mean(axis=0) for p in point_sets]
    subsets: list = [None] * count  # type: ignore[type-arg]
    tries, repairs = [0] * count, [0] * count
    active = list(range(count))

    def again(k: int) -> None:
        tries[k] += 1
        repairs[k] = 0
        subsets[k] = None

    while active:
        members = {k: point_sets[k] if subsets[k] is None else point_sets[k][subsets[k]] for k in active}
        moved = {k: _pushed_before(members[k], centres[k], extents[k], rngs[k]) for k in active}
        built = {k: kernel.hull_mesh(moved[k]) for k in active}
        for k in active:
            if len(built[k][1]) < 4:
                again(k)
        round_ = [k for k in active if len(built[k][1]) >= 4]
        corners = _which_points_before([moved[k] for k in round_], [built[k][0] for k in round_])
        for k, c in zip(round_, corners, strict=True):
            if c is None:
                again(k)
        good = [(k, members[k][c], c) for k, c in zip(round_, corners, strict=True) if c is not None]
        verdict, facets, _ = collision._holds_many(
            [point_sets[k] for k, _, _ in good],
            [(positions, built[k][1]) for k, positions, _ in good],
            [extents[k] for k, _, _ in good],
            [tested[k] for k, _, _ in good],
        )
        for (k, positions, c), missed, facet in zip(good, verdict, facets, strict=True):
            faces = built[k][1]
            if missed is None and facet is not None:
                out[k] = (collision.Hull(positions, faces, volume(positions, faces)), facet)
            elif missed is None or not len(missed) or repairs[k] == collision._REPAIRS:
                again(k)
            else:
                repairs[k] += 1
                hulled = c if subsets[k] is None else subsets[k][c]
                subsets[k] = np.union1d(hulled, missed)
        active = [k for k in active if out[k] is None and tries[k] < collision._PUSH_TRIES]
    return out


def _unlucky_kernel(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """``kernel.hull_mesh`` made to fail by the points' bits (the same points fail the same way in
    either version): a flat hull (a fresh try), or the hull of half the points (a repair with the
    points it missed), or none of them; the kinds of failure seen."""
    from fracture import kernel

    real = kernel.hull_mesh
    seen: list[str] = []

    def unlucky(points: np.ndarray):  # type: ignore[no-untyped-def]
        kind = int(np.ascontiguousarray(points).view(np.uint64)[0, 0] % np.uint64(5))
        if kind == 0 and len(points) > 8:
            seen.append("repair")
            return real(points[: len(points) // 2])
        if kind == 1:
            seen.append("flat")
            positions, faces = real(points)
            return positions, faces[:0]
        return real(points)

    monkeypatch.setattr(kernel, "hull_mesh", unlucky)
    return seen


def _same_found(a: tuple | None, b: tuple | None) -> bool:  # type: ignore[type-arg]
    if a is None or b is None:
        return a is None and b is None
    return (
        _same_hull(a[0], b[0])
        and np.array_equal(a[1][0], b[1][0])
        and np.array_equal(a[1][1], b[1][1])
        and type(a[0].volume) is type(b[0].volume)
    )


def _noisy_point_sets() -> tuple[list, list, list]:  # type: ignore[type-arg]
    """Distinct positions of a noisy job's pieces and a flat torus job's, their extents, and their
    points to check both ways (extreme ones, and all)."""
    sets = [
        p.positions[np.sort(np.unique(p.positions, axis=0, return_index=True)[1])]
        for p in _job_pieces("sphere", 12, noisy=True)
    ] + [p.positions for p in _job_pieces("torus", 10, noisy=False)]
    extents = [float(np.ptp(p, axis=0).max()) for p in sets]
    tested = [collision._extreme(p) if k % 2 else np.arange(len(p)) for k, p in enumerate(sets)]
    return sets, extents, tested


def test_batched_pushes_are_the_pushes_of_before(monkeypatch: pytest.MonkeyPatch) -> None:
    """The pushed hulls of real pieces, all together, are those of a generator per set, bit for bit:
    as they come, and with the kernel made to fail (every set then takes several rounds, its draws
    read on from where its last round left off)."""
    sets, extents, tested = _noisy_point_sets()
    now = collision._pushed_hulls(sets, extents, tested)
    before = _pushed_hulls_before(sets, extents, tested)
    assert all(f is not None for f in now)
    assert all(_same_found(a, b) for a, b in zip(now, before, strict=True))
    seen = _unlucky_kernel(monkeypatch)
    now = collision._pushed_hulls(sets, extents, tested)
    assert "repair" in seen and "flat" in seen
    seen.clear()
    before = _pushed_hulls_before(sets, extents, tested)
    assert sum(f is not None for f in now) >= len(sets) // 2
    assert all(_same_found(a, b) for a, b in zip(now, before, strict=True))


def test_draws_are_each_generators_draws() -> None:
    draws = collision._Draws()
    got = [draws.take(0, 5), draws.take(3, 40), draws.take(40, 1), draws.take(0, 300)]
    rng = np.random.default_rng(collision._PUSH_SEED)
    stream = rng.uniform(0.5, 1.0, (300, 1))
    assert np.array_equal(got[0], stream[:5]) and np.array_equal(got[1], stream[3:43])
    assert np.array_equal(got[2], stream[40:41]) and np.array_equal(got[3], stream)


def test_corner_search_is_the_search_of_before() -> None:
    """``_which_points`` against the set-by-set search of before (a batched one was tried and held
    to it): the pushed points of real pieces with their kernel hulls' corners, and sets that must
    fall back (repeated x, a corner from another set, an empty set)."""
    from fracture import kernel

    sets, extents, _ = _noisy_point_sets()
    rng = np.random.default_rng(3)
    moved = [_pushed_before(p, p.mean(axis=0), e, rng) for p, e in zip(sets, extents, strict=True)]
    corners = [kernel.hull_mesh(m)[0] for m in moved]
    tied = sets[0].copy()
    tied[1, 0] = tied[0, 0]
    point_sets = [*moved, tied, moved[1], np.zeros((0, 3)), moved[2]]
    corner_sets = [*corners, tied[[1, 0, 5]], corners[0][:3], np.zeros((0, 3)), corners[2][::-1]]
    now = collision._which_points(point_sets, corner_sets)
    before = _which_points_before(point_sets, corner_sets)
    assert now[-4] is not None and now[-3] is None and now[-1] is not None
    assert all(
        (a is None and b is None) or (a is not None and np.array_equal(a, b)) for a, b in zip(now, before, strict=True)
    )


def test_surfaces_checked_together_give_their_volumes() -> None:
    """``_holds_many``'s volumes are ``geometry.volume`` of each surface, bit for bit."""
    from fracture import kernel
    from fracture.geometry import volume

    sets, extents, tested = _noisy_point_sets()
    surfaces = [kernel.hull_mesh(p) for p in sets]
    _, _, volumes = collision._holds_many(sets, surfaces, extents, tested)
    assert volumes == [volume(p, f) for p, f in surfaces]


def _cluster_many_before(items: list, ks: list) -> list:  # type: ignore[type-arg]
    """``_cluster_many`` as it was: chunks of up to 1 << 22 padded facets × directions, fresh arrays
    each round."""
    out: list = [np.zeros((0, 3))] * len(items)  # type: ignore[type-arg]
    chunk: list[int] = []
    widest = 0

    def run(chunk: list[int]) -> None:
        part = [items[j] for j in chunk]
        counts = np.array([min(ks[j], len(items[j][0])) for j in chunk], dtype=np.int64)
        p, m, k = len(part), max(len(u) for u, _ in part), int(counts.max(initial=0))
        if k == 0 or m == 0:
            return
        unit, area = np.zeros((p, m, 3)), np.zeros((p, m))
        for j, (u, a) in enumerate(part):
            unit[j, : len(u)], area[j, : len(a)] = u, a
        rows = np.arange(p)
        centres = np.empty((p, k, 3))
        centres[:, 0] = unit[rows, np.argmax(area, axis=1)]
        nearest = collision._along(unit, centres[:, 0])
        for s in range(1, k):
            score = area * (1.0 - nearest)
            far = np.argmax(score, axis=1)
            centres[:, s] = np.where((score[rows, far] > 0)[:, None], unit[rows, far], centres[:, 0])
            nearest = np.maximum(nearest, collision._along(unit, centres[:, s]))
        for j, c in zip(chunk, [centres[j, : counts[j]] for j in range(p)], strict=True):
            out[j] = c

    for i in sorted(range(len(items)), key=lambda i: (len(items[i][0]), i)):
        widest = max(widest, ks[i], 1)
        if chunk and len(items[i][0]) * widest * (len(chunk) + 1) > 1 << 22:
            run(chunk)
            chunk, widest = [], max(ks[i], 1)
        chunk.append(i)
    if chunk:
        run(chunk)
    return out


def test_directions_in_small_chunks_are_the_directions_of_before(monkeypatch: pytest.MonkeyPatch) -> None:
    """The directions picked for a noisy job's pieces and a flat one's, in chunks small enough to
    stay in cache (here smaller still: many chunks), are those picked in the large chunks of before
    (all these in one), bit for bit."""
    pieces = _job_pieces("sphere", 40, noisy=True) + _job_pieces("torus", 30, noisy=False)
    shapes = collision.piece_shapes(pieces)
    for max_vertices, chunk in ((64, collision._CLUSTER_CHUNK), (64, 1 << 13), (16, 1 << 11), (32, 1 << 14)):
        monkeypatch.setattr(collision, "_CLUSTER_CHUNK", chunk)
        todo = [p for p in (collision._plan(s, max_vertices) for s in shapes) if isinstance(p, collision._Plan)]
        assert len(todo) >= 20
        items, ks = [(p.unit, p.area) for p in todo], [p.free for p in todo]
        now, before = collision._cluster_many(items, ks), _cluster_many_before(items, ks)
        assert all(np.array_equal(a, b) for a, b in zip(now, before, strict=True))


def test_unique_ints_is_numpys_unique() -> None:
    rng = np.random.default_rng(11)
    for n, top in ((0, 5), (1, 5), (2, 1), (84, 40), (9000, 10**7), (500, 3)):
        values = rng.integers(-top, top + 1, n)
        got, want = unique_ints(values), np.unique(values)
        assert got.dtype == want.dtype and np.array_equal(got, want)


def test_weld_by_piece_when_vertices_share_the_hashs_high_bits(monkeypatch: pytest.MonkeyPatch) -> None:
    """Neighbouring floats (only their lowest bits differ) under a hash that keeps them apart only
    in its low bits: the sorted high bits tie for different vertices, and the whole hash's order
    must still give each vertex its class's first; with no hash at all, every vertex ties."""
    rng = np.random.default_rng(5)
    xs = [1.0]  # 64 floats one ulp apart
    for _ in range(63):
        xs.append(float(np.nextafter(xs[-1], 2.0)))
    positions = np.zeros((400, 3))
    positions[:, 0] = np.array(xs)[rng.integers(0, 64, 400)]
    positions[:, 1] = rng.integers(0, 2, 400).astype(np.float64)
    owner = rng.integers(0, 3, 400).astype(np.int64)
    first, inverse = exact_classes(np.hstack([positions, owner[:, None].astype(np.float64)]))
    want = first[inverse]
    for multipliers in ((1, 1, 1, 1), (0, 0, 0, 0)):
        monkeypatch.setattr(geometry, "_HASH_MULTIPLIERS", multipliers)
        assert np.array_equal(collision.weld_by_piece(positions, owner), want)

"""The noisy cells' tiling against the flat cells: the same Voronoi planes, bit for bit.

``tiling.voronoi_tiling`` promises that each face between two sites lies on the plane that
``cells.voronoi_cells`` gives the same two sites (the same floats): the noisy path and the flat
one must agree on where a crack is before noise moves it.
"""

from __future__ import annotations

import contextlib
import copy
import itertools
from collections.abc import Callable, Iterator

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fracture.cells import voronoi_cells, voronoi_guards
from fracture.errors import EngineError
from fracture.patterns import PATTERNS, Placement
from fracture.tiling import BOX, Face, Tiling, box_tiling, voronoi_tiling


def _planes_agree(sites: np.ndarray) -> int:
    """How many faces between two sites the check compared (it fails on the first that differs)."""
    lo, hi = sites.min(axis=0) - 0.5, sites.max(axis=0) + 0.5
    tiling = voronoi_tiling(sites, voronoi_guards(lo, hi), float(np.max(hi - lo)))
    cells = {c.index: c for c in voronoi_cells(sites, lo, hi)}
    compared = 0
    for face in tiling.faces:
        if face is None or face.b == BOX:
            continue
        cell = cells[face.a]
        slots = np.flatnonzero(cell.neighbours == face.b)
        if not len(slots):
            continue  # a neighbour across the box's edge only: the flat cell was clipped before it
        j = int(slots[0])
        assert np.array_equal(cell.normals[j], face.normal), (face.a, face.b, cell.normals[j] - face.normal)
        assert cell.offsets[j] == face.offset, (face.a, face.b, cell.offsets[j] - face.offset)
        compared += 1
    return compared


@settings(max_examples=25, deadline=None, derandomize=True, database=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    count=st.integers(3, 80),
    stretch=st.sampled_from([(1.0, 1.0, 1.0), (10.0, 0.1, 1.0), (1e-3, 1e-3, 1e-3)]),
    # (the engine hands the tiling coordinates about the mesh's own origin: Surface.origin)
    shift=st.sampled_from([0.0, 1.0, 1e3]),
)
def test_tiling_faces_lie_on_the_flat_cells_planes(seed: int, count: int, stretch: tuple, shift: float) -> None:
    rng = np.random.default_rng(seed)
    sites = rng.uniform(-1.0, 1.0, (count, 3)) * np.array(stretch) + shift
    assert _planes_agree(sites) > 0


def test_tiling_planes_on_a_lattice() -> None:
    axis = np.linspace(-1.0, 1.0, 4)
    lattice = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
    assert _planes_agree(lattice + np.random.default_rng(3).normal(0.0, 1e-6, lattice.shape)) > 50


@settings(max_examples=25, deadline=None, derandomize=True, database=None)
@given(seed=st.integers(0, 2**32 - 1), count=st.integers(0, 200))
def test_ring_means_are_the_rings_own_means(seed: int, count: int) -> None:
    """``geometry.ring_means`` (the faces' centres of the noisy path) gives each ring's
    ``mean(axis=0)``, bit for bit (``np.add.reduceat`` would not)."""
    from fracture.geometry import ring_means

    rng = np.random.default_rng(seed)
    points = rng.normal(size=(500, 3)) * np.array([1.0, 1e3, 1e-3])
    rings = [[int(v) for v in rng.integers(0, 500, int(rng.integers(3, 12)))] for _ in range(count)]
    means, lengths, first, ring_pts = ring_means(points, rings)
    assert means.shape == (count, 3) and lengths.tolist() == [len(r) for r in rings]
    for k, ring in enumerate(rings):
        assert np.array_equal(means[k], points[ring].mean(axis=0))
        assert np.array_equal(ring_pts[first[k] : first[k] + lengths[k]], points[ring])


# ---------------------------------------------------------------------------------------------
# split against the code it replaced: the same tiling afterwards, field by field


def _ref_split(
    self: Tiling,
    normal: np.ndarray,
    offset: float,
    keep_far: bool = True,
    cap_neighbour: int | None = None,
    cap_gap: float = 0.0,
) -> None:
    """``Tiling.split`` as it was before the keep_far=False path and the face rows (a reference)."""
    normal = np.asarray(normal, dtype=np.float64)
    pts = self._points_array()
    s = pts @ normal - offset
    eps = 1e-12 * self.scale
    sign = np.where(s > eps, 1, np.where(s < -eps, -1, 0))
    n_old = len(sign)
    beyond, before = bool((sign > 0).any()), bool((sign < 0).any())
    if not beyond or (not before and keep_far):
        return
    crossing, far_only, face_lo, face_hi = _ref_sides(self, sign, keep_far)
    if not crossing and not far_only:
        return
    next_id = max(self.cells) + 1 if self.cells else 0
    far_of: dict[int, int] = {}
    for c in crossing:
        far_of[c] = next_id
        next_id += 1
    cut_vertex: dict[tuple[int, int], int] = {}

    def cut(u: int, v: int) -> int:
        key = (u, v) if u < v else (v, u)
        w = cut_vertex.get(key)
        if w is None:
            lo, hi = key
            t = s[lo] / (s[lo] - s[hi])
            w = self.add_point(pts[lo] + t * (pts[hi] - pts[lo]))
            cut_vertex[key] = w
        return w

    faces_of = sorted({fid for c in crossing for fid in self.cells[c]})
    for fid in faces_of:
        face = self.faces[fid]
        assert face is not None
        a_near, b_near = face.a, face.b
        a_far = far_of.get(face.a, face.a)
        b_far = far_of.get(face.b, face.b) if face.shared and face.b != BOX else face.b
        if face_lo[fid] < 0 < face_hi[fid]:
            near, far = [], []
            k = len(face.ring)
            for i in range(k):
                u, v = face.ring[i], face.ring[(i + 1) % k]
                if sign[u] <= 0:
                    near.append(u)
                if sign[u] >= 0:
                    far.append(u)
                if sign[u] * sign[v] < 0:
                    w = cut(u, v)
                    near.append(w)
                    far.append(w)
            self.drop_face(fid)
            self.add_face(Face(near, face.normal, face.offset, a_near, b_near, face.shared, face.gap))
            self.add_face(Face(far, face.normal, face.offset, a_far, b_far, face.shared, face.gap))
        elif face_hi[fid] > 0 and (a_far != face.a or b_far != face.b):
            self.drop_face(fid)
            self.add_face(Face(face.ring, face.normal, face.offset, a_far, b_far, face.shared, face.gap))
    for c in crossing:
        nxt: dict[int, int] = {}
        for fid in self.cells[c]:
            ring, _, _ = self.oriented(fid, c)
            k = len(ring)
            for i in range(k):
                u, v = ring[i], ring[(i + 1) % k]
                if (u >= n_old or sign[u] == 0) and (v >= n_old or sign[v] == 0):
                    nxt[v] = u
        cap = _ref_chain(nxt)
        if cap is None:
            raise EngineError("splitting a cell by a plane: its cut is not one loop")
        across = far_of[c] if cap_neighbour is None else cap_neighbour
        self.add_face(Face(cap, normal.copy(), float(offset), c, across, shared=cap_neighbour is None, gap=cap_gap))
    for c in crossing:
        self.site.setdefault(far_of[c], self.site.get(c, np.zeros(3)))
    if not keep_far:
        for c in [far_of[c] for c in crossing] + far_only:
            _ref_drop_cell(self, c)


def _ref_sides(self: Tiling, sign: np.ndarray, keep_far: bool) -> tuple[list[int], list[int], np.ndarray, np.ndarray]:
    pairs = [(fid, f) for fid, f in enumerate(self.faces) if f is not None]
    ids = [fid for fid, _ in pairs]
    live = [f for _, f in pairs]
    if not live:
        return [], [], np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    lengths = np.fromiter((len(f.ring) for f in live), dtype=np.int64, count=len(live))
    total = int(lengths.sum())
    rings = np.fromiter(itertools.chain.from_iterable(f.ring for f in live), dtype=np.int64, count=total)
    starts = np.cumsum(lengths) - lengths
    face_min = np.minimum.reduceat(sign[rings], starts)
    face_max = np.maximum.reduceat(sign[rings], starts)
    a = np.fromiter((f.a for f in live), dtype=np.int64, count=len(live))
    b = np.fromiter((f.b if f.shared else BOX for f in live), dtype=np.int64, count=len(live))
    top = max(self.cells) + 1 if self.cells else 0
    lo = np.full(top, 2, dtype=np.int64)
    hi = np.full(top, -2, dtype=np.int64)
    two = b != BOX
    np.minimum.at(lo, a, face_min)
    np.maximum.at(hi, a, face_max)
    np.minimum.at(lo, b[two], face_min[two])
    np.maximum.at(hi, b[two], face_max[two])
    crossing, far_only = [], []
    for c in sorted(self.cells):
        if lo[c] < 0 < hi[c]:
            crossing.append(c)
        elif hi[c] > 0 and not keep_far:
            far_only.append(c)
    by_id_lo = np.zeros(len(self.faces), dtype=np.int64)
    by_id_hi = np.zeros(len(self.faces), dtype=np.int64)
    by_id_lo[ids] = face_min
    by_id_hi[ids] = face_max
    return crossing, far_only, by_id_lo, by_id_hi


def _ref_drop_cell(self: Tiling, cell: int) -> None:
    for fid in sorted(self.cells.pop(cell, set())):
        face = self.faces[fid]
        if face is None:
            continue
        other = face.b if face.a == cell else face.a
        if other == BOX or other not in self.cells or not face.shared:
            self.drop_face(fid)
            continue
        ring, normal, offset = self.oriented(fid, other)
        self.faces[fid] = Face(ring, normal, offset, other, BOX, True, face.gap)
    self.site.pop(cell, None)


def _ref_chain(nxt: dict[int, int]) -> list[int] | None:
    if len(nxt) < 3:
        return None
    start = min(nxt)
    loop = [start]
    u = nxt[start]
    while u != start:
        if u not in nxt or len(loop) > len(nxt):
            return None
        loop.append(u)
        u = nxt[u]
    return loop if len(loop) == len(nxt) else None


@contextlib.contextmanager
def _reference() -> Iterator[None]:
    """Every split (clip_box, clip_around, shrunk, the slice pattern) by the reference code."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(Tiling, "split", _ref_split)
        patch.setattr(Tiling, "_drop_cell", _ref_drop_cell)
        yield


def _same_tiling(x: Tiling, y: Tiling) -> int:
    """Fails where the two differ in any point's floats, any slot of ``faces``, any cell's faces
    (as sets, and in their iteration order) or any site; the faces compared."""
    assert x.scale == y.scale
    assert len(x.points) == len(y.points)
    assert np.asarray(x.points).tobytes() == np.asarray(y.points).tobytes()
    assert len(x.faces) == len(y.faces)
    live = 0
    for fid, (f, g) in enumerate(zip(x.faces, y.faces, strict=True)):
        assert (f is None) == (g is None), fid
        if f is None or g is None:
            continue
        assert (f.ring, f.a, f.b, f.shared) == (g.ring, g.a, g.b, g.shared), (fid, f, g)
        assert f.normal.dtype == g.normal.dtype and f.normal.tobytes() == g.normal.tobytes(), fid
        assert (type(f.offset), f.offset, type(f.gap), f.gap) == (type(g.offset), g.offset, type(g.gap), g.gap), fid
        live += 1
    assert list(x.cells) == list(y.cells)
    for c in x.cells:
        assert x.cells[c] == y.cells[c], c
        assert list(x.cells[c]) == list(y.cells[c]), c
    assert list(x.site) == list(y.site)
    for c in x.site:
        assert np.asarray(x.site[c]).tobytes() == np.asarray(y.site[c]).tobytes(), c
    return live


def _both(tiling: Tiling, work: Callable[[Tiling], Tiling | None]) -> tuple[Tiling, Tiling]:
    """``work`` on two copies of ``tiling``, by the reference split and by the new; their results
    (the copy itself where ``work`` returns None) after checking they are the same."""
    old, new = copy.deepcopy(tiling), copy.deepcopy(tiling)
    with _reference():
        old_out = work(old) or old
    new_out = work(new) or new
    assert _same_tiling(old_out, new_out) > 0
    return old_out, new_out


def _cloud(rng: np.random.Generator, count: int, centre: np.ndarray, radius: float) -> np.ndarray:
    d = rng.normal(size=(count, 3))
    return np.asarray(centre + radius * d / np.linalg.norm(d, axis=1, keepdims=True), dtype=np.float64)


@settings(max_examples=12, deadline=None, derandomize=True, database=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    count=st.integers(4, 70),
    stretch=st.sampled_from([(1.0, 1.0, 1.0), (5.0, 0.2, 1.0), (1e-3, 1e-3, 1e-3)]),
    pad=st.sampled_from([0.0, 0.05]),
    gap=st.sampled_from([0.0, 0.02]),
)
def test_clip_around_and_gaps_as_before(seed: int, count: int, stretch: tuple, pad: float, gap: float) -> None:
    """Voronoi tilings of random sites clipped by clip_around's 26 planes, then shrunk by a gap
    (each cell clipped on its own by its faces moved in), then clipped to a box: the new split
    leaves each the same tiling as the old one."""
    rng = np.random.default_rng(seed)
    scale = np.array(stretch)
    sites = rng.uniform(-1.0, 1.0, (count, 3)) * scale
    lo, hi = sites.min(axis=0) - 0.5 * scale, sites.max(axis=0) + 0.5 * scale
    tiling = voronoi_tiling(sites, voronoi_guards(lo, hi), float(np.max(hi - lo)))
    mesh = _cloud(rng, 500, 0.5 * (lo + hi), 0.6 * float(np.min(hi - lo))) * (scale / scale.max())
    _, clipped = _both(tiling, lambda t: t.clip_around(mesh, pad * float(np.max(scale))))
    if gap:
        _both(clipped, lambda t: t.shrunk(gap * float(np.max(scale))))
    box_lo, box_hi = 0.6 * lo + 0.4 * hi, 0.4 * lo + 0.6 * hi
    _both(clipped, lambda t: t.clip_box(box_lo, box_hi))


def test_planes_through_vertices_as_before() -> None:
    """A lattice's Voronoi cells, cut by planes through their vertices and faces: faces on the
    plane, cells wholly beyond it (dropped, their on-plane faces made outer ones) and cells that
    only touch it, kept and cut alike."""
    axis = np.linspace(-1.0, 1.0, 5)
    sites = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
    lo, hi = np.full(3, -1.5), np.full(3, 1.5)
    tiling = voronoi_tiling(sites, voronoi_guards(lo, hi), 3.0)
    # 0.25 and 0.75: the cells' faces; 0.5: through edges and vertices diagonally
    _, boxed = _both(tiling, lambda t: t.clip_box(np.array([-0.75, -1.25, -0.25]), np.array([0.25, 0.75, 1.0])))
    diagonal = np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0)
    _, cut = _both(boxed, lambda t: t.split(diagonal, float(diagonal @ np.array([0.25, 0.25, 0.0])), keep_far=False))
    _both(cut, lambda t: t.split(np.array([0.0, 0.0, 1.0]), 0.25, keep_far=True))
    _both(cut, lambda t: t.shrunk(0.1))
    points = np.array([[x, y, z] for x in (-0.6, 0.1) for y in (-1.1, 0.6) for z in (-0.1, 0.9)])
    _both(cut, lambda t: t.clip_around(points, 0.0))


@pytest.mark.parametrize("gap", [0.0, 0.03])
@pytest.mark.parametrize("counts", [[3, 1, 1], [2, 3, 2]])
def test_slice_pattern_as_before(counts: list[int], gap: float) -> None:
    """The slice pattern's arrangement (a split per plane, keeping both sides), its gaps, and
    the arrangement clipped."""
    from fracture.options import SliceParams

    pattern = PATTERNS["slice"]
    assert pattern.tile is not None
    place = Placement(np.array([0.1, -0.2, 0.05]), 0.9, np.eye(3))
    lo, hi = np.array([-1.0, -0.8, -1.2]), np.array([1.1, 0.9, 1.0])
    params = SliceParams(counts=counts, angle_jitter=10.0, offset_jitter=0.3)
    assert pattern.tile is not None
    tile = pattern.tile
    with _reference():
        old = tile(params, np.random.default_rng(7), place, lo, hi, gap)
    new = tile(params, np.random.default_rng(7), place, lo, hi, gap)
    assert _same_tiling(old, new) > 0
    if gap == 0:
        mesh = _cloud(np.random.default_rng(8), 300, np.zeros(3), 0.8)
        _both(new, lambda t: t.clip_around(mesh, 0.01))


@pytest.mark.parametrize("mortar", [0.0, 0.02])
def test_brick_pattern_clipped_as_before(mortar: float) -> None:
    """Bricks (T-junctions in their rings; with mortar, faces that are their own cell's alone)
    clipped by the 26 planes, a box, and planes kept on both sides."""
    from fracture.options import BrickParams

    pattern = PATTERNS["brick"]
    assert pattern.tile is not None
    rotation = np.linalg.qr(np.random.default_rng(2).normal(size=(3, 3)))[0]
    place = Placement(np.array([0.05, 0.1, -0.1]), 1.0, rotation)
    lo, hi = np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0])
    tiling = pattern.tile(
        BrickParams(size=[0.6, 0.3, 0.4], mortar=mortar), np.random.default_rng(3), place, lo, hi, 0.0
    )
    mesh = _cloud(np.random.default_rng(4), 400, np.zeros(3), 0.7)
    _, clipped = _both(tiling, lambda t: t.clip_around(mesh, 0.02))
    _both(clipped, lambda t: t.clip_box(np.full(3, -0.5), np.full(3, 0.45)))
    tilt = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    _both(clipped, lambda t: t.split(tilt, 0.1, keep_far=True))


def test_a_box_cut_by_many_planes_as_before() -> None:
    """One box cut by planes kept on both sides, then clipped: many cells, many slots emptied
    and reused faces replaced (the rows kept between splits must follow every change)."""
    rng = np.random.default_rng(11)
    tiling = box_tiling(np.full(3, -1.0), np.full(3, 1.0))
    normals = rng.normal(size=(12, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    offsets = rng.uniform(-0.5, 0.5, 12)

    def work(t: Tiling) -> None:
        for k in range(8):
            t.split(normals[k], float(offsets[k]), keep_far=True)
        for k in range(8, 12):
            t.split(normals[k], float(offsets[k]), keep_far=False)
        t.clip_around(rng_points, 0.0)

    rng_points = _cloud(np.random.default_rng(12), 200, np.zeros(3), 0.9)
    _both(tiling, work)

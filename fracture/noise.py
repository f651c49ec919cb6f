"""Noisy cracks: each crack between two cells becomes one displaced surface, shared by both.

Why the pieces stay exact (closed, no overlap, volumes summing to the input's):

- Each face F of a tiling (``tiling.py``: the Voronoi ridge, one polygon for both cells) is
  meshed on its own, with every edge subdivided by its two end vertices alone (the lower id
  first), so all faces meet conformingly and the cells' meshes are closed by index.
- Only interior vertices x of F move, along F's normal n (out of the lower cell i, towards j),
  by t(x). Moved into cell i (t < 0), the point stays in F's closest-plane region of i,
  R_F = {p in i : dist(p, F) <= dist(p, G) for every other plane G of i}, iff
  |t| <= dist_G(x) / (1 - n_G · n) for every G (the bisector of F and G); moved into j, the
  same with j's planes. We keep half of that bound. Every R_F is convex, different faces'
  regions have disjoint interiors, and a displaced face is a height field over F inside its
  region: so every noisy cell is a closed surface that does not touch itself. On F's border
  dist_G = 0 for a neighbouring G: the displacement is 0 there and cracks join watertight
  where three or more cells meet.
- Both cells use the same vertices (opposite windings), so the noisy cells still tile space.
- A face is meshed only as finely as its noise needs (``_spacings``, at most ``detail`` per cell)
  and simplified where it is nearly flat (``_simplify_faces``): its border points all stay, its
  other points are still points of F moved along n within the bound above, and its mesh is a
  counter-clockwise height field over F, which is all this argument uses.

The displacement is fractal gradient noise (``octaves`` octaves of Perlin's improved noise,
seeded from the job's seed), ``amplitude`` × the mean cell size at its peaks, clamped as above,
and then slope-limited: no triangle of a crack is tilted more than 30° from the crack's plane
(``MAX_SLOPE``), so the cut faces' planar UVs stretch by at most 1/cos 30° (15%) anywhere.
Faces towards the outside (``BOX``) stay flat. A face moved in by a gap (``Tiling.shrunk``)
belongs to its cell alone: it moves into its cell as above and out by at most a quarter of the
gap, so it never leaves its own unshrunk cell and pieces never meet.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from . import kernel
from .geometry import cross, dense_labels, exact_classes, plane_frame, ragged_arange, ring_means, unique_ints
from .model import F64, I64
from .options import NoiseOptions
from .tiling import BOX, Face, Tiling

#: the steepest a crack may rise over its plane (tan 30°): its planar UVs stretch by at most 15%
MAX_SLOPE = math.tan(math.radians(30.0))
#: the share of the distance to a face's bisectors that its displacement may use
SAFETY = 0.5
#: a crack whose displacement came out under this share of what was asked is noted in the manifest
_NOTE_BELOW = 0.75
#: a crack is subdivided more coarsely than cell / ``detail`` (h) while its flat triangles would
#: stay within this share of h of its displacement (``_spacings``), up to 4 h (``_STEPS``)
DEVIATION = 0.125
#: a crack's border is cut this many times coarser than its inside: the displacement is 0 along
#: it, so its points only set where the triangles next to it meet it (and are kept by every face)
_BORDER = 2.0
#: the displaced faces' quadric edge collapses stop at (this × the tolerance)² (``_simplify_faces``);
#: a face whose result does not hold tries the next, and keeps its fine mesh after the last
_QUADRICS = (2.0, 0.5)
#: the simplifier's lossless threshold (``Simplify.h``: DBL_EPSILON), in its squared units
_EPSILON = float(np.finfo(np.float64).eps)
#: the spacings tried, as multiples of h
_STEPS = (1.0, 1.25, 1.5, 1.75, 2.0, 2.5, 3.0, 4.0)
#: the side of the patch, in mean cell sizes, on which the noise's interpolation error is measured
_PATCH = 1.0

# the 12 edge directions of the cube (Perlin's improved noise), 16 entries so a hash picks one
_GRADIENTS = np.array(
    [
        (1, 1, 0),
        (-1, 1, 0),
        (1, -1, 0),
        (-1, -1, 0),
        (1, 0, 1),
        (-1, 0, 1),
        (1, 0, -1),
        (-1, 0, -1),
        (0, 1, 1),
        (0, -1, 1),
        (0, 1, -1),
        (0, -1, -1),
        (1, 1, 0),
        (-1, 1, 0),
        (0, -1, 1),
        (0, -1, -1),
    ],
    dtype=np.float64,
)
_GX, _GY, _GZ = (np.ascontiguousarray(_GRADIENTS[:, k]) for k in range(3))
#: the standard deviation of one octave of the gradient noise (measured over 200k points)
_OCTAVE_STD = 0.2725
#: noise of unit variance is squashed by tanh(x / _SOFT): |x| > 0.82 (two points in five) gives
#: over half the amplitude, the peaks of a crack (1.5 to 2.5 sigma) reach 0.75 to 0.95 of it
_SOFT = 1.5


class Fbm:
    """Seeded fractal gradient noise: ``octaves`` octaves, each twice the frequency and half the
    amplitude of the one before, scaled to unit variance and squashed into (-1, 1)."""

    def __init__(self, seed: int, octaves: int, frequency: float) -> None:
        rng = np.random.default_rng([seed, 0x6E6F697365])  # a stream of its own: "noise"
        perm = rng.permutation(256).astype(np.int64)
        self._perm = np.concatenate([perm, perm])
        self._shift = rng.uniform(0.0, 256.0, size=(octaves, 3))  # octaves do not share a lattice
        self._octaves = octaves
        self._frequency = frequency

    def __call__(self, p: F64) -> F64:
        """Noise at points ``p`` (n, 3) given in units of the mean cell size."""
        total = np.zeros(len(p))
        for o in range(self._octaves):
            total += 0.5**o * self._noise(p * (self._frequency * 2.0**o) + self._shift[o])
        # octaves are independent: the sum's deviation is the root of the squared weights'
        std = _OCTAVE_STD * math.sqrt(sum(0.25**o for o in range(self._octaves)))
        return np.asarray(np.tanh(total / (std * _SOFT)), dtype=np.float64)

    def _noise(self, p: F64) -> F64:
        cell = np.floor(p)
        f = p - cell
        i = cell.astype(np.int64) & 255
        u = f * f * f * (f * (f * 6.0 - 15.0) + 10.0)
        perm = self._perm
        fx, fy, fz = f[:, 0], f[:, 1], f[:, 2]
        corners = []
        for dx in (0, 1):
            hx = perm[i[:, 0] + dx] + i[:, 1]  # the hash is perm[perm[perm[x] + y] + z]: shared per axis
            for dy in (0, 1):
                hxy = perm[hx + dy] + i[:, 2]
                for dz in (0, 1):
                    h = perm[hxy + dz] & 15
                    # the gradient's dot with the offset from this corner
                    corners.append(_GX[h] * (fx - dx) + _GY[h] * (fy - dy) + _GZ[h] * (fz - dz))
        # trilinear blend of the 8 corner values by the faded coordinates
        c = corners
        x0 = c[0] + u[:, 2] * (c[1] - c[0])
        x1 = c[2] + u[:, 2] * (c[3] - c[2])
        x2 = c[4] + u[:, 2] * (c[5] - c[4])
        x3 = c[6] + u[:, 2] * (c[7] - c[6])
        y0 = x0 + u[:, 1] * (x1 - x0)
        y1 = x2 + u[:, 1] * (x3 - x2)
        out = y0 + u[:, 0] * (y1 - y0)
        return out


@dataclass
class CellMeshes:
    """Every cell's own closed mesh and the largest displacement of each of its faces.

    surfaces     : cell -> (vertices (n, 3), triangles (m, 3), each triangle's face (m,)), counter-
                   clockwise outwards; faces numbered in the cell's sorted face-id order
    displacement : cell -> (p,) per face of the cell, in sorted face-id order
    notes        : for the manifest
    """

    surfaces: dict[int, tuple[F64, I64, I64]]
    displacement: dict[int, F64]
    notes: list[str]
    #: every vertex of the faces' meshes (global keys), where it lies and where it lay before the noise
    moved: F64 = field(default_factory=lambda: np.zeros((0, 3)))
    flat: F64 = field(default_factory=lambda: np.zeros((0, 3)))
    #: face id -> its triangles (keys into ``moved``), counter-clockwise about the face's normal
    face_tris: dict[int, I64] = field(default_factory=dict)
    #: face id -> the largest distance its vertices moved (0: flat)
    face_dmax: dict[int, float] = field(default_factory=dict)


def cell_meshes(
    tiling: Tiling, noise: NoiseOptions | None, seed: int, cell_size: float, flat: set[int] | None = None
) -> CellMeshes:
    """The cells' meshes: faces between cells displaced by seeded noise (``noise``), or all flat.

    ``cell_size``: the mean cell size the noise's amplitude, frequency and detail are given in;
    ``flat``: faces to leave flat all the same (they lie off the mesh: nothing of them shows).
    """
    noisy = noise is not None and noise.amplitude > 0
    points = np.asarray(tiling.points, dtype=np.float64)
    skip = flat or set()
    faces = [(fid, f) for fid, f in enumerate(tiling.faces) if f is not None]
    wanted = np.array([noisy and f.b != BOX and fid not in skip for fid, f in faces], dtype=bool)
    spacing = np.full(len(faces), math.inf)
    h_min = cell_size / noise.detail if noise is not None and noisy else math.inf
    planes: Planes = {}
    todo = np.flatnonzero(wanted)
    if len(todo):
        assert noise is not None
        planes = _cell_planes(tiling)
        spacing[todo] = _spacings(tiling, points, planes, [faces[k] for k in todo], noise, seed, cell_size)
    border = _borders(points, [f.ring for _, f in faces], spacing)
    normals = np.array([f.normal for _, f in faces], dtype=np.float64).reshape(-1, 3)
    meshed = _mesh_faces(_ring_table(border, normals, todo, spacing[todo])) if len(todo) else {}

    # every face's own points after the tiling's and the borders': a flat face's centre (the hub
    # of its fan), a meshed face's inner points
    n_faces = len(faces)
    b_len = np.diff(border.face_start)
    own_len = np.ones(n_faces, dtype=np.int64)
    for k, (inner3, _) in meshed.items():
        own_len[k] = len(inner3)
    own_start = len(border.positions) + np.cumsum(own_len) - own_len
    # the fans of the flat faces, all at once: (hub, border point, the next one round the ring)
    flat_k = np.array([k for k in range(n_faces) if k not in meshed], dtype=np.int64)
    f_len = b_len[flat_k]
    f_at = np.repeat(border.face_start[flat_k], f_len) + ragged_arange(f_len)
    f_next = np.repeat(border.face_start[flat_k], f_len) + (ragged_arange(f_len) + 1) % np.repeat(f_len, f_len)
    fans = np.stack([np.repeat(own_start[flat_k], f_len), border.keys[f_at], border.keys[f_next]], axis=1)
    fan_start = np.cumsum(f_len) - f_len
    centres, _, _, _ = ring_means(points, [faces[k][1].ring for k in flat_k.tolist()])
    parts_pos: list[F64] = [border.positions]
    face_tris: dict[int, I64] = {}
    inner_keys: dict[int, I64] = {}  # displaced face -> keys of its moving vertices
    face_tri_list: list[I64] = []
    face_normal_list: list[F64] = []
    slot = 0
    for k, (fid, f) in enumerate(faces):
        mesh = meshed.get(k)
        if mesh is None:
            face_tris[fid] = fans[fan_start[slot] : fan_start[slot] + f_len[slot]]
            parts_pos.append(centres[slot : slot + 1])
            slot += 1
            continue
        b = border.keys[border.face_start[k] : border.face_start[k + 1]]
        inner3, tris = mesh
        start = int(own_start[k])
        keys = np.concatenate([b, np.arange(start, start + len(inner3), dtype=np.int64)])
        parts_pos.append(inner3)
        inner_keys[fid] = keys[len(b) :]
        face_tris[fid] = keys[tris]
        face_tri_list.append(face_tris[fid])
        face_normal_list.append(np.broadcast_to(f.normal, (len(tris), 3)))

    pos = np.vstack(parts_pos)
    disp = np.zeros(len(pos))
    notes: list[str] = []
    if inner_keys:
        assert noise is not None
        asked = _asked(tiling, pos, inner_keys, noise, seed, cell_size)
        bound_in, bound_out = _bounds(tiling, {fid: pos[keys] for fid, keys in inner_keys.items()}, planes)
        every_key = np.concatenate(list(inner_keys.values()))
        low = -SAFETY * np.concatenate([bound_in[fid] for fid in inner_keys])
        high = SAFETY * np.concatenate([bound_out[fid] for fid in inner_keys])
        disp[every_key] = np.clip(np.concatenate([asked[fid] for fid in inner_keys]), low, high)
        moving = np.zeros(len(pos), dtype=bool)
        moving[every_key] = True
        disp = _limit_slope(disp, moving, np.vstack(face_tri_list), np.vstack(face_normal_list), pos, MAX_SLOPE)
        want = float(sum(np.abs(t).sum() for t in asked.values()))
        got = float(np.abs(disp).sum())
        if want > 0 and got < _NOTE_BELOW * want:
            notes.append(
                f"noise: the cracks were displaced {got / want:.0%} as much as asked on average: they are held "
                "under 30° of slope (so their planar UVs stretch by 15% at most) and from folding where cells "
                "are thin; a lower frequency allows more displacement. Every piece is still closed"
            )
        pos, disp, face_tris, inner_keys = _simplify_faces(
            tiling, planes, pos, disp, face_tris, inner_keys, DEVIATION * h_min
        )
    moved = pos.copy()
    if inner_keys:
        # each moving point belongs to one face: moved along that face's normal, all at once
        moving_fids = list(inner_keys)
        counts = np.array([len(inner_keys[fid]) for fid in moving_fids], dtype=np.int64)
        all_keys = np.concatenate([inner_keys[fid] for fid in moving_fids])
        along = np.array([tiling.faces[fid].normal for fid in moving_fids], dtype=np.float64)  # type: ignore[union-attr]
        moved[all_keys] += disp[all_keys, None] * np.repeat(along.reshape(-1, 3), counts, axis=0)
        peak = np.zeros(len(moving_fids))
        np.maximum.at(peak, np.repeat(np.arange(len(moving_fids)), counts), np.abs(disp[all_keys]))
        face_dmax = dict(zip(moving_fids, peak.tolist(), strict=True))
    else:
        face_dmax = {}

    surfaces: dict[int, tuple[F64, I64, I64]] = {}
    displacement: dict[int, F64] = {}
    for c in sorted(tiling.cells):
        fids = sorted(tiling.cells[c])
        if not fids:
            continue
        tri = [face_tris[fid] if tiling.faces[fid].a == c else face_tris[fid][:, ::-1] for fid in fids]  # type: ignore[union-attr]
        keys = np.vstack(tri)
        used, local = dense_labels(keys, len(moved))
        which = np.repeat(np.arange(len(fids), dtype=np.int64), [len(t) for t in tri])
        surfaces[c] = (moved[used], local, which)
        displacement[c] = np.array([face_dmax.get(fid, 0.0) for fid in fids], dtype=np.float64)
    return CellMeshes(surfaces, displacement, notes, moved, pos, face_tris, face_dmax)


def _simplify_faces(
    tiling: Tiling,
    planes: Planes,
    pos: F64,
    disp: F64,
    face_tris: dict[int, I64],
    inner_keys: dict[int, I64],
    tol: float,
) -> tuple[F64, F64, dict[int, I64], dict[int, I64]]:
    """The displaced faces' meshes simplified where their surface is nearly flat: (flat positions,
    displacements, face triangles, each face's moving keys), with new keys for the moved vertices.

    Each face's mesh (a disc in its plane's frame, height = displacement) goes through quadric
    edge collapses (``fast_simplification``) that keep its border points, with the quadrics'
    threshold at (``_QUADRICS[0]`` × ``tol``)²: on the benchmark's sphere the simplified surface stays
    within ``tol`` of the fine one at every vertex taken away (tests/engine/test_engine_noise.py
    holds it within 2 ``tol``). What the argument of this module needs is checked again after:
    each new vertex is a point of its face moved along the normal, held within its bisector
    bounds and slope-limited (``_limit_slope``'s passes); a face any of whose new points that
    moves by more than a quarter of the threshold, or whose mesh is not counter-clockwise in its
    plane (a height field), keeps its fine mesh.
    """
    face_tris = dict(face_tris)
    inner_keys = dict(inner_keys)
    todo = sorted(inner_keys)
    for quadric in _QUADRICS:  # a face that failed tries again with a finer threshold
        if not todo:
            break
        pos, disp, done = _collapse(tiling, planes, pos, disp, face_tris, inner_keys, todo, quadric * tol)
        for f, (tris, keys) in done.items():
            face_tris[f], inner_keys[f] = tris, keys
        todo = [f for f in todo if f not in done]
    return pos, disp, face_tris, inner_keys


def _collapse(
    tiling: Tiling,
    planes: Planes,
    pos: F64,
    disp: F64,
    face_tris: dict[int, I64],
    inner_keys: dict[int, I64],
    fids: list[int],
    threshold: float,
) -> tuple[F64, F64, dict[int, tuple[I64, I64]]]:
    """One pass of ``_simplify_faces`` over the faces ``fids``: (flat positions and displacements,
    new vertices appended; per face that holds, its triangles and moving keys)."""
    import fast_simplification  # noisy cracks only

    n_keys = len(pos)
    sizes = np.array([len(face_tris[f]) for f in fids], dtype=np.int64)
    tri_face = np.repeat(np.arange(len(fids)), sizes)
    # every face a mesh of its own: a border point shared by faces is one vertex per face
    vertex, local = np.unique(tri_face[:, None] * n_keys + np.vstack([face_tris[f] for f in fids]), return_inverse=True)
    local = local.reshape(-1, 3)
    v_face, v_key = vertex // n_keys, vertex % n_keys
    normals = np.array([tiling.faces[f].normal for f in fids], dtype=np.float64)  # type: ignore[union-attr]
    across, up = plane_frame(normals)  # counter-clockwise in 2D is about the normal
    count = np.bincount(v_face, minlength=len(fids)).astype(np.float64)
    sums = [np.bincount(v_face, weights=pos[v_key, k], minlength=len(fids)) for k in range(3)]
    origin = np.asarray(np.stack(sums, axis=1) / count[:, None], dtype=np.float64)
    rel = pos[v_key] - origin[v_face]
    frame_xy = np.stack([np.einsum("ij,ij->i", rel, across[v_face]), np.einsum("ij,ij->i", rel, up[v_face])], axis=1)
    # the quadrics' threshold is the machine epsilon in the simplifier's units: its lossless mode
    # collapses every edge under that, pass after pass, and stops at the first pass that takes
    # none (5 to 10 passes here); the lossy mode with a fixed threshold (agg 0) ran all its 100
    # passes over every triangle after the last collapse (48k triangles: 120 ms against 73 ms)
    scale = math.sqrt(_EPSILON) / threshold
    points = np.column_stack([frame_xy, disp[v_key]]) * scale
    out_pts, out_tris, collapses = fast_simplification.simplify(
        points, local, lossless=True, preserve_border=True, return_collapses=True
    )
    gone = np.zeros(len(vertex), dtype=bool)
    gone[np.asarray(collapses, dtype=np.int64)[:, 1]] = True
    kept = np.flatnonzero(~gone)  # the simplifier numbers what is left in its input's order
    moving = np.zeros(n_keys, dtype=bool)
    moving[np.concatenate([inner_keys[f] for f in fids])] = True
    border = ~moving[v_key]
    if len(kept) != len(out_pts) or border[gone].any():
        return pos, disp, {}
    out_pts = np.asarray(out_pts, dtype=np.float64) / scale
    tris = kept[np.asarray(out_tris, dtype=np.int64)]
    # the kept vertices: border points as they were, inner ones as new keys where the simplifier put them
    inner = kept[~border[kept]]
    new_key = np.full(len(vertex), -1, dtype=np.int64)
    new_key[border] = v_key[border]
    new_key[inner] = n_keys + np.arange(len(inner))
    xy_new = out_pts[np.searchsorted(kept, inner)]
    f_in = v_face[inner]
    flat_new = origin[f_in] + xy_new[:, 0:1] * across[f_in] + xy_new[:, 1:2] * up[f_in]
    pos = np.vstack([pos, flat_new])
    disp = np.concatenate([disp, xy_new[:, 2]])
    face_of = v_face[tris[:, 0]]
    order = np.argsort(face_of, kind="stable")
    tris, face_of = tris[order], face_of[order]
    cuts = np.searchsorted(face_of, np.arange(len(fids) + 1))
    # the new points come face after face (kept in (face, key) order): each face's are one run
    runs = np.searchsorted(f_in, np.arange(len(fids) + 1)).tolist()
    new_inner = {fids[k]: n_keys + np.arange(runs[k], runs[k + 1]) for k in range(len(fids))}
    keyed = new_key[tris]
    # a face keeps its fine mesh where the simplified one does not hold: a new point well past its
    # bisector bounds or slope limit, or a triangle no longer counter-clockwise in the plane (not a
    # height field)
    bound_in, bound_out = _bounds(tiling, {f: pos[keys] for f, keys in new_inner.items() if len(keys)}, planes)
    # where the fine crack sat on its bound or its slope limit, the new surface may overshoot it a
    # little: held back to it, each new point by no more than a quarter of the threshold, or the
    # face keeps its fine mesh
    before = disp[n_keys:].copy()
    if len(bound_in):  # the runs in order cover every new point: one clip for all
        low = -SAFETY * np.concatenate(list(bound_in.values()))
        disp[n_keys:] = np.clip(disp[n_keys:], low, SAFETY * np.concatenate(list(bound_out.values())))
    moving_new = np.zeros(len(pos), dtype=bool)
    moving_new[n_keys:] = True
    held = _limit_slope(disp, moving_new, keyed, normals[face_of], pos, MAX_SLOPE, envelope=False)
    disp[n_keys:] = held[n_keys:]  # the fine meshes' points (fixed here, so zeroed in ``held``) stay
    change = np.zeros(len(fids))
    np.maximum.at(change, f_in, np.abs(disp[n_keys:] - before))
    xy_local = frame_xy.copy()  # per face's own vertex: a shared border point has one per face
    xy_local[inner] = xy_new[:, :2]
    a, b, c = xy_local[tris[:, 0]], xy_local[tris[:, 1]], xy_local[tris[:, 2]]
    twice = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    folded = (change > 0.25 * threshold) | (np.bincount(face_of, weights=twice <= 0, minlength=len(fids)) > 0)
    return (
        pos,
        disp,
        {f: (keyed[cuts[k] : cuts[k + 1]], new_inner[f]) for k, f in enumerate(fids) if not folded[k]},
    )


def _spacings(
    tiling: Tiling,
    points: F64,
    planes: Planes,
    faces: list[tuple[int, Face]],
    noise: NoiseOptions,
    seed: int,
    cell_size: float,
) -> F64:
    """How far apart each face's points are meant to be: the largest of ``_STEPS`` × h (h = cell
    / ``detail``) at which its flat triangles would stay within ``DEVIATION`` × h of its noise.

    A face's noise is the job's noise scaled to the face's room: the asked amplitude, held by how
    far its centre may move (``_bounds``) and by the slope limit from its border (its inradius ×
    0.7 ``MAX_SLOPE``, as ``_limit_slope`` rises). Small cracks and cracks whose cells leave them
    little room are meshed coarsely; a crack that takes the whole amplitude gets the spacing at
    which the noise's own interpolation error (``_interpolation_error``) fits the tolerance.
    """
    h = cell_size / noise.detail
    error = _noise_error(seed, noise.octaves, noise.frequency, noise.detail)
    # each face's centre (its ring's mean) and inradius about it (the least distance to an edge's
    # line), every face's ring at once: the ring's points summed in ring order, as ``mean`` does
    centres, ring_len, first, ring = ring_means(points, [f.ring for _, f in faces])
    face_of = np.repeat(np.arange(len(faces)), ring_len)
    edge = ring[first[face_of] + (ragged_arange(ring_len) + 1) % ring_len[face_of]] - ring
    arm = cross(edge, centres[face_of] - ring)
    # the normal's product face by face: a matrix-vector product of the same rows as before
    spans = zip(first.tolist(), ring_len.tolist(), faces, strict=True)
    off = np.concatenate([arm[a : a + k] @ f.normal for a, k, (_, f) in spans]) if faces else np.zeros(0)
    off = np.abs(off / np.maximum(np.linalg.norm(edge, axis=1), 1e-300))
    inradius = np.minimum.reduceat(off, first).tolist() if len(faces) else []
    where = {fid: centres[k][None] for k, (fid, _) in enumerate(faces)}
    bound_in, bound_out = _bounds(tiling, where, planes)
    room = np.array(
        [
            min(noise.amplitude * cell_size, SAFETY * float(bound_in[fid][0]), SAFETY * float(bound_out[fid][0]))
            for fid, _ in faces
        ]
    )
    room = np.minimum(room, 0.7 * MAX_SLOPE * np.array(inradius))
    steps = np.array(_STEPS) * h
    fits = room[:, None] * error[None, :] <= DEVIATION * h
    # a face keeps at least one inset ring (fewer than its inradius apart), else it would stay flat
    fits &= steps[None, :] < 0.9 * np.array(inradius)[:, None]
    fits[:, 0] = True  # h itself: ``detail`` is the finest a crack is ever meshed
    coarsest = np.cumprod(fits, axis=1).sum(axis=1) - 1  # the steps all fit up to it
    return np.asarray(steps[coarsest], dtype=np.float64)


@functools.lru_cache(maxsize=64)
def _noise_error(seed: int, octaves: int, frequency: float, detail: int) -> F64:
    """``_interpolation_error`` of the job's noise at ``_STEPS`` / ``detail``: a pure function of
    these four, kept for the next job that asks the same (the default seed is 0: most do)."""
    error = _interpolation_error(Fbm(seed, octaves, frequency), np.array(_STEPS) / detail)
    error.flags.writeable = False  # shared between jobs
    return error


def _interpolation_error(fbm: Fbm, spacings: F64) -> F64:
    """The largest difference between ``fbm`` and its linear interpolation over a grid of right
    triangles, per spacing (in mean cell sizes), on a patch ``_PATCH`` cells wide of a tilted
    plane: measured at the edges' midpoints and the triangles' centroids, where it peaks."""
    origin = np.array([0.37, 0.61, 0.29])
    e1 = np.array([0.8, 0.36, 0.48])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(e1, np.array([0.0, 0.0, 1.0]))
    e2 /= np.linalg.norm(e2)
    # every spacing's grid vertices and samples (midpoints, centroids), noise read in one call
    offsets = [(0.5, 0.0), (0.0, 0.5), (0.5, 0.5), (2 / 3, 1 / 3), (1 / 3, 2 / 3)]
    where, sizes = [], []
    for step in spacings.tolist():
        n = max(2, math.ceil(_PATCH / step))
        i, j = (g.reshape(-1, 1) for g in np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij"))
        where.append(origin + step * (i * e1 + j * e2))
        si, sj = (g.reshape(-1, 1) for g in np.meshgrid(np.arange(n), np.arange(n), indexing="ij"))
        where.extend(origin + step * ((si + di) * e1 + (sj + dj) * e2) for di, dj in offsets)
        sizes.append(n)
    values = fbm(np.vstack(where))
    out = np.zeros(len(spacings))
    at = 0
    for k, n in enumerate(sizes):
        v = values[at : at + (n + 1) ** 2].reshape(n + 1, n + 1)
        at += (n + 1) ** 2
        a, b, c, d = v[:-1, :-1], v[1:, :-1], v[1:, 1:], v[:-1, 1:]
        # each square split along its diagonal (a, c): the samples' linear values
        for linear in ((a + b) / 2, (a + d) / 2, (a + c) / 2, (a + b + c) / 3, (a + c + d) / 3):
            exact = values[at : at + n * n]
            at += n * n
            out[k] = max(out[k], float(np.abs(exact - linear.reshape(-1)).max()))
    return out


@dataclass
class _Borders:
    """Every face's border points, each edge subdivided by its two ends alone (the lower id
    first), so faces that share an edge share its points.

    positions  : (n, 3) the tiling's points, then the edges' inner points
    keys       : (b,) each border point (into ``positions``), face after face, in ring order
    place      : (b,) the edge of the face it lies on + how far along it (0 at the edge's start)
    face_start : (f + 1,) each face's border points in ``keys``
    """

    positions: F64
    keys: I64
    place: F64
    face_start: I64


def _borders(points: F64, rings: list[list[int]], spacing: F64) -> _Borders:
    """The faces' borders: an edge of a face is cut into pieces at most ``_BORDER`` × the face's
    ``spacing`` long (infinite: left whole), and so it is for every face that holds it (the
    finest wins)."""
    nv = len(points)
    ring_len = np.array([len(r) for r in rings], dtype=np.int64)
    ring_v = np.concatenate([np.asarray(r, dtype=np.int64) for r in rings]) if rings else np.zeros(0, np.int64)
    ring_start = np.concatenate([[0], np.cumsum(ring_len)])
    face_of = np.repeat(np.arange(len(rings)), ring_len)
    local = np.arange(len(ring_v)) - ring_start[face_of]
    u = ring_v
    v = ring_v[ring_start[face_of] + (local + 1) % np.maximum(ring_len[face_of], 1)]
    length = np.linalg.norm(points[v] - points[u], axis=1)
    # an unmeshed face's spacing is infinite: one piece per edge
    need = np.maximum(1.0, np.ceil(length / (_BORDER * spacing[face_of]))).astype(np.int64)
    edge_keys, edge_of = np.unique(np.minimum(u, v) * nv + np.maximum(u, v), return_inverse=True)
    edge_of = edge_of.reshape(-1)
    n_edge = np.ones(len(edge_keys), dtype=np.int64)
    np.maximum.at(n_edge, edge_of, need)
    # the edges' inner points, edge after edge in key order, from the lower id end
    extra = n_edge - 1
    base = nv + np.cumsum(extra) - extra
    which = np.repeat(np.arange(len(edge_keys)), extra)
    t = (ragged_arange(extra) + 1).astype(np.float64)
    lo, hi = points[edge_keys[which] // nv], points[edge_keys[which] % nv]
    inner = lo + (t / n_edge[which])[:, None] * (hi - lo)
    # each ring position: its vertex, then its edge's inner points from it towards the next
    n_here = n_edge[edge_of]
    of = np.repeat(np.arange(len(ring_v)), n_here)
    step = ragged_arange(n_here)
    n_of = n_here[of]
    along = np.where(u[of] < v[of], step - 1, n_of - step - 1)
    keys = np.where(step == 0, u[of], base[edge_of][of] + along)
    place = local[of] + step / n_of
    face_start = np.concatenate([[0], np.cumsum(np.bincount(face_of[of], minlength=len(rings)))])
    return _Borders(np.vstack([points, inner]), keys.astype(np.int64), place, face_start.astype(np.int64))


@dataclass
class _RingTable:
    """The faces to mesh, each in its own 2D frame, and their rings: the border (ring 0), then the
    border moved in by ``step``, 2 ``step``, ... (each inset ring given by its corners).

    face        : (f,) the index (in ``_Borders``) of each face to mesh
    centre      : (f, 3), frame (f, 2, 3): 2D point p is centre + p @ frame
    border_xy   : (b, 2), border_place (b,), border_face (b,): the faces' border points
    corners     : (c, 2) each face's corners, face_corner_start (f + 1,)
    ring_face   : (r,) the face of each inset ring (faces in order, rings inwards)
    cxy (q, 2), cedge (q,), cring (q,): each inset ring's corners, ring after ring: corner i starts
                 the face's edge ``cedge`` (the edges left at that depth)
    spacing     : (f,) how far apart each face's points are meant to be
    """

    face: I64
    centre: F64
    frame: F64
    border_xy: F64
    border_place: F64
    border_face: I64
    corners: F64
    face_corner_start: I64
    ring_face: I64
    cxy: F64
    cedge: I64
    cring: I64
    spacing: F64


def _ring_table(border: _Borders, normals: F64, todo: I64, h: F64) -> _RingTable:
    """Frames, borders and inset rings (evenly spaced about ``h`` (one per face) apart up to the
    inradius, so the last one is no sliver) of the faces ``todo``."""
    counts = border.face_start[todo + 1] - border.face_start[todo]
    at = np.repeat(border.face_start[todo], counts) + ragged_arange(counts)
    local_face = np.repeat(np.arange(len(todo)), counts)
    pts = border.positions[border.keys[at]]
    sums = np.stack([np.bincount(local_face, weights=pts[:, k], minlength=len(todo)) for k in range(3)], axis=1)
    centre = np.asarray(sums / counts[:, None], dtype=np.float64)
    n = normals[todo]
    frame = np.stack(plane_frame(n), axis=1)  # counter-clockwise about the normal
    rel = pts - centre[local_face]
    xy = np.stack([np.einsum("ij,ij->i", rel, frame[local_face, k]) for k in range(2)], axis=1)
    place = border.place[at]
    is_corner = place == np.floor(place)
    corners = xy[is_corner]
    k_of = np.bincount(local_face[is_corner], minlength=len(todo))
    face_corner_start = np.concatenate([[0], np.cumsum(k_of)]).astype(np.int64)
    # each face's edges as lines n . p <= c (outward unit normals), and when each vanishes inwards
    nxt = np.arange(len(corners)) + 1
    last = face_corner_start[1:] - 1
    nxt[last] = face_corner_start[:-1]
    e = corners[nxt] - corners
    length = np.linalg.norm(e, axis=1)
    ok = length > 0
    safe = np.where(ok, length, 1.0)
    lines = np.stack([e[:, 1] / safe, -e[:, 0] / safe, np.zeros(len(e))], axis=1)
    lines[:, 2] = lines[:, 0] * corners[:, 0] + lines[:, 1] * corners[:, 1]
    face_ok = np.bincount(np.repeat(np.arange(len(todo)), k_of), weights=~ok, minlength=len(todo)) == 0
    vanish, depth = _skeletons(lines, face_corner_start, np.flatnonzero(face_ok & (k_of >= 3)))
    count = np.where(depth > 0, np.ceil(depth / h), 0).astype(np.int64)
    rings = np.maximum(count - 1, 0)  # ring r at r * step, r = 1 .. count - 1
    step = np.where(count > 0, depth / np.maximum(count, 1), h)
    ring_face = np.repeat(np.arange(len(todo)), rings)
    ring_depth = (ragged_arange(rings) + 1) * step[ring_face]
    # (ring, edge) pairs: the edges still there at the ring's depth, in order; corner i of a ring
    # is where the edge before it (cyclically) meets edge i
    pair_ring = np.repeat(np.arange(len(ring_face)), k_of[ring_face])
    pair_edge = face_corner_start[ring_face][pair_ring] + ragged_arange(k_of[ring_face])
    alive = vanish[pair_edge] > ring_depth[pair_ring]
    pair_ring, pair_edge = pair_ring[alive], pair_edge[alive]
    first = np.flatnonzero(np.r_[True, pair_ring[1:] != pair_ring[:-1]])
    size = np.diff(np.append(first, len(pair_ring)))
    prev = np.arange(len(pair_ring)) - 1
    prev[first] = first + size - 1
    d = ring_depth[pair_ring]
    a, b = lines[pair_edge[prev]], lines[pair_edge]
    det = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    ca, cb = a[:, 2] - d, b[:, 2] - d
    with np.errstate(divide="ignore", invalid="ignore"):
        cxy = np.stack([(ca * b[:, 1] - cb * a[:, 1]) / det, (a[:, 0] * cb - b[:, 0] * ca) / det], axis=1)
    # a ring with fewer than three edges, or two that no longer turn left, closed up: fewer rings
    bad = (det <= 1e-15) | ~np.isfinite(cxy).all(axis=1)
    bad_ring = np.bincount(pair_ring, weights=bad, minlength=len(ring_face)) > 0
    bad_ring |= np.bincount(pair_ring, minlength=len(ring_face)) < 3
    # a face keeps its rings up to its first bad one
    first_bad = np.full(len(todo), np.iinfo(np.int64).max)
    np.minimum.at(first_bad, ring_face[bad_ring], np.flatnonzero(bad_ring))
    keep_ring = np.arange(len(ring_face)) < first_bad[ring_face]
    keep_pair = keep_ring[pair_ring]
    renumber = np.cumsum(keep_ring) - 1
    return _RingTable(
        face=todo,
        centre=centre,
        frame=frame,
        border_xy=xy,
        border_place=place,
        border_face=local_face,
        corners=corners,
        face_corner_start=face_corner_start,
        ring_face=ring_face[keep_ring],
        cxy=cxy[keep_pair],
        cedge=(pair_edge - face_corner_start[ring_face][pair_ring])[keep_pair],
        cring=renumber[pair_ring[keep_pair]],
        spacing=h,
    )


def _skeletons(lines: F64, start: I64, which: I64) -> tuple[F64, F64]:
    """When each edge of a convex polygon vanishes as all its edges move in at the same speed
    (the polygon's straight skeleton), and the depth at which the polygon closes up: the faces
    ``which`` (their edges ``start[f]`` up to ``start[f + 1]``), all at once; (vanish (c,), depth
    (f,)), 0 for the faces left out.

    ``lines``: per edge (nx, ny, c), outward unit normal, n . p <= c inside, counter-clockwise.
    Each step, every edge's length between its neighbours shrinks linearly with the depth: the
    first to reach zero leaves and its neighbours meet; the polygon closes when three edges are
    left, or two that no longer turn left become neighbours (a slot closes along its length).
    Every open polygon takes one step per pass, with the float operations, in the order, that
    stepping it alone took (the test holds it to that per-polygon loop bit for bit).
    """
    vanish = np.zeros(len(lines))
    depth_of = np.zeros(len(start) - 1)
    k = start[which + 1] - start[which]
    alive = np.repeat(start[which], k) + ragged_arange(k)  # each open polygon's edges, in order
    owner = np.repeat(np.arange(len(which)), k)
    depth = np.zeros(len(which))
    vanish[alive] = np.inf
    lx, ly, lc = lines[:, 0], lines[:, 1], lines[:, 2]
    while len(alive):
        first = np.flatnonzero(np.r_[True, owner[1:] != owner[:-1]])
        m = np.diff(np.append(first, len(alive)))
        at = np.arange(len(alive))
        prev = at - 1
        prev[first] = first + m - 1
        nxt = at + 1
        nxt[first + m - 1] = first
        # corner j (where edge j - 1 meets edge j), now and one unit deeper
        p, q = alive[prev], alive[at]
        px, py, pc, qx, qy, qc = lx[p], ly[p], lc[p], lx[q], ly[q], lc[q]
        det = px * qy - py * qx
        # two neighbours no longer turn left: closed up (or never open: collinear corners)
        bad = np.logical_or.reduceat(det <= 1e-15, first)
        d = depth[owner]
        deeper = d + 1.0
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            ca, cb = pc - d, qc - d
            xs = (ca * qy - cb * py) / det
            ys = (px * cb - qx * ca) / det
            ca, cb = pc - deeper, qc - deeper
            xbs = (ca * qy - cb * py) / det
            ybs = (px * cb - qx * ca) / det
            # length along the edge's direction (-ny, nx), now and one unit deeper
            now = (xs[nxt] - xs) * -qy + (ys[nxt] - ys) * qx
            later = (xbs[nxt] - xbs) * -qy + (ybs[nxt] - ybs) * qx
            rate = now - later
            # max(now, 0.0) as Python's max: now unless 0.0 is greater
            when = np.where(rate > 0, d + np.where(now < 0.0, 0.0, now) / rate, np.inf)
        best = np.minimum.reduceat(when, first)
        # the first edge that reaches it (a strict < scan)
        best_at = np.minimum.reduceat(np.where(when == np.repeat(best, m), at, len(alive)), first)
        go = ~bad & (best < np.inf)
        group = owner[first]
        depth[group[go]] = best[go]
        step = go & (m > 3)
        vanish[alive[best_at[step]]] = best[step]
        # closed: three edges left, or no edge shrinks, or two stopped turning left
        done = ~step
        drop = np.zeros(len(alive), dtype=bool)
        drop[best_at[step]] = True
        done_rows = np.repeat(done, m)
        vanish[alive[done_rows]] = depth[owner[done_rows]]
        drop |= done_rows
        alive, owner = alive[~drop], owner[~drop]
    depth_of[which] = depth
    return vanish, depth_of


def _skeleton(lines: list[list[float]]) -> tuple[list[float], float]:
    """``_skeletons`` of one polygon (``lines``: its edges (nx, ny, c)): when each edge vanishes,
    and the depth at which it closes up."""
    k = len(lines)
    vanish, depth = _skeletons(
        np.asarray(lines, dtype=np.float64).reshape(-1, 3),
        np.array([0, k], dtype=np.int64),
        np.arange(1 if k >= 3 else 0, dtype=np.int64),
    )
    return vanish.tolist() if k >= 3 else [0.0] * k, float(depth[0])


def _mesh_faces(table: _RingTable) -> dict[int, tuple[F64, I64]]:
    """Every face's triangulation at once: its border, its inset rings (each edge cut into pieces
    about the face's spacing long) and a strip across the last; per face (by its index in ``_Borders``: inner points
    (i, 3) and triangles over border then inner points, counter-clockwise); a face left out stays
    flat.

    Each ring's edges are parallel to the face's, so a point's place (its edge + where it
    projects on the face's edge of that index) says where it lies along the border: consecutive
    rings are zipped in that order, each step along either ring making a triangle with the
    current point of the other. A band where that would fold (never seen) is triangulated by the
    kernel's polygon triangulator instead; failing that, the face stays flat.
    """
    n_faces = len(table.face)
    out: dict[int, tuple[F64, I64]] = {}
    insets_of = np.bincount(table.ring_face, minlength=n_faces)
    live = np.flatnonzero(insets_of > 0)
    if len(live) == 0:
        return out
    # the ring table: ring 0 of each live face is its border, then its insets
    per_face = insets_of[live] + 1
    ring_face_a = np.repeat(live, per_face)
    n_rings = len(ring_face_a)
    block = np.zeros(n_faces, dtype=np.int64)
    block[live] = np.cumsum(per_face) - per_face
    inset_g = block[table.ring_face] + ragged_arange(insets_of[live]) + 1
    face_corner_start = table.face_corner_start[:-1]
    k_of = np.diff(table.face_corner_start)
    all_corners = table.corners
    cxy = table.cxy
    cedge = table.cedge
    cring = inset_g[table.cring]
    cface = table.ring_face[table.cring]
    ck = k_of[cface]
    # insets: each edge cut into pieces about h long
    first_of = np.r_[True, cring[1:] != cring[:-1]]
    ring_first = np.flatnonzero(first_of)
    ring_len = np.diff(np.append(ring_first, len(cring)))
    pos_in = np.arange(len(cring)) - np.repeat(ring_first, ring_len)
    nxt = np.repeat(ring_first, ring_len) + (pos_in + 1) % np.repeat(ring_len, ring_len)
    prv = np.repeat(ring_first, ring_len) + (pos_in - 1) % np.repeat(ring_len, ring_len)
    seg = cxy[nxt] - cxy
    length = np.linalg.norm(seg, axis=1)
    h = table.spacing
    n = np.maximum(1, np.round(length / h[cface])).astype(np.int64)
    t = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
    w = (t / np.repeat(n, n))[:, None]
    ipts = np.repeat(cxy, n, axis=0) + w * np.repeat(seg, n, axis=0)
    iedge = np.repeat(cedge, n)
    iface = np.repeat(cface, n)
    ik = np.repeat(ck, n)
    iring = np.repeat(cring, n)
    e0 = all_corners[face_corner_start[iface] + iedge]
    e1 = all_corners[face_corner_start[iface] + (iedge + 1) % ik]
    along = e1 - e0
    frac = np.einsum("ij,ij->i", ipts - e0, along) / np.einsum("ij,ij->i", along, along)
    iplace = iedge + np.clip(frac, 1e-6, 1 - 1e-6)
    # a corner sits at the start of its edge, or midway along the edges that vanished before it
    vanished = (cedge - cedge[prv] - 1) % ck
    iplace[np.cumsum(n) - n] = (cedge - vanished / 2.0) % ck
    bad_ring = np.zeros(n_rings, dtype=bool)
    bad_ring[cring[length <= 1e-9 * h[cface]]] = True
    # roll each inset ring to start at its smallest place
    order = np.lexsort((iplace, iring))
    first_pt = np.r_[True, iring[order][1:] != iring[order][:-1]]
    min_at = order[first_pt]
    pt_first = np.flatnonzero(np.r_[True, iring[1:] != iring[:-1]])
    pt_len = np.diff(np.append(pt_first, len(iring)))
    rel_min = min_at - pt_first
    rank = (np.arange(len(iring)) - np.repeat(pt_first, pt_len) - np.repeat(rel_min, pt_len)) % np.repeat(
        pt_len, pt_len
    )
    rolled = np.empty(len(iring), dtype=np.int64)
    rolled[np.repeat(pt_first, pt_len) + rank] = np.arange(len(iring))
    ipts, iplace = ipts[rolled], iplace[rolled]
    # all rings' points in ring order: border rings from the faces, insets from above
    border_live = np.isin(table.border_face, live)
    b_xy, b_place = table.border_xy[border_live], table.border_place[border_live]
    b_face = table.border_face[border_live]
    b_first = np.searchsorted(b_face, live)
    b_len = np.bincount(b_face, minlength=n_faces)[live]
    ring_src = np.zeros(n_rings, dtype=np.int64)
    ring_len_all = np.zeros(n_rings, dtype=np.int64)
    ring_src[block[live]] = b_first
    ring_len_all[block[live]] = b_len
    inset_rings = iring[pt_first]
    ring_src[inset_rings] = len(b_xy) + pt_first
    ring_len_all[inset_rings] = pt_len
    src_xy = np.vstack([b_xy, ipts])
    src_place = np.concatenate([b_place, iplace])
    gather = np.repeat(ring_src, ring_len_all) + ragged_arange(ring_len_all)
    xy_all = src_xy[gather]
    place_all = src_place[gather]
    r_len = ring_len_all
    r_start = np.cumsum(r_len) - r_len
    # each face's last ring is zipped across as a strip
    last = np.flatnonzero(np.r_[ring_face_a[1:] != ring_face_a[:-1], True])

    # bands: ring gi (outer) and gi + 1 (inner) of one face
    bo = np.flatnonzero(np.r_[ring_face_a[1:] == ring_face_a[:-1], False])
    bi = bo + 1
    kb = k_of[ring_face_a[bo]]
    n_o, n_i = r_len[bo], r_len[bi]
    so, si = r_start[bo], r_start[bi]
    nb = len(bo)
    band_of_o = np.repeat(np.arange(nb), n_o)
    band_of_i = np.repeat(np.arange(nb), n_i)
    j_o = np.arange(int(n_o.sum())) - np.repeat(np.cumsum(n_o) - n_o, n_o)
    j_i = np.arange(int(n_i.sum())) - np.repeat(np.cumsum(n_i) - n_i, n_i)
    p_first = place_all[so]
    # the walk starts at the outer ring's first point and the last inner point not past it
    inner_pl = place_all[si[band_of_i] + j_i]
    start = np.bincount(band_of_i, weights=(inner_pl <= p_first[band_of_i]), minlength=nb).astype(np.int64) - 1

    def q(band: I64, idx: I64) -> F64:
        """Place of the inner ring's point ``idx`` (any integer), unwrapped by turns."""
        m = n_i[band]
        return np.asarray(place_all[si[band] + idx % m] + kb[band] * np.floor_divide(idx, m), dtype=np.float64)

    p_here = place_all[so[band_of_o] + j_o]
    p_next = np.where(
        j_o + 1 < n_o[band_of_o],
        place_all[so[band_of_o] + (j_o + 1) % n_o[band_of_o]],
        p_first[band_of_o] + kb[band_of_o],
    )
    key_o = (p_here + p_next) / 2
    idx_i = start[band_of_i] + j_i
    key_i = (q(band_of_i, idx_i) + q(band_of_i, idx_i + 1)) / 2
    ev_band = np.concatenate([band_of_o, band_of_i])
    ev_key = np.concatenate([key_o, key_i])
    ev_inner = np.concatenate([np.zeros(len(key_o), dtype=np.int64), np.ones(len(key_i), dtype=np.int64)])
    order = np.lexsort((ev_inner, ev_key, ev_band))
    ev_band, ev_inner = ev_band[order], ev_inner[order]
    is_o = ev_inner == 0
    band_ev_start = np.searchsorted(ev_band, np.arange(nb))
    cum_o = np.cumsum(is_o) - is_o
    cum_i = np.cumsum(~is_o) - ~is_o
    cur_o = cum_o - cum_o[band_ev_start][ev_band]
    cur_i = cum_i - cum_i[band_ev_start][ev_band]
    m_o, m_i = n_o[ev_band], n_i[ev_band]
    o_here = so[ev_band] + cur_o % m_o
    o_next = so[ev_band] + (cur_o + 1) % m_o
    i_here = si[ev_band] + (start[ev_band] + cur_i) % m_i
    i_next = si[ev_band] + (start[ev_band] + cur_i + 1) % m_i
    tri = np.where(
        is_o[:, None], np.stack([o_here, o_next, i_here], axis=1), np.stack([o_here, i_next, i_here], axis=1)
    )
    tri_band = ev_band
    # the last rings (no wider than two steps): a strip across each, zipped along its length
    fan, fan_face_ring = _strips(xy_all, r_start[last], r_len[last])

    # which faces came out clean
    tiny = 1e-9 * float(h.min()) ** 2

    def positive(t: I64) -> np.ndarray:
        a, b_, c = xy_all[t[:, 0]], xy_all[t[:, 1]], xy_all[t[:, 2]]
        return np.asarray(
            (b_[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b_[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]) > tiny
        )

    band_ok = np.bincount(tri_band, weights=~positive(tri), minlength=nb) == 0
    band_ok &= ~bad_ring[bo] & ~bad_ring[bi]
    face_ok = np.ones(n_faces, dtype=bool)
    strip_bad = np.bincount(fan_face_ring, weights=~positive(fan), minlength=len(last)) > 0
    # the kernel's triangulator for a strip that folded: its triangles leave the strips' and its
    # new ones follow them, strip after strip (all at once, not a copy of the strips each)
    redone: list[I64] = []
    redone_ring: list[I64] = []
    redone_j: list[int] = []
    for j in np.flatnonzero(strip_bad).tolist():
        gi = int(last[j])
        t2 = kernel.triangulate([xy_all[r_start[gi] : r_start[gi] + r_len[gi]]]) + r_start[gi]
        if len(t2) == r_len[gi] - 2 and positive(t2).all():
            redone.append(t2)
            redone_ring.append(np.full(len(t2), j))
            redone_j.append(j)
            strip_bad[j] = False
    if redone:
        stays = ~np.isin(fan_face_ring, redone_j)
        fan = np.vstack([fan[stays], *redone])
        fan_face_ring = np.concatenate([fan_face_ring[stays], *redone_ring])
    face_ok[ring_face_a[last][strip_bad]] = False
    face_ok[ring_face_a[bad_ring]] = False
    band_tris: dict[int, I64] = {}
    for band in np.flatnonzero(~band_ok).tolist():
        f = int(ring_face_a[bo[band]])
        if not face_ok[f]:
            continue
        outer = xy_all[so[band] : so[band] + n_o[band]]
        inner = xy_all[si[band] : si[band] + n_i[band]]
        t2 = kernel.triangulate([outer, inner[::-1]])
        t2 = np.where(t2 < n_o[band], t2 + so[band], si[band] + (n_i[band] - 1 - (t2 - n_o[band])))
        if len(t2) != n_o[band] + n_i[band] or not positive(t2).all():
            face_ok[f] = False
        else:
            band_tris[band] = t2
    # per face: its triangles, over its border points then its inner points
    tri_face = ring_face_a[bo][tri_band]
    keep = band_ok[tri_band]
    all_tri = np.vstack([tri[keep]] + list(band_tris.values()) + [fan])
    all_face = np.concatenate(
        [tri_face[keep]]
        + [np.full(len(t_), ring_face_a[bo[bd]]) for bd, t_ in band_tris.items()]
        + [ring_face_a[last][fan_face_ring]]
    )
    by_face = np.argsort(all_face, kind="stable")
    all_tri, all_face = all_tri[by_face], all_face[by_face]
    cuts = np.searchsorted(all_face, np.arange(n_faces + 1))
    for f in live.tolist():
        if not face_ok[f]:
            continue
        gi0 = int(block[f])
        lo_pt = int(r_start[gi0])
        n_border = int(r_len[gi0])
        last_ring = int(last[np.searchsorted(ring_face_a[last], f)])
        hi_pt = int(r_start[last_ring] + r_len[last_ring])
        local = all_tri[cuts[f] : cuts[f + 1]] - lo_pt  # border 0..b-1, then the inner ring points
        inner = xy_all[lo_pt + n_border : hi_pt]
        out[int(table.face[f])] = (table.centre[f] + inner @ table.frame[f], local.astype(np.int64))
    return out


def _strips(xy: F64, start: I64, n: I64) -> tuple[I64, I64]:
    """Triangles over each convex ring ``xy[start[j] : start[j] + n[j]]`` (indices into xy), and
    the ring of each: its two sides from the point least far along its longest direction to the
    farthest, zipped in order along it, each triangle turned counter-clockwise."""
    rings = len(start)
    ring = np.repeat(np.arange(rings), n)
    idx = np.repeat(start, n) + ragged_arange(n)
    pts = xy[idx]
    count = n.astype(np.float64)
    mean = np.stack([np.bincount(ring, weights=pts[:, k], minlength=rings) for k in range(2)], axis=1) / count[:, None]
    centred = pts - mean[ring]
    cov = np.zeros((rings, 2, 2))
    np.add.at(cov, ring, centred[:, :, None] * centred[:, None, :])
    axis = np.linalg.eigh(cov)[1][:, :, -1]
    t = np.einsum("ij,ij->i", centred, axis[ring])
    # the two ends are corners, so the sides leave them along different edges
    pos = ragged_arange(n)
    ring_first = np.cumsum(n) - n
    prv = ring_first[ring] + (pos - 1) % n[ring]
    nxt = ring_first[ring] + (pos + 1) % n[ring]
    before, after = pts - pts[prv], pts[nxt] - pts
    turn = before[:, 0] * after[:, 1] - before[:, 1] * after[:, 0]
    reach = np.zeros(rings)
    np.maximum.at(reach, ring, np.abs(centred).max(axis=1))
    corner = turn > 1e-9 * reach[ring] ** 2
    few = np.bincount(ring, weights=corner, minlength=rings) < 3
    corner |= few[ring]
    low = np.lexsort((pos, np.where(corner, t, np.inf), ring))
    high = np.lexsort((pos, np.where(corner, -t, np.inf), ring))
    i0 = pos[low[ring_first]]
    i1 = pos[high[ring_first]]
    # side one: i0 forward to i1; side other: i0 backward to i1 (both hold both ends)
    len_one = (i1 - i0) % n + 1
    len_other = (i0 - i1) % n + 1
    one_ring = np.repeat(np.arange(rings), len_one)
    one = (np.repeat(i0, len_one) + ragged_arange(len_one)) % n[one_ring]
    other_ring = np.repeat(np.arange(rings), len_other)
    other = (np.repeat(i0, len_other) - ragged_arange(len_other)) % n[other_ring]
    one_first = np.cumsum(len_one) - len_one
    other_first = np.cumsum(len_other) - len_other
    # steps: along one to its point a + 1 (key: that point's t), or along other to its b + 1
    step_one = np.flatnonzero(ragged_arange(len_one) > 0)
    step_other = np.flatnonzero(ragged_arange(len_other) > 0)
    t_one = t[ring_first[one_ring[step_one]] + one[step_one]]
    t_other = t[ring_first[other_ring[step_other]] + other[step_other]]
    ev_ring = np.concatenate([one_ring[step_one], other_ring[step_other]])
    ev_key = np.concatenate([t_one, t_other])
    ev_side = np.concatenate([np.zeros(len(step_one), np.int64), np.ones(len(step_other), np.int64)])
    ev_at = np.concatenate([step_one, step_other])
    order = np.lexsort((ev_side, ev_key, ev_ring))
    ev_ring, ev_side, ev_at = ev_ring[order], ev_side[order], ev_at[order]
    is_one = ev_side == 0
    ev_first = np.searchsorted(ev_ring, np.arange(rings))
    done_one = np.cumsum(is_one) - is_one
    done_other = np.cumsum(~is_one) - ~is_one
    a = done_one - done_one[ev_first][ev_ring]  # steps along one before this one
    b = done_other - done_other[ev_first][ev_ring]
    g = ring_first[ev_ring]
    p_a = one[one_first[ev_ring] + a]
    p_b = other[other_first[ev_ring] + b]
    p_a1 = one[one_first[ev_ring] + np.minimum(a + 1, len_one[ev_ring] - 1)]
    p_b1 = other[other_first[ev_ring] + np.minimum(b + 1, len_other[ev_ring] - 1)]
    tri = np.where(is_one[:, None], np.stack([p_a, p_a1, p_b], axis=1), np.stack([p_a, p_b1, p_b], axis=1)) + g[:, None]
    keep = (tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 2] != tri[:, 0])
    tri, owner = tri[keep], ev_ring[keep]
    local = tri - g[keep][:, None]
    p0 = pts[ring_first[owner] + local[:, 0]]
    p1 = pts[ring_first[owner] + local[:, 1]]
    p2 = pts[ring_first[owner] + local[:, 2]]
    area = (p1[:, 0] - p0[:, 0]) * (p2[:, 1] - p0[:, 1]) - (p1[:, 1] - p0[:, 1]) * (p2[:, 0] - p0[:, 0])
    tri = np.where((area < 0)[:, None], tri[:, ::-1], tri)
    out = idx[ring_first[owner][:, None] + (tri - g[keep][:, None])]
    return out.astype(np.int64), owner.astype(np.int64)


def _asked(
    tiling: Tiling, pos: F64, inner_keys: dict[int, I64], noise: NoiseOptions, seed: int, cell_size: float
) -> dict[int, F64]:
    """The displacement the noise asks of each displaced face's moving vertices, along its normal.

    The noise is read on the plane the face shares with its neighbour (a gap's face is moved
    back out by its gap / 2), and signed from the lower cell to the higher, so both sides of a
    crack ask the same displacement of the same point.
    """
    fbm = Fbm(seed, noise.octaves, noise.frequency)
    fids = sorted(inner_keys)
    where, sizes = [], []
    for fid in fids:
        f = tiling.faces[fid]
        assert f is not None
        where.append(pos[inner_keys[fid]] + (f.gap / 2) * f.normal)
        sizes.append(len(inner_keys[fid]))
    values = fbm(np.vstack(where) / cell_size) * (noise.amplitude * cell_size)
    out = {}
    start = 0
    for fid, size in zip(fids, sizes, strict=True):
        f = tiling.faces[fid]
        assert f is not None
        sign = 1.0 if f.a < f.b else -1.0
        out[fid] = sign * values[start : start + size]
        start += size
    return out


Planes = dict[int, tuple[F64, F64, I64]]


def _cell_planes(tiling: Tiling) -> Planes:
    """Each cell's planes: (outward normals (p, 3), offsets (p,), face ids (p,)), sorted by face id."""
    planes: Planes = {}
    for c in tiling.cells:
        fids = sorted(tiling.cells[c])
        ns, offs = [], []
        for fid in fids:
            _, n, o = tiling.oriented(fid, c)
            ns.append(n)
            offs.append(o)
        planes[c] = (np.array(ns).reshape(-1, 3), np.array(offs), np.array(fids, dtype=np.int64))
    return planes


def _bounds(tiling: Tiling, where: dict[int, F64], planes: Planes) -> tuple[dict[int, F64], dict[int, F64]]:
    """How far each point of a face (``where``: face id -> (k, 3) points on it) may go in (into
    cell a) and out (along the face's normal) before it reaches the bisector of its face and
    another face of the cell it moves into (``planes``: ``_cell_planes``)."""
    # every (face, side) asks its points' distance into one cell: grouped by cell, one product each
    asks: dict[int, list[tuple[int, int, F64, F64]]] = {}
    for fid, x in where.items():
        f = tiling.faces[fid]
        assert f is not None
        asks.setdefault(f.a, []).append((fid, 0, f.normal, x))
        if f.shared:
            asks.setdefault(f.b, []).append((fid, 1, -f.normal, x))
    got: dict[tuple[int, int], F64] = {}
    for cell, rows in asks.items():
        ns, offs, fids = planes[cell]
        x = np.vstack([r[3] for r in rows])
        owner = np.repeat(np.array([r[0] for r in rows], dtype=np.int64), [len(r[3]) for r in rows])
        outward = np.repeat(np.array([r[2] for r in rows]).reshape(-1, 3), [len(r[3]) for r in rows], axis=0)
        cos = outward @ ns.T
        # coplanar planes (a brick's other top) do not bound it, nor does its own
        keep = (fids[None, :] != owner[:, None]) & (cos < 1.0 - 1e-9)
        dist = offs[None, :] - x @ ns.T
        with np.errstate(divide="ignore", invalid="ignore"):
            room = np.where(keep, np.maximum(dist / (1.0 - cos), 0.0), np.inf).min(axis=1, initial=np.inf)
        at = 0
        for fid, side, _, pts in rows:
            got[(fid, side)] = room[at : at + len(pts)]
            at += len(pts)
    bound_in: dict[int, F64] = {}
    bound_out: dict[int, F64] = {}
    for fid in where:
        f = tiling.faces[fid]
        assert f is not None
        bound_in[fid] = got[(fid, 0)]
        if f.shared:
            bound_out[fid] = got[(fid, 1)]
        else:  # a gap's face: out by at most a quarter of the gap, so it stays in its own unshrunk cell
            bound_out[fid] = np.minimum(bound_in[fid], f.gap / (4 * SAFETY))
    return bound_in, bound_out


def _limit_slope(
    disp: F64, moving: np.ndarray, tris: I64, normals: F64, pos: F64, slope: float, envelope: bool = True
) -> F64:
    """``disp`` moved towards 0 (never past it) until no triangle's surface rises more than
    ``slope`` over its plane; fixed points (not ``moving``) stay at 0.

    First the largest function under |disp| that rises at most 0.7 ``slope`` along every edge,
    for the positive and the negative part (shortest paths from a source joined to each vertex
    by its value: one Dijkstra each). That leaves only triangles whose corners differ across a
    short side steeper than their edges: their corners are scaled towards 0 by how much too
    steep they are, pass by pass over the triangles around what changed, until none is (after
    many passes, the corners of any still too steep are set to 0). Without ``envelope``, only the
    passes (for a surface that is within the limit but for a few triangles).

    ``tris`` are consistently oriented discs (the displaced faces' meshes) whose moving points
    are inside, not on the border: every edge at a moving point is then the half-edge of two
    triangles, one each way, and the triangles' half-edges are the graph's edges both ways.
    """
    d = np.where(moving, disp, 0.0)
    n = len(d)
    p0, p1, p2 = pos[tris[:, 0]], pos[tris[:, 1]], pos[tris[:, 2]]
    twice = np.einsum("ij,ij->i", cross(p1 - p0, p2 - p0), normals)  # twice the area, > 0
    ok = twice > 0
    every = bool(ok.all())
    corner = tris.reshape(-1)
    # the corners grouped by vertex: the triangles around a vertex (the passes) and, as each corner
    # starts a half-edge, the graph's rows (the envelope)
    by_vertex = np.argsort(corner, kind="stable") if envelope or every else np.zeros(0, dtype=np.int64)
    if envelope:
        # every half-edge (corner k to k + 1) once: an edge at a moving point comes both ways,
        # one with both ends fixed may come once or twice (both ends are at the source's hair:
        # no path through it is shorter), so the distances are those of the undirected edges
        tail = corner[by_vertex]
        head = tris[:, [1, 2, 0]].reshape(-1)[by_vertex]
        # each half-edge's length from the corners at hand, the sum of squares as ``norm`` adds them
        step = np.empty((len(tris), 3, 3))
        np.subtract(p0, p1, out=step[:, 0])
        np.subtract(p1, p2, out=step[:, 1])
        np.subtract(p2, p0, out=step[:, 2])
        sq = np.square(step.reshape(-1, 3), out=step.reshape(-1, 3))
        length = np.sqrt(sq[:, 0] + sq[:, 1] + sq[:, 2])[by_vertex]
        d = np.where(d > 0, _envelope(np.maximum(d, 0.0), tail, head, length, 0.7 * slope), 0.0) - np.where(
            d < 0, _envelope(np.maximum(-d, 0.0), tail, head, length, 0.7 * slope), 0.0
        )
    if not every:
        tris, normals, twice = tris[ok], normals[ok], twice[ok]
        p0, p1, p2 = p0[ok], p1[ok], p2[ok]
        corner = tris.reshape(-1)
        by_vertex = np.argsort(corner, kind="stable")
    vertex_start = np.concatenate([[0], np.cumsum(np.bincount(corner, minlength=n))])
    # gradient of the hat function of each corner: n × (opposite edge) / twice the area
    g = np.empty((len(tris), 3, 3))
    g[:, 0], g[:, 1], g[:, 2] = cross(normals, p2 - p1), cross(normals, p0 - p2), cross(normals, p1 - p0)
    g /= twice[:, None, None]
    active = np.arange(len(tris))
    scale = np.ones(n)  # back to 1 after each pass: a pass costs what it touches
    for sweep in range(10_000):
        if sweep == 0:  # every triangle: the arrays themselves rather than copies of them
            grad = np.einsum("tkj,tk->tj", g, d[tris])
        else:
            grad = np.einsum("tkj,tk->tj", g[active], d[tris[active]])
        steep = np.sqrt(np.einsum("ij,ij->i", grad, grad))
        too = steep > slope
        if not too.any():
            break
        bad = active[too]
        factor = slope / steep[too] * (1 - 1e-9)
        corners = tris[bad].reshape(-1)
        np.minimum.at(scale, corners, np.repeat(factor, 3))
        if sweep >= 100:
            scale[corners] = 0.0
        changed = unique_ints(corners)
        d[changed] *= scale[changed]
        scale[changed] = 1.0
        # next pass: the triangles around the corners that moved
        counts = vertex_start[changed + 1] - vertex_start[changed]
        active = unique_ints(by_vertex[np.repeat(vertex_start[changed], counts) + ragged_arange(counts)] // 3)
    d[~moving] = 0.0
    return d


def _envelope(value: F64, tail: I64, head: I64, length: F64, slope: float) -> F64:
    """The largest function under ``value`` (>= 0) that rises at most ``slope`` × length along each
    edge (``tail`` to ``head``, ``length`` long, in ``tail`` order), where ``value`` > 0 (0 elsewhere)."""
    n = len(value)
    # a source joined to every vertex by value / slope (plus a hair: zero weights are no edges)
    hair = 1e-12 * (float(length.max(initial=0.0)) or 1.0)
    # a vertex at 0 is at the least distance there is (the hair): a shortest path to a positive
    # vertex starts at its last one, and only edges into positive vertices count (about half)
    into = value[head] > 0
    counts = np.bincount(tail[into], minlength=n)
    start = np.concatenate([[0], np.cumsum(counts)])
    joined = np.flatnonzero((value > 0) | (counts > 0))  # the vertices these paths may start at
    indptr = np.concatenate([start, [start[-1] + len(joined)]])
    indices = np.concatenate([head[into], joined])
    weight = np.concatenate([length[into], value[joined] / slope + hair])
    from scipy.sparse import csr_matrix  # noisy cracks only: importing scipy costs ~0.3 s
    from scipy.sparse.csgraph import dijkstra

    graph = csr_matrix((weight, indices, indptr), shape=(n + 1, n + 1))
    dist = np.asarray(dijkstra(graph, directed=True, indices=n))[:n]
    return np.asarray(np.minimum(value, np.maximum(dist - hair, 0.0) * slope), dtype=np.float64)


def crack_normals(positions: F64, faces: I64, crack: I64) -> F64:
    """Per corner (k, 3, 3) of the cut faces ``faces`` (k, 3): the area-weighted mean of the face
    normals around the corner's position, over the faces of the same crack only."""
    tri = positions[faces]
    geo = cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # length: twice the area
    # corners at the very same position on the same crack are one group: positions classed once
    # per vertex the faces use, then (class, crack) pairs numbered
    used, corner = dense_labels(faces.reshape(-1))
    _, cls = exact_classes(positions[used])
    lowest = int(crack.min(initial=0))
    _, slot = dense_labels(crack - lowest)
    _, group = dense_labels(cls[corner] * (int(slot.max(initial=0)) + 1) + np.repeat(slot, 3))
    # bincount adds each group's corners in corner order, as a sum over the corners' repeated
    # normals would; lengths and quotients are taken once per group and then spread (the same
    # floats with fewer rows); a face's own normal only where its group's sum is zero
    summed = np.stack([np.bincount(group, weights=np.repeat(geo[:, j], 3)) for j in range(3)], axis=1)
    length = np.sqrt(np.einsum("ij,ij->i", summed, summed))[:, None]
    some = length[:, 0] > 0
    out = (summed / np.where(some[:, None], length, 1.0))[group]
    if not some.all():
        geo_len = np.sqrt(np.einsum("ij,ij->i", geo, geo))[:, None]
        flat = np.repeat(np.divide(geo, geo_len, out=np.zeros_like(geo), where=geo_len > 0), 3, axis=0)
        out = np.where(some[group][:, None], out, flat)
    return out.reshape(-1, 3, 3)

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

The displacement is fractal gradient noise (``octaves`` octaves of Perlin's improved noise,
seeded from the job's seed), ``amplitude`` × the mean cell size at its peaks, clamped as above,
and then slope-limited: no triangle of a crack is tilted more than 30° from the crack's plane
(``MAX_SLOPE``), so the cut faces' planar UVs stretch by at most 1/cos 30° (15%) anywhere.
Faces towards the outside (``BOX``) stay flat. A face moved in by a gap (``Tiling.shrunk``)
belongs to its cell alone: it moves into its cell as above and out by at most a quarter of the
gap, so it never leaves its own unshrunk cell and pieces never meet.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import kernel
from .geometry import cross, ragged_arange
from .model import F64, I64
from .options import NoiseOptions
from .tiling import BOX, Tiling
from .validate import same_position

#: the steepest a crack may rise over its plane (tan 30°): its planar UVs stretch by at most 15%
MAX_SLOPE = math.tan(math.radians(30.0))
#: the share of the distance to a face's bisectors that its displacement may use
SAFETY = 0.5
#: a crack whose displacement came out under this share of what was asked is noted in the manifest
_NOTE_BELOW = 0.75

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
        out = np.zeros(len(p))
        corners = []
        for dx in (0, 1):
            for dy in (0, 1):
                for dz in (0, 1):
                    h = perm[perm[perm[i[:, 0] + dx] + i[:, 1] + dy] + i[:, 2] + dz] & 15
                    g = _GRADIENTS[h]
                    d = f - np.array([dx, dy, dz], dtype=np.float64)
                    corners.append(np.einsum("ij,ij->i", g, d))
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
    h = cell_size / noise.detail if noise is not None and noisy else math.inf
    points = np.asarray(tiling.points, dtype=np.float64)
    nv = len(points)
    faces = [(fid, f) for fid, f in enumerate(tiling.faces) if f is not None]
    skip = flat or set()
    displaced = {fid for fid, f in faces if noisy and f.b != BOX and fid not in skip}

    # edges: subdivided only where a displaced face needs them, the same for every face that holds them
    edge_n: dict[tuple[int, int], int] = {}
    for fid, f in faces:
        ring = f.ring
        for i in range(len(ring)):
            u, v = ring[i], ring[(i + 1) % len(ring)]
            key = (u, v) if u < v else (v, u)
            n = 1
            if fid in displaced:
                n = max(1, math.ceil(float(np.linalg.norm(points[v] - points[u])) / h))
            edge_n[key] = max(edge_n.get(key, 1), n)
    edge_base: dict[tuple[int, int], int] = {}
    next_key = nv
    parts_pos = [points]
    for key in sorted(edge_n):
        n = edge_n[key]
        if n > 1:
            edge_base[key] = next_key
            t = np.arange(1, n, dtype=np.float64)[:, None] / n
            lo, hi = points[key[0]], points[key[1]]
            parts_pos.append(lo + t * (hi - lo))
            next_key += n - 1
    edge_pos = np.vstack(parts_pos)

    def boundary(ring: list[int]) -> tuple[list[int], list[int], list[float]]:
        """Keys of the face's border points in ring order, with each one's edge and place on it."""
        keys, edge, tau = [], [], []
        for i in range(len(ring)):
            u, v = ring[i], ring[(i + 1) % len(ring)]
            key = (u, v) if u < v else (v, u)
            n = edge_n[key]
            keys.append(u)
            edge.append(i)
            tau.append(0.0)
            for t in range(1, n):
                keys.append(edge_base[key] + ((t if u < v else n - t) - 1))
                edge.append(i)
                tau.append(t / n)
        return keys, edge, tau

    face_tris: dict[int, I64] = {}
    inner_keys: dict[int, I64] = {}  # displaced face -> keys of its moving vertices
    face_tri_list: list[I64] = []
    face_normal_list: list[F64] = []
    borders: dict[int, I64] = {}
    todo: list[int] = []
    rings: list[_FaceRings] = []
    frames: list[tuple[F64, F64]] = []
    for fid, f in faces:
        loop, edge, tau = boundary(f.ring)
        b = np.array(loop, dtype=np.int64)
        borders[fid] = b
        if fid not in displaced:
            continue
        centre = edge_pos[b].mean(axis=0)
        ref = np.array([1.0, 0.0, 0.0]) if abs(f.normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        across = _cross3(f.normal, ref)
        across /= math.sqrt(float(across @ across))
        frame = np.stack([across, _cross3(f.normal, across)])  # counter-clockwise about the normal
        flat2 = (edge_pos[b] - centre) @ frame.T
        tau_a = np.array(tau)
        corners = flat2[tau_a == 0]
        lines = _edge_lines([(float(x), float(y)) for x, y in corners.tolist()])
        insets = []
        if lines is not None:
            # rings evenly spaced about h apart up to the inradius, so the last one is not a sliver
            deepest = _inradius(lines, float(np.abs(corners).max()), 0.01 * h)
            count = math.ceil(deepest / h)
            step = deepest / count if count else h
            for r in range(1, count):
                inset = _inset(lines, r * step)
                if inset is None:
                    break
                insets.append(inset)
        todo.append(fid)
        rings.append(_FaceRings(flat2, np.array(edge) + tau_a, corners, insets))
        frames.append((centre, frame))
    meshed = dict(zip(todo, _mesh_faces(rings, h), strict=True))
    slot_of = {fid: k for k, fid in enumerate(todo)}
    for fid, f in faces:
        b = borders[fid]
        mesh = meshed.get(fid)
        if mesh is None:  # flat: a fan from the centre
            centre = points[f.ring].mean(axis=0)
            parts_pos.append(centre[None])
            face_tris[fid] = np.stack([np.full(len(b), next_key), b, np.roll(b, -1)], axis=1)
            next_key += 1
            continue
        centre, frame = frames[slot_of[fid]]
        inner2, tris = mesh
        keys = np.concatenate([b, np.arange(next_key, next_key + len(inner2), dtype=np.int64)])
        parts_pos.append(centre + inner2 @ frame)
        inner_keys[fid] = keys[len(b) :]
        next_key += len(inner2)
        face_tris[fid] = keys[tris]
        face_tri_list.append(face_tris[fid])
        face_normal_list.append(np.broadcast_to(f.normal, (len(tris), 3)))

    pos = np.vstack(parts_pos)
    disp = np.zeros(len(pos))
    notes: list[str] = []
    if inner_keys:
        assert noise is not None
        asked = _asked(tiling, pos, inner_keys, noise, seed, cell_size)
        bound_in, bound_out = _bounds(tiling, pos, inner_keys)
        for fid, keys in inner_keys.items():
            disp[keys] = np.clip(asked[fid], -SAFETY * bound_in[fid], SAFETY * bound_out[fid])
        moving = np.zeros(len(pos), dtype=bool)
        for keys in inner_keys.values():
            moving[keys] = True
        disp = _limit_slope(disp, moving, np.vstack(face_tri_list), np.vstack(face_normal_list), pos, MAX_SLOPE)
        want = float(sum(np.abs(t).sum() for t in asked.values()))
        got = float(np.abs(disp).sum())
        if want > 0 and got < _NOTE_BELOW * want:
            notes.append(
                f"noise: the cracks were displaced {got / want:.0%} as much as asked on average: they are held "
                "under 30° of slope (so their planar UVs stretch by 15% at most) and from folding where cells "
                "are thin; a lower frequency allows more displacement. Every piece is still closed"
            )
    moved = pos.copy()
    for fid, keys in inner_keys.items():
        moving_face = tiling.faces[fid]
        assert moving_face is not None
        moved[keys] += disp[keys, None] * moving_face.normal

    surfaces: dict[int, tuple[F64, I64, I64]] = {}
    displacement: dict[int, F64] = {}
    for c in sorted(tiling.cells):
        fids = sorted(tiling.cells[c])
        tri = []
        which = []
        dmax = np.zeros(len(fids))
        for slot, fid in enumerate(fids):
            own = tiling.faces[fid]
            assert own is not None
            ft = face_tris[fid]
            tri.append(ft if own.a == c else ft[:, ::-1])
            which.append(np.full(len(ft), slot, dtype=np.int64))
            if fid in inner_keys:
                dmax[slot] = float(np.abs(disp[inner_keys[fid]]).max(initial=0.0))
        if not tri:
            continue
        keys = np.vstack(tri)
        used, local = np.unique(keys, return_inverse=True)
        surfaces[c] = (moved[used], local.reshape(-1, 3).astype(np.int64), np.concatenate(which))
        displacement[c] = dmax
    face_dmax = {fid: float(np.abs(disp[keys]).max(initial=0.0)) for fid, keys in inner_keys.items()}
    return CellMeshes(surfaces, displacement, notes, moved, pos, face_tris, face_dmax)


@dataclass
class _FaceRings:
    """What the ring mesher needs of one face, in the face's own 2D frame."""

    border: F64  # (b, 2) the border points in order, from corner 0
    place: F64  # (b,) edge index + place along it
    corners: F64  # (k, 2)
    insets: list[tuple[list[int], list[tuple[float, float]]]]  # rings 1..R: (edges left, corners)


def _mesh_faces(rings: list[_FaceRings], h: float) -> list[tuple[F64, I64] | None]:
    """Every face's triangulation at once: its border, rings moved in by h, 2h, ... (each edge
    cut into pieces about h long) and a centre; per face (inner points (i, 2), triangles over
    border then inner points, counter-clockwise), or None where the face stays flat.

    Each ring's edges are parallel to the face's, so a point's place (its edge + where it
    projects on the face's edge of that index) says where it lies along the border: consecutive
    rings are zipped in that order, each step along either ring making a triangle with the
    current point of the other. A band where that would fold (never seen) is triangulated by the
    kernel's polygon triangulator instead; failing that, the face stays flat.
    """
    n_faces = len(rings)
    out: list[tuple[F64, I64] | None] = [None] * n_faces
    live = [f for f in range(n_faces) if rings[f].insets]
    if not live:
        return out
    # the ring table: ring 0 of each live face is its border, then its insets
    ring_face, ring_level, pts_parts, place_parts = [], [], [], []
    corner_xy, corner_edge, corner_ring, corner_k, corner_face = [], [], [], [], []
    k_of = np.array([len(r.corners) for r in rings])
    face_corner_start = np.concatenate([[0], np.cumsum(k_of)[:-1]])
    all_corners = np.vstack([r.corners for r in rings])
    g = 0
    for f in live:
        fr = rings[f]
        ring_face.append(f)
        ring_level.append(0)
        pts_parts.append(fr.border)
        place_parts.append(fr.place)
        g += 1
        for level, (active, pts) in enumerate(fr.insets, start=1):
            ring_face.append(f)
            ring_level.append(level)
            corner_xy.extend(pts)
            corner_edge.extend(active)
            corner_ring.extend([g] * len(active))
            corner_k.extend([len(fr.corners)] * len(active))
            corner_face.extend([f] * len(active))
            g += 1
    n_rings = g
    ring_face_a = np.array(ring_face)
    # insets: each edge cut into pieces about h long
    cxy = np.array(corner_xy, dtype=np.float64)
    cedge = np.array(corner_edge, dtype=np.int64)
    cring = np.array(corner_ring, dtype=np.int64)
    ck = np.array(corner_k, dtype=np.int64)
    cface = np.array(corner_face, dtype=np.int64)
    first_of = np.r_[True, cring[1:] != cring[:-1]]
    ring_first = np.flatnonzero(first_of)
    ring_len = np.diff(np.append(ring_first, len(cring)))
    pos_in = np.arange(len(cring)) - np.repeat(ring_first, ring_len)
    nxt = np.repeat(ring_first, ring_len) + (pos_in + 1) % np.repeat(ring_len, ring_len)
    prv = np.repeat(ring_first, ring_len) + (pos_in - 1) % np.repeat(ring_len, ring_len)
    seg = cxy[nxt] - cxy
    length = np.linalg.norm(seg, axis=1)
    n = np.maximum(1, np.round(length / h)).astype(np.int64)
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
    bad_ring[cring[length <= 1e-9 * h]] = True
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
    inset_start = dict(zip(np.unique(iring).tolist(), pt_first.tolist(), strict=True))
    inset_len = dict(zip(np.unique(iring).tolist(), pt_len.tolist(), strict=True))
    parts_xy, parts_place, r_start, r_len = [], [], np.zeros(n_rings, dtype=np.int64), np.zeros(n_rings, dtype=np.int64)
    at = 0
    b = 0
    for gi in range(n_rings):
        if ring_level[gi] == 0:
            xy, pl = pts_parts[b], place_parts[b]
            b += 1
        else:
            s0, ln = inset_start[gi], inset_len[gi]
            xy, pl = ipts[s0 : s0 + ln], iplace[s0 : s0 + ln]
        parts_xy.append(xy)
        parts_place.append(pl)
        r_start[gi], r_len[gi] = at, len(xy)
        at += len(xy)
    # each face's last ring is fanned from its centre, added after all ring points
    last = np.flatnonzero(np.r_[ring_face_a[1:] != ring_face_a[:-1], True])
    centres = np.array([parts_xy[gi].mean(axis=0) for gi in last.tolist()])
    xy_all = np.vstack(parts_xy + [centres])
    place_all = np.concatenate(parts_place)
    centre_id = at + np.arange(len(last))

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
    strips = [_strip(xy_all, int(r_start[gi]), int(r_len[gi])) for gi in last.tolist()]
    fan = np.vstack(strips)
    fan_face_ring = np.repeat(np.arange(len(last)), [len(t) for t in strips])

    # which faces came out clean
    def positive(t: I64) -> np.ndarray:
        a, b_, c = xy_all[t[:, 0]], xy_all[t[:, 1]], xy_all[t[:, 2]]
        return np.asarray(
            (b_[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b_[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]) > 1e-9 * h * h
        )

    band_ok = np.bincount(tri_band, weights=~positive(tri), minlength=nb) == 0
    band_ok &= ~bad_ring[bo] & ~bad_ring[bi]
    face_ok = np.ones(n_faces, dtype=bool)
    strip_bad = np.bincount(fan_face_ring, weights=~positive(fan), minlength=len(last)) > 0
    for j in np.flatnonzero(strip_bad).tolist():  # the kernel's triangulator for a strip that folded
        gi = int(last[j])
        t2 = kernel.triangulate([xy_all[r_start[gi] : r_start[gi] + r_len[gi]]]) + r_start[gi]
        if len(t2) == r_len[gi] - 2 and positive(t2).all():
            fan = np.vstack([fan[fan_face_ring != j], t2])
            fan_face_ring = np.concatenate([fan_face_ring[fan_face_ring != j], np.full(len(t2), j)])
            strip_bad[j] = False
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
    face_first_ring = np.searchsorted(ring_face_a, np.arange(n_faces))
    for f in live:
        if not face_ok[f]:
            continue
        gi0 = int(face_first_ring[f])
        lo_pt = int(r_start[gi0])
        n_border = int(r_len[gi0])
        last_ring = int(last[np.searchsorted(ring_face_a[last], f)])
        hi_pt = int(r_start[last_ring] + r_len[last_ring])
        t_f = all_tri[cuts[f] : cuts[f + 1]]
        centre = int(centre_id[np.searchsorted(ring_face_a[last], f)])
        # local: border 0..b-1, inner ring points, then the centre
        local = np.where(t_f == centre, hi_pt - lo_pt, t_f - lo_pt)
        inner = np.vstack([xy_all[lo_pt + n_border : hi_pt], xy_all[centre][None]])
        out[f] = (inner, local.astype(np.int64))
    return out


def _cross3(a: F64, b: F64) -> F64:
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _strip(xy: F64, start: int, n: int) -> I64:
    """Triangles over the convex ring ``xy[start : start + n]``: its two sides from the point least
    far along its longest direction to the farthest, zipped in order along it (indices into xy)."""
    pts = xy[start : start + n]
    centred = pts - pts.mean(axis=0)
    axis = np.linalg.eigh(centred.T @ centred)[1][:, -1]
    t = centred @ axis
    # the two ends are corners, so the sides leave them along different edges
    before, after = pts - np.roll(pts, 1, axis=0), np.roll(pts, -1, axis=0) - pts
    turn = before[:, 0] * after[:, 1] - before[:, 1] * after[:, 0]
    corner = np.flatnonzero(turn > 1e-9 * float(np.abs(centred).max()) ** 2)
    if len(corner) < 3:
        corner = np.arange(n)
    i0, i1 = int(corner[np.argmin(t[corner])]), int(corner[np.argmax(t[corner])])
    one = [(i0 + k) % n for k in range((i1 - i0) % n + 1)]
    other = [(i0 - k) % n for k in range((i0 - i1) % n + 1)]
    tris = []
    a = b = 0
    while a < len(one) - 1 or b < len(other) - 1:
        if b == len(other) - 1 or (a < len(one) - 1 and t[one[a + 1]] <= t[other[b + 1]]):
            tri = (one[a], one[a + 1], other[b])
            a += 1
        else:
            tri = (one[a], other[b + 1], other[b])
            b += 1
        if tri[0] != tri[1] != tri[2] != tri[0]:
            tris.append(tri)
    out = np.array(tris, dtype=np.int64).reshape(-1, 3)
    # the side walked first may run either way round: turn every triangle counter-clockwise
    p0, p1, p2 = pts[out[:, 0]], pts[out[:, 1]], pts[out[:, 2]]
    area = (p1[:, 0] - p0[:, 0]) * (p2[:, 1] - p0[:, 1]) - (p1[:, 1] - p0[:, 1]) * (p2[:, 0] - p0[:, 0])
    out = np.where((area < 0)[:, None], out[:, ::-1], out)
    return out + start


def _edge_lines(corners: list[tuple[float, float]]) -> list[tuple[float, float, float]] | None:
    """(nx, ny, c) per edge of a counter-clockwise convex polygon: outward unit normal, n · p <= c inside."""
    out = []
    k = len(corners)
    for i in range(k):
        (x0, y0), (x1, y1) = corners[i], corners[(i + 1) % k]
        ex, ey = x1 - x0, y1 - y0
        length = math.hypot(ex, ey)
        if length <= 0:
            return None
        nx, ny = ey / length, -ex / length
        out.append((nx, ny, nx * x0 + ny * y0))
    return out


def _inradius(lines: list[tuple[float, float, float]], reach: float, precision: float) -> float:
    """How far the polygon's edges move in before nothing is left (to within ``precision``)."""
    lo, hi = 0.0, reach
    while hi - lo > precision:
        mid = 0.5 * (lo + hi)
        if _inset(lines, mid) is None:
            hi = mid
        else:
            lo = mid
    return lo


def _inset(lines: list[tuple[float, float, float]], depth: float) -> tuple[list[int], list[tuple[float, float]]] | None:
    """(edges left, corners) of the convex polygon with every edge moved in by ``depth``, corner i
    starting edge i, or None when nothing is left."""
    active = list(range(len(lines)))
    while len(active) >= 3:
        pts = []
        for i in range(len(active)):
            a, b = lines[active[i - 1]], lines[active[i]]
            det = a[0] * b[1] - a[1] * b[0]
            if det <= 1e-15:
                return None  # neighbouring edges turned parallel or back: the polygon closed up
            ca, cb = a[2] - depth, b[2] - depth
            pts.append(((ca * b[1] - cb * a[1]) / det, (a[0] * cb - b[0] * ca) / det))
        # edge i runs from pts[i] to pts[i + 1]; one that came out backwards has vanished
        worst, worst_len = -1, 0.0
        for i in range(len(active)):
            nx, ny, _ = lines[active[i]]
            (x0, y0), (x1, y1) = pts[i], pts[(i + 1) % len(active)]
            length = (x1 - x0) * -ny + (y1 - y0) * nx
            if length < worst_len:
                worst, worst_len = i, length
        if worst < 0:
            return active, pts
        del active[worst]
    return None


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


def _bounds(tiling: Tiling, pos: F64, inner_keys: dict[int, I64]) -> tuple[dict[int, F64], dict[int, F64]]:
    """How far each moving vertex may go in (into cell a) and out (along the face's normal)
    before it reaches the bisector of its face and another face of the cell it moves into."""
    planes: dict[int, tuple[F64, F64, I64]] = {}
    for c in tiling.cells:
        fids = sorted(tiling.cells[c])
        ns, offs = [], []
        for fid in fids:
            _, n, o = tiling.oriented(fid, c)
            ns.append(n)
            offs.append(o)
        planes[c] = (np.array(ns).reshape(-1, 3), np.array(offs), np.array(fids, dtype=np.int64))

    def bound(cell: int, fid: int, outward: F64, x: F64) -> F64:
        """Distance x may move against ``outward`` (into ``cell``) and stay in the face's region."""
        ns, offs, fids = planes[cell]
        cos = ns @ outward
        keep = (fids != fid) & (cos < 1.0 - 1e-9)  # coplanar planes (a brick's other top) do not bound it
        dist = offs[keep][None, :] - x @ ns[keep].T
        return np.asarray(np.maximum(dist / (1.0 - cos[keep])[None, :], 0.0).min(axis=1, initial=np.inf))

    bound_in: dict[int, F64] = {}
    bound_out: dict[int, F64] = {}
    for fid, keys in inner_keys.items():
        f = tiling.faces[fid]
        assert f is not None
        x = pos[keys]
        bound_in[fid] = bound(f.a, fid, f.normal, x)
        if f.shared:
            bound_out[fid] = bound(f.b, fid, -f.normal, x)
        else:  # a gap's face: out by at most a quarter of the gap, so it stays in its own unshrunk cell
            bound_out[fid] = np.minimum(bound_in[fid], f.gap / (4 * SAFETY))
    return bound_in, bound_out


def _limit_slope(disp: F64, moving: np.ndarray, tris: I64, normals: F64, pos: F64, slope: float) -> F64:
    """``disp`` moved towards 0 (never past it) until no triangle's surface rises more than
    ``slope`` over its plane; fixed points (not ``moving``) stay at 0.

    First the largest function under |disp| that rises at most 0.7 ``slope`` along every edge,
    for the positive and the negative part (shortest paths from a source joined to each vertex
    by its value: one Dijkstra each). That leaves only triangles whose corners differ across a
    short side steeper than their edges: their corners are scaled towards 0 by how much too
    steep they are, pass by pass over the triangles around what changed, until none is (after
    many passes, the corners of any still too steep are set to 0).
    """
    d = np.where(moving, disp, 0.0)
    both = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
    key = np.sort(np.minimum(both[:, 0], both[:, 1]) * len(d) + np.maximum(both[:, 0], both[:, 1]))
    key = key[np.r_[True, key[1:] != key[:-1]]]  # each edge once: the sparse graph would add up repeats
    edges = np.stack([key // len(d), key % len(d)], axis=1)
    length = np.linalg.norm(pos[edges[:, 0]] - pos[edges[:, 1]], axis=1)
    d = np.where(d > 0, _envelope(np.maximum(d, 0.0), edges, length, 0.7 * slope), 0.0) - np.where(
        d < 0, _envelope(np.maximum(-d, 0.0), edges, length, 0.7 * slope), 0.0
    )
    p0, p1, p2 = pos[tris[:, 0]], pos[tris[:, 1]], pos[tris[:, 2]]
    twice = np.einsum("ij,ij->i", cross(p1 - p0, p2 - p0), normals)  # twice the area, > 0
    ok = twice > 0
    tris, normals, twice = tris[ok], normals[ok], twice[ok]
    p0, p1, p2 = p0[ok], p1[ok], p2[ok]
    # gradient of the hat function of each corner: n × (opposite edge) / twice the area
    g = (
        np.stack([cross(normals, p2 - p1), cross(normals, p0 - p2), cross(normals, p1 - p0)], axis=1)
        / twice[:, None, None]
    )
    corner = tris.reshape(-1)
    by_vertex = np.argsort(corner, kind="stable")
    vertex_start = np.searchsorted(corner[by_vertex], np.arange(len(d) + 1))
    active = np.arange(len(tris))
    for sweep in range(10_000):
        grad = np.einsum("tkj,tk->tj", g[active], d[tris[active]])
        steep = np.sqrt(np.einsum("ij,ij->i", grad, grad))
        too = steep > slope
        if not too.any():
            break
        bad = active[too]
        factor = slope / steep[too] * (1 - 1e-9)
        corners = tris[bad].reshape(-1)
        scale = np.ones(len(d))
        np.minimum.at(scale, corners, np.repeat(factor, 3))
        if sweep >= 100:
            scale[corners] = 0.0
        mark = np.zeros(len(d), dtype=bool)
        mark[corners] = True
        changed = np.flatnonzero(mark)
        d[changed] *= scale[changed]
        # next pass: the triangles around the corners that moved
        counts = vertex_start[changed + 1] - vertex_start[changed]
        around = np.zeros(len(tris), dtype=bool)
        around[by_vertex[np.repeat(vertex_start[changed], counts) + ragged_arange(counts)] // 3] = True
        active = np.flatnonzero(around)
    d[~moving] = 0.0
    return d


def _envelope(value: F64, edges: I64, length: F64, slope: float) -> F64:
    """The largest function under ``value`` (>= 0) that rises at most ``slope`` × length along each edge."""
    n = len(value)
    # a source joined to every vertex by value / slope (plus a hair: zero weights are no edges)
    hair = 1e-12 * (float(length.max(initial=0.0)) or 1.0)
    rows = np.concatenate([edges[:, 0], edges[:, 1], np.full(n, n)])
    cols = np.concatenate([edges[:, 1], edges[:, 0], np.arange(n)])
    weight = np.concatenate([length, length, value / slope + hair])
    from scipy.sparse import coo_matrix  # noisy cracks only: importing scipy costs ~0.3 s
    from scipy.sparse.csgraph import dijkstra

    graph = coo_matrix((weight, (rows, cols)), shape=(n + 1, n + 1)).tocsr()
    dist = np.asarray(dijkstra(graph, directed=True, indices=n))[:n]
    return np.asarray(np.minimum(value, np.maximum(dist - hair, 0.0) * slope), dtype=np.float64)


def crack_normals(positions: F64, faces: I64, crack: I64) -> F64:
    """Per corner (k, 3, 3) of the cut faces ``faces`` (k, 3): the area-weighted mean of the face
    normals around the corner's position, over the faces of the same crack only."""
    tri = positions[faces]
    geo = cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # length: twice the area
    _, cls = same_position(positions)
    _, slot = np.unique(crack, return_inverse=True)
    _, group = np.unique(cls[faces] * (int(slot.max(initial=0)) + 1) + slot.reshape(-1, 1), return_inverse=True)
    group = group.reshape(-1)
    own = np.repeat(geo, 3, axis=0)
    summed = np.stack([np.bincount(group, weights=own[:, j]) for j in range(3)], axis=1)
    n = summed[group]
    length = np.linalg.norm(n, axis=1, keepdims=True)
    own_len = np.linalg.norm(own, axis=1, keepdims=True)
    flat = np.divide(own, own_len, out=np.zeros_like(own), where=own_len > 0)
    out = np.where(length > 0, n / np.where(length > 0, length, 1.0), flat)
    return out.reshape(-1, 3, 3)

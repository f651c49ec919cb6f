"""Tilings: convex cells that share their faces exactly, one vertex array for all of them.

The noisy cracks (``noise.py``) and the brick and slice patterns need what a list of
separate convex cells does not give: the face between two cells as *one* polygon, the same
vertex ids (so the same floats) on both sides, and every edge the same segment in each face
that holds it. A ``Tiling`` keeps that: global vertices, faces as rings of vertex ids
(counter-clockwise about the face's normal, which points out of cell ``a``), and which cells
each face bounds.

One operation builds everything: ``split`` cuts every cell a plane crosses into its two
parts, exactly as a polyhedral complex is cut. A crossing edge gets one new vertex, made from
its lower id end, and every face through the edge gets it; each split cell gets a cap on the
plane, chained from the on-plane edges of its faces (no angle sorting, so no trouble with
near-coincident vertices). Clipping to a box is six splits that drop the far side; the slice
pattern's arrangement is a split per plane; a gap is a per-cell clip by its faces' planes
moved in. Because every cell a plane crosses is split, an edge never ends inside another
face (no T-junctions) except where a builder puts them on purpose (``brick``).
"""

from __future__ import annotations

import itertools
import operator
from dataclasses import dataclass, field

import numpy as np

from .errors import EngineError
from .geometry import unique_ints
from .model import F64, I64

BOX = -1  # the other side of an outer face: nothing (cells.BOX_FACE)

# a face's sides of a plane as bits (Tiling._sides): vertices before it, on it, beyond it
_NEAR, _ON, _FAR = 1, 2, 4
_BOTH = _NEAR | _FAR
_SIDE_BITS = np.array([_NEAR, _ON, _FAR], dtype=np.int64)  # by side + 1
# the columns of _FaceRows.meta, and those a dead row has -1 in
_ID, _START, _LEN, _A, _B = range(5)
_DEAD_COLUMNS = np.array([_ID, _A, _B], dtype=np.int64)

_DOP = np.array([d for d in itertools.product((-1.0, 0.0, 1.0), repeat=3) if any(d)], dtype=np.float64)
#: the 26 directions of the axes, face diagonals and corner diagonals (a 26-DOP)
DOP_DIRECTIONS = _DOP / np.linalg.norm(_DOP, axis=1, keepdims=True)


@dataclass
class Face:
    """A convex polygon between cell ``a`` and ``b`` (or BOX); ``normal`` points out of ``a``.

    ``shared``: both cells hold this very ring (a tiling); otherwise it belongs to ``a`` alone
    and ``b`` is only the neighbour across it (after a gap). ``gap``: how far the face was moved
    in from the plane it shares with ``b``.

    A tiling keeps its faces' rings and cells as arrays between splits (``Tiling._face_rows``),
    found again by identity: replace a face in its slot, never change one in place.
    """

    ring: list[int]
    normal: F64
    offset: float
    a: int
    b: int
    shared: bool = True
    gap: float = 0.0


@dataclass
class Tiling:
    """Convex cells with shared faces; ``site`` of each cell (its Voronoi site, or its centroid)."""

    points: list[F64]
    faces: list[Face | None]
    cells: dict[int, set[int]]  # cell -> face ids
    site: dict[int, F64] = field(default_factory=dict)
    scale: float = 1.0  # the size of the whole: signs within 1e-12 of it are "on the plane"

    def add_point(self, p: F64) -> int:
        self.points.append(np.asarray(p, dtype=np.float64))
        return len(self.points) - 1

    def add_face(self, face: Face) -> int:
        self.faces.append(face)
        fid = len(self.faces) - 1
        self.cells.setdefault(face.a, set()).add(fid)
        if face.shared and face.b != BOX:
            self.cells.setdefault(face.b, set()).add(fid)
        return fid

    def drop_face(self, fid: int) -> None:
        face = self.faces[fid]
        assert face is not None
        for c in (face.a, face.b):
            if c in self.cells:
                self.cells[c].discard(fid)
        self.faces[fid] = None

    def oriented(self, fid: int, cell: int) -> tuple[list[int], F64, float]:
        """(ring, outward normal, offset) of face ``fid`` as seen from ``cell``."""
        f = self.faces[fid]
        assert f is not None
        if f.a == cell:
            return f.ring, f.normal, f.offset
        return f.ring[::-1], -f.normal, -f.offset

    def neighbour(self, fid: int, cell: int) -> int:
        f = self.faces[fid]
        assert f is not None
        return f.b if f.a == cell else f.a

    def cell_vertices(self, cell: int) -> list[int]:
        ids: set[int] = set()
        for fid in self.cells[cell]:
            f = self.faces[fid]
            assert f is not None
            ids.update(f.ring)
        return sorted(ids)

    def centroid(self, cell: int) -> F64:
        pts = np.array([self.points[v] for v in self.cell_vertices(cell)])
        return np.asarray(pts.mean(axis=0), dtype=np.float64)

    # ------------------------------------------------------------------------------------

    def split(
        self, normal: F64, offset: float, keep_far: bool = True, cap_neighbour: int | None = None, cap_gap: float = 0.0
    ) -> None:
        """Cut every cell that the plane ``normal · x = offset`` crosses into its two parts.

        The near part (``normal · x < offset``) keeps the cell's id; the far part gets a new id,
        or is dropped with ``keep_far`` False (its faces towards kept cells become outer faces).
        ``cap_neighbour``: the neighbour the caps face (BOX unless given; a gap's clip names the
        cell across the face it moved).
        """
        normal = np.asarray(normal, dtype=np.float64)
        pts = self._points_array()
        s = pts @ normal - offset
        eps = 1e-12 * self.scale
        sign = np.where(s > eps, 1, np.where(s < -eps, -1, 0))
        n_old = len(sign)
        beyond, before = bool((sign > 0).any()), bool((sign < 0).any())
        if not beyond or (not before and keep_far):
            return  # the plane crosses no cell (and, clipping, nothing lies beyond it)
        crossing, far_only, sides = self._sides(sign, keep_far)
        if not crossing and not far_only:
            return
        if not keep_far:
            self._clip(normal, offset, s, sign, crossing, far_only, sides, cap_neighbour, cap_gap)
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
            # a face's own neighbour (not shared: a gap's) is only a name, never one of these parts
            b_far = far_of.get(face.b, face.b) if face.shared and face.b != BOX else face.b
            if sides[fid] & _BOTH == _BOTH:  # vertices on both sides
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
            elif sides[fid] & _FAR and (a_far != face.a or b_far != face.b):  # wholly on the far side
                self.drop_face(fid)
                self.add_face(Face(face.ring, face.normal, face.offset, a_far, b_far, face.shared, face.gap))
        # caps: each split cell's on-plane edges, as its near part's faces see them, reversed
        for c in crossing:
            nxt: dict[int, int] = {}
            for fid in self.cells[c]:
                ring, _, _ = self.oriented(fid, c)
                k = len(ring)
                for i in range(k):
                    u, v = ring[i], ring[(i + 1) % k]
                    # new vertices (ids past the signs) lie on the plane
                    if (u >= n_old or sign[u] == 0) and (v >= n_old or sign[v] == 0):
                        nxt[v] = u
            cap = _chain(nxt)
            if cap is None:
                raise EngineError("splitting a cell by a plane: its cut is not one loop")
            across = far_of[c] if cap_neighbour is None else cap_neighbour
            self.add_face(Face(cap, normal.copy(), float(offset), c, across, shared=cap_neighbour is None, gap=cap_gap))
        for c in crossing:
            self.site.setdefault(far_of[c], self.site.get(c, np.zeros(3)))
        if not keep_far:
            for c in [far_of[c] for c in crossing] + far_only:
                self._drop_cell(c)

    def _clip(
        self,
        normal: F64,
        offset: float,
        s: F64,
        sign: I64,
        crossing: list[int],
        far_only: list[int],
        sides: I64,
        cap_neighbour: int | None,
        cap_gap: float,
    ) -> None:
        """``split`` with ``keep_far`` False: what the general path leaves, written directly.

        The general path builds every far part (the far half of each crossing face, the far
        faces relabelled to the far cells, a cap on each far part) and then drops those cells,
        which leaves their slots None and turns the caps into outer faces of the near parts.
        Here the far parts are never built: their face ids are only counted (so every later id
        is the one the general path gives), the near halves and the caps are made once, and the
        cells' face sets see the same adds and discards in the same order (their iteration order
        is then the same too, which the caps' chaining reads). Cut vertices are made all at once,
        in the order the general path meets their edges, with the same float operations.
        """
        faces, cells = self.faces, self.cells
        rows = self.__dict__["_rows_cache"]  # as _sides left it: up to date
        assert isinstance(rows, _FaceRows)
        side = sign.tolist()
        next_id = max(cells) + 1 if cells else 0
        far_ids = [next_id + i for i in range(len(crossing))]
        cut_cells = set(crossing)
        faces_of = sorted({fid for c in crossing for fid in cells[c]})
        base = slot = len(faces)
        new_faces: list[Face | None] = []  # far halves and far faces stay None
        # a cut face with no vertex on the plane and one crossing each way: its near half's one
        # edge on the plane (from the cut going beyond to the one coming back)
        plain_edge: dict[int, tuple[int, int]] = {}
        emptied: list[int] = []
        cut_vertex: dict[tuple[int, int], int] = {}
        cut_lo: list[int] = []
        cut_hi: list[int] = []
        first_new = len(self.points)
        for fid, bits in zip(faces_of, sides[faces_of].tolist(), strict=True):
            if bits & _BOTH == _BOTH:
                halved = True
            elif bits & _FAR:
                face = faces[fid]
                assert face is not None
                # the general path's a_far != a or b_far != b: relabelled to a far part
                if face.a not in cut_cells and not (face.shared and face.b != BOX and face.b in cut_cells):
                    continue
                halved = False
            else:
                continue
            face = faces[fid]
            assert face is not None
            a, b = face.a, face.b
            # drop_face's discards (its slot is emptied below)
            if a in cells:
                cells[a].discard(fid)
            if b in cells:
                cells[b].discard(fid)
            faces[fid] = None
            rows.seen[fid] = None
            emptied.append(fid)
            if not halved:
                new_faces.append(None)
                slot += 1
                continue
            near: list[int] = []
            ring = face.ring
            out = back = crossings = 0
            for u, v in zip(ring, ring[1:] + ring[:1], strict=True):
                su = side[u]
                if su <= 0:
                    near.append(u)
                if su * side[v] < 0:
                    key = (u, v) if u < v else (v, u)
                    w = cut_vertex.get(key)
                    if w is None:
                        w = first_new + len(cut_lo)
                        cut_lo.append(key[0])
                        cut_hi.append(key[1])
                        cut_vertex[key] = w
                    near.append(w)
                    crossings += 1
                    if su < 0:
                        out = w
                    else:
                        back = w
            if crossings == 2 and not bits & _ON:
                plain_edge[slot] = (out, back)
            cells.setdefault(a, set()).add(slot)
            if face.shared and b != BOX:
                cells.setdefault(b, set()).add(slot)
            new_faces.append(Face(near, face.normal, face.offset, a, b, face.shared, face.gap))
            new_faces.append(None)
            slot += 2
        rows.forget(emptied)
        if cut_lo:
            pts = self._points_array()
            lo_i = np.array(cut_lo, dtype=np.int64)
            hi_i = np.array(cut_hi, dtype=np.int64)
            t = s[lo_i] / (s[lo_i] - s[hi_i])
            made = pts[lo_i] + t[:, None] * (pts[hi_i] - pts[lo_i])
            self.points.extend(list(made))
        faces.extend(new_faces)
        # caps: each cut cell's on-plane edges, as its near part's faces see them, reversed, in
        # the general path's order (a plain near half gives its one edge where its ring would);
        # the new vertices lie on the plane, and an old face with no vertex on it has no edge there
        on = (sign == 0).tolist() + [True] * len(cut_lo)
        edgeless = (sides[:base] & _ON == 0).tolist()
        for c in crossing:
            nxt: dict[int, int] = {}
            for fid in cells[c]:
                if fid < base:
                    if edgeless[fid]:
                        continue
                else:
                    edge = plain_edge.get(fid)
                    if edge is not None:
                        f = faces[fid]
                        assert f is not None
                        if f.a == c:
                            nxt[edge[1]] = edge[0]
                        else:  # the ring reversed
                            nxt[edge[0]] = edge[1]
                        continue
                f = faces[fid]
                assert f is not None
                ring = f.ring if f.a == c else f.ring[::-1]
                for u, v in zip(ring, ring[1:] + ring[:1], strict=True):
                    if on[u] and on[v]:
                        nxt[v] = u
            cap = _chain(nxt)
            if cap is None:
                raise EngineError("splitting a cell by a plane: its cut is not one loop")
            cells[c].add(len(faces))
            # as the general path leaves it: the far part's drop turns the cap into an outer face
            if cap_neighbour is None:
                faces.append(Face(cap, normal.copy(), float(offset), c, BOX, True, cap_gap))
            else:
                faces.append(Face(cap, normal.copy(), float(offset), c, cap_neighbour, False, cap_gap))
        for c in far_ids:
            self.site.pop(c, None)
        for c in far_only:
            self._drop_cell(c)

    def _points_array(self) -> F64:
        """``points`` as one array, kept between calls (points are only ever appended)."""
        cached = self.__dict__.get("_points_cache")
        if cached is None or len(cached) > len(self.points):
            cached = np.asarray(self.points, dtype=np.float64).reshape(-1, 3)
        elif len(cached) < len(self.points):
            cached = np.vstack([cached, np.asarray(self.points[len(cached) :], dtype=np.float64)])
        self.__dict__["_points_cache"] = cached
        return cached

    def _face_rows(self) -> _FaceRows:
        """The live faces as arrays (``_FaceRows``), kept between calls like ``_points_cache``.

        Faces are values here: a slot whose face is replaced (not changed in place) is read
        again, found by identity against the faces last read; slots added since are appended.
        """
        faces = self.faces
        rows = self.__dict__.get("_rows_cache")
        if not isinstance(rows, _FaceRows) or len(rows.seen) > len(faces):
            rows = _FaceRows()
        seen = rows.seen
        n = len(seen)
        try:
            fresh = seen == faces[:n]  # item by item, identity first: quick when nothing changed
        except ValueError:  # two distinct faces compared by value: numpy normals
            fresh = False
        read: list[int] = []
        if not fresh:
            changed = np.flatnonzero(~np.fromiter(map(operator.is_, seen, faces), bool, count=n))
            rows.forget(changed)
            for fid in changed.tolist():
                seen[fid] = faces[fid]
                if faces[fid] is not None:
                    read.append(fid)
        if len(faces) > n:
            seen.extend(faces[n:])
            rows.grow_slots(len(faces))
            read.extend(fid for fid in range(n, len(faces)) if faces[fid] is not None)
        if read:
            rows.read(read, faces)
        if 2 * rows.dead > rows.n:
            rows.compact()
        self.__dict__["_rows_cache"] = rows
        return rows

    def _sides(self, sign: I64, keep_far: bool) -> tuple[list[int], list[int], I64]:
        """(cells with vertices on both sides of a plane, cells wholly beyond it unless
        ``keep_far``, in id order; each face's sides, by face id, as bits: _NEAR, _ON, _FAR for
        a vertex before, on and beyond the plane) from each vertex's side (-1, 0, 1): all faces
        at once. Slots past the faces (one) and empty ones hold anything."""
        rows = self._face_rows()
        n = rows.n
        meta = rows.meta[:n]
        if n:
            bits = np.bitwise_or.reduceat(_SIDE_BITS[sign + 1][rows.flat[: rows.n_flat]], meta[:, _START])
        else:
            bits = np.zeros(0, dtype=np.int64)
        top = max(self.cells) + 1 if self.cells else 0
        # a dead row's labels and face id are -1: the extra last entry, never read
        per_cell = np.zeros(top + 1, dtype=np.int64)
        np.bitwise_or.at(per_cell, meta[:, _A], bits)
        np.bitwise_or.at(per_cell, meta[:, _B], bits)
        crossing, far_only = [], []
        cell_bits = per_cell.tolist()
        for c in sorted(self.cells):
            got = cell_bits[c]
            if got & _BOTH == _BOTH:
                crossing.append(c)
            elif got & _FAR and not keep_far:
                far_only.append(c)
        by_id = np.zeros(len(self.faces) + 1, dtype=np.int64)
        by_id[meta[:, _ID]] = bits
        return crossing, far_only, by_id

    def _drop_cell(self, cell: int) -> None:
        """Remove ``cell``; faces towards it from other cells become outer faces."""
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

    def clip_box(self, lo: F64, hi: F64) -> None:
        """Keep only what lies in the box [lo, hi]."""
        eye = np.eye(3)
        for k in range(3):
            self.split(eye[k], float(hi[k]), keep_far=False)
            self.split(-eye[k], float(-lo[k]), keep_far=False)

    def clip_around(self, points: F64, pad: float) -> None:
        """Keep only what lies within ``pad`` of the 26-sided hull of ``points`` (the box with its
        edges and corners cut off at 45°): a round mesh's cells lose twice the volume the box takes
        off them."""
        for direction in DOP_DIRECTIONS:
            self.split(direction, float((points @ direction).max()) + pad, keep_far=False)

    def shrunk(self, gap: float) -> Tiling:
        """Every cell on its own, each face towards another cell moved in by ``gap / 2``.

        The cells no longer share faces; each face still names the cell across it.
        """
        out = Tiling([], [], {}, dict(self.site), self.scale)
        for c in sorted(self.cells):
            one = Tiling([], [], {}, {c: self.site.get(c, np.zeros(3))}, self.scale)
            remap: dict[int, int] = {}
            for v in self.cell_vertices(c):
                remap[v] = one.add_point(self.points[v])
            planes = []
            for fid in sorted(self.cells[c]):
                ring, normal, offset = self.oriented(fid, c)
                across = self.neighbour(fid, c)
                one.add_face(Face([remap[v] for v in ring], normal, offset, c, across, shared=False))
                if across != BOX:
                    planes.append((normal, offset, across))
            for normal, offset, across in planes:
                if c not in one.cells:
                    break
                one._clip_own(normal, offset - gap / 2, across, gap)
            if c not in one.cells or not one.cells[c]:
                continue  # the gap swallowed the cell
            base = len(out.points)
            out.points.extend(one.points)
            for fid in sorted(one.cells[c]):
                f = one.faces[fid]
                assert f is not None
                out.add_face(Face([v + base for v in f.ring], f.normal, f.offset, c, f.b, False, f.gap))
        out.site = {c: out.site[c] for c in out.cells if c in out.site}
        return out

    def _clip_own(self, normal: F64, offset: float, across: int, gap: float) -> None:
        """Clip the single cell of this tiling by a plane moved in; the cap faces ``across``."""
        (cell,) = self.cells
        pts = np.asarray(self.points)
        s = pts[self.cell_vertices(cell)] @ normal - offset
        eps = 1e-12 * self.scale
        if s.max() <= eps:
            return  # already inside (the face moved by an earlier, parallel plane)
        if s.min() >= -eps:
            self.cells.pop(cell)
            return
        self.split(normal, offset, keep_far=False, cap_neighbour=across, cap_gap=gap)


class _FaceRows:
    """A tiling's faces as arrays, one row a face (``Tiling._face_rows``): in ``meta``, the face
    id, its ring's start in ``flat`` (all rings end to end) and length, ``a``, and ``b`` where
    shared, else BOX; ``row_of`` maps a face id to its row (-1: none); ``seen`` holds the faces
    read. The first ``n`` rows and ``n_flat`` ids are used (the arrays grow by doubling). A
    dropped face's row stays, its id and labels -1, until such rows are half of them."""

    def __init__(self) -> None:
        self.seen: list[Face | None] = []
        self.meta = np.zeros((64, 5), dtype=np.int64)
        self.flat = np.zeros(256, dtype=np.int64)
        self.row_of = np.full(64, -1, dtype=np.int64)
        self.n = self.n_flat = self.dead = 0

    def grow_slots(self, slots: int) -> None:
        """Room in ``row_of`` for ``slots`` face ids (the new ones rowless)."""
        if slots > len(self.row_of):
            more = np.full(max(slots, 2 * len(self.row_of)), -1, dtype=np.int64)
            more[: len(self.row_of)] = self.row_of
            self.row_of = more

    def read(self, fids: list[int], faces: list[Face | None]) -> None:
        """Append rows for the faces ``fids`` (none of them empty)."""
        meta: list[tuple[int, int, int, int, int]] = []
        flat: list[int] = []
        for fid in fids:
            f = faces[fid]
            assert f is not None
            meta.append((fid, self.n_flat + len(flat), len(f.ring), f.a, f.b if f.shared else BOX))
            flat.extend(f.ring)
        n, m = self.n + len(meta), self.n_flat + len(flat)
        if n > len(self.meta):
            grown = np.zeros((max(n, 2 * len(self.meta)), 5), dtype=np.int64)
            grown[: self.n] = self.meta[: self.n]
            self.meta = grown
        if m > len(self.flat):
            longer = np.zeros(max(m, 2 * len(self.flat)), dtype=np.int64)
            longer[: self.n_flat] = self.flat[: self.n_flat]
            self.flat = longer
        self.meta[self.n : n] = meta
        self.flat[self.n_flat : m] = flat
        self.row_of[fids] = np.arange(self.n, n)
        self.n, self.n_flat = n, m

    def forget(self, fids: list[int] | I64) -> None:
        """The faces ``fids`` left their slots: their rows (where they have one) die."""
        rows = self.row_of[fids]
        rows = rows[rows >= 0]
        self.meta[rows[:, None], _DEAD_COLUMNS] = -1
        self.row_of[fids] = -1
        self.dead += len(rows)

    def compact(self) -> None:
        """Drop the dead rows."""
        meta = self.meta[: self.n]
        keep = meta[:, _ID] >= 0
        flat = self.flat[: self.n_flat][np.repeat(keep, meta[:, _LEN])]
        meta = meta[keep]
        meta[:, _START] = np.cumsum(meta[:, _LEN]) - meta[:, _LEN]
        self.n, self.n_flat, self.dead = len(meta), len(flat), 0
        self.meta = np.zeros((max(64, 2 * self.n), 5), dtype=np.int64)
        self.meta[: self.n] = meta
        self.flat = np.zeros(max(256, 2 * self.n_flat), dtype=np.int64)
        self.flat[: self.n_flat] = flat
        self.row_of[:] = -1
        self.row_of[meta[:, _ID]] = np.arange(self.n)


def _chain(nxt: dict[int, int]) -> list[int] | None:
    """The single loop through the directed edges ``u -> nxt[u]``, from the lowest id, or None."""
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


def voronoi_tiling(sites: F64, guards: F64, scale: float) -> Tiling:
    """The Voronoi cells of ``sites`` (bounded by the ``guards``) as a tiling.

    Ridges come from Qhull with their vertices in order; vertices closer than 1e-12 × scale
    are merged first (co-spherical sites give several copies of one vertex), so a ridge that
    shrinks to a segment or a point drops out and its neighbours close over it. Each face's
    plane is the one ``cells.voronoi_cells`` gives the same two sites, bit for bit.
    """
    from scipy.spatial import QhullError, Voronoi, cKDTree  # noisy cells only: importing it costs ~0.4 s

    k = len(sites)
    pts = np.vstack([sites, guards])
    try:
        vor = Voronoi(pts)
    except QhullError as exc:
        raise EngineError(f"Voronoi diagram failed: {str(exc).splitlines()[0]}") from None
    verts = np.asarray(vor.vertices, dtype=np.float64)
    rep = np.arange(len(verts))
    pairs = cKDTree(verts).query_pairs(1e-12 * scale, output_type="ndarray") if len(verts) else np.zeros((0, 2))
    for u, v in sorted(map(tuple, np.asarray(pairs, dtype=np.int64).tolist())):
        ru, rv = _root(rep, u), _root(rep, v)
        if ru != rv:
            rep[max(ru, rv)] = min(ru, rv)
    rep = np.array([_root(rep, i) for i in range(len(rep))], dtype=np.int64)
    tiling = Tiling([], [], {}, {i: sites[i] for i in range(k)}, scale)
    new_id = np.full(len(verts), -1, dtype=np.int64)
    used_of = {}
    for v in unique_ints(rep).tolist():
        new_id[v] = tiling.add_point(verts[v])
        used_of[int(new_id[v])] = v
    # the rings first (merged vertices, refusals in ridge order), then every plane and winding at once
    kept: list[tuple[int, int, list[int]]] = []
    for (a, b), ring in zip(np.asarray(vor.ridge_points).tolist(), vor.ridge_vertices, strict=True):
        if a >= k and b >= k:
            continue
        if -1 in ring:
            raise EngineError(f"Voronoi cell {min(a, b)} is unbounded")
        ids = [int(new_id[rep[v]]) for v in ring]
        ids = [v for i, v in enumerate(ids) if v != ids[i - 1]] if len(set(ids)) > 1 else []
        if len(set(ids)) < 3:
            continue  # a ridge merged down to a segment or a point
        if len(set(ids)) != len(ids):
            raise EngineError(f"Voronoi ridge between sites {a} and {b} is not a simple polygon")
        kept.append((min(a, b), max(a, b), ids))
    if kept:
        lo_site = np.array([r[0] for r in kept], dtype=np.int64)
        hi_site = np.array([r[1] for r in kept], dtype=np.int64)
        # the planes as voronoi_cells computes them for the lower site
        d = pts[hi_site] - sites[lo_site]
        normals = d / np.linalg.norm(d, axis=1, keepdims=True)
        offsets = np.einsum("ij,ij->i", normals, 0.5 * (pts[hi_site] + sites[lo_site]))
        # each ring's area vector: the fan from its first corner, summed ring by ring
        sizes = np.array([len(r[2]) for r in kept], dtype=np.int64)
        start = np.cumsum(sizes) - sizes
        corner = verts[np.array([used_of[v] for r in kept for v in r[2]], dtype=np.int64)]
        fans = sizes - 2
        fan_start = np.cumsum(fans) - fans
        tri_ring = np.repeat(np.arange(len(kept)), fans)
        first = start[tri_ring]
        inner = first + 1 + np.arange(len(tri_ring)) - fan_start[tri_ring]
        e1, e2 = corner[inner] - corner[first], corner[inner + 1] - corner[first]
        twice = e1[:, [1, 2, 0]] * e2[:, [2, 0, 1]] - e1[:, [2, 0, 1]] * e2[:, [1, 2, 0]]
        area = np.add.reduceat(twice, fan_start, axis=0)
        backwards = np.einsum("ij,ij->i", area, normals) < 0
        for r, (lo, hi, ids) in enumerate(kept):
            ring = ids[::-1] if backwards[r] else ids
            tiling.add_face(Face(ring, normals[r].copy(), float(offsets[r]), lo, hi if hi < k else BOX))
    for i in range(k):
        tiling.cells.setdefault(i, set())
    return tiling


def _root(rep: I64, i: int) -> int:
    while rep[i] != i:
        i = int(rep[i])
    return i


def box_tiling(lo: F64, hi: F64) -> Tiling:
    """One cell (id 0): the box [lo, hi], every face an outer one."""
    tiling = Tiling([], [], {0: set()}, {0: 0.5 * (lo + hi)}, float(np.max(hi - lo)) or 1.0)
    ids = {}
    for corner in range(8):
        p = np.array([hi[k] if corner >> k & 1 else lo[k] for k in range(3)])
        ids[corner] = tiling.add_point(p)
    eye = np.eye(3)
    for k in range(3):
        a, b = (k + 1) % 3, (k + 2) % 3
        for side in (0, 1):
            # the face's corners counter-clockwise about its outward normal (±e_k)
            quad = [(0, 0), (1, 0), (1, 1), (0, 1)] if side else [(0, 0), (0, 1), (1, 1), (1, 0)]
            ring = [ids[(side << k) | (i << a) | (j << b)] for i, j in quad]
            normal = eye[k] if side else -eye[k]
            offset = float(hi[k]) if side else float(-lo[k])
            tiling.add_face(Face(ring, normal, offset, 0, BOX))
    return tiling


def renumbered(tiling: Tiling) -> Tiling:
    """The same tiling with its cells numbered 0, 1, ... in the order of their ids."""
    new = {c: i for i, c in enumerate(sorted(c for c in tiling.cells if tiling.cells[c]))}
    out = Tiling(list(tiling.points), [], {i: set() for i in new.values()}, {}, tiling.scale)
    for f in tiling.faces:
        if f is None or f.a not in new:
            continue
        b = new.get(f.b, BOX) if f.b != BOX else BOX
        out.add_face(Face(f.ring, f.normal, f.offset, new[f.a], b, f.shared, f.gap))
    for c, i in new.items():
        out.site[i] = tiling.site[c] if c in tiling.site else out.centroid(i)
    return out

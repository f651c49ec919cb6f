"""Clean-up: merge small islands into the neighbour they touch; optional simplification."""

from __future__ import annotations

import numpy as np

from . import kernel
from .band import no_band
from .cells import Cell, cell_solid
from .cut import kernel_solid, read_piece
from .errors import EngineError
from .geometry import bounds, components, cross, unique_ints
from .interior import tangent_frame
from .metadata import contact_graph
from .model import F64, I64, INTERIOR, Piece, Solid
from .validate import same_position, topology, weld_by_position


def merge_small(pieces: list[Piece], cells: dict[int, Cell], solid: Solid, threshold: float) -> list[Piece]:
    """Merge every piece under ``threshold`` volume into the neighbour it shares most area with.

    The merged piece is cut afresh: mesh ∩ (the union of the convex cells of
    every piece merged into it so far), read back from manifold3d. Voronoi
    cells share their faces exactly, so that union has no face between the
    merged cells and the result no internal wall; uniting the two pieces
    instead keeps both of their near-coincident, differently triangulated crack
    faces. Volume is conserved (checked).

    Which islands of the re-cut make up the merged piece is decided by a point
    strictly inside each original piece. Where an island also holds a piece
    that was not asked for (on a non-convex input, another island of one of the
    cells that touches the merged piece through the removed crack), that piece
    is merged too. A small piece that touches nothing (a separate body) stays.
    """
    if threshold <= 0 or all(p.volume >= threshold for p in pieces):
        return pieces  # the usual case: nothing to merge, and no inside points to find
    pieces = list(pieces)
    # the original pieces (islands of mesh ∩ one cell) by index; a current piece holds a set of them
    orig_cell = [p.cell for p in pieces]
    orig_volume = [p.volume for p in pieces]
    orig_point = [_inside_point(p) for p in pieces]
    held: list[list[int]] = [[k] for k in range(len(pieces))]
    raw_neighbour = [p.face_neighbour for p in pieces]
    whole: kernel.Manifold | None = None
    hulls: dict[int, kernel.Manifold] = {}
    while True:
        target = _merge_target(pieces, threshold)
        if target is None:
            return pieces
        k, into = target
        if whole is None:
            whole = kernel_solid(solid, no_band(solid.surface))
        merging = {k, into}
        while True:
            origs = sorted(o for i in merging for o in held[i])
            region_cells = sorted({orig_cell[o] for o in origs})
            for c in region_cells:
                if c not in hulls:
                    hulls[c] = _cell_solid(cells[c])
            region = kernel.union([hulls[c] for c in region_cells], "merging a small piece: the union of its cells")
            part = kernel.checked(whole ^ region, "merging a small piece: the boolean")
            islands = part.decompose()
            # every island of mesh ∩ region is a union of original pieces of the region's cells
            near = [o for o in range(len(orig_cell)) if orig_cell[o] in region_cells]
            owner = dict(zip(near, _owners(islands, np.array([orig_point[o] for o in near])), strict=True))
            if any(w < 0 for w in owner.values()):
                raise EngineError("merging a small piece: a piece was not found again in the re-cut")
            kept = sorted({owner[o] for o in origs})
            extra = {o for o in near if owner[o] in kept} - set(origs)
            if not extra:
                break
            merging |= {i for i, h in enumerate(held) if extra & set(h)}
        expected = sum(orig_volume[o] for o in origs)
        got = sum(float(islands[i].volume()) for i in kept)
        if abs(got - expected) > 1e-9 * abs(solid.volume):
            raise EngineError(f"merging a small piece changed the volume from {expected!r} to {got!r}")
        union = kernel.compose([islands[i] for i in kept])
        merged = read_piece(union, pieces[into].cell, [cells[c] for c in region_cells], solid.run_material)
        if merged is None:
            raise EngineError("merging a small piece gave an empty solid")
        pieces[into], held[into], raw_neighbour[into] = merged, origs, merged.face_neighbour
        stay = [i for i in range(len(pieces)) if i == into or i not in merging]
        pieces = [pieces[i] for i in stay]
        held = [held[i] for i in stay]
        raw_neighbour = [raw_neighbour[i] for i in stay]
        _alias_neighbours(pieces, held, orig_cell, raw_neighbour)


def _cell_solid(cell: Cell) -> kernel.Manifold:
    """A convex cell as a manifold whose face triangulation depends only on the face.

    Two cells sharing a face then carry the very same triangles on it, so their
    union has no trace of it. (A plain convex hull of each cell triangulates a
    shared polygon each its own way; its corners are not exactly coplanar, so
    the union keeps a zero-volume wall between the cells.)
    """
    if cell.surface is not None:  # noisy or brick cells: their own surfaces share their faces' triangles
        return cell_solid(cell)
    v = cell.vertices
    tol = 1e-9 * (float(np.ptp(v, axis=0).max()) or 1.0)
    tris: list[I64] = []
    for n, off in zip(cell.normals, cell.offsets, strict=True):
        on = np.flatnonzero(np.abs(v @ n - off) <= tol)
        if len(on) < 3:
            continue
        rel = v[on] - v[on].mean(axis=0)
        t1, t2 = tangent_frame(n[None, :])
        # (t1, -t2) turns counter-clockwise about n: the ring runs the way the face is wound
        ring = on[np.argsort(np.arctan2(-(rel @ t2[0]), rel @ t1[0]), kind="stable")]
        # a fan from the face's lexicographically smallest corner: the same from either side
        first = min(range(len(ring)), key=lambda i: tuple(v[ring[i]]))
        ring = np.roll(ring, -first)
        tris.append(np.stack([np.full(len(ring) - 2, ring[0]), ring[1:-1], ring[2:]], axis=1))
    if tris:
        solid = kernel.try_solid(v, np.vstack(tris))
        if solid is not None:
            return solid
    # degenerate corners (e.g. a gap's half-space intersection): the hull is still the cell
    return kernel.hull(v)


def _merge_target(pieces: list[Piece], threshold: float) -> tuple[int, int] | None:
    """(small piece, the neighbour it shares most contact area with), smallest first, or None."""
    graph = contact_graph(pieces)
    for _, k in sorted((p.volume, k) for k, p in enumerate(pieces) if p.volume < threshold):
        best = max(
            ((area, b if a == k else a) for (a, b), area in graph.items() if k in (a, b)),
            default=None,
        )
        if best is not None:
            return k, best[1]
    return None


def _alias_neighbours(pieces: list[Piece], held: list[list[int]], orig_cell: list[int], raw: list[I64]) -> None:
    """Point cut faces at the cell of the piece that now holds all of their neighbour cell.

    The contact graph finds the piece across a crack by the cell index in
    ``face_neighbour``; once every island of cell ``c`` lies in a merged piece
    of cell ``d``, faces towards ``c`` face ``d``. (A cell whose islands went
    to different pieces keeps its index: its faces then find no piece.)
    """
    holders: dict[int, set[int]] = {}
    for i, h in enumerate(held):
        for o in h:
            holders.setdefault(orig_cell[o], set()).add(i)
    alias = {c: pieces[next(iter(hs))].cell for c, hs in holders.items() if len(hs) == 1}
    alias = {c: d for c, d in alias.items() if c != d}
    for p, nb in zip(pieces, raw, strict=True):
        out = nb.copy()
        for c, d in alias.items():
            out[nb == c] = d
        p.face_neighbour = out


def _inside_point(piece: Piece) -> F64:
    """A point strictly inside a closed piece: halfway along an inward ray from a large face."""
    tri = piece.positions[piece.faces]
    geo = cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = np.linalg.norm(geo, axis=1)
    size = float(np.ptp(piece.positions, axis=0).max()) or 1.0
    best: tuple[float, F64] | None = None
    for f in np.argsort(-area, kind="stable")[:4]:
        if area[f] <= 0:
            break
        origin = tri[f].mean(axis=0)
        direction = -geo[f] / area[f]
        t = _ray_hits(origin, direction, tri)
        t[f] = np.inf
        t = t[(t > 1e-9 * size) & np.isfinite(t)]  # a ray that hits nothing else says nothing
        if len(t) and (best is None or t.min() > best[0]):
            best = (float(t.min()), origin + direction * 0.5 * float(t.min()))
    if best is None:
        return np.asarray(piece.positions.mean(axis=0), dtype=np.float64)
    return best[1]


def _ray_hits(origin: F64, direction: F64, tri: F64) -> F64:
    """Distance along the ray to each triangle (Möller-Trumbore), inf where it misses."""
    e1 = tri[:, 1] - tri[:, 0]
    e2 = tri[:, 2] - tri[:, 0]
    p = cross(np.broadcast_to(direction, e2.shape), e2)
    det = np.einsum("ij,ij->i", e1, p)
    ok = np.abs(det) > 1e-300
    inv = np.divide(1.0, det, out=np.zeros_like(det), where=ok)
    s = origin - tri[:, 0]
    u = np.einsum("ij,ij->i", s, p) * inv
    q = cross(s, e1)
    v = (q @ direction) * inv
    t = np.einsum("ij,ij->i", e2, q) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1)
    return np.where(hit, t, np.inf)


def _owners(islands: list[kernel.Manifold], points: F64) -> list[int]:
    """Index of the island each point lies in (winding number > 1/2), or -1."""
    owner = np.full(len(points), -1, dtype=np.int64)
    for i, island in enumerate(islands):
        lo, hi = kernel.bounding_box(island)
        sel = np.flatnonzero((owner < 0) & np.all((points >= lo) & (points <= hi), axis=1))
        if len(sel) == 0:
            continue
        pos, faces = kernel.positions_and_faces(island)
        tri = pos[faces]
        w = _winding_numbers(tri, points[sel])
        owner[sel[w > 0.5]] = i
    return [int(x) for x in owner]


def _winding_numbers(tri: F64, points: F64, chunk: int = 1 << 20) -> F64:
    """Generalised winding number of the closed triangle soup ``tri`` at each point."""
    out = np.zeros(len(points))
    step = max(1, chunk // max(len(points), 1))
    for s in range(0, len(tri), step):
        t = tri[None, s : s + step] - points[:, None, None, :]  # (k, m, 3, 3)
        a, b, c = t[:, :, 0], t[:, :, 1], t[:, :, 2]
        la, lb, lc = (np.linalg.norm(x, axis=2) for x in (a, b, c))
        det = np.einsum("kmj,kmj->km", a, cross(b, c))
        den = (
            la * lb * lc
            + np.einsum("kmj,kmj->km", a, b) * lc
            + np.einsum("kmj,kmj->km", b, c) * la
            + np.einsum("kmj,kmj->km", c, a) * lb
        )
        out += 2.0 * np.arctan2(det, den).sum(axis=1)
    return out / (4.0 * np.pi)


def simplify(piece: Piece, ratio: float) -> tuple[Piece, bool]:
    """Simplify the exterior of a piece, keeping its cut faces and their boundary exactly.

    Exterior attributes of the new vertices come from the nearest original
    exterior vertex. Returns (piece, True), or the piece unchanged and False
    when the result would not be closed.
    """
    ext = np.flatnonzero(piece.face_material != INTERIOR)
    if ratio >= 1 or len(ext) < 16:
        return piece, False
    weld = weld_by_position(piece.positions)
    ext_faces = weld[piece.faces[ext]]
    used, local = np.unique(ext_faces, return_inverse=True)
    local = local.reshape(-1, 3)
    import fast_simplification  # only when simplifying

    pts, tris = fast_simplification.simplify(
        piece.positions[used].astype(np.float64),
        local.astype(np.int64),
        target_reduction=1.0 - ratio,
        preserve_border=True,
    )
    tris = np.asarray(tris, dtype=np.int64)
    pts = np.asarray(pts, dtype=np.float64)
    if len(tris) == 0:
        return piece, False
    # material of a new face: that of the original exterior face nearest its centroid
    orig_centroids = piece.positions[piece.faces[ext]].mean(axis=1)
    from scipy.spatial import cKDTree  # only when simplifying: importing it costs ~0.4 s

    _, face_near = cKDTree(orig_centroids).query(pts[tris].mean(axis=1))
    _, vert_near = cKDTree(piece.positions[piece.faces[ext]].reshape(-1, 3)).query(pts)
    corner = piece.faces[ext].reshape(-1)[vert_near]
    interior = np.flatnonzero(piece.face_material == INTERIOR)
    n_new = len(pts)
    positions = np.vstack([pts, piece.positions])
    normals = np.vstack([piece.normals[corner], piece.normals])
    uvs = np.vstack([piece.uvs[corner], piece.uvs])
    colors = np.vstack([piece.colors[corner], piece.colors])
    faces = np.vstack([tris, piece.faces[interior] + n_new])
    topo = topology(positions, weld_by_position(positions)[faces])
    if not topo.closed or topo.misoriented_edges or abs(topo.volume - piece.volume) > 0.5 * abs(piece.volume):
        return piece, False
    return (
        Piece(
            cell=piece.cell,
            positions=positions,
            faces=faces,
            normals=normals,
            uvs=uvs,
            colors=colors,
            face_material=np.concatenate([piece.face_material[ext][face_near], piece.face_material[interior]]),
            face_neighbour=np.concatenate([np.full(len(tris), -3), piece.face_neighbour[interior]]),
            face_normal=np.vstack([np.zeros((len(tris), 3)), piece.face_normal[interior]]),
            volume=topo.volume,
        ),
        True,
    )


#: corners of a piece closer than this × its extent are one corner. A GLB stores positions as float32
#: about the piece's centroid (inside its box, so each coordinate is at most the extent D): rounding
#: moves each by at most 2^-24 D, so corners that differ by more than 2^-23 D along some axis stay
#: apart, as do corners over 2^-22 D apart (their largest axis difference is over 2^-22 D / √3)
SLIVER_EDGE = 2.0**-22


def collapse_slivers(pieces: list[Piece]) -> int:
    """Collapse the edges too short to survive float32, in place; returns how many faces went.

    A cut through a sliver (the seams of a union of overlapping bodies, a cut that grazes a
    vertex) leaves edges of ~1e-9 of a piece's size. Written as float32 their ends weld,
    and the faces on them fold onto their neighbours: the piece in the file is no longer
    closed. Here such edges are collapsed first (their ends moved onto one of them) and the
    faces that collapse with them dropped, while the rest stays closed and consistently
    wound; otherwise the piece is left as it was. Pieces without short edges (nearly all)
    cost one vectorised pass: over all pieces at once where they are small, over each one's
    faces where they are large (its temporaries stay in cache, and nothing is concatenated).
    """
    if not pieces:
        return 0
    if sum(len(p.faces) for p in pieces) < _PER_PIECE_FACES * len(pieces):
        return _collapse_slivers_at_once(pieces)
    dropped = 0
    for piece in pieces:
        if len(piece.faces) == 0:  # nothing to collapse (and no box to measure)
            continue
        radius = SLIVER_EDGE * _extent(piece.positions)
        if _has_short_edge(piece.positions, piece.faces, radius * radius):
            dropped += _collapse_short_edges(piece, radius)
    return dropped


#: faces per piece from which ``collapse_slivers`` goes piece by piece (below it the per-call
#: cost of a pass per piece outweighs the whole-array pass: 100 pieces of ~150 faces, 0.8 against 3 ms)
_PER_PIECE_FACES = 1024


def _collapse_slivers_at_once(pieces: list[Piece]) -> int:
    """``collapse_slivers`` for many small pieces: every piece's edges in one pass (the same
    squared lengths and limits as piece by piece)."""
    counts = np.array([len(p.faces) for p in pieces])
    n_verts = np.array([len(p.positions) for p in pieces])
    vert_start = np.concatenate([[0], np.cumsum(n_verts)[:-1]])
    positions = np.concatenate([p.positions for p in pieces])
    faces = np.concatenate([p.faces + s for p, s in zip(pieces, vert_start, strict=True)])
    extent = (np.maximum.reduceat(positions, vert_start) - np.minimum.reduceat(positions, vert_start)).max(axis=1)
    x, y, z = positions.T.copy()  # contiguous coordinate rows: faster gathers than positions[faces]
    a, b, c = faces.T

    def length2(i: I64, j: I64) -> F64:
        return np.asarray((x[i] - x[j]) ** 2 + (y[i] - y[j]) ** 2 + (z[i] - z[j]) ** 2)

    shortest = np.minimum(np.minimum(length2(a, b), length2(b, c)), length2(c, a))
    limit = (SLIVER_EDGE * extent) ** 2
    owner = np.repeat(np.arange(len(pieces)), counts)
    dropped = 0
    for k in unique_ints(owner[shortest < limit[owner]]):
        dropped += _collapse_short_edges(pieces[int(k)], SLIVER_EDGE * float(extent[k]))
    return dropped


def _extent(positions: F64) -> float:
    """The largest side of the box of (n, 3) ``positions``."""
    lo, hi = bounds(positions)
    return float((hi - lo).max())


def _has_short_edge(positions: F64, faces: I64, limit: float) -> bool:
    """Whether an edge of ``faces`` is shorter than sqrt(``limit``): its squared length
    dx² + dy² + dz², summed in that order, below ``limit``. One piece at a time: its corners
    gathered once, as (axis, corner, face) rows, and the temporaries small enough to stay in
    cache."""
    corner = np.take(np.ascontiguousarray(positions.T), np.ascontiguousarray(faces.T), axis=1)
    d = np.empty_like(corner)  # edges a - b, b - c, c - a
    np.subtract(corner[:, :2], corner[:, 1:], out=d[:, :2])
    np.subtract(corner[:, 2], corner[:, 0], out=d[:, 2])
    d *= d
    length2 = d[0] + d[1]
    length2 += d[2]
    return bool((length2 < limit).any())


def _length2(d: F64) -> F64:
    return np.einsum("ij,ij->i", d, d)


def _collapse_short_edges(piece: Piece, radius: float) -> int:
    """Merge the ends of every edge shorter than ``radius``; drop the faces that collapse."""
    # weld by exact position: the copies of a vertex the kernel split by attributes are bit-equal
    first, cls = same_position(piece.positions)
    upos = piece.positions[first] + 0.0
    f = cls[piece.faces]
    label = np.arange(len(upos))
    for _ in range(8):  # a collapse moves corners: an edge next to it may become short
        e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
        e = e[e[:, 0] != e[:, 1]]
        short = e[_length2(np.take(upos, e[:, 0], axis=0) - np.take(upos, e[:, 1], axis=0)) < radius * radius]
        if len(short) == 0:
            break
        _, comp = components(len(upos), short[:, 0], short[:, 1])
        rep = np.full(comp.max() + 1, len(upos), dtype=np.int64)
        np.minimum.at(rep, comp, np.arange(len(upos)))
        step = rep[comp]
        label = step[label]
        upos = upos[step]
        f = step[f]
    keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])
    if keep.all():
        return 0
    t = topology(upos, f[keep])
    if not (t.closed and t.misoriented_edges == 0 and t.volume > 0):
        return 0
    piece.positions = np.ascontiguousarray(upos[label][cls])
    piece.faces = piece.faces[keep]
    piece.face_material = piece.face_material[keep]
    piece.face_neighbour = piece.face_neighbour[keep]
    piece.face_normal = piece.face_normal[keep]
    piece.volume = t.volume
    return int((~keep).sum())

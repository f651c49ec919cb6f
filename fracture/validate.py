"""Validate (and optionally repair) a loaded asset into one closed, manifold ``Surface``.

glTF splits vertices along UV and normal seams, so topology is always judged on
vertices welded by position; the attributes stay per original vertex.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from . import kernel
from .crossings import star_shaped
from .errors import (
    InsideOutError,
    NoMeshError,
    NonFiniteError,
    NonManifoldError,
    NotClosedError,
    TooLargeError,
    ZeroVolumeError,
)
from .geometry import (
    bounds,
    components,
    connected_labels,
    edge_key,
    edge_runs,
    exact_classes,
    face_blocks,
    near_in_order,
    near_pairs,
    near_pairs_grid,
    projection,
    stable_order,
    unique_ints,
    volume,
)
from .kernel import mesh_arrays, run_faces
from .model import F64, I64, Asset, Surface
from .tolerances import TOL


@dataclass(frozen=True)
class Limits:
    """Resource limits the caller (the service) imposes on one job."""

    max_triangles: int = 2_000_000
    #: nodes a glTF may hold, and times its nodes and GPU instances may place a mesh: each costs
    #: the loader work however small its mesh (700,000 one-triangle nodes, 15 MB, took a minute)
    max_nodes: int = 100_000
    #: seconds a job may spend on convex decomposition (``collision.mode = "decompose"``); when they
    #: run out the remaining pieces keep a single hull. None: no limit
    collision_seconds: float | None = None
    #: pieces a job may make over all its fracture levels (``levels``; levels.py): each is a GLB
    max_pieces_total: int = 5000


@dataclass
class Topology:
    """Edge statistics of a welded triangle mesh."""

    boundary_edges: int
    holes: int
    nonmanifold_edges: int
    misoriented_edges: int
    bodies: int
    volume: float
    #: each half edge's twin (half edge 3 f + k runs from corner k of face f to corner k + 1): the
    #: other use of its edge, run the other way; -1 where the edge is not used exactly so twice.
    #: The self-crossing check's patches walk it (``crossings.crossing_pairs``); made here from
    #: the edge sort the counts already did
    twins: I64 = field(default_factory=lambda: np.zeros(0, dtype=np.int64), repr=False, compare=False)
    #: the star-shaped certificate (``crossings.star_shaped``, tried on closed surfaces from
    #: ``_STAR_BODIES`` faces): True, the surface crosses itself nowhere; False, it was tried and
    #: failed (the self-crossing check need not try it again); None, not tried
    crossing_free: bool | None = field(default=None, repr=False, compare=False)

    @property
    def closed(self) -> bool:
        return self.boundary_edges == 0 and self.nonmanifold_edges == 0

    def as_dict(self) -> dict[str, int | float | bool]:
        return {
            "closed": self.closed,
            "boundary_edges": self.boundary_edges,
            "holes": self.holes,
            "nonmanifold_edges": self.nonmanifold_edges,
            "misoriented_edges": self.misoriented_edges,
            "bodies": self.bodies,
            "volume": self.volume,
        }


#: |coordinate| past which a position is refused: cubes of extents (volumes) and squared distances
#: stay far inside float64 (1e45, 1e30), and float32 export far inside its range
MAX_COORDINATE = 1e15


def to_surface(asset: Asset) -> Surface:
    """Concatenate the primitives into one attribute layout and weld by position."""
    prims = asset.primitives
    if not prims or asset.triangle_count == 0:
        raise NoMeshError("the file holds no triangles")
    offsets = np.cumsum([0] + [len(p.positions) for p in prims])
    # one primitive (most files): no concatenated copies (its positions are shifted into new ones below)
    if len(prims) == 1:
        positions, faces = prims[0].positions, prims[0].faces + offsets[0]
    else:
        positions = np.concatenate([p.positions for p in prims])
        faces = np.concatenate([p.faces + offsets[i] for i, p in enumerate(prims)])
    face_material = np.concatenate(
        [np.full(len(p.faces), -1 if p.material is None else p.material, dtype=np.int64) for p in prims]
    )
    has_normals = all(p.normals is not None for p in prims)
    has_uvs = any(p.uvs is not None for p in prims)
    has_colors = any(p.colors is not None for p in prims)
    uvs = _joined([p.uvs for p in prims], [len(p.positions) for p in prims], 0.0, 2)
    colors = _joined([p.colors for p in prims], [len(p.positions) for p in prims], 1.0, 4)
    # whole-array tests first (a row-wise reduction of an (n, 3) array is ten times slower)
    if not np.isfinite(positions).all():
        bad = ~np.isfinite(positions).all(axis=1)
        raise NonFiniteError(f"{int(bad.sum())} vertex positions are NaN or infinite", count=int(bad.sum()))
    if len(positions) and float(np.abs(positions).max()) > MAX_COORDINATE:
        huge = (np.abs(positions) > MAX_COORDINATE).any(axis=1)
        raise NonFiniteError(
            f"{int(huge.sum())} vertex positions lie beyond ±{MAX_COORDINATE:.0e} (the largest is "
            f"{float(np.abs(positions).max()):.3g}): volumes and distances would overflow; rescale the asset",
            count=int(huge.sum()),
            limit=MAX_COORDINATE,
        )
    origin = local_origin(positions)
    positions = positions - origin
    weld = weld_by_position(positions)
    if has_normals:
        normals = np.concatenate([p.normals for p in prims if p.normals is not None])
    else:
        normals = vertex_normals(positions, weld[faces.T].T, weld)  # (corners, faces) in memory: no transposed copy
    return Surface(
        positions=positions,
        faces=faces,
        normals=normals,
        uvs=uvs,
        colors=colors,
        face_material=face_material,
        weld=weld,
        has_normals=has_normals,
        has_uvs=has_uvs,
        has_colors=has_colors,
        materials=asset.materials,
        images=asset.images,
        notes=list(asset.notes),
        origin=origin,
    )


def _joined(parts: list[F64 | None], counts: list[int], fill: float, width: int) -> F64:
    """One attribute of every primitive, concatenated (a copy), ``fill`` where a primitive has none."""
    return np.concatenate([np.full((c, width), fill) if p is None else p for p, c in zip(parts, counts, strict=True)])


def local_origin(positions: F64) -> F64:
    """Where the engine puts its origin: the box centre of a mesh that lies farther from the world
    origin than its own size, else the world origin (so most assets' numbers stay as they are).

    Signed volumes sum products of coordinates, and the kernel's and Qhull's precision is
    relative to the coordinates' size: a unit sphere 1e6 from the origin came out with pieces
    141 times its volume, and a box at 1e9 as one piece of 4e-5 of it."""
    lo, hi = bounds(positions)
    if np.any((lo == 0) & (hi == 0)):
        # an axis flat at 0: the centre's zero takes its sign from the reduction's order
        lo, hi = positions.min(axis=0), positions.max(axis=0)
    centre = 0.5 * (lo + hi)
    if float(np.abs(centre).max()) <= float((hi - lo).max()):
        return np.zeros(3)
    return centre


def same_position(positions: F64) -> tuple[I64, I64]:
    """(first, inverse): the first vertex of each class of bit-equal positions, and each vertex's class.

    Each row is one opaque 24-byte value: a 1-D sort, several times faster than
    ``np.unique(axis=0)`` (+ 0.0 makes -0.0 and 0.0 the same bytes; positions must be finite).
    """
    rows = np.ascontiguousarray(positions, dtype=np.float64) + 0.0
    as_bytes = rows.view(np.dtype((np.void, 24))).reshape(-1)
    _, first, inverse = np.unique(as_bytes, return_index=True, return_inverse=True)
    return first.astype(np.int64), inverse.reshape(-1).astype(np.int64)


def weld_by_position(positions: F64) -> I64:
    """For each vertex, the lowest index of the vertices at (almost) the same position.

    One sort of the positions along a generic direction (``geometry.projection``) gives both:
    bit-equal positions are runs of equal projections, and near ones (within the weld's radius)
    are found among the classes in that order (``geometry.near_in_order``: almost never any).
    Where two different positions project alike, or the projections crowd, the classes come from
    ``geometry.exact_classes`` and the pairs from ``near_pairs`` instead (the same weld)."""
    n = len(positions)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    lo, hi = bounds(positions)
    scale = float((hi - lo).max()) or 1.0
    radius = TOL.weld * scale
    proj = projection(positions)
    order = np.argsort(proj)
    s = proj[order]
    new = np.empty(n, dtype=bool)
    new[:1] = True
    np.not_equal(s[1:], s[:-1], out=new[1:])
    again = np.flatnonzero(~new[1:])  # sorted positions i + 1 projected as i: they must be equal
    if len(again) == 0 or bool(
        (np.take(positions, order[again], axis=0) == np.take(positions, order[again + 1], axis=0)).all()
    ):
        starts = np.flatnonzero(new)
        first = np.minimum.reduceat(order, starts)
        inverse = np.empty(n, dtype=np.int64)
        inverse[order] = np.cumsum(new) - 1
        near = near_in_order(positions, first, s[starts], radius, lo, hi)
        # crowded projections: the grid (``near_pairs`` would sort the same projections again)
        pairs = near if near is not None else near_pairs_grid(positions[first], radius)
    else:
        first, inverse = exact_classes(positions)
        pairs = near_pairs(positions[first], radius)
    if len(pairs):
        _, label = components(len(first), pairs[:, 0], pairs[:, 1])
        rep_of_label = np.full(label.max() + 1, n, dtype=np.int64)
        np.minimum.at(rep_of_label, label, first)
        return rep_of_label[label[inverse]]
    return first[inverse].astype(np.int64)


def vertex_normals(positions: F64, welded_faces: I64, weld: I64) -> F64:
    """Area-weighted normals on welded vertices, copied to every seam copy.

    Bit for bit what ``np.add.at`` of ``np.cross(b - a, c - a)`` over the three corners and
    ``np.linalg.norm`` gave: the same products and differences (in blocks of faces), added per
    vertex in the same order by bincount, one coordinate at a time."""
    n, m = len(positions), len(welded_faces)
    x, y, z = (np.ascontiguousarray(positions[:, k]) for k in range(3))
    cross = np.empty((3, m))
    for first, last, (a, b, c) in face_blocks(welded_faces):
        xa, ya, za = x[a], y[a], z[a]
        ux, uy, uz = x[b] - xa, y[b] - ya, z[b] - za
        vx, vy, vz = x[c] - xa, y[c] - ya, z[c] - za
        np.subtract(uy * vz, uz * vy, out=cross[0, first:last])
        np.subtract(uz * vx, ux * vz, out=cross[1, first:last])
        np.subtract(ux * vy, uy * vx, out=cross[2, first:last])
    corner = np.ascontiguousarray(welded_faces.T).reshape(-1)  # corner 0 of every face, then 1, then 2
    weights = np.empty(3 * m)
    acc = []
    for k in range(3):
        weights[:m] = weights[m : 2 * m] = weights[2 * m :] = cross[k]
        acc.append(np.bincount(corner, weights=weights, minlength=n))
    del cross, weights, corner
    ax, ay, az = acc
    length = np.sqrt(ax * ax + ay * ay + az * az)
    unit = np.zeros((n, 3))
    fine = length > 0
    for k, a in enumerate(acc):
        np.divide(a, length, out=unit[:, k], where=fine)
    return np.take(unit, weld, axis=0)  # (a fancy row index gathers several times slower)


def topology(positions: F64, welded_faces: I64) -> Topology:
    """Count open, non-manifold and mis-oriented edges, holes and bodies.

    One sort of the half edges' edge keys gives them all, and the twins. The half-edge arrays are
    dropped as soon as the key is made (at 320k faces each is 8 MB of fresh pages)."""
    f = np.asarray(welded_faces, dtype=np.int64)
    m = len(f)
    n = max(len(positions), int(f.max()) + 1 if m else 0, 1)
    # half edge 3 f + k runs from corner k of face f to corner k + 1
    tail = np.ascontiguousarray(f).reshape(-1)
    head = np.empty_like(tail)
    head[:-1] = tail[1:]  # corner k + 1 of the same face, but for k = 2 (one contiguous copy)
    head[2::3] = tail[0::3]
    keep = tail != head  # degenerate (collapsed) edges do not count
    kept = None if keep.all() else np.flatnonzero(keep)
    del keep
    if kept is not None:
        tail, head = tail[kept], head[kept]
    forward = tail < head
    key = np.minimum(tail, head)
    key *= n
    key += np.maximum(tail, head)  # edge_key(tail, head, n)
    del tail, head
    order, keys = stable_order(key, consume=True)
    del key
    e = len(order)
    new_run = np.empty(e, dtype=bool)
    new_run[:1] = True
    np.not_equal(keys[1:], keys[:-1], out=new_run[1:])
    starts = np.flatnonzero(new_run)
    counts = np.diff(np.append(starts, e))
    open_keys = keys[starts[counts == 1]]
    del keys
    boundary = np.stack([open_keys // n, open_keys % n], axis=1)
    nonmanifold = int((counts > 2).sum())
    # A closed, consistently wound edge is used once in each direction.
    forward = forward[order]
    two = starts[counts == 2]
    once_each = forward[two] != forward[two + 1]
    del forward
    misoriented = len(two) - int(np.count_nonzero(once_each))
    holes = 0
    if len(boundary):
        nodes, local = np.unique(boundary.ravel(), return_inverse=True)
        local = local.reshape(-1, 2)
        holes = _count_components(len(nodes), local[:, 0], local[:, 1])
    # the twins: runs of two uses in opposite directions (one of them forward), as half-edge ids
    # (before ``keep``)
    pair = two[once_each]
    h0, h1 = order[pair], order[pair + 1]
    if kept is not None:
        h0, h1 = kept[h0], kept[h1]
    twins = np.full(3 * m, -1, dtype=np.int64)
    twins[h0] = h1
    twins[h1] = h0
    del h0, h1, pair
    bodies = 0
    closed = len(boundary) == 0 and nonmanifold == 0 and misoriented == 0
    tried = m >= _STAR_BODIES and closed
    star = tried and star_shaped(positions, f, twins)
    if star:
        bodies = 1  # a closed surface star-shaped about a point is one body (crossings.star_shaped)
    elif m:
        face = (order if kept is None else kept[order]) // 3
        same = ~new_run[1:]
        bodies = _count_components(m, face[:-1][same], face[1:][same])
    return Topology(
        boundary_edges=len(boundary),
        holes=holes,
        nonmanifold_edges=nonmanifold,
        misoriented_edges=misoriented,
        bodies=bodies,
        volume=volume(positions, f),
        twins=twins,
        crossing_free=star if tried else None,
    )


#: faces from which the topology tries the star-shaped certificate for its body count (fewer
#: are counted faster than certified: a piece, a body being repaired)
_STAR_BODIES = 2048


def _count_components(n: int, a: I64, b: I64) -> int:
    """How many connected components ``n`` nodes joined by the edges (a[i], b[i]) form (each
    component's least node is its own label: ``components``' count without numbering them)."""
    if n == 0:
        return 0
    label = connected_labels(n, np.asarray(a, np.int64), np.asarray(b, np.int64))
    return int(np.count_nonzero(label == np.arange(n)))


def check(surface: Surface, limits: Limits, topo: Topology | None = None) -> Topology:
    """Raise the typed error that says what is wrong, or return the topology of a good solid
    (``topo``: the surface's, where the caller has it already)."""
    if surface.triangle_count > limits.max_triangles:
        raise TooLargeError(
            f"mesh has {surface.triangle_count} triangles; the limit is {limits.max_triangles}",
            triangles=surface.triangle_count,
            limit=limits.max_triangles,
        )
    if topo is None:
        topo = topology(surface.positions, surface.welded_faces())
    hint = "; turn on repair to try to fix it"
    if topo.nonmanifold_edges:
        raise NonManifoldError(
            f"mesh is not manifold: {topo.nonmanifold_edges} edges are shared by more than two faces" + hint,
            **topo.as_dict(),
        )
    if topo.boundary_edges:
        raise NotClosedError(
            f"mesh is not closed: {topo.boundary_edges} boundary edges in {topo.holes} "
            f"hole{'s' if topo.holes != 1 else ''}" + hint,
            **topo.as_dict(),
        )
    if topo.misoriented_edges:
        raise InsideOutError(
            f"mesh winding is inconsistent: {topo.misoriented_edges} edges join faces facing opposite ways" + hint,
            **topo.as_dict(),
        )
    lo, hi = bounds(surface.positions)
    extent = float((hi - lo).max())
    if extent <= 0 or abs(topo.volume) <= TOL.zero_volume * extent**3:
        raise ZeroVolumeError("mesh encloses no volume (it is flat or empty)", **topo.as_dict())
    if topo.volume < 0:
        raise InsideOutError(f"mesh is inside out: its volume is {topo.volume:.6g} (negative)" + hint, **topo.as_dict())
    return topo


def face_bodies(welded_faces: I64) -> I64:
    """Label of the body (edge-connected component) of each face."""
    f = welded_faces
    m = len(f)
    if m == 0:
        return np.zeros(0, dtype=np.int64)
    edges = np.stack([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]], axis=1).reshape(-1, 2)
    n = int(f.max()) + 1
    order, run_sorted, _ = edge_runs(edge_key(edges[:, 0], edges[:, 1], n))
    face = np.repeat(np.arange(m), 3)
    same = run_sorted[1:] == run_sorted[:-1]
    a, b = face[order][:-1][same], face[order][1:][same]
    return components(m, a, b)[1]


def label_groups(labels: I64, n: int) -> list[I64]:
    """The face indices of each label 0..n-1."""
    order = np.argsort(labels, kind="stable")
    cuts = np.searchsorted(labels[order], np.arange(n + 1))
    return [order[cuts[b] : cuts[b + 1]] for b in range(n)]


def unite_bodies(surface: Surface) -> Surface:
    """The surface with its closed bodies replaced by their exact union where any of them overlap.

    Overlapping (or nested) bodies handed to the cutter as one mesh are one
    self-intersecting solid: the overlap counts twice in every volume. Their
    union (manifold3d, with normals, UVs, colours and materials carried as
    vertex properties and runs) is one solid; bodies that only touch or lie
    apart are left exactly as they are. Materials and images are shared, not
    copied. Bodies that enclose no volume are left out first (noted). Expects closed,
    consistently wound bodies.
    """
    welded = surface.welded_faces()
    labels = face_bodies(welded)
    n_bodies = int(labels.max()) + 1 if len(labels) else 0
    if n_bodies < 2:
        return surface
    pos = surface.positions[surface.weld]
    body_volume = np.array([volume(pos, welded[f]) for f in label_groups(labels, n_bodies)])
    extent = float(np.ptp(surface.positions, axis=0).max())
    flat = np.abs(body_volume) <= TOL.zero_volume * extent**3
    if flat.any() and not flat.all():  # all of it flat: check() names a flat input as such
        # a body enclosing no volume (a node scaled to zero, a flat lid) adds nothing, and the
        # kernel refuses it as a whole: leave it out, with a note
        keep = ~flat[labels]
        n_flat = int(flat.sum())
        note = f"left out {n_flat} closed bod{'y' if n_flat == 1 else 'ies'} enclosing no volume"
        surface = replace(
            surface, faces=surface.faces[keep], face_material=surface.face_material[keep], notes=[*surface.notes, note]
        )
        welded, labels, body_volume = welded[keep], np.cumsum(~flat)[labels[keep]] - 1, body_volume[~flat]
        n_bodies = len(body_volume)
        if n_bodies < 2:
            return surface
    bodies = label_groups(labels, n_bodies)
    if np.any(body_volume < 0):
        # an inward-facing body is a cavity (a hollow ball): uniting would fill it in
        return surface
    boxes = np.array([[pos[welded[f]].min(axis=(0, 1)), pos[welded[f]].max(axis=(0, 1))] for f in bodies])
    lo, hi = boxes[:, 0], boxes[:, 1]
    touch = np.all((lo[:, None] <= hi[None, :]) & (lo[None, :] <= hi[:, None]), axis=2)
    np.fill_diagonal(touch, False)
    if not touch.any():
        return surface
    materials = unique_ints(surface.face_material)
    first_id = kernel.reserve_ids(len(materials))
    run_material = {first_id + k: int(m) for k, m in enumerate(materials)}
    solids = [body_manifold(surface, f, materials, first_id) for f in bodies]
    volumes = [s.volume() for s in solids]
    union = kernel.union(solids, "uniting the bodies")
    total = float(sum(volumes))
    if abs(total - union.volume()) <= 1e-12 * total:
        return surface  # they touch at most: nothing counts twice
    united = read_surface(union, surface, run_material)
    if not _clean(united):
        # slivers whose corners weld onto each other in a way dropping them does not fix
        extent = float(np.ptp(pos, axis=0).max())
        united = read_surface(union.simplify(4 * TOL.weld * extent), surface, run_material)
        if not _clean(united):
            surface.notes.append(f"{n_bodies} closed bodies overlap; their union is not clean, cut as they are")
            return surface
    lost = n_bodies - int(face_bodies(united.welded_faces()).max() + 1)
    united.notes.append(
        f"united {n_bodies} closed bodies into {n_bodies - lost} that do not overlap "
        f"(overlap: {(total - union.volume()) / union.volume():.3g} of the volume)"
    )
    return united


def _clean(surface: Surface) -> bool:
    """Drop the faces the position weld collapses (union slivers); True when the rest is a closed solid."""
    welded = surface.welded_faces()
    ok = (welded[:, 0] != welded[:, 1]) & (welded[:, 1] != welded[:, 2]) & (welded[:, 2] != welded[:, 0])
    if not ok.all():
        surface.faces = surface.faces[ok]
        surface.face_material = surface.face_material[ok]
        welded = welded[ok]
    t = topology(surface.positions, welded)
    return t.closed and t.misoriented_edges == 0 and t.volume > 0


def body_manifold(
    surface: Surface, faces: I64, materials: I64, first_id: int, *, face_ids: bool = False
) -> kernel.Manifold:
    """One closed body as a manifold: attributes as properties, one run (and original id) per material.

    ``face_ids``: each triangle keeps its index in ``surface`` as its face id, which the kernel's
    results report for every triangle (and it then keeps coplanar neighbours apart)."""
    faces = faces[np.argsort(surface.face_material[faces], kind="stable")]
    mat = surface.face_material[faces]
    tri = surface.faces[faces]
    used, local = np.unique(tri, return_inverse=True)
    rep = surface.weld[used]
    # seam copies are merged onto the copy of their position class that this body uses first
    rep_local = np.searchsorted(unique_ints(rep), rep)
    first = np.full(rep_local.max() + 1, len(used), dtype=np.int64)
    np.minimum.at(first, rep_local, np.arange(len(used)))
    target = first[rep_local]
    merge_from = np.flatnonzero(target != np.arange(len(used)))
    props = np.hstack([surface.positions[rep], surface.normals[used], surface.uvs[used], surface.colors[used]])
    change = np.flatnonzero(np.diff(mat)) + 1
    starts = np.concatenate([[0], change, [len(mat)]])
    ids = [first_id + int(np.searchsorted(materials, mat[s])) for s in starts[:-1]]
    return kernel.solid(
        props,
        local.reshape(-1, 3),
        what="a closed body",
        merge_from=merge_from,
        merge_to=target[merge_from],
        run_index=starts,
        run_ids=ids,
        face_id=faces if face_ids else None,
    )


def read_surface(union: kernel.Manifold, like: Surface, run_material: dict[int, int]) -> Surface:
    """A kernel result as a surface with ``like``'s materials and images, welded by position (a
    float32 input's new vertices snapped to float32 first)."""
    mesh = kernel.read(union)
    props, faces = mesh_arrays(mesh)
    face_material, _ = run_faces(mesh, run_material, unknown=-1)
    positions = np.ascontiguousarray(props[:, :3])
    merge_from = np.asarray(mesh.merge_from_vert, dtype=np.int64)
    merge_to = np.asarray(mesh.merge_to_vert, dtype=np.int64)
    positions[merge_from] = positions[merge_to]
    if np.array_equal(like.positions, like.positions.astype(np.float32)):
        # a float32 input (glTF) is written back as float32: new vertices are snapped to it here, so
        # that the slivers the union leaves collapse (and are dropped) now rather than in the GLBs
        positions = positions.astype(np.float32).astype(np.float64)
    return Surface(
        positions=positions,
        faces=faces,
        normals=np.ascontiguousarray(props[:, 3:6]),
        uvs=np.ascontiguousarray(props[:, 6:8]),
        colors=np.ascontiguousarray(props[:, 8:12]),
        face_material=face_material,
        weld=weld_by_position(positions),
        has_normals=like.has_normals,
        has_uvs=like.has_uvs,
        has_colors=like.has_colors,
        materials=like.materials,
        images=like.images,
        notes=list(like.notes),
        origin=like.origin,
    )

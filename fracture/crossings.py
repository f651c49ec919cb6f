"""Where a closed triangle mesh crosses itself: the pairs of triangles that pass through each other.

A solid whose surface crosses itself counts the region inside both sheets twice, and every cut
of it gives pieces that overlap there. ``crossing_pairs`` finds every pair of triangles that
share no vertex and of which an edge of one passes through the other (touching and coplanar
contact do not count), with exact predicates, in about the time it takes to sort the mesh's
edges: most of the mesh is shown not to cross itself without looking at pairs at all.

A closed surface star-shaped about the centre of its box (a sphere, a rock, any convex solid)
is certified whole first, in one pass over its faces (``star_shaped``): every face seen from
that point from inside, and one face on a ray from it. The rest of this docstring is for the
surfaces that are not.

Why most pairs need no test (the *certified patches*). Take a set S of triangles, all facing
the same side of a direction d (n · d > 0 for each face normal n), whose interior edges each
join two of its faces wound opposite ways. Project S along d onto a plane. Each triangle
projects one-to-one with positive orientation, so a point q (off the projected edges) lies in
as many projected triangles as the projected boundary chain ∂S winds around it (the interior
edges cancel in pairs). If the boundary is a set of closed loops, each simple (it visits a
vertex once), no two of its edges that share no vertex meet in the projection, and exactly one
loop has positive area, then that winding number is 1 inside that loop less the loops inside
it (which are then holes of negative area), so never 2: no point lies in two projected
triangles. Two triangles of S that crossed would overlap in projection around the crossing,
so none of S's triangles cross each other.

The mesh is split top-down into such patches: the faces whose centroids fall into one cell of
a grid form a candidate (with d the mean normal); a cell that fails is split by the dominant
axis of its faces' normals (d then that axis), and what still fails is tried again in cells
half the size, down to a few triangles across. A smooth closed surface certifies in a handful
of patches (a sphere of 328k triangles in its 8 octants); what never certifies (thin walls,
folds, the crossings themselves) is tested triangle by triangle.

Pairs are then only looked for between different patches (each uncertified triangle is a
patch of its own): a coarse grid keeps only the triangles near another patch, and a fine
multi-level grid over their bounding boxes gives the candidate pairs whose boxes overlap and
that share no vertex. The narrow phase is exact: orientations are computed in floating point
with a bound on their rounding error, and the few whose sign the bound leaves open are
recomputed in integers.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from .geometry import bounds, components, cycle_labels, edge_key, face_blocks, ragged_arange, stable_order, unique_ints
from .model import F64, I64

B = npt.NDArray[np.bool_]

#: patch cells are refined down to this many median triangle sizes (below it a patch is too small
#: to spare any pairs: its triangles are tested one by one)
_MIN_PATCH = 4.0
#: the fine grid's cells, in median triangle sizes (at level 0; each level above doubles them)
_FINE_CELL = 2.0
#: the coarse grid that keeps only triangles near another patch, in median triangle sizes
_COARSE_CELL = 4.0
#: relative slack of the floating-point tests of the certificate (they only ever reject more)
_SLACK = 1e-9
#: relative error bound of a floating-point orientation (Shewchuk's is 7.8e-16 of the permanent)
_ORIENT_ERR = 4e-15


def crossing_pairs(positions: F64, faces: I64, twins: I64 | None = None, certify: bool = True) -> I64:
    """(k, 2) face indices (a < b, sorted) of the triangles that cross each other.

    ``faces`` index ``positions`` (welded: a vertex shared by two faces is one index). Pairs of
    triangles that share a vertex are never reported; neither is touching or coplanar contact.
    ``twins``: the half edges' twins of these faces where the caller has them
    (``validate.Topology.twins``, the same as ``_twins(faces)``), else found here; ``certify``:
    try the star-shaped certificate first (False where the caller's topology tried it and it failed).
    """
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    m = len(faces)
    if m < 2:
        return np.zeros((0, 2), dtype=np.int64)
    twin = twins if twins is not None and len(twins) == 3 * m else _twins(faces)
    if certify and star_shaped(positions, faces, twin):
        return np.zeros((0, 2), dtype=np.int64)
    cols = np.ascontiguousarray(np.asarray(positions, dtype=np.float64).T)
    lo, hi, centre, normal = _face_geometry(cols, faces)
    size = hi - lo
    extent = np.maximum(np.maximum(size[0], size[1]), size[2])
    typical = float(np.median(extent))
    if typical <= 0:
        typical = float(extent.max()) or 1.0
    group, certified = _patches(cols, faces, twin, lo, hi, centre, normal, typical)
    near = _near_other_patches(centre, lo, hi, extent, group, certified, typical)
    a, b = _box_pairs(lo, hi, centre, normal, group, near, typical)
    fa, fb = np.take(faces, a, axis=0), np.take(faces, b, axis=0)
    shared = np.zeros(len(a), dtype=bool)
    for i in range(3):
        for j in range(3):
            shared |= fa[:, i] == fb[:, j]
    a, b = a[~shared], b[~shared]
    hit = _cross(cols, faces, a, b)
    pairs = np.stack([np.minimum(a[hit], b[hit]), np.maximum(a[hit], b[hit])], axis=1)
    if len(pairs) == 0:
        return pairs.reshape(0, 2)
    return np.unique(pairs, axis=0)


# -- the whole surface at once: star-shaped about a point ------------------------------------------

#: the ray ``star_shaped`` counts the faces along (any direction with no simple ratio between its
#: coordinates: a mesh's edges and diagonals line up with simple ones, and a ray along one of them
#: is likelier to graze an edge)
_RAY = (0.5698402909980532, 0.7548776662466927, 0.3247179572447460)


def star_shaped(positions: F64, faces: I64, twin: I64) -> bool:
    """Whether the closed surface ``faces`` is shown to cross itself nowhere, and to be one body,
    by being star-shaped about the centre p of its box (a rock, a sphere, any convex solid).

    The certificate: every edge is used once each way (``twin`` has every half edge's twin), and
    every face is seen from p from its inner side, ``det[a - p, b - p, c - p] > 0``. Projected
    from p onto a sphere about it, each face then covers its spherical triangle once, with
    positive orientation, and since the surface is closed the triangles cover every direction
    (off the projected edges) the same number w of times: its winding number about p. Where
    w = 1 no direction meets two faces, so no two faces cross (a crossing would put points of
    both faces on one ray from p, around the crossing), and there is no second body (each closed
    body winds at least once about p). w is the number of faces one ray from p passes through:
    the few faces near its line are found from signs per vertex, and the ray's side of their
    edges is decided with exact predicates (a ray that grazes an edge or a vertex decides nothing).
    """
    m = len(faces)
    if m < 4 or len(twin) != 3 * m or int(twin.min()) < 0:
        return False
    if len(positions) > 3 * m:  # a part of a larger mesh: work on its own vertices
        used = unique_ints(faces)
        positions, faces = positions[used], np.searchsorted(used, faces)
    lo, hi = bounds(positions)
    p = 0.5 * (lo + hi)
    size = float(np.abs(np.concatenate([lo, hi])).max())
    # det[a - p, b - p, c - p] as (a - p) · ((b - a) × (c - a)) from the corners less p: its
    # rounding stays under 2,000 ulps of the largest coordinate cubed, far below this
    least = 1e-11 * size**3
    x, y, z = (positions[:, k] - p[k] for k in range(3))
    for _, _, (a, b, c) in face_blocks(faces):
        xa, ya, za = x[a], y[a], z[a]
        ux, uy, uz = x[b] - xa, y[b] - ya, z[b] - za
        vx, vy, vz = x[c] - xa, y[c] - ya, z[c] - za
        det = xa * (uy * vz - uz * vy)
        det += ya * (uz * vx - ux * vz)
        det += za * (ux * vy - uy * vx)
        if not bool((det > least).all()):
            return False
    # the faces whose closure may meet the line through p along the ray: per vertex, which side
    # of two planes through that line it may lie on (with a margin far above the rounding)
    q = np.array(_RAY)
    e1 = np.cross(q, (1.0, 0.0, 0.0))
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(q, e1)
    margin = 1e-10 * size
    code = np.zeros(len(positions), dtype=np.uint8)
    for bit, e in ((1, e1), (4, e2)):
        s = x * e[0] + y * e[1] + z * e[2]
        code |= (s > -margin).astype(np.uint8) * np.uint8(bit)
        code |= (s < margin).astype(np.uint8) * np.uint8(2 * bit)
    near = np.concatenate(
        [first + np.flatnonzero((code[a] | code[b] | code[c]) == 15) for first, _, (a, b, c) in face_blocks(faces)]
    )
    cols = np.ascontiguousarray(positions.T)
    tip = p + size * q  # the ray runs from p through this point
    rays = np.repeat(tip[:, None], len(near), axis=1)
    centre = np.repeat(p[:, None], len(near), axis=1)
    pa, pb, pc = (np.take(cols, faces[near, k], axis=1) for k in range(3))
    sides = np.stack([_orient(rays, pa, pb, centre), _orient(rays, pb, pc, centre), _orient(rays, pc, pa, centre)])
    inside = (sides > 0).all(axis=0)
    grazed = (sides >= 0).all(axis=0) & ~inside
    return int(inside.sum()) == 1 and not grazed.any()


# -- geometry -------------------------------------------------------------------------------------


def _face_geometry(cols: F64, faces: I64) -> tuple[F64, F64, F64, F64]:
    """Per face, as (3, m) rows: box corners, centroid and the (unnormalised) normal."""
    m = len(faces)
    corner = [[cols[k][faces[:, c]] for k in range(3)] for c in range(3)]  # corner, axis
    lo, hi, centre = np.empty((3, m)), np.empty((3, m)), np.empty((3, m))
    for k in range(3):
        xa, xb, xc = corner[0][k], corner[1][k], corner[2][k]
        np.minimum(np.minimum(xa, xb, out=lo[k]), xc, out=lo[k])
        np.maximum(np.maximum(xa, xb, out=hi[k]), xc, out=hi[k])
        np.add(np.add(xa, xb, out=centre[k]), xc, out=centre[k])
    centre /= 3.0
    u = [corner[1][k] - corner[0][k] for k in range(3)]
    v = [corner[2][k] - corner[0][k] for k in range(3)]
    normal = np.stack([u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]])
    return lo, hi, centre, normal


def _twins(faces: I64) -> I64:
    """The twin of each half edge (3 f + k runs from corner k of face f to corner k + 1): the
    other use of its edge, run the other way; -1 where the edge is not used exactly so twice."""
    m = len(faces)
    tail = faces.reshape(-1)
    head = np.empty_like(tail)
    head[:-1] = tail[1:]  # corner k + 1 of the same face, but for k = 2 (one contiguous copy)
    head[2::3] = tail[0::3]
    order, keys = stable_order(edge_key(tail, head, int(faces.max()) + 1))
    first = np.empty(len(keys), dtype=bool)
    first[:1] = True
    np.not_equal(keys[1:], keys[:-1], out=first[1:])
    starts = np.flatnonzero(first)
    sizes = np.diff(np.append(starts, len(keys)))
    pair = starts[sizes == 2]
    h0, h1 = order[pair], order[pair + 1]
    opposite = tail[h0] != tail[h1]
    h0, h1 = h0[opposite], h1[opposite]
    twin = np.full(3 * m, -1, dtype=np.int64)
    twin[h0] = h1
    twin[h1] = h0
    return twin


def _unit(v: F64) -> tuple[F64, F64]:
    length = np.sqrt(np.einsum("ij,ij->j", v, v))
    return v / np.where(length > 0, length, 1.0), length


def _compact(key: I64) -> tuple[I64, I64]:
    """(label 0..k-1 of each key in the order of the distinct keys, the distinct keys)."""
    order, keys = stable_order(key)
    first = np.empty(len(keys), dtype=bool)
    first[:1] = True
    np.not_equal(keys[1:], keys[:-1], out=first[1:])
    label = np.empty(len(keys), dtype=np.int64)
    label[order] = np.cumsum(first) - 1
    return label, np.asarray(keys[first], dtype=np.int64)


def _cell_key(cell: I64, nonnegative: bool = False) -> I64:
    """One int64 per (3, k) grid cell."""
    if not nonnegative:
        cell = cell - cell.min(axis=1, keepdims=True)
    dims = cell.max(axis=1) + 1
    return (cell[0] * dims[1] + cell[1]) * dims[2] + cell[2]


# -- certified patches ----------------------------------------------------------------------------


def _patches(
    cols: F64, faces: I64, twin: I64, lo: F64, hi: F64, centre: F64, normal: F64, typical: float
) -> tuple[I64, int]:
    """(patch of each face, how many patches are certified): certified patches are 0..k-1 and
    every other face has a patch of its own."""
    m = len(faces)
    unit_normal, length = _unit(normal)
    usable = (twin.reshape(m, 3) >= 0).all(axis=1) & (length > 0)
    patch = np.full(m, -1, dtype=np.int64)
    count = 0
    active = np.flatnonzero(usable)
    base = lo.min(axis=1, keepdims=True)
    size = float((hi.max(axis=1) - base[:, 0]).max()) / 2
    while len(active) and size >= _MIN_PATCH * typical:
        cell = _cell_key(((np.take(centre, active, axis=1) - base) / size).astype(np.int64), nonnegative=True)
        todo = np.arange(len(active))
        # the faces of a cell, then each connected part of them, then each part facing one side
        # of an axis (a thin wall, the edge of a box)
        for stage in range(3):
            members = active[todo]
            side = None
            if stage == 0:
                label, _ = _compact(cell[todo])
            elif stage == 1:
                label = _parts(twin, members, cell[todo])
            else:
                axis = np.argmax(np.abs(np.take(normal, members, axis=1)), axis=0)
                side = axis * 2 + (normal[axis, members] < 0)
                label = _parts(twin, members, cell[todo] * 6 + side)
            passed = _certify(cols, faces, twin, label, members, centre, normal, unit_normal, side)
            done = passed[label]
            kept, new = _compact(label[done])
            patch[members[done]] = count + kept
            count += len(new)
            todo = todo[~done]
            if not len(todo):
                break
        active = active[todo]
        size /= 2
    loose = patch < 0
    patch[loose] = count + np.arange(int(loose.sum()))
    return patch, count


def _parts(twin: I64, members: I64, key: I64) -> I64:
    """Label 0..k-1 of the edge-connected parts of the faces ``members`` that share a ``key``."""
    n = len(members)
    local = np.full(len(twin) // 3, -1, dtype=np.int64)
    local[members] = np.arange(n)
    other = local[twin[(3 * members[:, None] + np.arange(3)).reshape(-1)] // 3]
    own = np.repeat(np.arange(n), 3)
    joined = other > own  # each edge once (from its lower face), and only between members
    joined[joined] = key[other[joined]] == key[own[joined]]
    return components(n, own[joined], other[joined])[1]


def _certify(
    cols: F64,
    faces: I64,
    twin: I64,
    label: I64,
    members: I64,
    centre: F64,
    normal: F64,
    unit_normal: F64,
    side: I64 | None,
) -> B:
    """Whether each candidate patch (``label`` 0..k-1 of the faces ``members``) is certified: its
    faces all face one side of its direction (the mean normal, or the axis of ``side``) and its
    boundary passes ``_embedded``."""
    k = int(label.max()) + 1 if len(label) else 0
    count = np.bincount(label, minlength=k).astype(np.float64)
    middle = np.stack([np.bincount(label, weights=centre[i, members], minlength=k) for i in range(3)]) / count
    if side is None:
        total = np.stack([np.bincount(label, weights=normal[i, members], minlength=k) for i in range(3)]).astype(float)
        direction, length = _unit(total)
        facing = length > 0
    else:
        first = np.zeros(k, dtype=np.int64)
        first[label] = side
        direction = np.zeros((3, k))
        direction[first // 2, np.arange(k)] = np.where(first % 2 == 0, 1.0, -1.0)
        facing = np.ones(k, dtype=bool)
    # einsum("ij,ij->j") of the gathered columns, term for term: numpy's einsum on this build sums
    # the three as (x + z) + y (checked equal on 49k faces; an explicit order, whatever the build)
    # (np.take: a fancy column index gathers several times slower)
    un, dl = np.take(unit_normal, members, axis=1), np.take(direction, label, axis=1)
    cosine = un[0] * dl[0]
    cosine += un[2] * dl[2]
    cosine += un[1] * dl[1]
    order, sorted_label = stable_order(label)
    starts = np.flatnonzero(np.concatenate([[True], sorted_label[1:] != sorted_label[:-1]]))
    lowest = np.full(k, -np.inf)
    lowest[sorted_label[starts]] = np.minimum.reduceat(cosine[order], starts)
    ok = facing & (lowest > 1e-6)
    candidates = np.flatnonzero(ok)
    if len(candidates):
        face_patch = np.full(len(faces), -1, dtype=np.int64)
        slot = np.full(k, -1, dtype=np.int64)
        slot[candidates] = np.arange(len(candidates))
        face_patch[members] = slot[label]
        ok[candidates] = _embedded(cols, faces, twin, face_patch, middle[:, candidates], direction[:, candidates])
    return ok


def _succ(h: I64) -> I64:
    """The next half edge of the same face."""
    return h - h % 3 + (h % 3 + 1) % 3


def _embedded(cols: F64, faces: I64, twin: I64, face_patch: I64, middle: F64, direction: F64) -> B:
    """For each patch (``face_patch`` 0..k-1, -1 for faces of none), whether its boundary proves its
    projection along ``direction`` one-to-one (see the module docstring)."""
    k = direction.shape[1]
    members = np.flatnonzero(face_patch >= 0)
    half = (3 * members[:, None] + np.arange(3)).reshape(-1)
    own = np.repeat(face_patch[members], 3)
    across = face_patch[twin[half] // 3]
    edge = half[across != own]
    patch = own[across != own]
    ok = np.zeros(k, dtype=bool)
    ok[patch] = True  # a patch with no boundary is closed: it faces every way
    n = len(edge)
    if n == 0:
        return ok
    tail = faces.reshape(-1)[edge]
    head = faces.reshape(-1)[_succ(edge)]
    # the boundary edge that follows each one: turn about its head through the patch's faces
    where = np.full(3 * len(faces), -1, dtype=np.int64)
    where[edge] = np.arange(n)
    following = np.full(n, -1, dtype=np.int64)
    todo = np.arange(n)
    turn = _succ(edge)
    while len(todo):
        back = twin[turn]
        inside = face_patch[back // 3] == patch[todo]
        following[todo[~inside]] = where[turn[~inside]]
        todo = todo[inside]
        turn = _succ(back[inside])
    # the boundary's loops: every edge is followed by exactly one other
    heads, loop = np.unique(cycle_labels(following), return_inverse=True)
    loops = len(heads)
    # each loop simple: it passes each vertex once
    visit, _ = _compact(loop * (int(tail.max()) + 1) + tail)
    ok[patch[np.bincount(visit)[visit] > 1]] = False
    # the boundary in the plane across the direction, about the patch's middle
    u, v = _frame(direction)
    ax, bx = [cols[i][tail] - middle[i][patch] for i in range(3)], [cols[i][head] - middle[i][patch] for i in range(3)]
    au = ax[0] * u[0][patch] + ax[1] * u[1][patch] + ax[2] * u[2][patch]
    av = ax[0] * v[0][patch] + ax[1] * v[1][patch] + ax[2] * v[2][patch]
    bu = bx[0] * u[0][patch] + bx[1] * u[1][patch] + bx[2] * u[2][patch]
    bv = bx[0] * v[0][patch] + bx[1] * v[1][patch] + bx[2] * v[2][patch]
    det = au * bv - av * bu
    magnitude = (np.abs(au) + np.abs(av)) * (np.abs(bu) + np.abs(bv))
    area = np.bincount(loop, weights=det, minlength=loops)
    scale = np.bincount(loop, weights=magnitude, minlength=loops)
    loop_patch = np.zeros(loops, dtype=np.int64)
    loop_patch[loop] = patch
    ok[loop_patch[np.abs(area) <= _SLACK * scale]] = False
    ok &= np.bincount(loop_patch, weights=area > 0, minlength=k) == 1
    # no two boundary edges that share no vertex meet (candidates: overlapping angles about the middle)
    turned = np.arctan2(det, au * bu + av * bv)
    ok[patch[np.abs(turned) > np.pi - 1e-3]] = False  # passes (almost) through the middle
    left = np.flatnonzero(ok[patch])
    start = np.arctan2(av[left], au[left])
    first, last = np.minimum(start, start + turned[left]), np.maximum(start, start + turned[left])
    over, under = np.flatnonzero(last > np.pi), np.flatnonzero(first < -np.pi)
    which = left[np.concatenate([np.arange(len(left)), over, under])]
    first = np.concatenate([first, first[over] - 2 * np.pi, first[under] + 2 * np.pi])
    last = np.concatenate([last, last[over] - 2 * np.pi, last[under] + 2 * np.pi])
    key_first = patch[which] * 16.0 + (first + 8.0)
    key_last = patch[which] * 16.0 + (last + 8.0)
    order = np.argsort(key_first, kind="stable")
    after = np.arange(1, len(order) + 1)
    count = np.maximum(np.searchsorted(key_first[order], key_last[order], side="left") - after, 0)
    # far more candidates than edges: the boundary winds about the middle, it is not worth proving
    per_patch = np.bincount(patch[which[order]], weights=count, minlength=k)
    edges = np.bincount(patch, minlength=k)
    crowded = per_patch > 8 * edges + 64
    ok &= ~crowded
    count[crowded[patch[which[order]]]] = 0
    i = which[np.repeat(order, count)]
    j = which[order[np.repeat(after, count) + ragged_arange(count)]]
    apart_ends = (tail[i] != tail[j]) & (tail[i] != head[j]) & (head[i] != tail[j]) & (head[i] != head[j])
    i, j = i[apart_ends], j[apart_ends]
    if len(i):
        meet = ~(
            _one_side(au[i], av[i], bu[i], bv[i], au[j], av[j], bu[j], bv[j])
            | _one_side(au[j], av[j], bu[j], bv[j], au[i], av[i], bu[i], bv[i])
        )
        ok[patch[i[meet]]] = False
    return ok


def _frame(direction: F64) -> tuple[F64, F64]:
    """Two unit vectors (3, k) across each unit ``direction`` (3, k)."""
    d = direction
    e = np.zeros_like(d)
    e[np.argmin(np.abs(d), axis=0), np.arange(d.shape[1])] = 1.0
    u, _ = _unit(np.stack([d[1] * e[2] - d[2] * e[1], d[2] * e[0] - d[0] * e[2], d[0] * e[1] - d[1] * e[0]]))
    v = np.stack([d[1] * u[2] - d[2] * u[1], d[2] * u[0] - d[0] * u[2], d[0] * u[1] - d[1] * u[0]])
    return u, v


def _one_side(pu: F64, pv: F64, qu: F64, qv: F64, ru: F64, rv: F64, su: F64, sv: F64) -> B:
    """Whether r and s lie strictly on one side of the line through p and q (beyond the slack)."""
    eu, ev = qu - pu, qv - pv
    width = np.abs(eu) + np.abs(ev)
    sr = eu * (rv - pv) - ev * (ru - pu)
    ss = eu * (sv - pv) - ev * (su - pu)
    tr = _SLACK * width * (np.abs(ru - pu) + np.abs(rv - pv))
    ts = _SLACK * width * (np.abs(su - pu) + np.abs(sv - pv))
    return ((sr > tr) & (ss > ts)) | ((sr < -tr) & (ss < -ts))


# -- broad phase ----------------------------------------------------------------------------------


def _near_other_patches(centre: F64, lo: F64, hi: F64, extent: F64, patch: I64, certified: int, typical: float) -> I64:
    """The faces that may meet a face of another patch: those whose centroid's cell of a coarse grid
    (cells at least as large as the faces) is next to a cell holding another patch (uncertified
    faces count as all patches). Faces larger than the cells are always kept and mark every cell
    their box meets."""
    m = len(patch)
    cell_size = max(_COARSE_CELL * typical, float(np.quantile(extent, 0.99)))
    big = extent > cell_size
    base = lo.min(axis=1, keepdims=True)
    small = np.flatnonzero(~big)
    cells = [np.floor((np.take(centre, small, axis=1) - base) / cell_size).astype(np.int64)]
    owners = [np.where(patch[small] < certified, patch[small], certified)]
    large = np.flatnonzero(big)
    if len(large):
        first = np.floor((lo[:, large] - base) / cell_size).astype(np.int64)
        span = np.floor((hi[:, large] - base) / cell_size).astype(np.int64) - first + 1
        count = span[0] * span[1] * span[2]
        if int(count.sum()) > 4 * m:
            return np.arange(m)
        face = np.repeat(np.arange(len(large)), count)
        k = ragged_arange(count)
        sx, sy = span[0][face], span[1][face]
        cells.append(first[:, face] + np.stack([k % sx, (k // sx) % sy, k // (sx * sy)]))
        owners.append(np.where(patch[large] < certified, patch[large], certified)[face])
    cell = np.concatenate(cells, axis=1) + 1
    owner = np.concatenate(owners)
    dims = cell.max(axis=1) + 2
    key = (cell[0] * dims[1] + cell[1]) * dims[2] + cell[2]
    label, distinct = _compact(key * (certified + 1) + owner)
    held_cell, held_owner = distinct // (certified + 1), distinct % (certified + 1)
    # every owner spreads to the 27 cells around its own
    offsets = np.array([(x * dims[1] + y) * dims[2] + z for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1)])
    spread_cell = (held_cell[:, None] + offsets[None, :]).reshape(-1)
    spread_owner = np.repeat(held_owner, 27)
    _, pairs = _compact(spread_cell * (certified + 1) + spread_owner)
    pair_cell, pair_owner = pairs // (certified + 1), pairs % (certified + 1)
    boundary = np.flatnonzero(np.diff(pair_cell)) + 1
    starts = np.concatenate([[0], boundary])
    owners_here = np.diff(np.append(starts, len(pair_cell)))
    mixed = (owners_here > 1) | (pair_owner[starts] == certified)
    contested = pair_cell[starts][mixed]
    place = np.minimum(np.searchsorted(contested, key[: len(small)]), max(len(contested) - 1, 0))
    keep = contested[place] == key[: len(small)] if len(contested) else np.zeros(len(small), dtype=bool)
    return np.sort(np.concatenate([small[keep], large]))


def _box_pairs(
    lo: F64, hi: F64, centre: F64, normal: F64, patch: I64, faces_in: I64, typical: float
) -> tuple[I64, I64]:
    """Pairs (a < b) of ``faces_in`` from different patches whose boxes overlap, each once.

    Each face is entered in the cells of a uniform grid that its box meets and that its plane
    passes near (a large slanted face stays out of most cells of its box); pairs are taken in
    the cells they share, between different patches only.
    """
    none = np.zeros(0, dtype=np.int64)
    if len(faces_in) < 2:
        return none, none
    size = _FINE_CELL * typical
    base = lo.min(axis=1, keepdims=True)
    while True:
        first = np.floor((np.take(lo, faces_in, axis=1) - base) / size).astype(np.int64)
        span = np.floor((np.take(hi, faces_in, axis=1) - base) / size).astype(np.int64) - first + 1
        count = span[0] * span[1] * span[2]
        if int(count.sum()) <= 32 * len(faces_in) + 4096:
            break
        size *= 2  # a few faces far larger than the rest: coarser cells rather than millions of them
    entry = np.repeat(np.arange(len(faces_in)), count)
    k = ragged_arange(count)
    sx, sy = span[0][entry], span[1][entry]
    cell = np.take(first, entry, axis=1) + np.stack([k % sx, (k // sx) % sy, k // (sx * sy)])
    face = faces_in[entry]
    if len(face) > len(faces_in):
        # the cell meets the face's plane only if its centre lies within half a cell (in the norm
        # dual to the normal's) of it
        n = normal[:, face]
        middle = base + (cell + 0.5) * size
        offset = np.einsum("ij,ij->j", n, middle - centre[:, face])
        reach = 0.5 * size * (np.abs(n[0]) + np.abs(n[1]) + np.abs(n[2])) * (1 + 1e-9)
        near = np.abs(offset) <= reach
        cell, face = cell[:, near], face[near]
    order, i, j = _pairs_in_cells(_cell_key(cell), patch[face])
    if len(i) == 0:
        return none, none
    # the boxes of the entries in cell order, so each pair's tests read small arrays; an axis at a
    # time, the pairs apart on it dropped before the next
    face = face[order]
    for axis in range(3):
        low, high = lo[axis][face], hi[axis][face]
        overlap = np.flatnonzero((low[i] <= high[j]) & (low[j] <= high[i]))
        i, j = i[overlap], j[overlap]
    a, b = face[i], face[j]
    m = len(patch)
    key = np.sort(np.minimum(a, b) * m + np.maximum(a, b))  # (np.unique hashes: 20× slower here)
    key = key[np.concatenate([[True], key[1:] != key[:-1]])]
    return key // m, key % m


def _pairs_in_cells(cell: I64, patch: I64) -> tuple[I64, npt.NDArray[np.int32], npt.NDArray[np.int32]]:
    """(order, i, j): the entries sorted by cell and patch (``order``), and the pairs of places
    i < j in that order that share a cell and not a patch (a pair sharing several cells comes
    once from each)."""
    label, _ = _compact(patch)
    n_patch = int(label.max()) + 1
    order, sorted_key = stable_order(cell * n_patch + label)
    sorted_cell = sorted_key // n_patch
    sorted_patch = sorted_key - sorted_cell * n_patch
    n = len(order)
    new_cell = np.empty(n, dtype=bool)
    new_cell[:1] = True
    np.not_equal(sorted_cell[1:], sorted_cell[:-1], out=new_cell[1:])
    new_patch = new_cell.copy()
    new_patch[1:] |= sorted_patch[1:] != sorted_patch[:-1]
    cell_end = np.append(np.flatnonzero(new_cell)[1:], n)[np.cumsum(new_cell) - 1]
    patch_end = np.append(np.flatnonzero(new_patch)[1:], n)[np.cumsum(new_patch) - 1]
    count = cell_end - patch_end
    # int32 places (there are fewer entries than 2**31): half the memory to repeat and gather
    i = np.repeat(np.arange(n, dtype=np.int32), count)
    # each entry's pairs run from its patch's end: j = patch_end + 0, 1, ... (ragged_arange folded in)
    j = np.arange(len(i), dtype=np.int32)
    j += np.repeat((patch_end - (np.cumsum(count) - count)).astype(np.int32), count)
    return order, i, j


# -- narrow phase ---------------------------------------------------------------------------------


def _cross(cols: F64, faces: I64, a: I64, b: I64) -> B:
    """Which pairs (a[i], b[i]) of triangles cross: an edge of one passes through the other."""
    if len(a) == 0:
        return np.zeros(0, dtype=bool)
    pa = [np.take(cols, faces[a, k], axis=1) for k in range(3)]
    pb = [np.take(cols, faces[b, k], axis=1) for k in range(3)]
    # the corners of each against the other's plane: both must have corners strictly on both sides
    sb = np.stack([_orient(pa[0], pa[1], pa[2], pb[k]) for k in range(3)])
    maybe = (sb.max(axis=0) > 0) & (sb.min(axis=0) < 0)
    idx = np.flatnonzero(maybe)
    pa, pb, sb = [np.take(p, idx, axis=1) for p in pa], [np.take(p, idx, axis=1) for p in pb], sb[:, idx]
    sa = np.stack([_orient(pb[0], pb[1], pb[2], pa[k]) for k in range(3)])
    maybe = (sa.max(axis=0) > 0) & (sa.min(axis=0) < 0)
    idx = idx[maybe]
    pa, pb, sa, sb = [p[:, maybe] for p in pa], [p[:, maybe] for p in pb], sa[:, maybe], sb[:, maybe]
    hit = _through(pa, pb, sa) | _through(pb, pa, sb)
    out = np.zeros(len(a), dtype=bool)
    out[idx[hit]] = True
    return out


def _through(edges_of: list[F64], tri: list[F64], signs: npt.NDArray[np.int8]) -> B:
    """Whether an edge of the triangles ``edges_of`` passes through the triangles ``tri``
    (``signs``: the orientation of each corner of ``edges_of`` against ``tri``'s plane)."""
    out = np.zeros(signs.shape[1], dtype=bool)
    for e in range(3):
        p, q = edges_of[e], edges_of[(e + 1) % 3]
        straddle = np.flatnonzero(signs[e] * signs[(e + 1) % 3] < 0)
        if not len(straddle):
            continue
        ps, qs = np.take(p, straddle, axis=1), np.take(q, straddle, axis=1)
        x, y, z = (np.take(t, straddle, axis=1) for t in tri)
        s1, s2, s3 = _orient(ps, qs, x, y), _orient(ps, qs, y, z), _orient(ps, qs, z, x)
        inside = ((s1 > 0) & (s2 > 0) & (s3 > 0)) | ((s1 < 0) & (s2 < 0) & (s3 < 0))
        out[straddle[inside]] = True
    return out


def _orient(a: F64, b: F64, c: F64, d: F64) -> npt.NDArray[np.int8]:
    """The exact sign of det[a - d, b - d, c - d] for columns of (3, k) rows: which side of the
    plane (a, b, c) d lies on (0: on it)."""
    adx, ady, adz = a[0] - d[0], a[1] - d[1], a[2] - d[2]
    bdx, bdy, bdz = b[0] - d[0], b[1] - d[1], b[2] - d[2]
    cdx, cdy, cdz = c[0] - d[0], c[1] - d[1], c[2] - d[2]
    bc, cb = bdx * cdy, bdy * cdx
    ca, ac = cdx * ady, cdy * adx
    ab, ba = adx * bdy, ady * bdx
    det = adz * (bc - cb) + bdz * (ca - ac) + cdz * (ab - ba)
    permanent = np.abs(adz) * (np.abs(bc) + np.abs(cb)) + np.abs(bdz) * (np.abs(ca) + np.abs(ac))
    permanent += np.abs(cdz) * (np.abs(ab) + np.abs(ba))
    sign = np.sign(det).astype(np.int8)
    unsure = np.flatnonzero(np.abs(det) <= _ORIENT_ERR * permanent)
    if len(unsure):
        sign[unsure] = _orient_exact(a[:, unsure], b[:, unsure], c[:, unsure], d[:, unsure])
    return sign


def _orient_exact(a: F64, b: F64, c: F64, d: F64) -> npt.NDArray[np.int8]:
    """``_orient``'s signs in integers: a float is an integer (its 53-bit mantissa) times a power of
    two, so the twelve coordinates of each tetrahedron, scaled to its smallest such power, are
    integers, and the determinant of their differences is exact (Python integers, column-wise)."""
    values = np.stack([a, b, c, d])  # (4, 3, k)
    mantissa, exponent = np.frexp(values)
    whole = (mantissa * 2.0**53).astype(np.int64)
    low = np.where(whole == 0, np.iinfo(np.int64).max, exponent).min(axis=(0, 1))
    shift = np.maximum(exponent - low[None, None, :], 0)
    exact = whole.astype(object) * np.power(2, shift.astype(object))
    (ax, ay, az), (bx, by, bz), (cx, cy, cz), (dx, dy, dz) = exact
    adx, ady, adz = ax - dx, ay - dy, az - dz
    bdx, bdy, bdz = bx - dx, by - dy, bz - dz
    cdx, cdy, cdz = cx - dx, cy - dy, cz - dz
    det = adz * (bdx * cdy - bdy * cdx) + bdz * (cdx * ady - cdy * adx) + cdz * (adx * bdy - ady * bdx)
    return ((det > 0).astype(np.int8) - (det < 0).astype(np.int8)).astype(np.int8)

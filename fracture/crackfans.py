"""Coarse noisy cells for the kernel: the parts of each crack clear of the mesh's surface are
fans while the kernel cuts, and are put back afterwards.

The cut keeps mesh ∩ cell. Where a displaced crack is far from the mesh's surface, the kernel's
work on it is only to decide that it is wholly inside the mesh (and keep every triangle) or
wholly outside (and drop it). So before the cut, each such region of a crack, a *patch*, is
replaced by a coarse triangulation of its border alone (its "fan"; ``band.py`` does the like for
the mesh); after the cut a fan that came out (whole) is swapped back for its patch's triangles. The kernel then
sees the fine crack triangles only in a strip along the mesh's surface.

Why the pieces are exactly those of the fine cells (closed, the same volumes, the same crack
surface on both sides):

- A patch P is a connected set of triangles of one face F's mesh (``noise.py``) whose border
  passes each vertex once (an outer loop and maybe holes, no pinch); its fan is the kernel's
  triangulation of those loops in F's plane, kept only when it checks out (``_tile``): as many
  triangles as such a region has, each counter-clockwise about F's normal in projection, every
  loop edge used once and every other edge once each way. Its projection then tiles P's
  projection exactly: fan and patch are two height fields over the same region of F's plane
  with the same border, and replacing one by the other changes the cell only by the region V
  between them.
- Every vertex of F's mesh moves along F's normal by at most F's largest displacement d, so V
  lies in the union of the prisms T × [-d, d] (along the normal) over the triangles T of P; P
  is made only of triangles whose prism meets no triangle of the mesh's surface (tested
  conservatively on a voxel grid, with a margin). So V lies wholly inside the mesh or wholly
  outside it: mesh ∩ cell changes by all of V or none of it, and the fan lies inside the mesh
  (and comes out of the cut untouched) exactly when P does.
- The fan stays clear of the cell's other faces: every moved vertex of F lies in F's
  closest-plane regions of its two cells (``noise.py``); their union Q_F is convex (at each
  edge of F the two regions' angles are half the two cells' dihedral angles, which add up to
  less than 180°), so the fan, in the hull of P's border vertices, lies in Q_F, and the faces' regions
  have disjoint interiors. Within F the fan covers only P's region, so it meets none of F's
  other triangles. This needs the cells' planes to be Voronoi-like: a face whose cells have two
  coplanar planes (a brick's top facing two bricks), or that belongs to one cell only (a gap),
  keeps all its triangles.
- The mesh's own fans (``band.py``) lie in each cell's convex cell shrunk by its faces'
  displacement, which no crack's fan enters.

A fan the kernel changed anyway (never seen) makes the cut of that cell again with its fine
surface (``put_back`` returns None).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from . import kernel
from .geometry import bounds, cycle_labels, dense_labels, exact_classes, plane_frame, ragged_arange, unique_ints
from .model import F64, I64, INTERIOR
from .tiling import BOX, Tiling

#: a crack triangle's kernel face id is its cell's plane; a fan's is this plus its patch (the
#: kernel keeps face ids as 32-bit signed integers: larger ones are lost)
FAN_FACE_BASE = 1 << 24
_MAX_PATCHES = (1 << 31) - FAN_FACE_BASE - 1
#: a patch smaller than this many triangles saves the kernel too little to be worth a fan
_MIN_PATCH = 12
#: a patch whose fan would fold is halved, at most this many times over
_SPLITS = 10
#: the prism of a crack triangle fits in this many voxels either way of its centre's voxel
_REACH = 2
#: the voxel grid's size is capped: beyond it voxels grow (the test only gets more cautious)
_MAX_VOXELS = 4_000_000
#: keys labelled at once by ``_labels_by_group`` (a mark array and an int32 index of this many)
_LABEL_SPAN = 1 << 22


@dataclass
class CrackFans:
    """The patches of every crack and their fans, shared by the cells.

    positions   : (n, 3) every crack vertex where it lies (keys of ``noise.CellMeshes``); a fan
                  has no vertex of its own (it triangulates its patch's border)
    patch_face  : (p,) the tiling face of each patch
    patch_tris  : (t, 3) the patches' triangles, counter-clockwise about their face's normal
    patch_start : (p + 1,) each patch's triangles in ``patch_tris``
    fan_size    : (p,) the triangles of each patch's fan
    """

    positions: F64
    patch_face: I64
    patch_tris: I64
    patch_start: I64
    fan_size: I64


@dataclass
class CellFans:
    """One cell's view for the kernel: its surface with fans, and how to put its patches back.

    surface : (vertices (n, 3), triangles (m, 3), kernel face id (m,) uint64): the plane's slot in
              the cell for crack triangles, FAN_FACE_BASE + patch for a fan's
    patches : (q,) sorted ids of the patches on the cell's faces; ``slot`` (q,) the plane of each
              in the cell and ``flip`` (q,) whether the cell sees its face from the back
    back    : all the cell's patches ready to be put back (``PatchesBack``); None: put_back
              gathers them itself
    """

    surface: tuple[F64, I64, npt.NDArray[np.uint64]]
    fans: CrackFans
    patches: I64
    slot: I64
    flip: npt.NDArray[np.bool_]
    back: PatchesBack | None = None


@dataclass
class PatchesBack:
    """All of one cell's patches as ``put_back`` puts them back when an island has every one (the
    usual case), made for all cells at once in ``crack_fans``.

    positions : (u, 3) their vertices (sorted by key), ``local`` (t, 3) their triangles over them
                (patch by patch, as the cell sees them), ``slot`` (t,) each triangle's plane
    x, order  : the vertices' x coordinates' bits (of x + 0.0, so -0.0 is 0.0), sorted, and
                whose each is: an island's fan vertex is found by its x
    distinct  : no two vertices share an x (else put_back matches whole positions instead)
    """

    positions: F64
    local: I64
    slot: I64
    x: npt.NDArray[np.uint64]
    order: I64
    distinct: bool


def crack_fans(
    tiling: Tiling,
    moved: F64,
    flat: F64,
    face_tris: dict[int, I64],
    face_dmax: dict[int, float],
    surface_tri: F64,
    margin: float,
) -> dict[int, CellFans]:
    """Each cell's surface for the kernel, where some crack of it has a patch clear of the mesh.

    ``moved``/``flat``/``face_tris``/``face_dmax``: the cells' meshes (``noise.CellMeshes``);
    ``surface_tri`` (m, 3, 3): the mesh's triangles; ``margin``: how far (world units) a patch's
    prisms keep from them at least.
    """
    eligible = _eligible_faces(tiling, face_dmax)
    if not eligible:
        return {}
    fids = np.array(eligible, dtype=np.int64)
    tris = np.vstack([face_tris[f] for f in eligible])
    tri_face = np.repeat(np.arange(len(fids)), [len(face_tris[f]) for f in eligible])
    normals = np.array([tiling.faces[f].normal for f in eligible])  # type: ignore[union-attr]
    dmax = np.array([face_dmax[f] for f in eligible])
    clear = _prisms_clear(flat, tris, normals[tri_face], dmax[tri_face] + margin, surface_tri)
    patch_of, coarse = _patches(flat, tris, tri_face, normals, clear)
    n_patch = len(coarse)
    if n_patch == 0 or n_patch > _MAX_PATCHES:
        return {}
    # the patches' triangles grouped by patch
    in_patch = np.flatnonzero(patch_of >= 0)
    order = in_patch[np.argsort(patch_of[in_patch], kind="stable")]
    patch_start = np.searchsorted(patch_of[order], np.arange(n_patch + 1))
    fan = np.vstack(coarse)
    fan_size = np.array([len(c) for c in coarse], dtype=np.int64)
    fan_start = np.concatenate([[0], np.cumsum(fan_size)])
    fans = CrackFans(
        positions=moved,
        patch_face=fids[tri_face[order[patch_start[:-1]]]],
        patch_tris=tris[order],
        patch_start=patch_start,
        fan_size=fan_size,
    )
    # per face: what stays (the triangles in no patch), and its patches
    rest = np.flatnonzero(patch_of < 0)  # in face order: tri_face is sorted
    bounds = np.searchsorted(tri_face[rest], np.arange(len(fids) + 1))
    face_rest = {int(fids[k]): tris[rest[bounds[k] : bounds[k + 1]]] for k in range(len(fids))}
    face_patches: dict[int, list[int]] = {}
    for p, f in enumerate(fans.patch_face.tolist()):
        face_patches.setdefault(f, []).append(p)
    # every cell's surface gathered at once from one table (each face's remaining triangles, then
    # every fan), and its vertices labelled all cells at once (_labels_by_group): per cell, this was ~20
    # small numpy calls (most of the cost of crack_fans beyond the clearance test)
    table_faces = sorted({f for c in tiling.cells for f in tiling.cells[c]} & set(face_tris))
    own_parts = [face_rest.get(f, face_tris[f]) for f in table_faces]
    own_start = dict(zip(table_faces, np.cumsum([0] + [len(t) for t in own_parts[:-1]]).tolist(), strict=True))
    own_size = {f: len(t) for f, t in zip(table_faces, own_parts, strict=True)}
    fan_at = int(sum(own_size.values()))
    table = np.vstack([*own_parts, fan])
    seg_start: list[int] = []
    seg_size: list[int] = []
    seg_back: list[bool] = []
    seg_id: list[int] = []
    cell_ids: list[int] = []
    cell_segs = [0]
    per_cell: list[tuple[list[int], list[int], list[bool]]] = []
    for c in sorted(tiling.cells):
        fs = sorted(tiling.cells[c])
        if not any(f in face_patches for f in fs):
            continue
        mine, slots, flips = [], [], []
        for slot, f in enumerate(fs):
            face = tiling.faces[f]
            assert face is not None
            back = face.a != c
            seg_start.append(own_start[f])
            seg_size.append(own_size[f])
            seg_back.append(back)
            seg_id.append(slot)
            for p in face_patches.get(f, []):
                seg_start.append(fan_at + int(fan_start[p]))
                seg_size.append(int(fan_size[p]))
                seg_back.append(back)
                seg_id.append(FAN_FACE_BASE + p)
                mine.append(p)
                slots.append(slot)
                flips.append(back)
        cell_ids.append(c)
        cell_segs.append(len(seg_start))
        per_cell.append((mine, slots, flips))
    out: dict[int, CellFans] = {}
    if not cell_ids:
        return out
    sizes = np.array(seg_size, dtype=np.int64)
    rows = np.repeat(np.array(seg_start, dtype=np.int64), sizes) + ragged_arange(sizes)
    keys = table[rows]
    back_row = np.repeat(np.array(seg_back, dtype=bool), sizes)
    keys[back_row] = keys[back_row][:, ::-1]
    ids = np.repeat(np.array(seg_id, dtype=np.uint64), sizes)
    tri_at = np.concatenate([[0], np.cumsum(sizes)])[cell_segs]  # each cell's first triangle
    n_pos = len(fans.positions)
    n_cells = len(cell_ids)
    used_all, local_all, vert_at = _labels_by_group(
        keys, np.repeat(np.arange(n_cells, dtype=np.int64), np.diff(tri_at)), n_cells, n_pos
    )
    # every cell's patches put back whole, sorted by patch (as put_back takes them)
    by_ids = [np.argsort(mine, kind="stable") for mine, _, _ in per_cell]
    cell_patch = [np.array(mine, dtype=np.int64)[o] for (mine, _, _), o in zip(per_cell, by_ids, strict=True)]
    cell_slot = [np.array(slots, dtype=np.int64)[o] for (_, slots, _), o in zip(per_cell, by_ids, strict=True)]
    cell_flip = [np.array(flips, dtype=bool)[o] for (_, _, flips), o in zip(per_cell, by_ids, strict=True)]
    all_patch = np.concatenate(cell_patch)
    p_size = patch_start[all_patch + 1] - patch_start[all_patch]
    b_rows = np.repeat(patch_start[all_patch], p_size) + ragged_arange(p_size)
    b_tri = fans.patch_tris[b_rows]
    b_flip = np.repeat(np.concatenate(cell_flip), p_size)
    b_tri[b_flip] = b_tri[b_flip][:, ::-1]
    b_slot = np.repeat(np.concatenate(cell_slot), p_size)
    patches_at = np.concatenate([[0], np.cumsum([len(p) for p in cell_patch])])
    b_at = np.concatenate([[0], np.cumsum(p_size)])[patches_at]
    b_used, b_local, b_vert_at = _labels_by_group(
        b_tri, np.repeat(np.arange(n_cells, dtype=np.int64), np.diff(b_at)), n_cells, n_pos
    )
    b_pos = fans.positions[b_used]
    b_x = (b_pos[:, 0] + 0.0).view(np.uint64)
    b_cell = np.repeat(np.arange(n_cells, dtype=np.int64), np.diff(b_vert_at))
    b_order = np.lexsort((b_x, b_cell))
    b_xs = b_x[b_order]
    twice = np.flatnonzero((b_xs[1:] == b_xs[:-1]) & (b_cell[b_order[1:]] == b_cell[b_order[:-1]]))
    shared_x = np.zeros(n_cells, dtype=bool)
    shared_x[b_cell[b_order[twice]]] = True
    for k, c in enumerate(cell_ids):
        v0, v1 = int(vert_at[k]), int(vert_at[k + 1])
        span = slice(int(tri_at[k]), int(tri_at[k + 1]))
        u0, u1 = int(b_vert_at[k]), int(b_vert_at[k + 1])
        b_span = slice(int(b_at[k]), int(b_at[k + 1]))
        out[c] = CellFans(
            surface=(fans.positions[used_all[v0:v1]], local_all[span], ids[span]),
            fans=fans,
            patches=cell_patch[k],
            slot=cell_slot[k],
            flip=cell_flip[k],
            back=PatchesBack(
                positions=b_pos[u0:u1],
                local=b_local[b_span],
                slot=b_slot[b_span],
                x=b_xs[u0:u1],
                order=b_order[u0:u1] - u0,
                distinct=not bool(shared_x[k]),
            ),
        )
    return out


def _labels_by_group(keys: I64, group: I64, n_groups: int, n: int) -> tuple[I64, I64, I64]:
    """``np.unique(k, return_inverse=True)`` of each group's keys k (rows of ``keys`` below ``n``;
    ``group`` (r,) sorted), all groups at once: (the groups' sorted distinct keys one group after
    another, each key's place among its group's, where each group's distinct keys start).

    Per group, this was several small numpy calls and a sort each. Here each group's keys move to
    a range of their own and a mark array over the ranges labels them, as many groups at a time as
    fit ``_LABEL_SPAN`` entries; past it (more crack vertices than the span), group by group by
    ``dense_labels``."""
    per = max(1, _LABEL_SPAN // max(n, 1))
    owns: list[I64] = []
    locals_: list[I64] = []
    ats: list[I64] = [np.zeros(1, dtype=np.int64)]
    done = 0
    if n > _LABEL_SPAN:
        # one group's range alone is past the span: a mark array per group would cost groups × n,
        # so each group by ``dense_labels`` (a sort where its keys are far fewer than n)
        bounds_ = np.searchsorted(group, np.arange(n_groups + 1)).tolist()
        for g in range(n_groups):
            used, place = dense_labels(keys[bounds_[g] : bounds_[g + 1]], n)
            owns.append(used)
            locals_.append(place)
            done += len(used)
            ats.append(np.array([done], dtype=np.int64))
        if not owns:
            return np.zeros(0, dtype=np.int64), np.zeros(keys.shape, dtype=np.int64), np.zeros(1, dtype=np.int64)
        return np.concatenate(owns), np.concatenate(locals_), np.concatenate(ats)
    for g0 in range(0, n_groups, per):
        g1 = min(g0 + per, n_groups)
        r0, r1 = np.searchsorted(group, [g0, g1]).tolist()
        mine = group[r0:r1] - g0
        spread = (keys[r0:r1] + (mine * n)[:, None]).reshape(-1)
        mark = np.zeros((g1 - g0) * n, dtype=bool)
        mark[spread] = True
        distinct = np.flatnonzero(mark)
        index = np.empty(len(mark), dtype=np.int32)  # places below the keys' count (< 2**31)
        index[distinct] = np.arange(len(distinct), dtype=np.int32)
        at = np.searchsorted(distinct, np.arange(g1 - g0 + 1, dtype=np.int64) * n)
        locals_.append(index[spread].reshape(-1, keys.shape[1]).astype(np.int64) - at[mine][:, None])
        owns.append(distinct.astype(np.int64) - np.repeat(np.arange(g1 - g0, dtype=np.int64) * n, np.diff(at)))
        ats.append(at[1:] + done)
        done += len(distinct)
    if not owns:
        return np.zeros(0, dtype=np.int64), np.zeros(keys.shape, dtype=np.int64), np.zeros(n_groups + 1, dtype=np.int64)
    return np.concatenate(owns), np.concatenate(locals_), np.concatenate(ats)


def put_back(
    cf: CellFans, props: F64, faces: I64, material: I64, fan: npt.NDArray[np.bool_], face_id: npt.NDArray[np.integer]
) -> tuple[F64, I64, I64, npt.NDArray[np.bool_], I64] | None:
    """One island of (band + fans) ∩ the cell's kernel surface with every crack fan in it swapped
    back for its patch (whose triangles get their plane's slot as face id); None if a fan did not
    come out whole."""
    fid = np.asarray(face_id).astype(np.int64)
    is_fan = (fid >= FAN_FACE_BASE) & (material == INTERIOR) & ~fan
    if not is_fan.any():
        return props, faces, material, fan, fid
    patch = fid[is_fan] - FAN_FACE_BASE
    f = cf.fans
    if patch.max() >= len(f.fan_size):
        return None
    # counts, sorted ids and first-seen marks by bincount and mark arrays (np.unique sorts: the
    # same values, several times slower on these small sets)
    counts = np.bincount(patch, minlength=len(f.fan_size))
    present = np.flatnonzero(counts)
    count = counts[present]
    k = np.searchsorted(cf.patches, present)
    if np.any(k >= len(cf.patches)) or np.any(cf.patches[np.minimum(k, len(cf.patches) - 1)] != present):
        return None
    if np.any(count != f.fan_size[present]):
        return None
    if cf.back is not None and cf.back.distinct and len(present) == len(cf.patches):
        return _put_back_all(cf.back, props, faces, material, fan, fid, is_fan)
    lo, hi = f.patch_start[present], f.patch_start[present + 1]
    sizes = hi - lo
    rows = np.repeat(lo - np.cumsum(sizes) + sizes, sizes) + np.arange(int(sizes.sum()))
    tri = f.patch_tris[rows]
    flip = np.repeat(cf.flip[k], sizes)
    tri = np.where(flip[:, None], tri[:, ::-1], tri)
    used, local = dense_labels(tri, len(f.positions))
    # the patches' border vertices are the fans' own, which the island has (the same floats): the
    # patches take those, and new vertices inside
    fan_verts, _ = dense_labels(faces[is_fan], len(props))
    _, cls = exact_classes(np.vstack([props[fan_verts, :3], f.positions[used]]))
    island_of = np.full(int(cls.max()) + 1, -1, dtype=np.int64)
    island_of[cls[: len(fan_verts)]] = fan_verts
    index = island_of[cls[len(fan_verts) :]]
    hit = np.zeros(len(props), dtype=bool)
    hit[index[index >= 0]] = True
    if int(np.count_nonzero(hit)) != len(fan_verts):
        return None  # a fan's vertex moved: the patch would not fit
    new = index < 0
    index[new] = len(props) + np.arange(int(new.sum()))
    extra = np.zeros((int(new.sum()), props.shape[1]))
    extra[:, :3] = f.positions[used[new]]
    keep = ~is_fan
    return (
        np.vstack([props, extra]),
        np.vstack([faces[keep], index[local.reshape(-1, 3)]]),
        np.concatenate([material[keep], np.full(len(tri), INTERIOR, dtype=np.int64)]),
        np.concatenate([fan[keep], np.zeros(len(tri), dtype=bool)]),
        np.concatenate([fid[keep], np.repeat(cf.slot[k], sizes)]),
    )


def _put_back_all(
    b: PatchesBack,
    props: F64,
    faces: I64,
    material: I64,
    fan: npt.NDArray[np.bool_],
    fid: I64,
    is_fan: npt.NDArray[np.bool_],
) -> tuple[F64, I64, I64, npt.NDArray[np.bool_], I64] | None:
    """``put_back`` of an island that has every patch of its cell (checked), from ``PatchesBack``:
    the same arrays. Each fan vertex is the patch vertex of its x (no two share one), if their
    positions are equal: the pairs ``put_back`` finds by classes of equal positions."""
    fan_verts, _ = dense_labels(faces[is_fan], len(props))
    mine = props[fan_verts, :3]
    at = np.minimum(np.searchsorted(b.x, (mine[:, 0] + 0.0).view(np.uint64)), len(b.x) - 1)
    match = b.order[at]
    if not np.array_equal(b.positions[match], mine):
        return None  # a fan's vertex moved: the patch would not fit
    index = np.full(len(b.positions), -1, dtype=np.int64)
    index[match] = fan_verts
    new = index < 0
    n_new = int(np.count_nonzero(new))
    if len(index) - n_new != len(fan_verts):
        return None  # two fan vertices at one place: the patch would not fit
    index[new] = len(props) + np.arange(n_new)
    extra = np.zeros((n_new, props.shape[1]))
    extra[:, :3] = b.positions[new]
    keep = ~is_fan
    return (
        np.vstack([props, extra]),
        np.vstack([faces[keep], index[b.local]]),
        np.concatenate([material[keep], np.full(len(b.local), INTERIOR, dtype=np.int64)]),
        np.concatenate([fan[keep], np.zeros(len(b.local), dtype=bool)]),
        np.concatenate([fid[keep], b.slot]),
    )


def _eligible_faces(tiling: Tiling, face_dmax: dict[int, float]) -> list[int]:
    """Displaced faces shared by two cells neither of which has two coplanar planes."""
    # every cell's planes as rows (the outward normal rounded to 9 places, and the offset), all
    # cells at once: a cell with two equal rows (next to each other once sorted) is coplanar
    ids = list(tiling.cells)
    owner_list, normal_list, offset_list = [], [], []
    for k, (c, fs) in enumerate(tiling.cells.items()):
        for f in fs:
            _, n, o = tiling.oriented(f, c)
            owner_list.append(k)
            normal_list.append(n)
            offset_list.append(round(o, 9))
    coplanar: set[int] = set()
    if owner_list:
        owner = np.array(owner_list)
        rows = np.column_stack([np.round(np.array(normal_list, dtype=np.float64).reshape(-1, 3), 9), offset_list])
        order = np.lexsort((rows[:, 3], rows[:, 2], rows[:, 1], rows[:, 0], owner))
        r, who = rows[order], owner[order]
        same = (who[1:] == who[:-1]) & np.all(r[1:] == r[:-1], axis=1)
        coplanar = {ids[k] for k in unique_ints(who[1:][same]).tolist()}
    out = []
    for f in sorted(face_dmax):
        face = tiling.faces[f]
        if face is None or face_dmax[f] <= 0 or not face.shared or face.b == BOX:
            continue
        if face.a in coplanar or face.b in coplanar:
            continue
        out.append(f)
    return out


def _prisms_clear(flat: F64, tris: I64, normal: F64, reach: F64, surface_tri: F64) -> npt.NDArray[np.bool_]:
    """Whether each crack triangle's prism (its flat triangle moved up to ``reach`` either way
    along ``normal``) surely meets no triangle of ``surface_tri``.

    On a voxel grid: the surface is sampled no farther apart than a voxel (so every point of it
    is within a voxel of a sample, in each axis), and a prism's box fits within ``_REACH`` voxels
    of its centre's voxel; a prism is clear when no sample lies within ``_REACH + 1`` voxels of
    that voxel. Conservative only: a prism called clear is clear.
    """
    a, b, c = flat[tris[:, 0]], flat[tris[:, 1]], flat[tris[:, 2]]
    spread = np.abs(normal) * reach[:, None]
    lo = np.minimum(np.minimum(a, b), c) - spread
    hi = np.maximum(np.maximum(a, b), c) + spread
    centre = 0.5 * (lo + hi)
    extent = hi - lo
    half = 0.5 * np.maximum(np.maximum(extent[:, 0], extent[:, 1]), extent[:, 2])  # max along axis 1
    if len(surface_tri) == 0:
        return np.ones(len(tris), dtype=bool)
    s_lo, s_hi = bounds(surface_tri.reshape(-1, 3))
    # voxels sized so that most prisms fit; the few larger ones are simply not clear
    size = float(np.quantile(half, 0.98)) / _REACH if len(half) else 1.0
    pad = _REACH + 2
    span = np.maximum(s_hi - s_lo, 1e-300)
    size = max(size, float(np.prod(span)) ** (1 / 3) / 1e4, 1e-300)
    while float(np.prod(np.ceil(span / size) + 2 * pad)) > _MAX_VOXELS:
        size *= 1.25
    origin = s_lo - pad * size
    dims = (np.ceil(span / size).astype(np.int64) + 2 * pad).tolist()
    occupied = np.zeros(dims, dtype=bool)
    for block in _surface_samples(surface_tri, size):
        # (sample - origin) / size, floored, in place (the same floats; the samples are ours)
        block -= origin[None, :, None]
        block /= size
        v = np.floor(block, out=block).astype(np.int64)
        occupied[v[:, 0].reshape(-1), v[:, 1].reshape(-1), v[:, 2].reshape(-1)] = True
    near = _dilate(occupied, _REACH + 1)
    at = np.floor((centre - origin) / size).astype(np.int64)
    inside_grid = np.all((at >= 0) & (at < np.array(dims)), axis=1)
    hit = np.zeros(len(tris), dtype=bool)
    ci = at[inside_grid]
    hit[inside_grid] = near[ci[:, 0], ci[:, 1], ci[:, 2]]
    return np.asarray(~hit & (half <= _REACH * size))


def _surface_samples(tri: F64, spacing: float) -> list[F64]:
    """Points on the triangles (m, 3, 3), every point of them within ``spacing`` of one: blocks
    (points per triangle, 3, triangles), one per number of subdivisions (in increasing order), so
    that ``block.transpose(2, 0, 1).reshape(-1, 3)`` are each triangle's points in turn.

    Laid out with the triangles last: every step runs along them (along an axis of three, or
    broadcast over one, numpy does not vectorise), each point's floats as ``a + u (b - a) +
    w (c - a)`` summed in that order, and the edges' lengths in the order np.linalg.norm sums."""
    t = np.ascontiguousarray(tri.transpose(1, 2, 0))  # (corner, axis, triangle)
    length = []
    for e in range(3):
        d = t[e] - t[(e + 1) % 3]
        length.append(np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]))
    edge = np.maximum(np.maximum(length[0], length[1]), length[2])
    k = np.maximum(1, np.ceil(edge / spacing)).astype(np.int64)
    kinds = unique_ints(k).tolist()
    out = []
    for n in kinds:
        sel = t if len(kinds) == 1 else t[:, :, k == n]  # one kind (the usual case): no copy
        i, j = np.triu_indices(n + 1)  # i <= j: (i, j - i) runs over i + j' <= n
        u = i / n
        w = (j - i) / n
        a, b, c = sel[0], sel[1], sel[2]
        pts = u[:, None, None] * (b - a)[None]
        pts += a[None]
        pts += w[:, None, None] * (c - a)[None]
        out.append(pts)
    return out


def _dilate(grid: npt.NDArray[np.bool_], r: int) -> npt.NDArray[np.bool_]:
    """``grid`` grown by ``r`` voxels along every axis (a cube of 2r + 1 about each voxel)."""
    out = grid
    for axis in range(3):
        src = np.moveaxis(out, axis, 0)
        grown = src.copy()
        for s in range(1, r + 1):
            grown[s:] |= src[:-s]
            grown[:-s] |= src[s:]
        out = np.moveaxis(grown, 0, axis)
    return np.ascontiguousarray(out)


def _patches(flat: F64, tris: I64, tri_face: I64, normals: F64, clear: npt.NDArray[np.bool_]) -> tuple[I64, list[I64]]:
    """The patches among the clear triangles: (patch of each triangle or -1, each patch's coarse
    triangles (keys, counter-clockwise about its face's normal)).

    A patch is a connected set of clear triangles of one face whose border passes each vertex
    once; its coarse triangles are a triangulation of that border alone (outer loop and holes),
    by the kernel's polygon triangulator in the face's plane, checked: as many triangles as a
    triangulation of that region has, each counter-clockwise. A set the triangulator fails on
    stays as it is.
    """
    from scipy.sparse import coo_matrix  # noisy cracks only: importing scipy costs ~0.3 s
    from scipy.sparse.csgraph import connected_components

    t = len(tris)
    n_keys = int(tris.max(initial=-1)) + 1
    start = tris.reshape(-1)
    end = tris[:, [1, 2, 0]].reshape(-1)
    he_tri = np.repeat(np.arange(t), 3)
    # each half-edge's twin within its own face (-1 on the face's border)
    key = (tri_face[he_tri] * n_keys + np.minimum(start, end)) * n_keys + np.maximum(start, end)
    order = np.argsort(key, kind="stable")
    ks = key[order]
    pair = np.flatnonzero(ks[1:] == ks[:-1])
    twin = np.full(3 * t, -1, dtype=np.int64)
    twin[order[pair]] = order[pair + 1]
    twin[order[pair + 1]] = order[pair]
    twin_tri = np.where(twin >= 0, he_tri[np.maximum(twin, 0)], -1)
    live = clear.copy()
    while True:
        inner = live[he_tri] & (twin_tri >= 0) & live[np.maximum(twin_tri, 0)]
        graph = coo_matrix((np.ones(int(inner.sum())), (he_tri[inner], twin_tri[inner])), shape=(t, t))
        _, comp = connected_components(graph, directed=False)
        # scipy labels in int32, and int32 × a Python int stays int32 (NumPy 2): the keys below
        # would wrap past 2**31 (e.g. 63k crack triangles × 34k vertices) and mislink borders
        comp = np.where(live, comp, -1).astype(np.int64)
        boundary = live[he_tri] & ~inner
        # a vertex the border of a set passes twice (a pinch): the set's triangles there leave it
        bkey = comp[he_tri[boundary]] * n_keys + start[boundary]
        bk, bcount = np.unique(bkey, return_counts=True)
        pinched = bk[bcount > 1]
        if len(pinched) == 0:
            break
        corner_key = np.repeat(comp, 3) * n_keys + start
        live[he_tri[np.isin(corner_key, pinched) & np.repeat(live, 3)]] = False
    patch_of = np.full(t, -1, dtype=np.int64)
    if not live.any():
        return patch_of, []
    # the borders as loops: the next border half-edge of a set starts where one ends
    b = np.flatnonzero(boundary)
    bc = comp[he_tri[b]]
    s_key = bc * n_keys + start[b]
    by_start = np.argsort(s_key, kind="stable")
    nxt = by_start[np.searchsorted(s_key[by_start], bc * n_keys + end[b])]
    loop = cycle_labels(nxt)
    rank = _rank_in_cycle(nxt, loop)
    # every set's loops, each from its least half-edge on, sets in order of their least triangle
    by_loop = np.lexsort((rank, loop, bc))
    e1, e2 = plane_frame(normals)  # (e1, e2) turn counter-clockwise about the normal
    vert = start[b][by_loop]
    face = tri_face[he_tri[b]][by_loop]
    set_of = bc[by_loop]
    loop_of = loop[by_loop]
    set_bounds = np.flatnonzero(np.r_[True, set_of[1:] != set_of[:-1], True])
    # in each face's plane, about each set's first vertex: the triangulator's tolerance is relative
    rel = flat[vert] - flat[vert[np.repeat(set_bounds[:-1], np.diff(set_bounds))]]
    xy = np.stack([np.einsum("ij,ij->i", rel, e1[face]), np.einsum("ij,ij->i", rel, e2[face])], axis=1)
    loop_starts = np.flatnonzero(np.r_[True, loop_of[1:] != loop_of[:-1]])
    loops_in_set = np.diff(np.searchsorted(loop_starts, set_bounds))
    set_ids = set_of[set_bounds[:-1]]
    comp_sorted = np.argsort(comp, kind="stable")
    comp_start = np.searchsorted(comp[comp_sorted], set_ids)
    size = np.searchsorted(comp[comp_sorted], set_ids + 1) - comp_start
    expect_all = np.diff(set_bounds) - 2 + 2 * (loops_in_set - 1)
    todo = np.flatnonzero(expect_all < size)  # else no fewer triangles: nothing to gain
    if len(todo) == 0:
        return patch_of, []
    # all sets triangulated in one call, each moved to a square of its own on a grid (the
    # triangulator keeps separate regions apart), then each checked
    point_set = np.repeat(np.arange(len(set_bounds) - 1), np.diff(set_bounds))
    take = np.isin(point_set, todo)
    width = 2.0 * float(np.abs(xy[take]).max(initial=0.0)) * 1.25 or 1.0
    columns = int(np.ceil(np.sqrt(len(todo))))
    cell_of = np.full(len(set_bounds) - 1, -1, dtype=np.int64)
    cell_of[todo] = np.arange(len(todo))
    offset = np.stack([cell_of % columns, cell_of // columns], axis=1) * width
    placed = np.flatnonzero(take)
    moved_xy = xy[placed] + offset[point_set[placed]]
    loop_cuts = np.flatnonzero(np.r_[True, loop_of[placed][1:] != loop_of[placed][:-1], True])
    contours = [moved_xy[a:z] for a, z in zip(loop_cuts[:-1].tolist(), loop_cuts[1:].tolist(), strict=True)]
    tri = placed[kernel.triangulate(contours)]
    tri_set = point_set[tri[:, 0]]
    mixed = (point_set[tri[:, 1]] != tri_set) | (point_set[tri[:, 2]] != tri_set)
    loop_end = np.append(loop_starts[1:], len(vert))
    place = np.arange(len(vert))
    owner_loop = np.searchsorted(loop_starts, place, side="right") - 1
    succ = np.where(place + 1 == loop_end[owner_loop], loop_starts[owner_loop], place + 1)
    ok = _tile(xy, tri[~mixed], tri_set[~mixed], succ, set_bounds, expect_all)
    ok[tri_set[mixed]] = False
    by_set = np.argsort(tri_set, kind="stable")
    tri_bounds = np.searchsorted(tri_set[by_set], np.arange(len(set_bounds)))
    coarse: list[I64] = []
    for k in todo[ok[todo]].tolist():
        patch_of[comp_sorted[comp_start[k] : comp_start[k] + size[k]]] = len(coarse)
        coarse.append(vert[tri[by_set[tri_bounds[k] : tri_bounds[k + 1]]]])
    return patch_of, coarse


def _tile(xy: F64, tri: I64, tri_set: I64, succ: I64, set_bounds: I64, expect: I64) -> npt.NDArray[np.bool_]:
    """Per set: whether its triangles (``tri`` over the loops' points ``xy``, ``tri_set`` saying
    whose) triangulate the region its loops bound (the points ``set_bounds[k]`` up to the next,
    ``succ`` the next point along each one's loop): ``expect`` triangles, each counter-clockwise,
    every loop edge used once and every other edge once each way. The triangles then form a surface
    whose border is the loops, mapped to the plane keeping orientation: each point of the region is
    covered once (the loops wind once about it), and nothing else is."""
    n_sets = len(set_bounds) - 1
    n = len(xy)
    bad = np.bincount(tri_set, minlength=n_sets) != expect
    p0, p1, p2 = xy[tri[:, 0]], xy[tri[:, 1]], xy[tri[:, 2]]
    turn = (p1[:, 0] - p0[:, 0]) * (p2[:, 1] - p0[:, 1]) - (p1[:, 1] - p0[:, 1]) * (p2[:, 0] - p0[:, 0])
    set_of_point = np.repeat(np.arange(n_sets), np.diff(set_bounds))
    span = np.zeros(n_sets)
    np.maximum.at(span, set_of_point, np.abs(xy).max(axis=1))
    bad |= np.bincount(tri_set, weights=turn <= 1e-12 * span[tri_set] ** 2, minlength=n_sets) > 0
    half = tri[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    half_set = np.repeat(tri_set, 3)
    key = half[:, 0] * n + half[:, 1]
    keys = np.sort(key)
    repeated = keys[1:][keys[1:] == keys[:-1]]
    bad[half_set[_member(key, repeated)]] = True
    border = np.arange(n) * n + succ
    bad[set_of_point[~_member(border, keys)]] = True
    inner = ~_member(key, np.sort(border))
    bad[half_set[inner][~_member(half[inner, 1] * n + half[inner, 0], keys)]] = True
    return ~bad


def _member(values: I64, sorted_keys: I64) -> npt.NDArray[np.bool_]:
    """Whether each value is one of ``sorted_keys`` (sorted)."""
    if len(sorted_keys) == 0:
        return np.zeros(len(values), dtype=bool)
    at = np.minimum(np.searchsorted(sorted_keys, values), len(sorted_keys) - 1)
    return np.asarray(sorted_keys[at] == values)


def _rank_in_cycle(nxt: I64, label: I64) -> I64:
    """Each node's place along its cycle of ``nxt``, from the cycle's least node (``label``) on."""
    n = len(nxt)
    # cut each cycle before its least node, then count the steps to the cut by pointer jumping
    head = label == np.arange(n)
    step = np.where(head[nxt], 0, 1).astype(np.int64)
    jump = np.where(head[nxt], np.arange(n), nxt)
    to_end = step.copy()
    for _ in range(max(1, int(np.ceil(np.log2(max(n, 2))))) + 1):
        to_end = to_end + to_end[jump] * (jump != np.arange(n))
        jump = jump[jump]
    length = np.bincount(label, minlength=n)
    return np.asarray(length[label] - 1 - to_end, dtype=np.int64)


def fan_stats(fans: dict[int, CellFans]) -> tuple[int, int]:
    """(patches, triangles in patches): how much of the cracks the kernel sees as fans."""
    if not fans:
        return 0, 0
    f = next(iter(fans.values())).fans
    return len(f.patch_face), int(f.patch_start[-1])


_ = math

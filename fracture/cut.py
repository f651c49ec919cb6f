"""Cut: each piece is mesh ∩ cell, computed exactly by manifold3d, split into islands.

Exterior attributes (normal, UV, colour) travel as manifold vertex properties
and are interpolated where a cut crosses a triangle. Each material is its own
run with a reserved original id, so every output triangle says whether it is
exterior (and of which material) or was made by the cut.

The kernel only sees the band of triangles near the cell faces (``band.py``):
patches of triangles inside one cell are replaced by fans and put back after
the cut. For large bands with many cells the band is first cut by the convex
hull of each group of about √K neighbouring cells, so each cell's exact boolean
only sees the mesh near it. Pieces are identical either way; the work is not.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from . import kernel
from .band import Band, find_band, no_band
from .cells import BOX_FACE, Cell, cell_kernel_solid, cell_solid, choose_planes, clipped_vertices
from .clip import clip_cells
from .crackfans import put_back
from .geometry import cross, dense_labels, unique_ints, volume
from .kernel import Manifold, mesh_arrays, run_faces
from .model import F64, I64, INTERIOR, Piece, Solid, Surface
from .tolerances import TOL

_GROUPING_MIN_TRIANGLES = 20_000
_GROUPING_MIN_CELLS = 24


def build_solid(surface: Surface) -> Solid:
    order = np.argsort(surface.face_material, kind="stable").astype(np.int64)
    materials = surface.face_material[order]
    change = np.flatnonzero(np.diff(materials)) + 1
    starts = np.concatenate([[0], change, [len(order)]]).astype(np.int64)
    run_materials = [int(materials[s]) for s in starts[:-1]]
    first_id = kernel.reserve_ids(len(run_materials) + 1)
    ids = np.arange(first_id, first_id + len(run_materials), dtype=np.uint32)
    positions = surface.positions[surface.weld]
    return Solid(
        surface=surface,
        run_ids=ids,
        run_starts=starts,
        order=order,
        run_material={int(i): m for i, m in zip(ids, run_materials, strict=True)},
        fan_id=int(first_id + len(run_materials)),
        volume=volume(positions, surface.faces),
        lo=positions.min(axis=0),
        hi=positions.max(axis=0),
    )


def kernel_solid(solid: Solid, band: Band) -> Manifold:
    """The band's triangles (with their attributes) closed by the fans, as a kernel solid."""
    s = solid.surface
    n = len(s.positions)
    keep = np.zeros(len(s.faces), dtype=bool)
    keep[band.band_faces] = True
    faces_sorted = solid.order[keep[solid.order]]
    # runs of the kept faces: one per material, then the fans
    run_of = np.searchsorted(solid.run_starts, np.flatnonzero(keep[solid.order]), side="right") - 1
    tri = np.vstack([s.faces[faces_sorted], band.fan_faces])
    face_id = np.concatenate([faces_sorted, band.fan_loop]).astype(np.uint64)
    counts = np.bincount(run_of, minlength=len(solid.run_ids))
    present = np.flatnonzero(counts)
    run_index = np.concatenate([[0], np.cumsum(counts[present]), [len(tri)] if len(band.fan_faces) else []])
    run_ids = np.concatenate(
        [solid.run_ids[present], np.array([solid.fan_id] if len(band.fan_faces) else [], dtype=np.uint32)]
    )
    # compact the vertices: the kernel only sees what the band and fans use (and their weld targets)
    used = unique_ints(tri[tri < n])
    used = np.union1d(used, s.weld[used])
    remap = np.full(n + len(band.loop_centres), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    remap[n:] = len(used) + np.arange(len(band.loop_centres))
    props = np.hstack([s.positions[s.weld[used]], s.normals[used], s.uvs[used], s.colors[used]])
    c = band.loop_centres
    centres = np.hstack([c, np.zeros((len(c), 5)), np.ones((len(c), 4))])
    merge_from = used[s.weld[used] != used]
    return kernel.solid(
        np.vstack([props, centres]),
        remap[tri],
        what="the mesh",
        merge_from=remap[merge_from],
        merge_to=remap[s.weld[merge_from]],
        run_index=run_index,
        run_ids=run_ids,
        face_id=face_id,
        input_error=True,
    )


def _convex(cell: Cell) -> bool:
    """Whether the cell is its planes' intersection (noisy cells carry their own surface)."""
    return getattr(cell, "surface", None) is None


def _groups(cells: list[Cell], size: int) -> list[list[Cell]]:
    """Split cells into spatially compact groups by recursive median cuts of their sites."""
    if len(cells) <= size:
        return [cells]
    sites = np.array([c.site for c in cells])
    axis = int(np.argmax(np.ptp(sites, axis=0)))
    order = np.argsort(sites[:, axis], kind="stable")
    half = len(cells) // 2
    return _groups([cells[i] for i in order[:half]], size) + _groups([cells[i] for i in order[half:]], size)


def _split(part: Manifold, cells: list[Cell], corners: dict[int, F64]) -> list[tuple[Manifold, list[Cell]]]:
    """Groups of at most 2√K neighbouring cells, each with the part of the mesh near it.

    A group's part is the mesh ∩ the hull of its cells (a little larger, so its
    faces never graze a cell face); each cell's exact boolean then sees only that.
    One level only: halving recursively was slower, each split cuts a cap across
    the whole mesh and the caps cost more than the smaller parts save; and groups
    of 2√K beat √K (328k triangles, 100 cells: 1.34 s against 1.45 s), since a
    cell's boolean costs about the same on a part twice the size.
    """
    out = []
    for group in _groups(cells, max(4, int(round(2.0 * np.sqrt(len(cells)))))):
        pts = np.vstack([corners[c.index] for c in group])
        centre = pts.mean(axis=0)
        # evaluated now: a lazy part would be flattened into every cell's boolean and recomputed there
        sub = kernel.checked(part ^ kernel.hull(centre + (pts - centre) * (1 + 1e-3)), "cutting the band into groups")
        out.append((sub, group))
    return out


def cut(
    solid: Solid,
    cells: list[Cell],
    extent: float,
    progress: Callable[[float], None] | None = None,
    gap: float = 0.0,
    use_band: bool = True,
    inside: Callable[[F64], npt.NDArray[np.bool_]] | None = None,
    use_clip: bool = True,
) -> list[Piece]:
    """Every island of solid ∩ cell, for every cell, in cell order.

    Convex cells are clipped in numpy (``clip.py``), and only the cells it leaves go to the
    kernel; noisy (non-convex) cells and gaps take the kernel path. Whatever path, the volumes
    must sum to the solid's, or the cut is made again the plainer way.
    """
    s = solid.surface
    clip = use_clip and use_band and gap == 0 and inside is not None and all(_convex(c) for c in cells)
    band = find_band(s, cells, TOL.on_plane * extent) if use_band and not clip else no_band(s)
    try:
        if clip:
            assert inside is not None
            clipped = clip_cells(s, cells, TOL.on_plane * extent, inside)
            pieces = [p for p in clipped.pieces if p.volume > TOL.dust_volume * abs(solid.volume)]
            if clipped.rest:
                band = find_band(s, cells, TOL.on_plane * extent)
                pieces += _cut_band(solid, band, clipped.rest, None, band_cells=cells)
            if progress is not None:
                progress(1.0)
        else:
            pieces = _cut_band(solid, band, cells, progress, shortcuts=use_band)
    except _BandFailed:
        return cut(solid, cells, extent, progress, gap, use_band=False)
    if clip:
        total = sum(p.volume for p in pieces)
        if abs(total - solid.volume) > 1e-9 * abs(solid.volume):
            return cut(solid, cells, extent, progress, gap, use_band, inside, use_clip=False)
    if use_band and gap == 0:
        total = sum(p.volume for p in pieces)
        # the fans and whole cells are exact by construction; this only guards against the unforeseen
        if abs(total - solid.volume) > 1e-7 * abs(solid.volume):
            return cut(solid, cells, extent, progress, gap, use_band=False)
    pieces.sort(key=lambda p: (p.cell, -p.volume))
    return pieces


def _cut_band(
    solid: Solid,
    band: Band,
    cells: list[Cell],
    progress: Callable[[float], None] | None,
    shortcuts: bool = True,
    band_cells: list[Cell] | None = None,
) -> list[Piece]:
    """The pieces of ``cells`` by the kernel; ``band_cells``: the cells the band was found with
    (all of them, when the kernel cuts only the cells the clipper left)."""
    band_solid = kernel_solid(solid, band) if len(band.band_faces) else None
    whole, live, kernel_box = cells_for_the_kernel(solid, band, cells, band_solid, shortcuts, band_cells)
    pieces = [_cell_piece(c) for c in whole]
    k_lo, k_hi = kernel_box
    groups: list[tuple[Manifold, list[Cell]]]
    if band_solid is None or not live:
        groups = []
    elif band_solid.num_tri() >= _GROUPING_MIN_TRIANGLES and len(live) >= _GROUPING_MIN_CELLS:
        assert k_lo is not None and k_hi is not None
        corners = {c.index: clipped_vertices(c, k_lo, k_hi) for c in live}
        groups = _split(band_solid, live, corners)
    else:
        groups = [(band_solid, live)]
    for _, (cell, islands) in sorted(_cell_islands(groups, solid, shortcuts).items()):
        pieces.extend(_assemble(islands, cell, solid, band))
    by_index = {c.index: c for c in cells}
    _tag_and_measure(pieces, [[by_index[p.cell]] for p in pieces])
    pieces = [p for p in pieces if p.volume > TOL.dust_volume * abs(solid.volume)]
    if progress is not None:
        progress(1.0)
    return pieces


def cells_for_the_kernel(
    solid: Solid,
    band: Band,
    cells: list[Cell],
    band_solid: Manifold | None,
    shortcuts: bool = True,
    band_cells: list[Cell] | None = None,
) -> tuple[list[Cell], list[Cell], tuple[F64 | None, F64 | None]]:
    """(cells wholly inside, cells that need a boolean with the kernel, the kernel's box).

    A cell clear of the kernel's box gives no piece from the kernel; with ``shortcuts``, a live
    cell that meets no kernel triangle is decided by its site instead of a boolean. The
    benchmark's kernel floor times the booleans of exactly these cells.
    """
    if band_solid is None or band_solid.is_empty():
        return [], [], (None, None)
    k_lo, k_hi = kernel.bounding_box(band_solid)
    live = [c for c in cells if np.all(c.hi >= k_lo) and np.all(c.lo <= k_hi)]
    whole: list[Cell] = []
    if live and shortcuts:
        found_with = cells if band_cells is None else band_cells
        with_patch = {found_with[int(k)].index for k in band.patch_cell}
        whole, live = _cells_off_the_surface(solid, band, live, with_patch)
    return whole, live, (k_lo, k_hi)


def _cells_off_the_surface(
    solid: Solid, band: Band, cells: list[Cell], with_patch: set[int]
) -> tuple[list[Cell], list[Cell]]:
    """(cells wholly inside the solid, cells that still need a boolean).

    A cell whose box meets no box of a kernel triangle (band or fan) and that
    holds no patch does not meet the surface: it is wholly inside or wholly
    outside, as its site is. Its piece is the cell itself, no kernel call.
    The site's side is read by ray parity along two axes; if they disagree
    (a ray grazing an edge) the cell just gets its boolean.
    """
    s = solid.surface
    n = len(s.positions)
    verts = np.vstack([s.positions[s.weld], band.loop_centres]) if len(band.loop_centres) else s.positions[s.weld]
    faces = np.vstack([s.faces[band.band_faces], band.fan_faces]) if len(band.fan_faces) else s.faces[band.band_faces]
    welded = np.where(faces < n, s.weld[np.minimum(faces, n - 1)], faces)
    tri = verts[welded]
    # corner by corner: a reduction along the short corner axis is not vectorised (only compared)
    t_lo = np.minimum(np.minimum(tri[:, 0], tri[:, 1]), tri[:, 2])
    t_hi = np.maximum(np.maximum(tri[:, 0], tri[:, 1]), tri[:, 2])
    candidates = [k for k, c in enumerate(cells) if c.index not in with_patch]
    free: list[int] = []
    for start in range(0, len(candidates), 16):  # boxes of 16 cells against all triangle boxes at once
        block = candidates[start : start + 16]
        lo = np.array([cells[k].lo for k in block])
        hi = np.array([cells[k].hi for k in block])
        # axis by axis (np.all along the short axis of three is not vectorised)
        over = (t_hi[None, :, 0] >= lo[:, None, 0]) & (t_lo[None, :, 0] <= hi[:, None, 0])
        for a in (1, 2):
            over &= (t_hi[None, :, a] >= lo[:, None, a]) & (t_lo[None, :, a] <= hi[:, None, a])
        meets = np.asarray(over.any(axis=1))
        free.extend(k for k, m in zip(block, meets, strict=True) if not m)
    if not free:
        return [], cells
    sites = np.array([cells[k].site for k in free])
    along_z = _parity(tri, sites, 2)
    along_x = _parity(tri, sites, 0)
    inside = [cells[k] for k, a, b in zip(free, along_z, along_x, strict=True) if a and b]
    decided = {cells[k].index for k, a, b in zip(free, along_z, along_x, strict=True) if a == b}
    return inside, [c for c in cells if c.index not in decided]


def _parity(tri: F64, points: F64, axis: int) -> npt.NDArray[np.bool_]:
    """Whether each point is inside the closed triangles ``tri`` (m, 3, 3): parity of a ray along +axis."""
    u, v = [(1, 2), (2, 0), (0, 1)][axis]
    out = np.zeros(len(points), dtype=bool)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    d = (b[:, v] - c[:, v]) * (a[:, u] - c[:, u]) + (c[:, u] - b[:, u]) * (a[:, v] - c[:, v])
    ok = d != 0
    for k, p in enumerate(points):
        with np.errstate(divide="ignore", invalid="ignore"):  # flat triangles (d == 0) never count
            w0 = ((b[:, v] - c[:, v]) * (p[u] - c[:, u]) + (c[:, u] - b[:, u]) * (p[v] - c[:, v])) / d
            w1 = ((c[:, v] - a[:, v]) * (p[u] - c[:, u]) + (a[:, u] - c[:, u]) * (p[v] - c[:, v])) / d
            w2 = 1.0 - w0 - w1
            hit = ok & (w0 >= 0) & (w1 >= 0) & (w2 >= 0)
            depth = w0 * a[:, axis] + w1 * b[:, axis] + w2 * c[:, axis]
        out[k] = int(np.count_nonzero(hit & (depth > p[axis]))) % 2 == 1
    return out


def _cell_piece(cell: Cell) -> Piece:
    """A cell wholly inside the solid, as a piece: every face is a crack face."""
    props, faces = mesh_arrays(cell_solid(cell).to_mesh64())  # a noisy cell: its own surface
    return _bare_piece(cell.index, props, faces, np.full(len(faces), INTERIOR, dtype=np.int64))


def _cell_islands(
    groups: list[tuple[Manifold, list[Cell]]], solid: Solid, shortcuts: bool = True
) -> dict[int, tuple[Cell, list[_Raw]]]:
    """Every island of part ∩ cell, for every group and cell, read back as arrays.

    One kernel call per cell: batching cells into one call (moving copies of the
    part apart) was 4-6× slower, manifold3d's transforms and compose cost more
    than its per-call overhead (~0.25 ms for a small part).
    """
    out: dict[int, tuple[Cell, list[_Raw]]] = {}
    for part, cells in groups:
        for cell in cells:
            islands = _islands_of(part, cell, solid, shortcuts)
            if islands:
                out[cell.index] = (cell, islands)
    return out


def _islands_of(part: Manifold, cell: Cell, solid: Solid, shortcuts: bool) -> list[_Raw]:
    """The islands of part ∩ cell. [noisy cells, cracks helper] With ``shortcuts`` a noisy cell is
    cut with the clear parts of its cracks as fans, swapped back after (``crackfans.py``); a fan
    that did not come out whole makes the cut again with the cell's fine surface."""
    fans = cell.fans if shortcuts else None
    with_fans = cell_kernel_solid(cell) if fans is not None else cell_solid(cell)
    raw = kernel.checked(part ^ with_fans, f"the boolean of cell {cell.index}")
    if raw.is_empty():
        return []
    islands = [_island(kernel.read(i), solid.run_material, solid.fan_id) for i in raw.decompose()]
    if fans is None:
        return islands
    back = [put_back(fans, r.props, r.faces, r.material, r.fan, r.face_id) for r in islands]
    if any(b is None for b in back):
        return _islands_of(part, cell, solid, shortcuts=False)
    return [_Raw(*b) for b in back if b is not None]


def _island(mesh: kernel.Mesh, run_material: dict[int, int], fan_id: int) -> _Raw:
    """One island of a kernel result as arrays (``fan_id`` -1: the kernel had no fans)."""
    props, faces = mesh_arrays(mesh)
    material, fan = run_faces(mesh, run_material, fan_id)
    return _Raw(props, faces, material, fan, np.asarray(mesh.face_id))


class _BandFailed(Exception):
    """The band shortcut cannot be trusted for this input; cut the whole mesh instead."""


@dataclass
class _Raw:
    """One island of (band + fans) ∩ cell as arrays."""

    props: F64
    faces: I64
    material: I64  # per face: material index, or INTERIOR for cut faces and fans
    fan: npt.NDArray[np.bool_]  # per face: a fan triangle (face_id is then its loop)
    face_id: I64  # per face


def _assemble(islands: list[_Raw], cell: Cell, solid: Solid, band: Band) -> list[Piece]:
    """Pieces from the kernel's islands: fans swapped back for their patches, islands a patch joins merged."""
    if not islands:
        return []
    if not any(r.fan.any() for r in islands):
        bare = [_bare_piece(cell.index, r.props, r.faces, r.material) for r in islands]
        return [_planes_from_ids(p, cell, r.face_id) for p, r in zip(bare, islands, strict=True)]
    fan = [r.fan for r in islands]
    fan_patch = [band.loop_patch[r.face_id[r.fan]] for r in islands]
    n_patch = len(band.patch_fans)
    # every fan comes out whole (it lies inside the cell); if the kernel changed one (a
    # degenerate input it simplified), putting the patch back would not close the piece
    per_island = [np.bincount(fp, minlength=n_patch) for fp in fan_patch]
    found = np.sum(per_island, axis=0) if len(per_island) > 1 else per_island[0]
    if np.any((found != 0) & (found != band.patch_fans)):
        raise _BandFailed(f"cell {cell.index}: the kernel changed a fan")
    patches = [np.flatnonzero(c) for c in per_island]
    # islands that share a patch are one piece (e.g. the two ends of a branch through the cell)
    parent = list(range(len(islands)))

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    owner: dict[int, int] = {}
    for i, ps in enumerate(patches):
        for p in ps:
            j = owner.setdefault(int(p), i)
            parent[find(i)] = find(j)
    members: dict[int, list[int]] = {}
    for i in range(len(islands)):
        members.setdefault(find(i), []).append(i)
    out = []
    for group in members.values():
        parts_props = [islands[i].props for i in group]
        parts_faces = []
        parts_mat = []
        parts_id = []
        offset = 0
        for i in group:
            r = islands[i]
            keep = ~fan[i]
            parts_faces.append(r.faces[keep] + offset)
            parts_mat.append(r.material[keep])
            parts_id.append(r.face_id[keep])
            offset += len(r.props)
        group_patches = (
            patches[group[0]] if len(group) == 1 else unique_ints(np.concatenate([patches[i] for i in group]))
        )
        if len(group_patches):
            pf = np.concatenate([band.patch_faces[int(p)] for p in group_patches])
            verts, local = dense_labels(solid.surface.faces[pf], len(solid.surface.positions))
            parts_props.append(_surface_props(solid.surface, verts))
            parts_faces.append(local + offset)
            parts_mat.append(solid.surface.face_material[pf])
            parts_id.append(pf)
        props = np.vstack(parts_props)
        faces = np.vstack(parts_faces)
        piece = _bare_piece(cell.index, props, faces, np.concatenate(parts_mat))
        out.append(_planes_from_ids(piece, cell, np.concatenate(parts_id)))
    return out


def _planes_from_ids(piece: Piece, cell: Cell, face_id: npt.NDArray[np.integer]) -> Piece:
    """[noisy cells, cracks helper] A cell with its own surface gave the kernel each triangle's
    plane as its face id, and a cut face keeps the id of the cell triangle it came from: its
    plane, known without measuring (``_tag_and_measure`` then leaves it as it is)."""
    if cell.surface is None:
        return piece
    cut_faces = np.flatnonzero(piece.face_material == INTERIOR)
    plane = np.asarray(face_id, dtype=np.int64)[cut_faces]
    if len(plane) == 0 or plane.min() < 0 or plane.max() >= len(cell.offsets):
        return piece  # not ids of its planes (never seen): measured instead
    piece.face_neighbour[cut_faces] = cell.neighbours[plane]
    piece.face_normal[cut_faces] = cell.normals[plane]
    return piece


def _surface_props(s: Surface, verts: I64) -> F64:
    return np.hstack([s.positions[s.weld[verts]], s.normals[verts], s.uvs[verts], s.colors[verts]])


def _bare_piece(index: int, props: F64, faces: I64, face_material: I64) -> Piece:
    """A piece whose cut faces are not yet matched to their planes and whose volume is not yet known."""
    return Piece(
        cell=index,
        positions=np.ascontiguousarray(props[:, :3]),
        faces=faces,
        normals=props[:, 3:6],
        uvs=props[:, 6:8],
        colors=props[:, 8:12],
        face_material=face_material,
        face_neighbour=np.full(len(faces), -3, dtype=np.int64),
        face_normal=np.zeros((len(faces), 3)),
        volume=0.0,
    )


def _tag_and_measure(pieces: list[Piece], cells_of: list[list[Cell]]) -> None:
    """Match every cut face to a plane of its piece's cells and measure every volume, in one pass.

    ``cells_of[k]``: the cells whose planes piece k's cut faces lie on (its own cell, or all the
    cells of a merged piece). Per piece this was ~15 small numpy calls: most of a small piece's
    Python cost.
    """
    if not pieces:
        return
    planes = [
        (
            np.vstack([c.normals for c in cs]),
            np.concatenate([c.offsets for c in cs]),
            np.concatenate([c.neighbours for c in cs]),
        )
        if cs
        else None
        for cs in cells_of
    ]
    width = max([len(pl[1]) for pl in planes if pl is not None], default=1)
    normals = np.zeros((len(pieces), width, 3))
    offsets = np.full((len(pieces), width), np.inf)  # padding planes are never nearest
    neighbours = np.full((len(pieces), width), BOX_FACE, dtype=np.int64)
    for k, pl in enumerate(planes):
        if pl is not None:
            m = len(pl[1])
            normals[k, :m], offsets[k, :m], neighbours[k, :m] = pl
    counts = np.array([len(p.faces) for p in pieces])
    base = np.concatenate([[0], np.cumsum([len(p.positions) for p in pieces])[:-1]])
    x, y, z = np.concatenate([p.positions for p in pieces]).T.copy()
    faces = np.concatenate([p.faces + b for p, b in zip(pieces, base, strict=True)])
    a, b, c = faces[:, 0], faces[:, 1], faces[:, 2]
    det = x[a] * (y[b] * z[c] - z[b] * y[c]) + y[a] * (z[b] * x[c] - x[b] * z[c]) + z[a] * (x[b] * y[c] - y[b] * x[c])
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    volumes = np.add.reduceat(det, starts) / 6.0
    material = np.concatenate([p.face_material for p in pieces])
    # [noisy cells] cut faces whose plane the kernel's face ids gave (``_planes_from_ids``) stay
    given_neighbour = np.concatenate([p.face_neighbour for p in pieces])
    cut_faces = np.flatnonzero((material == INTERIOR) & (given_neighbour == -3))
    if len(cut_faces):
        owner = np.repeat(np.arange(len(pieces)), counts)[cut_faces]
        fa, fb, fc = a[cut_faces], b[cut_faces], c[cut_faces]
        pa = np.stack([x[fa], y[fa], z[fa]], axis=1)
        pb = np.stack([x[fb], y[fb], z[fb]], axis=1)
        pc = np.stack([x[fc], y[fc], z[fc]], axis=1)
        centroid = (pa + pb + pc) / 3.0
        geo = cross(pb - pa, pc - pa)
        n = normals[owner]  # (f, width, 3)
        # a cut face lies on a plane of its cell and faces outwards along its normal
        dist = np.abs(np.einsum("fj,fpj->fp", centroid, n) - offsets[owner])
        dist[np.einsum("fj,fpj->fp", geo, n) <= 0] = np.inf
        best = np.argmin(dist, axis=1)
        # noisy cells and planes facing several neighbours (bricks): cells.choose_planes (cracks helper)
        best = choose_planes(best, centroid, n, offsets[owner], neighbours[owner], owner, cells_of)
        all_neighbour = given_neighbour.copy()
        all_normal = np.concatenate([p.face_normal for p in pieces])
        all_neighbour[cut_faces] = neighbours[owner, best]
        all_normal[cut_faces] = n[np.arange(len(cut_faces)), best]
    for k, p in enumerate(pieces):
        p.volume = float(volumes[k])
        if len(cut_faces):
            span = slice(starts[k], starts[k] + counts[k])
            p.face_neighbour = all_neighbour[span]
            p.face_normal = all_normal[span]


def read_piece(island: Manifold, index: int, cells: list[Cell], run_material: dict[int, int]) -> Piece | None:
    """A manifold read back into arrays; cut faces are matched to the nearest plane of ``cells``."""
    raw = _island(kernel.read(island), run_material, fan_id=-1)
    if len(raw.faces) == 0:
        return None
    piece = _bare_piece(index, raw.props, raw.faces, raw.material)
    _tag_and_measure([piece], [cells])
    return piece

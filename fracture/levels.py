"""Fracture levels: every piece of a level fractured again into its own pieces (a chunk hierarchy).

With ``levels: [{"pieces": 6}, {"pieces": 4}]`` each piece of the first fracture is cut into about
six, and each of those into about four, as Blast, Chaos and Houdini build their chunk hierarchies.

How a piece is fractured again
    A piece is closed, so it is fractured as a surface of its own: sites inside it (from a seed
    derived from the job's seed, the level and the parent's id: ``child_seed``), cells, the same
    cut and clean-up as the first level. Its exterior faces keep their material and attributes,
    interpolated again where a new crack crosses them. Its crack faces must come out as crack faces
    again, on the crack they were on: the cut knows only materials (every input material is a run
    of the kernel's original ids, and each face it makes is ``INTERIOR``), so each crack of the
    parent becomes a material of its own for the cut (``_Cracks.as_materials``) and is turned back
    into ``INTERIOR`` afterwards, with its crack's neighbour and plane normal (``face_neighbour``,
    ``face_normal``). Its interior UVs then are the same planar projection as the parent's, with
    the same orientation (``interior_corners`` here orients each crack by the two cells of the
    level that made it), so the texture continues across the new cracks' borders.

Which crack a face lies on
    Every crack face carries (``_Cracks``) the level that made its crack, the cell of its own
    piece's ancestor at that level and the cell across. Cells are numbered per level, over all the
    level's pieces (a parent's cells follow the previous parent's), so a crack is one key.

Bonds
    Siblings touch across the cracks of their own level: the contact graph of the first level
    (``metadata.bonds``), given only those faces. Children of two different parents touch across
    the parents' crack, which each side cut into its own children, each triangulating it its own
    way: there the contact is the overlap of the two sides' parts of the crack (``_cross_bonds``).
    On a flat crack each child's part is a region of the crack's plane, its outline chained from its
    triangles' edges, and two children's contact is the intersection of their regions (Clipper2,
    through ``kernel.overlap``: the two sides' thin fan triangles overlap pairwise by the ten
    thousands, their outlines once). On a noisy crack the triangles are clipped pairwise in the
    crack's mean plane, each overlap measured on its own triangle's slope. With ``gap = 0`` every
    crack face of a piece faces one of its level, so the contact areas of a piece add up to its
    interior area, as on the first level (to about 1e-8: Clipper2 keeps coordinates to 1e-8 of the
    contact's size).

Ids
    Level 1 first (as without levels), then level 2: the children of piece 0 in the cut's order,
    then those of piece 1, and so on; then level 3 the same way. A parent's id is always lower than
    its children's.

Site modes per level
    ``uniform`` sites lie inside each piece. ``impact`` and ``explicit`` are in world units, the
    same for every piece: a piece the impact sphere does not reach gets uniform sites; a piece the
    explicit points' cells do not cut (one point's cell holds all of it) has one child, itself, so
    that every level still covers the whole input. A ``pattern`` whose ``point`` is the default
    ``[0, 0, 0]`` is centred on each piece (its bounding box's centre), and one whose ``scale`` is
    the default ``1`` is scaled to each piece (half its largest extent: patterns span about ±1).
    "Default" is the value, not whether the field was sent: the job id hashes the canonical options
    (every default filled in), so the result must depend on the values alone.

What else applies per level
    ``gap``, ``noise``, ``interior`` and ``collision`` apply at every level; ``min_piece_volume``
    stays a fraction of the input's volume. ``simplify`` works on the first level only: the pieces
    below are cut from the simplified ones and keep their (already simplified) surface.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from . import kernel
from .cells import BOX_FACE
from .cleanup import collapse_slivers, merge_small
from .collision import Collider, collision_shapes
from .cut import build_solid, cut
from .errors import OptionsError
from .geometry import cross, exact_classes
from .inside import InsideTest
from .interior import tangent_frame
from .metadata import Bond, PieceInfo, bonds, piece_infos
from .model import F64, I64, INTERIOR, Piece, Surface
from .noise import crack_normals
from .options import (
    CollisionOptions,
    ExplicitSites,
    FractureOptions,
    ImpactSites,
    LevelOptions,
    PatternSites,
    SiteOptions,
    UniformSites,
)
from .patterns import PATTERNS
from .sites import SavedPatterns, make_cells, make_sites, saved_pattern
from .tolerances import TOL
from .validate import Limits, same_position

#: an overlap of two crack triangles under this share of the first one's area is their shared edge
#: seen through rounding, not a contact
_OVERLAP_FLOOR = 1e-10


@dataclass
class _Cracks:
    """Per face of a piece: the level that made its crack (0: an exterior face), the cell of this
    piece's ancestor at that level, and the cell across (``BOX_FACE`` or below: none)."""

    level: I64
    own: I64
    across: I64

    @staticmethod
    def first(piece: Piece) -> _Cracks:
        """A first-level piece's cracks: its own cell's."""
        inner = piece.face_material == INTERIOR
        return _Cracks(
            inner.astype(np.int64),
            np.where(inner, piece.cell, 0).astype(np.int64),
            np.where(inner, piece.face_neighbour, 0).astype(np.int64),
        )

    def select(self, sel: Any) -> _Cracks:
        return _Cracks(self.level[sel], self.own[sel], self.across[sel])


@dataclass
class _CrackMaterials:
    """A parent's cracks as materials ``first + k`` for the cut, and what each one stands for."""

    first: int
    level: I64
    own: I64
    across: I64
    neighbour: I64
    normal: F64


@dataclass
class Level:
    """The pieces of one level below the first, in id order."""

    number: int  # 2 for the first level below the first
    first_id: int
    pieces: list[Piece]
    parents: list[int]  # each piece's parent id
    cracks: list[_Cracks]
    sites: F64  # (K, 3) every cell's site over the whole level, by the pieces' ``cell``
    smooth: bool  # noisy cracks on this level: smooth interior normals


@dataclass
class Hierarchy:
    """The first level's pieces and the levels below them."""

    top: list[Piece]
    levels: list[Level] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    top_noisy: bool = False  # the first level's cracks are noisy

    @property
    def noisy_levels(self) -> frozenset[int]:
        """The levels whose cracks are noisy (smooth normals, curved contacts)."""
        return frozenset(([1] if self.top_noisy else []) + [lv.number for lv in self.levels if lv.smooth])

    @property
    def pieces(self) -> list[Piece]:
        """Every piece of every level, in id order."""
        return self.top + [p for lv in self.levels for p in lv.pieces]


def child_seed(seed: int, level: int, parent: int) -> int:
    """The seed of the sites (and noise) that cut piece ``parent`` into level ``level``."""
    state = np.random.SeedSequence([seed, level, parent]).generate_state(2, np.uint32)
    return int((int(state[0]) << 32 | int(state[1])) & (2**63 - 1))


def sites_per_piece(pieces: int, spec: SiteOptions, saved: SavedPatterns | None = None) -> int:
    """How many sites ``spec`` places in one piece (``pieces`` where the mode takes it): what the
    pieces limit counts before any work (a brick pattern's count depends on the piece's size: its
    count over the unit frame stands for it; ``split_levels`` checks the real counts as it goes)."""
    if isinstance(spec, ExplicitSites):
        return len(spec.points)
    if isinstance(spec, PatternSites):
        pattern = PATTERNS.get(spec.name)
        if pattern is None:
            own = saved_pattern(spec.name, saved)
            return len(own.sites) if own is not None else pieces
        if pattern.generate is not None and spec.params is not None:
            return len(pattern.generate(spec.params, np.random.default_rng(0)))
        if spec.name == "slice" and spec.params is not None:
            return int(np.prod(spec.params.counts))  # type: ignore[union-attr]
        return len(pattern.points)
    return pieces


def check_levels(options: FractureOptions, limits: Limits, saved: SavedPatterns | None = None) -> None:
    """Refuse, before any work, levels whose pieces in all would exceed ``limits.max_pieces_total``."""
    if not options.levels:
        return
    count = sites_per_piece(options.pieces, options.sites, saved)
    total = count
    for level in options.levels:
        count *= sites_per_piece(level.pieces, level.sites, saved)
        total += count
    if total > limits.max_pieces_total:
        raise _too_many(options, saved, total, limits.max_pieces_total)


def _too_many(options: FractureOptions, saved: SavedPatterns | None, total: int, limit: int) -> OptionsError:
    counts = [sites_per_piece(options.pieces, options.sites, saved)] + [
        sites_per_piece(lv.pieces, lv.sites, saved) for lv in options.levels
    ]
    product = " × ".join(str(c) for c in counts)
    return OptionsError(
        f"levels: {product} makes {total} pieces over all levels; the limit is {limit}: "
        "use fewer pieces or fewer levels",
        field="levels",
        pieces=total,
        limit=limit,
    )


def split_levels(
    top: list[Piece],
    surface: Surface,
    volume: float,
    options: FractureOptions,
    saved: SavedPatterns | None = None,
    limits: Limits | None = None,
    progress: Callable[[float], None] | None = None,
    *,
    top_noisy: bool = False,
) -> Hierarchy:
    """Every level of ``options.levels`` below the first-level pieces ``top`` (cleaned up), each
    piece cut again; ``volume``: the input's (``min_piece_volume`` is a fraction of it);
    ``top_noisy``: the first level's cracks are noisy."""
    tree = Hierarchy(top, top_noisy=top_noisy)
    if not options.levels:
        return tree
    limit = (limits or Limits()).max_pieces_total
    parents = list(top)
    parent_cracks = [_Cracks.first(p) for p in top]
    parent_ids = list(range(len(top)))
    next_id = len(top)
    n_levels = len(options.levels)
    for depth, level in enumerate(options.levels):
        number = depth + 2
        estimate = next_id + len(parents) * sites_per_piece(level.pieces, level.sites, saved)
        if estimate > limit:
            raise _too_many(options, saved, estimate, limit)
        lv = Level(number, next_id, [], [], [], np.zeros((0, 3)), False)
        site_rows: list[F64] = []
        n_cells = 0
        merged = slivers = 0
        for k, (parent, cracks, pid) in enumerate(zip(parents, parent_cracks, parent_ids, strict=True)):
            out = _split_piece(
                parent,
                cracks,
                surface,
                options,
                level,
                depth,
                child_seed(options.seed, number, pid),
                options.min_piece_volume * abs(volume),
                saved,
                n_cells,
            )
            merged += out.merged
            slivers += out.slivers
            lv.smooth = lv.smooth or out.noisy
            site_rows.append(out.sites)
            n_cells += len(out.sites)
            lv.pieces.extend(out.pieces)
            lv.cracks.extend(out.cracks)
            lv.parents.extend([pid] * len(out.pieces))
            if progress is not None:
                progress((depth + (k + 1) / max(len(parents), 1)) / n_levels)
        lv.sites = np.vstack(site_rows) if site_rows else np.zeros((0, 3))
        next_id += len(lv.pieces)
        if next_id > limit:
            raise _too_many(options, saved, next_id, limit)
        if merged:
            tree.notes.append(f"level {number}: merged {merged} pieces under min_piece_volume into neighbours")
        if slivers:
            tree.notes.append(f"level {number}: dropped {slivers} sliver faces narrower than float32 resolves")
        tree.levels.append(lv)
        parents, parent_cracks = lv.pieces, lv.cracks
        parent_ids = list(range(lv.first_id, lv.first_id + len(lv.pieces)))
    return tree


@dataclass
class _Split:
    pieces: list[Piece]
    cracks: list[_Cracks]
    sites: F64  # the cells' sites, by the pieces' local cell (before the level's offset)
    noisy: bool
    merged: int
    slivers: int


def _split_piece(
    parent: Piece,
    cracks: _Cracks,
    root: Surface,
    options: FractureOptions,
    level: LevelOptions,
    depth: int,
    seed: int,
    min_volume: float,
    saved: SavedPatterns | None,
    cell_offset: int,
) -> _Split:
    """``parent`` cut into the cells of ``level``'s sites: its children, with their cells numbered
    from ``cell_offset`` (the level's cells before this parent's)."""
    number = depth + 2
    surface, crack_materials = _as_surface(parent, cracks, root)
    solid = build_solid(surface)
    extent = float(np.ptp(surface.positions, axis=0).max())
    inside = InsideTest(surface.positions, surface.welded_faces())
    spec = _placed(level.sites, solid.lo, solid.hi, root)
    where = f"levels[{depth}]"
    if isinstance(spec, ExplicitSites):
        spec, alone = _explicit_near(spec, solid.lo, solid.hi, root)
        if alone is not None:  # one point's cell holds the whole piece: its only child is itself
            return _whole(parent, cracks, alone, cell_offset, number)
    opts = options.model_copy(
        update={"pieces": level.pieces, "sites": spec, "seed": seed, "simplify": None, "levels": []}
    )
    try:
        try:
            sites = make_sites(opts, inside, solid.lo, solid.hi, root.origin, saved)
        except OptionsError as exc:
            if not (isinstance(spec, ImpactSites) and exc.details.get("field") == "sites.point"):
                raise
            # the impact sphere misses this piece: it breaks evenly
            opts = opts.model_copy(update={"sites": UniformSites()})
            sites = make_sites(opts, inside, solid.lo, solid.hi, root.origin, saved)
        pad = TOL.box_pad * extent
        lo = np.minimum(solid.lo, sites.min(axis=0)) - pad
        hi = np.maximum(solid.hi, sites.max(axis=0)) + pad
        cells, _ = make_cells(opts, sites, lo, hi, solid, inside, saved)
    except OptionsError as exc:
        raise _located(exc, where) from None
    pieces = cut(solid, cells, extent, gap=opts.gap, inside=inside)
    if not pieces:
        raise OptionsError(
            f"{where}: gap {options.gap:g} leaves nothing of piece {parent.cell}'s children; use a smaller gap",
            field="levels",
        )
    before = len(pieces)
    if min_volume > 0:
        pieces = merge_small(pieces, {c.index: c for c in cells}, solid, min_volume)
    slivers = collapse_slivers(pieces)
    out_cracks = [_restore(p, crack_materials, cell_offset, number) for p in pieces]
    return _Split(pieces, out_cracks, sites, any(c.noisy for c in cells), before - len(pieces), slivers)


def _located(exc: OptionsError, where: str) -> OptionsError:
    """The same refusal, its field and message located under the level that caused it."""
    name = exc.details.get("field")
    located = f"{where}.{name}" if name else where
    message = exc.message.replace(f"{name}:", f"{located}:", 1) if name else f"{where}: {exc.message}"
    details = {k: v for k, v in exc.details.items() if k != "field"}
    return OptionsError(message, field=located, **details)


def _placed(spec: SiteOptions, lo: F64, hi: F64, root: Surface) -> SiteOptions:
    """A pattern left at its default point and scale, centred on the piece's box and scaled to it."""
    if not isinstance(spec, PatternSites):
        return spec
    update: dict[str, Any] = {}
    if spec.point == PatternSites.model_fields["point"].default:
        update["point"] = root.world(0.5 * (lo + hi))
    if spec.scale == PatternSites.model_fields["scale"].default:
        update["scale"] = 0.5 * float(np.max(hi - lo)) or 1.0
    return spec.model_copy(update=update) if update else spec


def _explicit_near(spec: ExplicitSites, lo: F64, hi: F64, root: Surface) -> tuple[ExplicitSites, F64 | None]:
    """The points whose cells can reach the piece's box, or (when one point's cell holds all of
    it) that point alone, in engine units.

    The distance to the nearest point changes by at most the distance moved, so over the box it is
    at most d(c) + h (c its centre, h its half-diagonal): a point farther than d(c) + 2h from c is
    nearest to no point of the box, and leaving it out changes no cell inside the box."""
    pts = np.asarray(spec.points, dtype=np.float64) - root.origin
    centre, half = 0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo))
    dist = np.linalg.norm(pts - centre, axis=1)
    reach = float(dist.min()) + 2.0 * half
    near = np.flatnonzero(dist <= reach * (1 + 1e-9) + 1e-12)
    if len(near) >= 2:
        unique = np.unique(pts[near], axis=0)
        if len(unique) >= 2:
            kept = [spec.points[i] for i in near.tolist()]
            return spec.model_copy(update={"points": kept}), None
    return spec, pts[int(np.argmin(dist))]


def _whole(parent: Piece, cracks: _Cracks, site: F64, cell_offset: int, number: int) -> _Split:
    """The parent as its own only child (its cell the level's next)."""
    child = replace(
        parent,
        cell=cell_offset,
        positions=parent.positions.copy(),
        faces=parent.faces.copy(),
        face_material=parent.face_material.copy(),
        face_neighbour=parent.face_neighbour.copy(),
        face_normal=parent.face_normal.copy(),
        interior_normals=None,
        interior_uvs=None,
    )
    return _Split([child], [cracks.select(slice(None))], site[None, :].copy(), False, 0, 0)


def _as_surface(piece: Piece, cracks: _Cracks, root: Surface) -> tuple[Surface, _CrackMaterials]:
    """A closed piece as a surface to cut: its exterior faces with their materials, each of its
    cracks a material of its own (numbered after the input's)."""
    inner = np.flatnonzero(piece.face_material == INTERIOR)
    normal = np.ascontiguousarray(piece.face_normal[inner] + 0.0)  # + 0.0: -0.0 and 0.0 one key
    key = np.column_stack(
        [
            cracks.level[inner],
            cracks.own[inner],
            cracks.across[inner],
            piece.face_neighbour[inner],
            normal.view(np.int64),
        ]
    )
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    start = len(root.materials)
    material = piece.face_material.copy()
    material[inner] = start + inverse.reshape(-1)
    table = _CrackMaterials(
        start,
        cracks.level[inner][first],
        cracks.own[inner][first],
        cracks.across[inner][first],
        piece.face_neighbour[inner][first],
        piece.face_normal[inner][first],
    )
    first_of, cls = same_position(piece.positions)
    normals = piece.normals.copy()
    # a crack's own corners carry no normal: give them their face's, so the kernel has finite ones
    weak = np.linalg.norm(normals, axis=1) < 0.5
    if weak.any():
        corner_faces = np.repeat(np.arange(len(piece.faces)), 3)
        corners = piece.faces.reshape(-1)
        pick = weak[corners]
        normals[corners[pick]] = piece.face_normal[corner_faces[pick]]
        still = np.linalg.norm(normals, axis=1) < 0.5
        normals[still] = (0.0, 0.0, 1.0)
    # the piece's geometry in the root's layout (attributes present, materials, images, origin)
    surface = replace(
        root,
        positions=piece.positions,
        faces=piece.faces,
        normals=normals,
        uvs=piece.uvs,
        colors=piece.colors,
        face_material=material,
        weld=first_of[cls],
        notes=[],
    )
    return surface, table


def _restore(piece: Piece, table: _CrackMaterials, cell_offset: int, number: int) -> _Cracks:
    """A child's inherited crack faces back to ``INTERIOR`` on their crack, and its cells (and its
    new cracks' neighbours) numbered over the whole level; returns the child's cracks."""
    material = piece.face_material
    inherited = material >= table.first
    new = material == INTERIOR
    k = material[inherited] - table.first
    level = np.zeros(len(material), dtype=np.int64)
    own = np.zeros(len(material), dtype=np.int64)
    across = np.zeros(len(material), dtype=np.int64)
    neighbour = piece.face_neighbour.copy()
    normal = piece.face_normal.copy()
    level[inherited], own[inherited], across[inherited] = table.level[k], table.own[k], table.across[k]
    neighbour[inherited], normal[inherited] = table.neighbour[k], table.normal[k]
    piece.cell += cell_offset
    neighbour[new] = np.where(neighbour[new] >= 0, neighbour[new] + cell_offset, neighbour[new])
    level[new], own[new], across[new] = number, piece.cell, neighbour[new]
    material = material.copy()
    material[inherited] = INTERIOR
    piece.face_material, piece.face_neighbour, piece.face_normal = material, neighbour, normal
    return _Cracks(level, own, across)


# ---------------------------------------------------------------------------------- interior


def interior_corners(
    piece: Piece, cracks: _Cracks, uv_scale: float, noisy_levels: frozenset[int] = frozenset()
) -> tuple[F64, F64]:
    """``interior.interior_corners`` for a piece below the first level: each crack oriented by the
    two cells of the level that made it, so that an inherited crack face gets its parent's UVs;
    the cracks of ``noisy_levels`` get smooth normals (noisy cracks), the others flat ones."""
    idx = np.flatnonzero(piece.face_material == INTERIOR)
    n = piece.face_normal[idx]
    own, across = cracks.own[idx], cracks.across[idx]
    forward = (across > own) | (across < 0)
    t1, t2 = tangent_frame(np.where(forward[:, None], n, -n))
    p = piece.positions[piece.faces[idx]]
    u = np.einsum("kcj,kj->kc", p, t1) * uv_scale
    v = np.einsum("kcj,kj->kc", p, t2) * uv_scale
    normals = np.repeat(n[:, None, :], 3, axis=1)
    smooth = np.flatnonzero(np.isin(cracks.level[idx], list(noisy_levels)))
    if len(smooth):
        key = np.column_stack([cracks.level[idx][smooth], across[smooth]])
        _, crack = np.unique(key, axis=0, return_inverse=True)
        normals[smooth] = crack_normals(piece.positions, piece.faces[idx[smooth]], crack.reshape(-1))
    return normals, np.stack([u, v], axis=2)


def fill_interior(tree: Hierarchy, uv_scale: float) -> None:
    """The interior normals and UVs of every piece below the first level."""
    noisy = tree.noisy_levels
    for lv in tree.levels:
        for piece, cracks in zip(lv.pieces, lv.cracks, strict=True):
            piece.interior_normals, piece.interior_uvs = interior_corners(piece, cracks, uv_scale, noisy)


# ---------------------------------------------------------------------------------- collision


def level_colliders(
    tree: Hierarchy,
    options: CollisionOptions,
    *,
    seed: int = 0,
    budget_seconds: float | None = None,
    clock: Callable[[], float] = time.monotonic,
) -> tuple[list[Collider], list[str]]:
    """``collision.collision_shapes`` level by level, in id order, under one time budget: each
    level's cells are numbered on their own, and pieces of one cell are islands (kept apart by
    planes between them) only within their level."""
    colliders: list[Collider] = []
    notes: list[str] = []
    deadline = None if budget_seconds is None else clock() + budget_seconds
    for pieces in [tree.top] + [lv.pieces for lv in tree.levels]:
        left = None if deadline is None else max(0.0, deadline - clock())
        found, more = collision_shapes(pieces, options, seed=seed, budget_seconds=left, clock=clock)
        colliders += found
        notes += more
    return colliders, notes


# ---------------------------------------------------------------------------------- metadata


def level_infos(
    tree: Hierarchy,
    top: list[PieceInfo],
    density: float,
    extent: float,
    world: Callable[[Any], list[float]],
) -> list[PieceInfo]:
    """The infos of every level (``top``: the first level's, bonds attached), ids in order, each
    with its level, parent, children and bonds (to the pieces of its own level)."""
    infos = list(top)
    for lv in tree.levels:
        new = piece_infos(lv.pieces, lv.sites, density)
        for k, info in enumerate(new):
            info.id = lv.first_id + k
            info.level = lv.number
            info.parent = lv.parents[k]
            infos[info.parent].children.append(info.id)
        infos.extend(new)
        found = dict(_sibling_bonds(lv, extent))
        found.update(_cross_bonds(lv, infos, extent, tree.noisy_levels))
        for (a, b), bond in sorted(found.items()):
            new[a].bonds.append((lv.first_id + b, bond))
            new[b].bonds.append((lv.first_id + a, bond.reversed()))
        for info in new:
            info.bonds.sort(key=lambda entry: entry[0])
            info.neighbours = [
                {"id": other, "area": bond.area, "normal": list(bond.normal), "centroid": world(bond.centroid)}
                for other, bond in info.bonds
            ]
    return infos


def _sibling_bonds(lv: Level, extent: float) -> dict[tuple[int, int], Bond]:
    """Bonds across the cracks of this level (between siblings), by the level's piece index."""
    own = [
        replace(p, face_neighbour=np.where(c.level == lv.number, p.face_neighbour, BOX_FACE))
        for p, c in zip(lv.pieces, lv.cracks, strict=True)
    ]
    return bonds(own, extent)


def _ancestry(infos: list[PieceInfo], pid: int) -> list[int]:
    """Ids from the first level down to ``pid``."""
    chain = [pid]
    while infos[chain[-1]].parent is not None:
        chain.append(infos[chain[-1]].parent)  # type: ignore[arg-type]
    return chain[::-1]


def _cross_bonds(
    lv: Level, infos: list[PieceInfo], extent: float, noisy: frozenset[int]
) -> dict[tuple[int, int], Bond]:
    """Bonds between children of bonded parents, across the parents' crack: the overlap of both
    sides' crack faces in the crack's plane, by the level's piece index. A flat crack's sides are
    regions of the plane (``_region_bonds``); a noisy one's are compared triangle by triangle
    (``_overlap_bonds``), each overlap measured on its own triangle's slope."""
    # per bond: side A's triangles and owners, side B's, the parents' bond normal and centroid
    flat_rows: list[tuple[F64, I64, F64, I64, F64, F64]] = []
    noisy_rows: list[tuple[F64, I64, F64, I64, F64, F64]] = []
    for p in sorted({pid for pid in lv.parents}):
        for q, bond in infos[p].bonds:
            if q < p or not infos[q].children:
                continue
            chain_p, chain_q = _ancestry(infos, p), _ancestry(infos, q)
            d = next(i for i, (x, y) in enumerate(zip(chain_p, chain_q, strict=True)) if x != y)
            cell_p, cell_q = infos[chain_p[d]].cell, infos[chain_q[d]].cell
            side_a = _crack_triangles(lv, infos[p].children, d + 1, cell_p, cell_q)
            side_b = _crack_triangles(lv, infos[q].children, d + 1, cell_q, cell_p)
            if side_a[0].size and side_b[0].size:
                rows = noisy_rows if d + 1 in noisy else flat_rows
                rows.append((*side_a, *side_b, np.asarray(bond.normal), np.asarray(bond.centroid)))
    found = _region_bonds(flat_rows) if flat_rows else {}
    if noisy_rows:
        found.update(_overlap_bonds(noisy_rows, extent))
    return found


def _crack_triangles(lv: Level, children: list[int], crack_level: int, own: int, across: int) -> tuple[F64, I64]:
    """The triangles (k, 3, 3) of ``children`` (ids) on the crack (level, own, across), and the
    level's index of the child each belongs to."""
    tris, owners = [], []
    for cid in children:
        k = cid - lv.first_id
        piece, cracks = lv.pieces[k], lv.cracks[k]
        sel = (
            (piece.face_material == INTERIOR)
            & (cracks.level == crack_level)
            & (cracks.own == own)
            & (cracks.across == across)
        )
        if sel.any():
            tris.append(piece.positions[piece.faces[sel]])
            owners.append(np.full(int(sel.sum()), k, dtype=np.int64))
    if not tris:
        return np.zeros((0, 3, 3)), np.zeros(0, dtype=np.int64)
    return np.concatenate(tris), np.concatenate(owners)


def _region_bonds(rows: list[Any]) -> dict[tuple[int, int], Bond]:
    """Contacts across flat cracks: each child's part of the crack as a region of its plane (the
    union of its triangles there), the contact of two children the intersection of their regions
    (``kernel.overlap``), its area and centroid measured from its contours and the centroid put
    back on the crack's plane; the normal is the first side's, from the lower index to the higher."""
    frames, tri2, tri3, children = [], [], [], []
    for r, (ta, oa, tb, ob, normal, origin) in enumerate(rows):
        n = normal / max(float(np.linalg.norm(normal)), 1e-300)
        t1, t2 = (t[0] for t in tangent_frame(n[None, :]))
        pa, pb = _project(ta, origin, t1, t2), _project(tb, origin, t1, t2)
        both = np.concatenate([pa.reshape(-1, 2), pb.reshape(-1, 2)])
        # at unit scale: the regions keep their coordinates to about 1e-8 of it
        mid = 0.5 * (both.min(axis=0) + both.max(axis=0))
        scale = max(float(np.ptp(both, axis=0).max()), 1e-300)
        frames.append((n, t1, t2, origin, mid, scale))
        for side, (p2, p3, owner) in enumerate(((pa, ta, oa), (pb, tb, ob))):
            tri2.append((p2 - mid) / scale)
            tri3.append(p3)
            children.append(np.stack([np.full(len(owner), r), np.full(len(owner), side), owner], axis=1))
    # one region per (row, side, child), all outlined at once
    keys, group = np.unique(np.concatenate(children), axis=0, return_inverse=True)
    regions = _regions(np.concatenate(tri2), np.concatenate(tri3), group.reshape(-1))
    sides: dict[tuple[int, int], list[int]] = {}
    for g, (r, side, _) in enumerate(keys.tolist()):
        sides.setdefault((r, side), []).append(g)
    out: dict[tuple[int, int], Bond] = {}
    for r, (n, t1, t2, origin, mid, scale) in enumerate(frames):
        for ga in sides.get((r, 0), []):
            region_a, lo_a, hi_a, unit, corner, area_a = regions[ga]
            for gb in sides.get((r, 1), []):
                region_b, lo_b, hi_b, _, _, area_b = regions[gb]
                if np.any(lo_a > hi_b) or np.any(lo_b > hi_a):
                    continue
                contours = kernel.overlap(region_a, region_b)
                if not contours:
                    continue
                area2, centre2 = _contour_measures(contours)
                if area2 <= _OVERLAP_FLOOR * min(area_a, area_b):
                    continue
                if not _in_contours(centre2, contours):  # a contact in several parts, or bent
                    centre2 = _point_in(contours, centre2)
                u, v = mid + scale * centre2
                at = origin + u * t1 + v * t2
                slope = float(unit @ n)
                at = at + float(unit @ (corner - at)) / slope * n
                i, j = int(keys[ga, 2]), int(keys[gb, 2])
                lo, hi = min(i, j), max(i, j)
                nx, ny, nz = (float(x) for x in (unit if i == lo else -unit))
                cx, cy, cz = (float(x) for x in at)
                out[(lo, hi)] = Bond(area2 * scale * scale / abs(slope), (nx, ny, nz), (cx, cy, cz))
    return out


def _regions(tri2: F64, tri3: F64, group: I64) -> list[tuple[Any, F64, F64, F64, F64, float]]:
    """Per group 0..g-1 of triangles (2D (k, 3, 2), 3D (k, 3, 3)): its region of the plane, its
    box, the unit normal of its faces, one corner of them (3D) and its area (plane units)."""
    count = int(group.max()) + 1
    outlines = _outlines(tri2, tri3, group)
    geo = cross(tri3[:, 1] - tri3[:, 0], tri3[:, 2] - tri3[:, 0])
    summed = np.stack([np.bincount(group, weights=geo[:, j], minlength=count) for j in range(3)], axis=1)
    unit = summed / np.maximum(np.linalg.norm(summed, axis=1), 1e-300)[:, None]
    d1, d2 = tri2[:, 1] - tri2[:, 0], tri2[:, 2] - tri2[:, 0]
    area = 0.5 * np.bincount(group, weights=np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]), minlength=count)
    order = np.argsort(group, kind="stable")
    starts = np.searchsorted(group[order], np.arange(count))
    lo = np.minimum.reduceat(tri2[order].min(axis=1), starts)
    hi = np.maximum.reduceat(tri2[order].max(axis=1), starts)
    corner = tri3[order[starts], 0]
    out = []
    for g in range(count):
        contours = outlines.get(g) or list(tri2[group == g])
        out.append((kernel.region(contours), lo[g], hi[g], unit[g], corner[g], float(area[g])))
    return out


def _outlines(tri2: F64, tri3: F64, owner: I64) -> dict[int, list[F64]]:
    """Per child: the closed contours (plane coordinates) that bound its patch of consistently
    wound triangles (2D (k, 3, 2), 3D (k, 3, 3)), so that its region costs Clipper the outline and
    not a union of every triangle. The outline is the edges without a twin (corners one by their
    3D position within the child), each corner with one edge out; its loops are the cycles of that
    successor, found for every child at once by pointer jumping. A child whose outline pinches (a
    corner with two edges out) or does not close is left out: its triangles stand for it."""
    rows = np.hstack([tri3.reshape(-1, 3), np.repeat(owner, 3)[:, None].astype(np.float64)])
    _, vid = exact_classes(rows)
    corners = vid.reshape(-1, 3)
    head, tail = corners.reshape(-1), corners[:, [1, 2, 0]].reshape(-1)
    n = int(vid.max()) + 1
    key = head * n + tail
    keys, counts = np.unique(key, return_counts=True)
    lone = ~np.isin(key, tail * n + head) & (counts[np.searchsorted(keys, key)] == 1) & (head != tail)
    vertex_owner = np.empty(n, dtype=np.int64)
    vertex_owner[vid] = np.repeat(owner, 3)
    where = np.empty((n, 2))
    where[vid] = tri2.reshape(-1, 2)  # the corners of one position project to one point
    a, b = head[lone], tail[lone]
    out_degree = np.bincount(a, minlength=n)
    succ = np.full(n, -1, dtype=np.int64)
    succ[a] = b
    bad = set(vertex_owner[a[(out_degree[a] != 1) | (succ[b] < 0)]].tolist())
    keep = ~np.isin(vertex_owner[a], list(bad))
    verts = a[keep]
    if not len(verts):
        return {}
    # cycles of the successor: each one's smallest corner, and each corner's distance to it
    hop = succ.copy()
    first = np.full(n, -1, dtype=np.int64)
    first[verts] = verts
    rounds = int(np.ceil(np.log2(len(verts) + 1))) + 1
    for _ in range(rounds):
        first[verts] = np.minimum(first[verts], first[hop[verts]])
        hop[verts] = hop[hop[verts]]
    rep = first[verts]
    # list ranking on each cycle cut before its smallest corner: steps from there to the cut
    end = succ[verts] == rep
    rank = np.zeros(n, dtype=np.int64)
    rank[verts] = np.where(end, 0, 1)
    nxt = np.arange(n)
    nxt[verts] = np.where(end, verts, succ[verts])
    for _ in range(rounds):
        rank[verts] = rank[verts] + rank[nxt[verts]]
        nxt[verts] = nxt[nxt[verts]]
    order = np.lexsort((-rank[verts], rep))
    ordered, loop_of = verts[order], rep[order]
    cuts = np.flatnonzero(np.diff(loop_of)) + 1
    outlines: dict[int, list[F64]] = {}
    for loop in np.split(ordered, cuts):
        if len(loop) >= 3:
            outlines.setdefault(int(vertex_owner[loop[0]]), []).append(where[loop])
    return outlines


def _contour_measures(contours: list[F64]) -> tuple[float, F64]:
    """Area and centroid of a region given by its contours (holes clockwise: they count negative)."""
    area, moment = 0.0, np.zeros(2)
    for c in contours:
        x, y = c[:, 0], c[:, 1]
        xn, yn = np.concatenate([x[1:], x[:1]]), np.concatenate([y[1:], y[:1]])
        w = x * yn - xn * y
        area += 0.5 * float(w.sum())
        moment += np.array([float(((x + xn) * w).sum()), float(((y + yn) * w).sum())]) / 6.0
    return area, moment / area if area > 0 else contours[0].mean(axis=0)


def _in_contours(point: F64, contours: list[F64]) -> bool:
    """Whether ``point`` lies in the region (non-zero winding over all contours)."""
    winding = 0
    px, py = float(point[0]), float(point[1])
    for c in contours:
        a, b = c, np.concatenate([c[1:], c[:1]])
        side = (b[:, 0] - a[:, 0]) * (py - a[:, 1]) - (px - a[:, 0]) * (b[:, 1] - a[:, 1])
        up = (a[:, 1] <= py) & (b[:, 1] > py) & (side > 0)
        down = (a[:, 1] > py) & (b[:, 1] <= py) & (side < 0)
        winding += int(up.sum()) - int(down.sum())
    return winding != 0


def _point_in(contours: list[F64], near: F64) -> F64:
    """A point of the region near ``near``: the centre of its triangle (the region triangulated)
    whose centre is nearest."""
    points = np.concatenate(contours)
    tri = points[kernel.triangulate(contours)]
    d1, d2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    real = np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) > 0
    centres = tri[real].mean(axis=1) if real.any() else tri.mean(axis=1)
    return np.asarray(centres[int(np.argmin(np.linalg.norm(centres - near, axis=1)))])


def _overlap_bonds(rows: list[Any], extent: float) -> dict[tuple[int, int], Bond]:
    """Contacts from the overlaps of each bond's two sides (their triangles projected on the plane
    of the parents' bond normal ``n``): area, normal (from the lower piece index to the higher) and
    centroid per pair of children, lifted back onto the first side's triangles."""
    a_tri: list[F64] = []
    b_tri: list[F64] = []
    a_own: list[I64] = []
    b_own: list[I64] = []
    t1s: list[F64] = []
    t2s: list[F64] = []
    ns: list[F64] = []
    origins: list[F64] = []
    for ta, oa, tb, ob, normal, origin in rows:
        n = normal / max(float(np.linalg.norm(normal)), 1e-300)
        t1, t2 = tangent_frame(n[None, :])
        pa, pb = _project(ta, origin, t1[0], t2[0]), _project(tb, origin, t1[0], t2[0])
        lo_a, hi_a, lo_b, hi_b = pa.min(axis=1), pa.max(axis=1), pb.min(axis=1), pb.max(axis=1)
        meets = np.all((lo_a[:, None] <= hi_b[None]) & (lo_b[None] <= hi_a[:, None]), axis=2)
        ia, ib = np.nonzero(meets)
        if not len(ia):
            continue
        a_tri.append(ta[ia])
        b_tri.append(pb[ib])
        a_own.append(oa[ia])
        b_own.append(ob[ib])
        for store, value in ((t1s, t1[0]), (t2s, t2[0]), (ns, n), (origins, origin)):
            store.append(np.broadcast_to(value, (len(ia), 3)))
    if not a_tri:
        return {}
    tri_a, tri_b2 = np.concatenate(a_tri), np.concatenate(b_tri)
    own_a, own_b = np.concatenate(a_own), np.concatenate(b_own)
    t1, t2, n, origin = (np.concatenate(s) for s in (t1s, t2s, ns, origins))
    rel = tri_a - origin[:, None, :]
    tri_a2 = np.stack([np.einsum("kcj,kj->kc", rel, t1), np.einsum("kcj,kj->kc", rel, t2)], axis=2)
    poly, count = _clip(tri_a2, tri_b2)
    area2, centre2 = _polygon_measures(poly, count)
    geo = cross(tri_a[:, 1] - tri_a[:, 0], tri_a[:, 2] - tri_a[:, 0])
    own_area = 0.5 * np.linalg.norm(geo, axis=1)
    unit = geo / np.maximum(2.0 * own_area, 1e-300)[:, None]
    cos = np.abs(np.einsum("kj,kj->k", unit, n))
    keep = (area2 > _OVERLAP_FLOOR * own_area * np.maximum(cos, 1e-12)) & (cos > 1e-6)
    if not keep.any():
        return {}
    idx = np.flatnonzero(keep)
    area = area2[idx] / cos[idx]

    def lift(uv: F64, rows: I64) -> F64:
        """Points of the plane frame of overlaps ``rows`` (of ``idx``) on their first-side triangles."""
        r = idx[rows]
        flat = origin[r] + uv[:, :1] * t1[r] + uv[:, 1:] * t2[r]
        h = np.einsum("kj,kj->k", unit[r], tri_a[r, 0] - flat) / np.einsum("kj,kj->k", unit[r], n[r])
        return np.asarray(flat + h[:, None] * n[r])

    lo, hi = np.minimum(own_a[idx], own_b[idx]), np.maximum(own_a[idx], own_b[idx])
    sign = np.where(own_a[idx] == lo, 1.0, -1.0)
    n_pieces = int(max(hi.max(), lo.max())) + 1
    key = lo * n_pieces + hi
    pairs, label = np.unique(key, return_inverse=True)
    label = label.reshape(-1)
    total = np.bincount(label, weights=area)
    normal = np.stack([np.bincount(label, weights=area * sign * unit[idx, j]) for j in range(3)], axis=1)
    normal /= np.maximum(np.linalg.norm(normal, axis=1), 1e-300)[:, None]
    # the centroid: the area-weighted mean in the crack's plane, lifted onto an overlap that holds
    # it (onto a noisy crack's surface); where none holds it (a contact in several parts, or bent),
    # the centre of the overlap nearest to it, so that it always lies on both pieces' crack faces
    mean2: F64 = np.stack([np.bincount(label, weights=area * centre2[idx, j]) for j in range(2)], axis=1)
    mean2 = mean2 / np.maximum(total, 1e-300)[:, None]
    on = np.flatnonzero(_in_polygons(poly[idx], count[idx], mean2[label]))
    holder = np.full(len(pairs), -1, dtype=np.int64)
    holder[label[on][::-1]] = on[::-1]  # the first overlap of each pair that holds its mean
    point2 = mean2.copy()
    for g in np.flatnonzero(holder < 0).tolist():
        members = np.flatnonzero(label == g)
        holder[g] = members[int(np.argmin(np.linalg.norm(centre2[idx[members]] - mean2[g], axis=1)))]
        point2[g] = centre2[idx[holder[g]]]
    centroid = lift(point2, holder)
    out: dict[tuple[int, int], Bond] = {}
    for g, k in enumerate(pairs.tolist()):
        a, b = divmod(int(k), n_pieces)
        nx, ny, nz = (float(x) for x in normal[g])
        cx, cy, cz = (float(x) for x in centroid[g])
        out[(a, b)] = Bond(float(total[g]), (nx, ny, nz), (cx, cy, cz))
    return out


def _project(tri: F64, origin: F64, t1: F64, t2: F64) -> F64:
    rel = tri - origin
    return np.stack([rel @ t1, rel @ t2], axis=-1)


def _ccw(tri: F64) -> F64:
    """2D triangles (k, 3, 2) turned counter-clockwise."""
    d1, d2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    cw = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0] < 0
    out = tri.copy()
    out[cw, 1], out[cw, 2] = tri[cw, 2], tri[cw, 1]
    return out


_MAX_CORNERS = 9  # a triangle clipped by three half-planes has at most six


def _clip(subject: F64, clipper: F64) -> tuple[F64, I64]:
    """Each 2D triangle of ``subject`` (k, 3, 2) clipped to the one of ``clipper`` (Sutherland–
    Hodgman, every pair at once): the convex polygons (k, 9, 2) and their corner counts (k,)."""
    k = len(subject)
    rows = np.arange(k)
    poly = np.zeros((k, _MAX_CORNERS, 2))
    poly[:, :3] = _ccw(subject)
    count = np.full(k, 3, dtype=np.int64)
    clip = _ccw(clipper)
    for e in range(3):
        p0, d = clip[:, e], clip[:, (e + 1) % 3] - clip[:, e]
        side = d[:, None, 0] * (poly[:, :, 1] - p0[:, None, 1]) - d[:, None, 1] * (poly[:, :, 0] - p0[:, None, 0])
        out = np.zeros_like(poly)
        n_out = np.zeros(k, dtype=np.int64)
        for i in range(_MAX_CORNERS):
            live = i < count
            if not live.any():
                break
            j = np.where(i + 1 < count, i + 1, 0)
            cur, nxt = poly[:, i], poly[rows, j]
            s_cur, s_nxt = side[:, i], side[rows, j]
            keep = live & (s_cur >= 0)
            at = np.flatnonzero(keep)
            out[at, n_out[at]] = cur[at]
            n_out += keep
            crossing = live & ((s_cur >= 0) != (s_nxt >= 0))
            at = np.flatnonzero(crossing)
            t = s_cur[at] / (s_cur[at] - s_nxt[at])
            out[at, np.minimum(n_out[at], _MAX_CORNERS - 1)] = cur[at] + t[:, None] * (nxt[at] - cur[at])
            n_out += crossing
        poly, count = out, np.minimum(n_out, _MAX_CORNERS)
    return poly, count


def _polygon_measures(poly: F64, count: I64) -> tuple[F64, F64]:
    """Areas (k,) and centroids (k, 2) of convex polygons (k, 9, 2) with ``count`` corners (a fan
    from the first corner; fewer than three corners: no area)."""
    k = len(poly)
    area = np.zeros(k)
    moment = np.zeros((k, 2))
    v0 = poly[:, 0]
    for i in range(1, _MAX_CORNERS - 1):
        live = i + 1 < count
        a, b = poly[:, i] - v0, poly[:, i + 1] - v0
        tri = np.where(live, 0.5 * (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]), 0.0)
        area += tri
        moment += tri[:, None] * (v0 + poly[:, i] + poly[:, i + 1]) / 3.0
    centre = np.where(area[:, None] > 0, moment / np.where(area > 0, area, 1.0)[:, None], v0)
    return area, centre


def _in_polygons(poly: F64, count: I64, points: F64) -> np.ndarray:
    """Whether each point (k, 2) lies in its convex counter-clockwise polygon (k, 9, 2)."""
    inside = count >= 3
    rows = np.arange(len(poly))
    for i in range(_MAX_CORNERS):
        live = i < count
        j = np.where(i + 1 < count, i + 1, 0)
        a, b = poly[:, i], poly[rows, j]
        side = (b[:, 0] - a[:, 0]) * (points[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (points[:, 0] - a[:, 0])
        inside &= ~live | (side >= 0)
    return inside

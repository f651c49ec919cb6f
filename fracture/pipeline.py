"""The engine's pipeline, stage by stage, as SPEC.md lists it.

load → validate → sites → cells → cut → cleanup → interior → metadata → collision → export

Each stage is announced to ``progress`` as it starts, so a progress bar shows what runs. The
interior attributes come after the clean-up: merging and simplifying change the cut faces. The
levels below the first (``levels``) are cut in the clean-up stage, each from the cleaned-up pieces
of the level above (``levels.py``); the stages after it cover every level.
"""

from __future__ import annotations

import gc
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeAlias

import numpy as np

from . import __version__
from .cells import Cell
from .cleanup import collapse_slivers, merge_small, simplify
from .cut import build_solid, cut
from .errors import OptionsError, TooLargeError
from .export import build_outputs, zip_files
from .geometry import unique_ints
from .inside import InsideTest
from .interior import interior_all
from .io import load
from .levels import check_levels, fill_interior, level_colliders, level_infos, split_levels
from .metadata import PieceInfo, attach_bonds, manifest_physics, piece_infos
from .model import Asset, Piece, Primitive, Solid, Surface
from .options import FractureOptions, parse_options
from .selfcrossing import resolve_crossings
from .sites import SavedPatterns, make_cells, make_sites
from .tolerances import TOL
from .validate import Limits, check, to_surface, topology, unite_bodies

if TYPE_CHECKING:
    import trimesh

#: a path, the file's bytes, a loaded asset, or a ``trimesh.Trimesh`` (trimesh is imported only
#: for OBJ/STL/PLY files and repair: importing it costs ~0.3 s of a whole run)
Source: TypeAlias = "str | Path | bytes | Asset | trimesh.Trimesh"
Progress = Callable[[str, float], None]

STAGES = ("load", "validate", "sites", "cells", "cut", "cleanup", "interior", "metadata", "collision", "export")


@dataclass
class Fracture:
    """The pieces and what is known about them, before export."""

    surface: Surface
    solid: Solid
    sites: np.ndarray
    cells: list[Cell]
    pieces: list[Piece]
    infos: list[PieceInfo]
    notes: list[str] = field(default_factory=list)


@dataclass
class FractureResult:
    manifest: dict[str, Any]
    files: dict[str, bytes]
    fracture: Fracture | None = None

    @property
    def preview_png(self) -> bytes | None:
        return self.files.get("preview.png")

    @property
    def scene_glb(self) -> bytes | None:
        return self.files.get("scene.glb")

    def zip_bytes(self) -> bytes:
        return zip_files(self.files)

    def write_zip(self, path: str | Path) -> None:
        Path(path).write_bytes(self.zip_bytes())


def _noop(stage: str, fraction: float) -> None:
    return None


def load_asset(source: Source, limits: Limits) -> Asset:
    if isinstance(source, Asset):
        asset = source
    elif hasattr(source, "vertices") and hasattr(source, "faces"):  # a trimesh.Trimesh
        asset = Asset(
            [Primitive(np.asarray(source.vertices, dtype=np.float64), np.asarray(source.faces, dtype=np.int64))],
            source_format="trimesh",
        )
    else:
        asset = load(source, max_triangles=limits.max_triangles, max_nodes=limits.max_nodes)
    if asset.triangle_count > limits.max_triangles:
        raise TooLargeError(
            f"mesh has {asset.triangle_count} triangles; the limit is {limits.max_triangles}",
            triangles=asset.triangle_count,
            limit=limits.max_triangles,
        )
    return asset


def validate_surface(asset: Asset, repair: bool, limits: Limits) -> Surface:
    surface = to_surface(asset)
    topo = None
    if repair:
        topo = topology(surface.positions, surface.welded_faces())
        if not (topo.closed and topo.misoriented_edges == 0 and topo.volume > 0):
            from .repair import repair as repair_surface  # trimesh, only when repairing

            surface = repair_surface(surface)  # unites overlapping bodies too
            check(surface, limits)
            return resolve_crossings(surface)
    topo = check(surface, limits, topo)  # a surface that needed no repair: the topology made above
    if topo.bodies > 1:
        # closed bodies that overlap (a head and its eyes) would count the overlap twice: cut their union
        surface = unite_bodies(surface)
        return resolve_crossings(surface)
    # a surface that crosses itself would give pieces that overlap where it does (the check walks
    # the edges the topology already paired)
    return resolve_crossings(surface, bodies=topo.bodies, twins=topo.twins, crossing_free=topo.crossing_free)


def compute(
    surface: Surface,
    options: FractureOptions,
    progress: Progress = _noop,
    saved: SavedPatterns | None = None,
    limits: Limits | None = None,
) -> Fracture:
    """Sites → cells → cut → clean-up → metadata on a validated surface."""
    solid = build_solid(surface)
    progress("sites", 0.0)
    extent = float(np.ptp(surface.positions, axis=0).max())
    inside = InsideTest(surface.positions, surface.welded_faces())
    sites = make_sites(options, inside, solid.lo, solid.hi, surface.origin, saved)
    progress("cells", 0.0)
    pad = TOL.box_pad * extent
    lo = np.minimum(solid.lo, sites.min(axis=0)) - pad
    hi = np.maximum(solid.hi, sites.max(axis=0)) + pad
    # Voronoi, brick or slice cells, noisy where noise is on (sites.make_cells)
    cells, cell_notes = make_cells(options, sites, lo, hi, solid, inside, saved)
    progress("cut", 0.0)
    pieces = cut(solid, cells, extent, progress=lambda f: progress("cut", f), gap=options.gap, inside=inside)
    if not pieces and options.gap > 0:
        raise OptionsError(
            f"gap: {options.gap:g} leaves no piece, it is wider than the cells (the mesh is {extent:.3g} across, "
            f"cut into {len(sites)} cells); use a smaller gap",
            field="gap",
        )
    progress("cleanup", 0.0)
    pieces, notes = clean_up(pieces, cells, solid, options)
    # levels below the first (levels.py): each cleaned-up piece cut again, within this stage
    smooth = any(c.noisy for c in cells)  # noisy cracks: normals follow the displaced surface
    tree = split_levels(
        pieces, surface, solid.volume, options, saved, limits, lambda f: progress("cleanup", f), top_noisy=smooth
    )
    notes = cell_notes + notes + tree.notes
    progress("interior", 0.0)
    for piece, (normals, uvs) in zip(pieces, interior_all(pieces, options.interior.uv_scale, smooth), strict=True):
        piece.interior_normals, piece.interior_uvs = normals, uvs
    fill_interior(tree, options.interior.uv_scale)
    progress("metadata", 0.0)
    infos = piece_infos(pieces, sites, options.density)
    attach_bonds(infos, pieces, extent, surface.world)
    infos = level_infos(tree, infos, options.density, extent, surface.world)
    pieces = tree.pieces  # every level's, in id order
    progress("collision", 0.0)
    budget = limits.collision_seconds if limits is not None else None
    colliders, more = level_colliders(tree, options.collision, seed=options.seed, budget_seconds=budget)
    for info, collider in zip(infos, colliders, strict=False):
        info.collider = collider
    return Fracture(surface, solid, sites, cells, pieces, infos, notes + more)


def clean_up(
    pieces: list[Piece], cells: list[Cell], solid: Solid, options: FractureOptions
) -> tuple[list[Piece], list[str]]:
    """Small islands merged into neighbours, optional simplification, float32 slivers collapsed."""
    notes: list[str] = []
    if options.min_piece_volume > 0:
        before = len(pieces)
        smallest = min((p.volume for p in pieces), default=0.0) / solid.volume
        pieces = merge_small(pieces, {c.index: c for c in cells}, solid, options.min_piece_volume * solid.volume)
        if len(pieces) < before:
            notes.append(
                f"merged {before - len(pieces)} pieces under min_piece_volume ({options.min_piece_volume:g} of the "
                f"volume; the smallest held {smallest:.2g}) into neighbours"
            )
    if options.simplify is not None:
        kept = 0
        for k, p in enumerate(pieces):
            pieces[k], ok = simplify(p, options.simplify.ratio)
            kept += not ok
        if kept:
            notes.append(f"simplify: {kept} pieces kept unsimplified to stay closed")
    # edges too short for float32 (slivers of a union's seams, cuts grazing a vertex) would weld in the GLBs
    slivers = collapse_slivers(pieces)
    if slivers:
        notes.append(f"dropped {slivers} sliver faces narrower than float32 resolves; the pieces stay closed")
    return pieces, notes


def manifest_of(result: Fracture, options: FractureOptions, source_format: str) -> dict[str, Any]:
    s = result.surface
    # every level's pieces sum to the input: the totals are the first level's (``pieces``: all levels')
    total = float(sum(i.volume for i in result.infos if i.level == 1))
    world = s.world  # the engine works about ``s.origin``; the manifest is in world units

    return {
        "engine": {"name": "fracture", "version": __version__},
        **manifest_physics(options),
        "options": options.model_dump(mode="json"),
        "input": {
            "format": source_format,
            "triangles": s.triangle_count,
            "vertices": int(len(unique_ints(s.weld))),
            "volume": result.solid.volume,
            "bounds": [world(result.solid.lo), world(result.solid.hi)],
            "materials": len(s.materials),
            "has_uvs": s.has_uvs,
            "has_colors": s.has_colors,
        },
        "notes": s.notes + result.notes,
        "totals": {
            "pieces": len(result.infos),
            "volume": total,
            "volume_relative_error": (total - result.solid.volume) / result.solid.volume,
            "triangles": int(sum(i.triangles for i in result.infos)),
        },
        "files": {
            "scene": "scene.glb" if options.output.scene else None,
            "preview": "preview.png" if options.output.preview else None,
        },
        "pieces": [
            {
                "id": i.id,
                "file": f"pieces/piece_{i.id:04d}.glb",
                "cell": i.cell,
                "site": world(i.site),
                "volume": i.volume,
                "mass": i.mass,
                "centroid": world(i.centroid),
                "offset": world(i.centroid),
                "bounds": [world(i.bounds[0]), world(i.bounds[1])],
                "inertia": i.inertia,
                "surface_area": i.surface_area,
                "interior_area": i.interior_area,
                "triangles": i.triangles,
                "neighbours": i.neighbours,
                "level": i.level,
                "parent": i.parent,
                "children": i.children,
                **i.physics(),
            }
            for i in result.infos
        ],
    }


def fracture(
    source: Source,
    options: FractureOptions | dict[str, Any] | str | None = None,
    *,
    progress: Progress | None = None,
    limits: Limits | None = None,
    patterns: SavedPatterns | None = None,
) -> FractureResult:
    """Fracture ``source`` (a path, bytes, an ``Asset`` or a trimesh) into closed pieces.

    ``patterns``: saved patterns (by id, see ``SavedPattern.id``) that ``sites.name`` may name, by
    id or display name; the caller keeps them (the service in its job store)."""
    report = progress or _noop
    opts = parse_options(options)
    limits = limits or Limits()
    check_levels(opts, limits, patterns)  # too many pieces over all levels: refused before any work
    with _collector_paused():
        report("load", 0.0)
        asset = load_asset(source, limits)
        report("validate", 0.0)
        surface = validate_surface(asset, opts.repair, limits)
        result = compute(surface, opts, report, patterns, limits)
        manifest = manifest_of(result, opts, asset.source_format)
        report("export", 0.0)
        files = build_outputs(surface, result.pieces, result.infos, opts, manifest)
        report("export", 1.0)
    return FractureResult(manifest, files, result)


@contextmanager
def _collector_paused() -> Iterator[None]:
    """Python's cyclic garbage collector off for the job, as it was afterwards.

    A job makes tens of thousands of small containers (dicts, lists, dataclasses, array views)
    that reference counting frees as soon as they die; none of them form cycles worth finding.
    Yet each 700 allocations start a young-generation pass, and every tenth of those an older
    one, which scan what the job holds: ~15 young passes per 100-piece job, and now and then a
    full pass over the ~85k objects an engine process keeps alive (numpy, scipy, pydantic), which
    took ~45 ms here. Paused, it only resumes after the job (what the job freed, reference counting
    already freed)."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def inspect(source: Source, limits: Limits | None = None) -> dict[str, Any]:
    """What was loaded and what is wrong with it; raises only when the file cannot be read."""
    from .errors import MeshError

    limits = limits or Limits()
    asset = load_asset(source, Limits(max_triangles=2**62))
    surface = to_surface(asset)
    topo = topology(surface.positions, surface.welded_faces())
    problem = None
    try:
        check(surface, limits)
    except (MeshError, TooLargeError) as exc:
        problem = exc.to_dict()
    lo, hi = surface.world(surface.positions.min(axis=0)), surface.world(surface.positions.max(axis=0))
    return {
        "format": asset.source_format,
        "primitives": len(asset.primitives),
        "instances": asset.instances,
        "triangles": surface.triangle_count,
        "vertices": int(len(surface.positions)),
        "welded_vertices": int(len(unique_ints(surface.weld))),
        "materials": len(asset.materials),
        "images": len(asset.images),
        "has_normals": surface.has_normals,
        "has_uvs": surface.has_uvs,
        "has_colors": surface.has_colors,
        "bounds": [lo, hi],
        "topology": topo.as_dict(),
        "fracturable": problem is None,
        "problem": problem,
        "notes": asset.notes,
    }

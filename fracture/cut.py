"""Cut: each piece is mesh ∩ cell, computed exactly by manifold3d, split into islands.

Exterior attributes (normal, UV, colour) travel as manifold vertex properties
and are interpolated where a cut crosses a triangle. Each material is its own
run with a reserved original id, so every output triangle says whether it is
exterior (and of which material) or was made by the cut.

For large meshes with many cells the mesh is first cut by the convex hull of
each group of neighbouring cells, so each exact per-cell boolean only sees the
part of the mesh near its cell; pieces are identical, the work is not.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import manifold3d as m3d
import numpy as np

from .cells import Cell
from .errors import EngineError, MeshError
from .geometry import cross
from .model import F64, I64, Surface
from .tolerances import TOL

INTERIOR = -2  # face_material of a triangle made by the cut
NPROP = 12  # x y z | nx ny nz | u v | r g b a
_GROUPING_MIN_TRIANGLES = 40_000
_GROUPING_MIN_CELLS = 24


@dataclass
class Piece:
    """One island of mesh ∩ cell.

    positions      : (n, 3) float64
    faces          : (m, 3) int64
    normals        : (n, 3) float64
    uvs            : (n, 2) float64
    colors         : (n, 4) float64
    face_material  : (m,) int64, material index, -1 default material, INTERIOR for cut faces
    face_neighbour : (m,) int64, for cut faces the site across the plane (cells.BOX_FACE if none)
    face_normal    : (m, 3) float64, for cut faces the outward normal of their cell plane
    """

    cell: int
    positions: F64
    faces: I64
    normals: F64
    uvs: F64
    colors: F64
    face_material: I64
    face_neighbour: I64
    face_normal: F64
    volume: float


@dataclass
class Solid:
    """The input as a manifold3d solid plus what is needed to read its pieces back."""

    manifold: m3d.Manifold
    run_material: dict[int, int]  # original id -> material index
    volume: float
    lo: F64
    hi: F64


def build_solid(surface: Surface) -> Solid:
    order = np.argsort(surface.face_material, kind="stable")
    faces = surface.faces[order]
    materials = surface.face_material[order]
    change = np.flatnonzero(np.diff(materials)) + 1
    starts = np.concatenate([[0], change, [len(faces)]])
    run_materials = [int(materials[s]) for s in starts[:-1]]
    first_id = m3d.Manifold.reserve_ids(len(run_materials))
    ids = np.arange(first_id, first_id + len(run_materials), dtype=np.uint32)
    positions = surface.positions[surface.weld]  # seam copies snapped onto one position
    props = np.hstack([positions, surface.normals, surface.uvs, surface.colors])
    merge_from = np.flatnonzero(surface.weld != np.arange(len(surface.weld)))
    mesh = m3d.Mesh64(
        vert_properties=np.ascontiguousarray(props, dtype=np.float64),
        tri_verts=np.ascontiguousarray(faces, dtype=np.uint64),
        merge_from_vert=np.ascontiguousarray(merge_from, dtype=np.uint64),
        merge_to_vert=np.ascontiguousarray(surface.weld[merge_from], dtype=np.uint64),
        run_index=np.ascontiguousarray(starts * 3, dtype=np.uint64),
        run_original_id=ids,
    )
    solid = m3d.Manifold(mesh)
    status = solid.status()
    if status != m3d.Error.NoError:
        raise MeshError(f"the geometry kernel rejects the mesh: {status.name}", kernel_status=status.name)
    return Solid(
        manifold=solid,
        run_material={int(i): m for i, m in zip(ids, run_materials, strict=True)},
        volume=float(solid.volume()),
        lo=positions.min(axis=0),
        hi=positions.max(axis=0),
    )


def _hull(points: F64) -> m3d.Manifold:
    return m3d.Manifold.hull_points(np.ascontiguousarray(points, dtype=np.float64))


def _groups(cells: list[Cell], size: int) -> list[list[Cell]]:
    """Split cells into spatially compact groups by recursive median cuts of their sites."""
    if len(cells) <= size:
        return [cells]
    sites = np.array([c.site for c in cells])
    axis = int(np.argmax(np.ptp(sites, axis=0)))
    order = np.argsort(sites[:, axis], kind="stable")
    half = len(cells) // 2
    return _groups([cells[i] for i in order[:half]], size) + _groups([cells[i] for i in order[half:]], size)


def cut(
    solid: Solid,
    cells: list[Cell],
    extent: float,
    progress: Callable[[float], None] | None = None,
) -> list[Piece]:
    """Every island of solid ∩ cell, for every cell, in cell order."""
    live = [c for c in cells if np.all(c.hi >= solid.lo) and np.all(c.lo <= solid.hi)]
    pieces: list[Piece] = []
    groups: list[tuple[m3d.Manifold, list[Cell]]]
    if solid.manifold.num_tri() >= _GROUPING_MIN_TRIANGLES and len(live) >= _GROUPING_MIN_CELLS:
        size = max(4, int(round(np.sqrt(len(live)))))
        groups = []
        for g in _groups(live, size):
            pts = np.vstack([c.vertices for c in g])
            centre = pts.mean(axis=0)
            # a little larger than the group's cells, so its faces never graze a cell face
            hull = _hull(centre + (pts - centre) * (1 + 1e-3))
            part = solid.manifold ^ hull
            groups.append((part, g))
    else:
        groups = [(solid.manifold, live)]
    done = 0
    for part, group in groups:
        for cell in group:
            piece = part ^ _hull(cell.vertices)
            if piece.status() != m3d.Error.NoError:
                raise EngineError(f"boolean failed for cell {cell.index}: {piece.status().name}")
            if not piece.is_empty():
                for island in piece.decompose():
                    p = _read_piece(island, cell, solid.run_material, extent)
                    if p is not None and p.volume > TOL.dust_volume * solid.volume:
                        pieces.append(p)
            done += 1
            if progress is not None:
                progress(done / max(1, len(live)))
    pieces.sort(key=lambda p: (p.cell, -p.volume))
    return pieces


def _read_piece(island: m3d.Manifold, cell: Cell, run_material: dict[int, int], extent: float) -> Piece | None:
    return read_piece(island, cell.index, [cell], run_material)


def read_piece(island: m3d.Manifold, index: int, cells: list[Cell], run_material: dict[int, int]) -> Piece | None:
    """A manifold read back into arrays; cut faces are matched to the nearest plane of ``cells``."""
    mesh = island.to_mesh64(normal_idx=0)
    props = np.asarray(mesh.vert_properties, dtype=np.float64)
    faces = np.asarray(mesh.tri_verts, dtype=np.int64).reshape(-1, 3)
    if len(faces) == 0:
        return None
    if props.shape[1] < NPROP:  # a piece made only of cut faces has no exterior properties
        props = np.hstack([props, np.zeros((len(props), NPROP - props.shape[1]))])
    run_index = np.asarray(mesh.run_index, dtype=np.int64) // 3
    run_ids = np.asarray(mesh.run_original_id, dtype=np.int64)
    face_material = np.full(len(faces), INTERIOR, dtype=np.int64)
    for r, oid in enumerate(run_ids):
        m = run_material.get(int(oid))
        if m is not None:
            face_material[run_index[r] : run_index[r + 1]] = m
    positions = props[:, :3]
    face_neighbour = np.full(len(faces), -3, dtype=np.int64)
    face_normal = np.zeros((len(faces), 3))
    cut_faces = np.flatnonzero(face_material == INTERIOR)
    if len(cut_faces):
        normals = np.vstack([c.normals for c in cells])
        offsets = np.concatenate([c.offsets for c in cells])
        neighbours = np.concatenate([c.neighbours for c in cells])
        centroid = positions[faces[cut_faces]].mean(axis=1)
        # a cut face lies on a plane of its cell and faces outwards along its normal
        tri = positions[faces[cut_faces]]
        geo = cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        dist = np.abs(centroid @ normals.T - offsets[None, :]) + np.where(geo @ normals.T > 0, 0.0, np.inf)
        best = np.argmin(dist, axis=1)
        face_neighbour[cut_faces] = neighbours[best]
        face_normal[cut_faces] = normals[best]
    return Piece(
        cell=index,
        positions=positions,
        faces=faces,
        normals=props[:, 3:6],
        uvs=props[:, 6:8],
        colors=props[:, 8:12],
        face_material=face_material,
        face_neighbour=face_neighbour,
        face_normal=face_normal,
        volume=float(island.volume()),
    )

"""Everything that talks to manifold3d, the exact geometry kernel.

The rest of the engine hands this module numpy arrays and gets manifolds or arrays back.
manifold3d reports failure through ``Manifold.status()``, not exceptions: every solid
built or computed here is checked in one place and a bad status becomes the engine's
own typed error (``MeshError`` when the input is what the kernel refuses,
``EngineError`` when the kernel fails on what the engine made).

Vertex properties are always ``NPROP`` wide: x y z | nx ny nz | u v | r g b a.
"""

from __future__ import annotations

from collections.abc import Sequence

import manifold3d as m3d
import numpy as np
import numpy.typing as npt
from manifold3d import Manifold as Manifold
from manifold3d import Mesh64 as Mesh

from .errors import EngineError, MeshError
from .model import F64, I64, INTERIOR

NPROP = 12  # x y z | nx ny nz | u v | r g b a


def _u64(a: npt.ArrayLike) -> npt.NDArray[np.uint64]:
    return np.ascontiguousarray(a, dtype=np.uint64)


def solid(
    props: F64,
    tri_verts: I64,
    *,
    what: str,
    merge_from: I64 | None = None,
    merge_to: I64 | None = None,
    run_index: npt.ArrayLike | None = None,
    run_ids: npt.ArrayLike | None = None,
    face_id: npt.ArrayLike | None = None,
    input_error: bool = False,
) -> m3d.Manifold:
    """A closed solid from vertex properties (n, p) and triangles (m, 3), checked.

    ``run_index`` are triangle offsets of the runs (one original id each, ``run_ids``);
    ``merge_from``/``merge_to`` weld property copies of one position. ``input_error``:
    a refusal is the input's fault (``MeshError``), not the engine's.
    """
    kwargs: dict[str, object] = {
        "vert_properties": np.ascontiguousarray(props, dtype=np.float64),
        "tri_verts": _u64(tri_verts),
    }
    if merge_from is not None and merge_to is not None:
        kwargs["merge_from_vert"] = _u64(merge_from)
        kwargs["merge_to_vert"] = _u64(merge_to)
    if run_index is not None and run_ids is not None:
        kwargs["run_index"] = _u64(np.asarray(run_index, dtype=np.int64) * 3)
        kwargs["run_original_id"] = np.ascontiguousarray(run_ids, dtype=np.uint32)
    if face_id is not None:
        kwargs["face_id"] = _u64(face_id)
    manifold = m3d.Manifold(m3d.Mesh64(**kwargs))
    status = manifold.status()
    if status != m3d.Error.NoError:
        if input_error:
            raise MeshError(f"the geometry kernel rejects the mesh: {status.name}", kernel_status=status.name)
        raise EngineError(f"{what}: the geometry kernel rejects it ({status.name})", kernel_status=status.name)
    return manifold


def try_solid(props: F64, tri_verts: I64) -> m3d.Manifold | None:
    """A closed solid of positive volume from plain positions, or None when the kernel refuses it."""
    manifold = m3d.Manifold(
        m3d.Mesh64(vert_properties=np.ascontiguousarray(props, dtype=np.float64), tri_verts=_u64(tri_verts))
    )
    if manifold.status() != m3d.Error.NoError or manifold.volume() <= 0:
        return None
    return manifold


def checked(manifold: m3d.Manifold, what: str) -> m3d.Manifold:
    """``manifold`` evaluated now, or the ``EngineError`` that says which operation failed."""
    status = manifold.status()
    if status != m3d.Error.NoError:
        raise EngineError(f"{what} failed: {status.name}", kernel_status=status.name)
    return manifold


def hull(points: F64) -> m3d.Manifold:
    """The convex hull of ``points`` (k, 3)."""
    return m3d.Manifold.hull_points(np.ascontiguousarray(points, dtype=np.float64))


def hull_mesh(points: F64) -> tuple[F64, I64]:
    """The convex hull of ``points`` (k, 3) as (its positions, its faces in a fixed
    order: each face from its lowest vertex id, winding kept, then sorted).

    Why: manifold3d builds large hulls in parallel and orders their faces by a spatial code whose
    ties keep the order the threads left them in: the same points gave another face order in
    another process (a 4k-point piece: 30 orders in 30 calls), and what the collision stage builds
    from a hull (reduced hulls, the volume summed face by face) followed it, so the same job's
    bytes differed between runs. The positions come out the same every time."""
    positions, faces = positions_and_faces(hull(points))
    if len(faces):
        first = np.argmin(faces, axis=1)
        turn = (first[:, None] + np.arange(3)[None, :]) % 3
        faces = np.take_along_axis(faces, turn, axis=1)
        n = len(positions)
        if n**3 < 2**63:  # the three ids as one integer key: one sort instead of three
            faces = faces[np.argsort((faces[:, 0] * n + faces[:, 1]) * n + faces[:, 2])]
        else:
            faces = faces[np.lexsort((faces[:, 2], faces[:, 1], faces[:, 0]))]
    return positions, faces


def union(solids: Sequence[m3d.Manifold], what: str) -> m3d.Manifold:
    return checked(m3d.Manifold.batch_boolean(list(solids), m3d.OpType.Add), what)


def subtract(solid: m3d.Manifold, cutters: Sequence[m3d.Manifold], what: str) -> m3d.Manifold:
    """``solid`` less every one of ``cutters``."""
    return checked(m3d.Manifold.batch_boolean([solid, *cutters], m3d.OpType.Subtract), what)


def compose(solids: Sequence[m3d.Manifold]) -> m3d.Manifold:
    """Disjoint solids as one manifold (no boolean: they must not overlap)."""
    return solids[0] if len(solids) == 1 else m3d.Manifold.compose(list(solids))


def reserve_ids(count: int) -> int:
    """The first of ``count`` fresh original ids; reserve them in a fixed order for the same bytes."""
    return int(m3d.Manifold.reserve_ids(count))


def triangulate(polygons: Sequence[F64]) -> I64:
    """Triangles (m, 3) of the planar polygons (each (k, 2), outer loops counter-clockwise, holes
    clockwise), indexing their vertices concatenated."""
    return np.asarray(m3d.triangulate([np.ascontiguousarray(p, dtype=np.float64) for p in polygons]), dtype=np.int64)


def mesh_arrays(mesh: Mesh) -> tuple[F64, I64]:
    """(properties (n, NPROP), faces (m, 3)) of a kernel mesh; a mesh made only of faces that had no
    properties (cut faces) gets zeros for them."""
    props = np.asarray(mesh.vert_properties, dtype=np.float64)
    faces = np.asarray(mesh.tri_verts, dtype=np.int64).reshape(-1, 3)
    if props.shape[1] < NPROP:
        props = np.hstack([props, np.zeros((len(props), NPROP - props.shape[1]))])
    return props, faces


def read(manifold: m3d.Manifold) -> Mesh:
    """The manifold as a mesh, normals (properties 3..5) renormalised where they were interpolated."""
    return manifold.to_mesh64(normal_idx=0)


def positions_and_faces(manifold: m3d.Manifold) -> tuple[F64, I64]:
    """Plain (positions (n, 3), faces (m, 3)) of a manifold."""
    mesh = manifold.to_mesh64()
    return (
        np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3],
        np.asarray(mesh.tri_verts, dtype=np.int64).reshape(-1, 3),
    )


def run_faces(
    mesh: Mesh, run_material: dict[int, int], fan_id: int | None = None, unknown: int = INTERIOR
) -> tuple[I64, npt.NDArray[np.bool_]]:
    """Per face: its material (``unknown``, INTERIOR by default, for faces of no input run: cut
    faces) and whether it is a fan, from the mesh's runs."""
    index = np.asarray(mesh.run_index, dtype=np.int64)
    counts = (index[1:] - index[:-1]) // 3
    ids = [int(i) for i in mesh.run_original_id]
    material = np.repeat(np.array([run_material.get(i, unknown) for i in ids], dtype=np.int64), counts)
    return material, np.repeat(np.array([i == fan_id for i in ids], dtype=bool), counts)


def bounding_box(manifold: m3d.Manifold) -> tuple[F64, F64]:
    box = np.asarray(manifold.bounding_box(), dtype=np.float64)
    return box[:3], box[3:]


def region(contours: Sequence[F64]) -> m3d.CrossSection:
    """A planar region from closed contours (each (k, 2), either winding, filled where their winding
    is not zero; levels.py: a piece's part of a crack). Clipper2 keeps coordinates to about 1e-8:
    give them at unit scale."""
    return m3d.CrossSection([np.ascontiguousarray(c, dtype=np.float64) for c in contours], m3d.FillRule.NonZero)


def overlap(a: m3d.CrossSection, b: m3d.CrossSection) -> list[F64]:
    """The contours (each (k, 2)) of the intersection of two regions: outer loops counter-clockwise,
    holes clockwise; none when they do not overlap."""
    return [np.asarray(c, dtype=np.float64) for c in (a ^ b).to_polygons()]

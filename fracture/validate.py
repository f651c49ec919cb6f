"""Validate (and optionally repair) a loaded asset into one closed, manifold ``Surface``.

glTF splits vertices along UV and normal seams, so topology is always judged on
vertices welded by position; the attributes stay per original vertex.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .errors import (
    InsideOutError,
    NoMeshError,
    NonFiniteError,
    NonManifoldError,
    NotClosedError,
    TooLargeError,
    ZeroVolumeError,
)
from .model import F64, I64, Asset, Surface
from .tolerances import TOL


@dataclass(frozen=True)
class Limits:
    """Resource limits the caller (the service) imposes on one job."""

    max_triangles: int = 2_000_000


@dataclass
class Topology:
    """Edge statistics of a welded triangle mesh."""

    boundary_edges: int
    holes: int
    nonmanifold_edges: int
    misoriented_edges: int
    bodies: int
    volume: float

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


def to_surface(asset: Asset) -> Surface:
    """Concatenate the primitives into one attribute layout and weld by position."""
    prims = asset.primitives
    if not prims or asset.triangle_count == 0:
        raise NoMeshError("the file holds no triangles")
    offsets = np.cumsum([0] + [len(p.positions) for p in prims])
    positions = np.concatenate([p.positions for p in prims])
    faces = np.concatenate([p.faces + offsets[i] for i, p in enumerate(prims)])
    face_material = np.concatenate(
        [np.full(len(p.faces), -1 if p.material is None else p.material, dtype=np.int64) for p in prims]
    )
    has_normals = all(p.normals is not None for p in prims)
    has_uvs = any(p.uvs is not None for p in prims)
    has_colors = any(p.colors is not None for p in prims)
    uvs = np.concatenate([p.uvs if p.uvs is not None else np.zeros((len(p.positions), 2)) for p in prims])
    colors = np.concatenate([p.colors if p.colors is not None else np.ones((len(p.positions), 4)) for p in prims])
    bad = ~np.isfinite(positions).all(axis=1)
    if bad.any():
        raise NonFiniteError(f"{int(bad.sum())} vertex positions are NaN or infinite", count=int(bad.sum()))
    weld = weld_by_position(positions)
    if has_normals:
        normals = np.concatenate([p.normals for p in prims if p.normals is not None])
    else:
        normals = vertex_normals(positions, weld[faces], weld)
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
    )


def weld_by_position(positions: F64) -> I64:
    """For each vertex, the lowest index of the vertices at (almost) the same position."""
    n = len(positions)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    scale = float(np.ptp(positions, axis=0).max()) or 1.0
    radius = TOL.weld * scale
    # Exact duplicates first (cheap), then near-duplicates through a k-d tree.
    _, first, inverse = np.unique(positions, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    uniq = positions[first]
    pairs = cKDTree(uniq).query_pairs(radius, output_type="ndarray")
    if len(pairs):
        m = len(uniq)
        graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(m, m))
        _, label = connected_components(graph, directed=False)
        rep_of_label = np.full(label.max() + 1, n, dtype=np.int64)
        np.minimum.at(rep_of_label, label, first)
        return rep_of_label[label[inverse]]
    return first[inverse].astype(np.int64)


def vertex_normals(positions: F64, welded_faces: I64, weld: I64) -> F64:
    """Area-weighted normals on welded vertices, copied to every seam copy."""
    tri = positions[welded_faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    acc = np.zeros_like(positions)
    for k in range(3):
        np.add.at(acc, welded_faces[:, k], fn)
    acc = acc[weld]
    length = np.linalg.norm(acc, axis=1, keepdims=True)
    return np.divide(acc, length, out=np.zeros_like(acc), where=length > 0)


def signed_volume(positions: F64, faces: I64) -> float:
    t = positions[faces]
    return float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6.0)


def topology(positions: F64, welded_faces: I64) -> Topology:
    """Count open, non-manifold and mis-oriented edges, holes and bodies."""
    f = welded_faces
    m = len(f)
    directed = np.stack([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]], axis=1).reshape(-1, 2)
    keep = directed[:, 0] != directed[:, 1]  # degenerate (collapsed) edges do not count
    directed = directed[keep]
    key_sorted = np.sort(directed, axis=1)
    uniq, inverse, counts = np.unique(key_sorted, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    boundary = uniq[counts == 1]
    nonmanifold = int((counts > 2).sum())
    # A closed, consistently wound edge is used once in each direction.
    forward = (directed[:, 0] < directed[:, 1]).astype(np.int64)
    fwd_count = np.bincount(inverse, weights=forward, minlength=len(uniq))
    misoriented = int(((counts == 2) & (fwd_count != 1)).sum())
    holes = 0
    if len(boundary):
        nodes, local = np.unique(boundary.ravel(), return_inverse=True)
        local = local.reshape(-1, 2)
        g = coo_matrix((np.ones(len(local)), (local[:, 0], local[:, 1])), shape=(len(nodes), len(nodes)))
        holes = int(connected_components(g, directed=False)[0])
    bodies = 0
    if m:
        face_of_edge = np.repeat(np.arange(m), 3)[keep]
        order = np.argsort(inverse, kind="stable")
        inv_sorted = inverse[order]
        same = inv_sorted[1:] == inv_sorted[:-1]
        a, b = face_of_edge[order][:-1][same], face_of_edge[order][1:][same]
        g = coo_matrix((np.ones(len(a)), (a, b)), shape=(m, m))
        bodies = int(connected_components(g, directed=False)[0])
    return Topology(
        boundary_edges=len(boundary),
        holes=holes,
        nonmanifold_edges=nonmanifold,
        misoriented_edges=misoriented,
        bodies=bodies,
        volume=signed_volume(positions, f),
    )


def check(surface: Surface, limits: Limits) -> Topology:
    """Raise the typed error that says what is wrong, or return the topology of a good solid."""
    if surface.triangle_count > limits.max_triangles:
        raise TooLargeError(
            f"mesh has {surface.triangle_count} triangles; the limit is {limits.max_triangles}",
            triangles=surface.triangle_count,
            limit=limits.max_triangles,
        )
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
    extent = float(np.ptp(surface.positions, axis=0).max())
    if extent <= 0 or abs(topo.volume) <= TOL.zero_volume * extent**3:
        raise ZeroVolumeError("mesh encloses no volume (it is flat or empty)", **topo.as_dict())
    if topo.volume < 0:
        raise InsideOutError(f"mesh is inside out: its volume is {topo.volume:.6g} (negative)" + hint, **topo.as_dict())
    return topo

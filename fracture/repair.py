"""Repair: fix winding and orientation, fill holes, keep the closed bodies.

Works on the position-welded topology and carries the per-corner attributes
along by mapping every repaired face back onto the original seam-split vertices.
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from .errors import NotClosedError, ZeroVolumeError
from .model import I64, Surface
from .validate import topology


def repair(surface: Surface) -> Surface:
    """A copy of ``surface`` made closed and consistently wound, or ``NotClosedError``."""
    notes = list(surface.notes)
    welded = surface.welded_faces()
    tri = surface.positions[welded]
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    distinct = (welded[:, 0] != welded[:, 1]) & (welded[:, 1] != welded[:, 2]) & (welded[:, 0] != welded[:, 2])
    keep = np.flatnonzero(distinct & (area2 > 0))
    # identical triangles (same three welded vertices) are kept once
    _, first = np.unique(np.sort(welded[keep], axis=1), axis=0, return_index=True)
    keep = keep[np.sort(first)]
    if len(keep) < len(welded):
        notes.append(f"repair: dropped {len(welded) - len(keep)} degenerate or duplicate triangles")
    faces = surface.faces[keep]
    material = surface.face_material[keep]

    mesh = trimesh.Trimesh(surface.positions, welded[keep], process=False, validate=False)
    trimesh.repair.fix_winding(mesh)
    trimesh.repair.fix_inversion(mesh, multibody=True)
    faces = _follow_permutation(faces, surface.weld, np.asarray(mesh.faces, dtype=np.int64))
    positions, normals, uvs, colors, weld = (
        surface.positions,
        surface.normals,
        surface.uvs,
        surface.colors,
        surface.weld,
    )
    loops = _boundary_loops(weld[faces])
    if loops:
        # Close each hole with a fan around a new vertex at the loop's centroid; its
        # attributes are the mean of the loop's, so a filled hole looks like its rim.
        start = len(positions)
        centre = np.array([positions[lp].mean(axis=0) for lp in loops])
        fan = [np.stack([np.roll(lp, -1), lp, np.full(len(lp), start + k)], axis=1) for k, lp in enumerate(loops)]
        positions = np.vstack([positions, centre])
        normals = np.vstack([normals, [normals[lp].mean(axis=0) for lp in loops]])
        uvs = np.vstack([uvs, [uvs[lp].mean(axis=0) for lp in loops]])
        colors = np.vstack([colors, [colors[lp].mean(axis=0) for lp in loops]])
        weld = np.concatenate([weld, np.arange(start, start + len(loops))])
        added = np.vstack(fan)
        faces = np.vstack([faces, added])
        material = np.concatenate([material, np.full(len(added), _dominant(material))])
        notes.append(f"repair: filled {len(loops)} holes with {len(added)} triangles")

    # Keep the bodies that are now closed; a multi-body asset is fractured body by body.
    welded_new = weld[faces]
    labels = _face_bodies(welded_new)
    kept: list[I64] = []
    dropped = 0
    for body in range(labels.max() + 1 if len(labels) else 0):
        idx = np.flatnonzero(labels == body)
        t = topology(positions, welded_new[idx])
        if t.closed and t.misoriented_edges == 0 and t.volume > 0:
            kept.append(idx)
        else:
            dropped += 1
    if not kept:
        t = topology(positions, welded_new)
        if t.closed and t.misoriented_edges == 0:  # closed now, but flat: say so, not "not closed"
            raise ZeroVolumeError("mesh encloses no volume (it is flat), also after repair", **t.as_dict())
        raise NotClosedError(
            f"mesh is not closed and repair could not close it: {t.boundary_edges} boundary edges "
            f"in {t.holes} holes, {t.nonmanifold_edges} non-manifold edges remain",
            **t.as_dict(),
        )
    if dropped:
        notes.append(f"repair: left out {dropped} of {dropped + len(kept)} bodies that could not be closed")
    idx = np.sort(np.concatenate(kept))
    return Surface(
        positions=positions,
        faces=faces[idx],
        normals=normals,
        uvs=uvs,
        colors=colors,
        face_material=material[idx],
        weld=weld,
        has_normals=surface.has_normals,
        has_uvs=surface.has_uvs,
        has_colors=surface.has_colors,
        materials=surface.materials,
        images=surface.images,
        notes=notes,
    )


def _follow_permutation(faces: I64, weld: I64, new_welded: I64) -> I64:
    """Reorder each original face's corners the way the repair reordered its welded face."""
    welded = weld[faces]
    out = np.empty_like(faces)
    for j in range(3):
        match = welded == new_welded[:, j : j + 1]
        corner = np.argmax(match, axis=1)
        out[:, j] = faces[np.arange(len(faces)), corner]
    return out


def _boundary_loops(welded: I64) -> list[I64]:
    """Ordered vertex loops of the open boundary (holes whose rim is a simple cycle).

    Each boundary half-edge a→b belongs to an existing face; a loop lists the
    vertices in that direction. Rims that touch themselves are left alone.
    """
    directed = np.stack([welded[:, [0, 1]], welded[:, [1, 2]], welded[:, [2, 0]]], axis=1).reshape(-1, 2)
    key = np.sort(directed, axis=1)
    _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    boundary = directed[counts[inv.reshape(-1)] == 1]
    if len(boundary) == 0:
        return []
    starts, n_out = np.unique(boundary[:, 0], return_counts=True)
    if (n_out > 1).any():
        bad = set(starts[n_out > 1].tolist())
        boundary = boundary[[a not in bad and b not in bad for a, b in boundary]]
    nxt = {int(a): int(b) for a, b in boundary}
    loops: list[I64] = []
    seen: set[int] = set()
    for a in sorted(nxt):
        if a in seen:
            continue
        loop = [a]
        seen.add(a)
        cur = nxt[a]
        while cur != a and cur in nxt and cur not in seen:
            loop.append(cur)
            seen.add(cur)
            cur = nxt[cur]
        if cur == a and len(loop) >= 3:
            loops.append(np.asarray(loop, dtype=np.int64))
    return loops


def _dominant(material: I64) -> int:
    if len(material) == 0:
        return -1
    values, counts = np.unique(material, return_counts=True)
    return int(values[np.argmax(counts)])


def _face_bodies(welded: I64) -> I64:
    m = len(welded)
    edges = np.sort(np.stack([welded[:, [0, 1]], welded[:, [1, 2]], welded[:, [2, 0]]], axis=1).reshape(-1, 2), axis=1)
    _, inv = np.unique(edges, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    face = np.repeat(np.arange(m), 3)
    order = np.argsort(inv, kind="stable")
    same = inv[order][1:] == inv[order][:-1]
    a, b = face[order][:-1][same], face[order][1:][same]
    g = coo_matrix((np.ones(len(a)), (a, b)), shape=(m, m))
    return connected_components(g, directed=False)[1].astype(np.int64)

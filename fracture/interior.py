"""Interior faces: normals and planar UVs per crack, in world units × uv_scale.

The tangent frame depends only on the crack's plane, taken with a canonical
orientation (from the lower site index to the higher), so both faces of one
crack get the same UVs and the texture continues across it. A flat crack has
its plane's normal; a noisy crack (``noise.py``) has normals that follow its
displaced surface, smooth within the crack and split where two cracks meet. Its
UVs stay the planar projection: the noise keeps every triangle of a crack within
30° of its plane, so the texture stretches by at most 15% on the steepest slopes.
"""

from __future__ import annotations

import numpy as np

from .geometry import cross, exact_classes
from .model import F64, INTERIOR, Piece
from .noise import crack_normals


def tangent_frame(n: F64) -> tuple[F64, F64]:
    """(t1, t2) for unit normals n (k, 3): t1 = n × z, or n × x when n is close to ±z."""
    ref = np.where(np.abs(n[:, 2:3]) > 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 0.0, 1.0]]))
    t1 = cross(n, ref)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = cross(t1, n)
    return t1, t2


def interior_corners(piece: Piece, uv_scale: float, smooth: bool = False) -> tuple[F64, F64]:
    """Per-corner normals (k, 3, 3) and UVs (k, 3, 2) of the piece's cut faces, in face order.

    ``smooth``: normals from the faces' geometry, averaged per corner within each crack (noisy
    cracks); otherwise each face has its plane's normal (flat cracks).
    """
    idx = np.flatnonzero(piece.face_material == INTERIOR)
    n = piece.face_normal[idx]
    forward = (piece.face_neighbour[idx] > piece.cell) | (piece.face_neighbour[idx] < 0)
    canonical = np.where(forward[:, None], n, -n)
    # one frame per crack plane (every face of a crack has its plane's normal)
    first, which = exact_classes(canonical)
    f1, f2 = tangent_frame(canonical[first])
    t1, t2 = f1[which], f2[which]
    p = piece.positions[piece.faces[idx]]  # (k, 3, 3)
    u = np.einsum("kcj,kj->kc", p, t1) * uv_scale
    v = np.einsum("kcj,kj->kc", p, t2) * uv_scale
    if smooth and len(idx):
        normals = crack_normals(piece.positions, piece.faces[idx], piece.face_neighbour[idx])
    else:
        normals = np.repeat(n[:, None, :], 3, axis=1)
    return normals, np.stack([u, v], axis=2)


def interior_all(pieces: list[Piece], uv_scale: float, smooth: bool = False) -> list[tuple[F64, F64]]:
    """``interior_corners`` of every piece (the same floats), the frames and UVs of all of them at
    once: one tangent frame per distinct crack orientation."""
    if not pieces:
        return []
    n_faces = np.array([len(p.faces) for p in pieces], dtype=np.int64)
    n_verts = np.array([len(p.positions) for p in pieces], dtype=np.int64)
    face_piece = np.repeat(np.arange(len(pieces)), n_faces)
    chosen = np.flatnonzero(np.concatenate([p.face_material == INTERIOR for p in pieces]))
    owner = face_piece[chosen]
    cell = np.array([p.cell for p in pieces], dtype=np.int64)[owner]
    # (np.take: a fancy row index gathers several times slower)
    n = np.take(np.concatenate([p.face_normal for p in pieces]), chosen, axis=0)
    across = np.concatenate([p.face_neighbour for p in pieces])[chosen]
    forward = (across > cell) | (across < 0)
    canonical = np.where(forward[:, None], n, -n)
    first, which = exact_classes(canonical)
    f1, f2 = tangent_frame(canonical[first])
    t1, t2 = np.take(f1, which, axis=0), np.take(f2, which, axis=0)
    positions = np.concatenate([p.positions for p in pieces])
    # the cut faces' rows, then their offsets (not every face's)
    faces = np.take(np.concatenate([p.faces for p in pieces]), chosen, axis=0).astype(np.int64, copy=False)
    faces += (np.cumsum(n_verts) - n_verts)[owner][:, None]
    p = np.take(positions, faces, axis=0)
    u = np.einsum("kcj,kj->kc", p, t1) * uv_scale
    v = np.einsum("kcj,kj->kc", p, t2) * uv_scale
    uvs = np.stack([u, v], axis=2)
    bounds = np.searchsorted(owner, np.arange(len(pieces) + 1)).tolist()
    if not smooth:
        normals = np.repeat(n[:, None, :], 3, axis=1)
        return [(normals[a:b], uvs[a:b]) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
    # noisy cracks' normals piece by piece: their sorts are cheaper small than all at once
    face_start = (np.cumsum(n_faces) - n_faces).tolist()
    out = []
    for k, piece in enumerate(pieces):
        a, b = bounds[k], bounds[k + 1]
        if a == b:
            out.append((np.repeat(n[a:b, None, :], 3, axis=1), uvs[a:b]))
            continue
        idx = chosen[a:b] - face_start[k]
        out.append((crack_normals(piece.positions, piece.faces[idx], piece.face_neighbour[idx]), uvs[a:b]))
    return out

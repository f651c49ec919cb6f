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

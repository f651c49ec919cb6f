"""A headless CPU render of the exploded pieces (painter's algorithm with Pillow)."""

from __future__ import annotations

import io

import numpy as np
from PIL import Image, ImageDraw

from .model import F64

_MAX_TRIANGLES = 150_000
BACKGROUND = (236, 238, 242)


def render_exploded(
    parts: list[tuple[F64, np.ndarray, np.ndarray]],
    offsets: list[F64],
    size: tuple[int, int] = (640, 480),
) -> bytes:
    """PNG bytes. ``parts`` = (triangles (m, 3, 3), rgb (m, 3) in 0..1, unused) per piece."""
    tris: np.ndarray = (
        np.concatenate([t + o for (t, _, _), o in zip(parts, offsets, strict=True)]) if parts else np.zeros((0, 3, 3))
    )
    rgb = np.concatenate([c for _, c, _ in parts]) if parts else np.zeros((0, 3))
    if len(tris) > _MAX_TRIANGLES:
        keep = np.linspace(0, len(tris) - 1, _MAX_TRIANGLES).astype(np.int64)
        tris, rgb = tris[keep], rgb[keep]
    img = Image.new("RGB", size, BACKGROUND)
    if len(tris):
        # view from the front-right, slightly above (y is up in glTF)
        yaw, pitch = np.radians(35.0), np.radians(-25.0)
        ry = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
        rx = np.array([[1, 0, 0], [0, np.cos(pitch), -np.sin(pitch)], [0, np.sin(pitch), np.cos(pitch)]])
        view = rx @ ry
        p = tris.reshape(-1, 3) @ view.T
        lo, hi = p.min(axis=0), p.max(axis=0)
        scale = 0.9 * min(size[0] / max(hi[0] - lo[0], 1e-12), size[1] / max(hi[1] - lo[1], 1e-12))
        centre = (lo + hi) / 2
        xy: np.ndarray = np.empty((len(p), 2))
        xy[:, 0] = (p[:, 0] - centre[0]) * scale + size[0] / 2
        xy[:, 1] = size[1] / 2 - (p[:, 1] - centre[1]) * scale
        xy = xy.reshape(-1, 3, 2)
        depth = p[:, 2].reshape(-1, 3).mean(axis=1)
        v = p.reshape(-1, 3, 3)
        n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        length = np.linalg.norm(n, axis=1)
        facing = n[:, 2] > 0
        n = n / np.maximum(length, 1e-300)[:, None]
        light = np.array([0.3, 0.5, 0.81])
        shade = 0.35 + 0.65 * np.clip(n @ light, 0, 1)
        colour = np.clip(rgb * shade[:, None] * 255, 0, 255).astype(np.uint8)
        order = np.argsort(depth, kind="stable")  # far (small z) first: camera looks down -z
        draw = ImageDraw.Draw(img)
        for k in order:
            if not facing[k] or length[k] == 0:
                continue
            c = tuple(int(x) for x in colour[k])
            draw.polygon([tuple(pt) for pt in xy[k].tolist()], fill=c, outline=c)
    buf = io.BytesIO()
    img.save(buf, format="PNG", optimize=False)
    return buf.getvalue()

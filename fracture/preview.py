"""A headless CPU render of the exploded pieces (painter's algorithm with Pillow)."""

from __future__ import annotations

import io

import numpy as np
from PIL import Image, ImageDraw

from .geometry import ragged_arange
from .model import F64

#: triangles whose screen box holds more pixels than this are filled by Pillow
_BIG_PIXELS = 24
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
    pixels = np.empty((size[1], size[0], 3), dtype=np.uint8)
    pixels[:] = BACKGROUND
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
        v = p.reshape(-1, 3, 3)
        n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        length = np.linalg.norm(n, axis=1)
        facing = (n[:, 2] > 0) & (length > 0)
        n = n / np.maximum(length, 1e-300)[:, None]
        light = np.array([0.3, 0.5, 0.81])
        shade = 0.35 + 0.65 * np.clip(n @ light, 0, 1)
        colour = np.clip(rgb * shade[:, None] * 255, 0, 255).astype(np.uint8)
        _rasterise(xy.reshape(-1, 3, 2)[facing], v[facing, :, 2], colour[facing], pixels)
    buf = io.BytesIO()
    Image.fromarray(pixels, "RGB").save(buf, format="PNG", optimize=False)
    return buf.getvalue()


def _rasterise(xy: F64, depth: F64, colour: np.ndarray, pixels: np.ndarray) -> None:
    """Fill ``pixels`` (h, w, 3) with the nearest triangle at each pixel (a z-buffer).

    xy (m, 3, 2) screen corners, depth (m, 3) larger is nearer, colour (m, 3) uint8.
    Triangles larger than a few pixels are filled by Pillow (in C) into an image of triangle
    ids, far ones first (among themselves a painter's algorithm, by mean depth); the small
    ones, which a big mesh has by the hundred thousand and which cost Pillow ~5 µs each from
    Python, are sampled at pixel centres with numpy and depth-tested per pixel against
    everything. So every triangle is drawn and none has to be thinned out (Pillow alone took
    0.8 s for 150k triangles, left holes, and needed the rest dropped).
    """
    h, w = pixels.shape[:2]
    ax, ay, bx, by, cx, cy = (np.ascontiguousarray(xy[:, i, j]) for i in range(3) for j in range(2))
    x0 = np.clip(np.ceil(np.minimum(np.minimum(ax, bx), cx) - 0.5), 0, w).astype(np.int64)
    x1 = np.clip(np.floor(np.maximum(np.maximum(ax, bx), cx) - 0.5), -1, w - 1).astype(np.int64)
    y0 = np.clip(np.ceil(np.minimum(np.minimum(ay, by), cy) - 0.5), 0, h).astype(np.int64)
    y1 = np.clip(np.floor(np.maximum(np.maximum(ay, by), cy) - 0.5), -1, h - 1).astype(np.int64)
    nx, ny = np.maximum(x1 - x0 + 1, 0), np.maximum(y1 - y0 + 1, 0)
    count = nx * ny
    # depth as a plane over the screen, per triangle: z(x, y) = zx * x + zy * y + z0
    area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    safe = np.where(area == 0, 1.0, area)
    da, db, dc = depth[:, 0], depth[:, 1], depth[:, 2]
    zx = ((db - da) * (cy - ay) - (dc - da) * (by - ay)) / safe
    zy = ((dc - da) * (bx - ax) - (db - da) * (cx - ax)) / safe
    z0 = da - zx * ax - zy * ay
    ids = np.full(h * w, -1, dtype=np.int64)
    zbuf = np.full(h * w, -np.inf)
    big = np.flatnonzero((count > _BIG_PIXELS) & (area != 0))
    if len(big):
        canvas = Image.new("I", (w, h), -1)
        draw = ImageDraw.Draw(canvas)
        far_first = big[np.argsort(depth[big].mean(axis=1), kind="stable")]
        for k, pts in zip(far_first.tolist(), xy[far_first].tolist(), strict=True):
            draw.polygon([(p[0], p[1]) for p in pts], fill=k, outline=k)
        ids = np.asarray(canvas, dtype=np.int64).reshape(-1).copy()
        hit = np.flatnonzero(ids >= 0)
        t = ids[hit]
        zbuf[hit] = zx[t] * (hit % w + 0.5) + zy[t] * (hit // w + 0.5) + z0[t]
    small = np.flatnonzero((count > 0) & (count <= _BIG_PIXELS) & (area != 0))
    if len(small):
        t = np.repeat(small, count[small])
        local = ragged_arange(count[small])
        px = x0[t] + local % nx[t]
        py = y0[t] + local // nx[t]
        fx, fy = px + 0.5, py + 0.5
        # edge functions, signed like the triangle's area: all >= 0 inside
        sg = np.sign(area[t])
        inside = ((bx[t] - ax[t]) * (fy - ay[t]) - (by[t] - ay[t]) * (fx - ax[t])) * sg >= 0
        inside &= ((cx[t] - bx[t]) * (fy - by[t]) - (cy[t] - by[t]) * (fx - bx[t])) * sg >= 0
        inside &= ((ax[t] - cx[t]) * (fy - cy[t]) - (ay[t] - cy[t]) * (fx - cx[t])) * sg >= 0
        t, pix = t[inside], (py * w + px)[inside]
        z = zx[t] * fx[inside] + zy[t] * fy[inside] + z0[t]
        order = np.lexsort((-z, pix))  # the nearest fragment of each pixel first
        pix, z, t = pix[order], z[order], t[order]
        first = np.ones(len(pix), dtype=bool)  # (no fragment at all when every centre is missed)
        first[1:] = pix[1:] != pix[:-1]
        pix, z, t = pix[first], z[first], t[first]
        nearer = z > zbuf[pix]
        ids[pix[nearer]] = t[nearer]
    drawn = np.flatnonzero(ids >= 0)
    pixels.reshape(-1, 3)[drawn] = colour[ids[drawn]]

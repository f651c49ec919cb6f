"""A headless CPU render of the exploded pieces (a z-buffer in numpy), written as a PNG."""

from __future__ import annotations

import struct
import zlib

import numpy as np

from .geometry import ragged_arange
from .model import F64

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
        # contiguous columns, corner by corner: numpy's reductions and products over the axes of
        # (n, 3) arrays are several times slower than over whole columns (and a matrix product
        # wakes BLAS threads that spin on a busy machine)
        # float32 throughout: the pieces are in the mesh's local frame, and a pixel is ~1/600 of
        # the view; the arrays of every corner move half the bytes
        wx, wy, wz = (np.ascontiguousarray(tris[:, :, k], dtype=np.float32).reshape(-1) for k in range(3))
        view = view.astype(np.float32)
        x, y, z = (view[k, 0] * wx + view[k, 1] * wy + view[k, 2] * wz for k in range(3))
        lo = [float(x.min()), float(y.min()), float(z.min())]
        hi = [float(x.max()), float(y.max()), float(z.max())]
        scale = 0.9 * min(size[0] / max(hi[0] - lo[0], 1e-12), size[1] / max(hi[1] - lo[1], 1e-12))
        # in pixels from here (Python floats keep the arrays float32), so that the normals' products
        # stay far from float32's underflow whatever the mesh's units
        x, y, z = (((c - (a + b) / 2) * scale).reshape(-1, 3) for c, a, b in zip((x, y, z), lo, hi, strict=True))
        sx = x + size[0] / 2
        sy = size[1] / 2 - y
        e1 = [c[:, 1] - c[:, 0] for c in (x, y, z)]
        e2 = [c[:, 2] - c[:, 0] for c in (x, y, z)]
        nx = e1[1] * e2[2] - e1[2] * e2[1]
        ny = e1[2] * e2[0] - e1[0] * e2[2]
        nz = e1[0] * e2[1] - e1[1] * e2[0]
        length = np.sqrt(nx * nx + ny * ny + nz * nz)
        facing = np.flatnonzero((nz > 0) & (length > 0))
        light = (0.3, 0.5, 0.81)
        lit = (nx[facing] * light[0] + ny[facing] * light[1] + nz[facing] * light[2]) / length[facing]
        shade = 0.35 + 0.65 * np.clip(lit, 0, 1)
        colour = np.clip(rgb[facing] * shade[:, None] * 255, 0, 255).astype(np.uint8)
        xy = np.stack([sx[facing], sy[facing]], axis=2)
        _rasterise(xy, z[facing], colour, pixels)
    return png_rgb(pixels)


#: zlib level of the preview's pixels: level 3 of unfiltered rows took 4.6 ms for a 640 × 480
#: preview (72 KB), where Pillow's level 1 took 10 ms (79 KB) and level 6 13 ms (57 KB)
_PNG_LEVEL = 3


def png_rgb(pixels: np.ndarray) -> bytes:
    """A PNG of ``pixels`` (h, w, 3) uint8: 8-bit RGB, every row unfiltered (filter type 0).

    Written here rather than by Pillow: the format is three chunks, and importing Pillow and its
    format plugins cost ~20 ms of every ``fracture run`` (it is still what decodes textures)."""
    h, w = pixels.shape[:2]
    raw = np.zeros((h, 1 + 3 * w), dtype=np.uint8)  # each row: its filter byte (0), then RGB
    raw[:, 1:] = pixels.reshape(h, 3 * w)
    header = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)  # 8 bits, RGB, deflate, no filter set, no interlace
    return (
        b"\x89PNG\r\n\x1a\n"
        + _chunk(b"IHDR", header)
        + _chunk(b"IDAT", zlib.compress(raw.tobytes(), _PNG_LEVEL))
        + _chunk(b"IEND", b"")
    )


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def _rasterise(xy: F64, depth: F64, colour: np.ndarray, pixels: np.ndarray) -> None:
    """Fill ``pixels`` (h, w, 3) with the nearest triangle at each pixel centre (a z-buffer).

    xy (m, 3, 2) screen corners, depth (m, 3) larger is nearer, colour (m, 3) uint8.
    Every triangle, large or a fraction of a pixel, becomes the spans of pixel centres it covers
    on each row it crosses (the three edge functions bound x on a row), so all of it is numpy
    over the triangles at once; the nearest fragment of each pixel wins, through a z-buffer of
    maxima. (Pillow's polygons, one Python call each, took 0.16 s
    for the 13k large cut faces of a 320k-triangle sphere in 100 pieces.)
    """
    h, w = pixels.shape[:2]
    ax, ay, bx, by, cx, cy = (np.ascontiguousarray(xy[:, i, j]) for i in range(3) for j in range(2))
    area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    keep = np.flatnonzero(area != 0)
    ax, ay, bx, by, cx, cy, area = ax[keep], ay[keep], bx[keep], by[keep], cx[keep], cy[keep], area[keep]
    # rows whose centre (y + 0.5) lies in the triangle's y-range
    y0 = np.clip(np.ceil(np.minimum(np.minimum(ay, by), cy) - 0.5), 0, h).astype(np.int64)
    y1 = np.clip(np.floor(np.maximum(np.maximum(ay, by), cy) - 0.5), -1, h - 1).astype(np.int64)
    rows = np.maximum(y1 - y0 + 1, 0)
    t = np.repeat(np.arange(len(keep)), rows)
    row_y = y0[t] + ragged_arange(rows)
    yc = row_y.astype(xy.dtype) + np.float32(0.5)
    # on a row, edge (p -> q) keeps the side where s * ((qx - px) * (yc - py) - (qy - py) * (x - px)) >= 0.
    # Each edge's terms are made per triangle (sign is ±1: its products are exact) and gathered
    # once per row; the row's bound is the same floats as from the per-row products
    sign = np.sign(area)
    lo = np.full(len(t), -np.inf, dtype=xy.dtype)
    hi = np.full(len(t), np.inf, dtype=xy.dtype)
    bound = np.empty(len(t), dtype=xy.dtype)
    for px, py, qx, qy in ((ax, ay, bx, by), (bx, by, cx, cy), (cx, cy, ax, ay)):
        dy = qy - py
        slope = (-dy * sign)[t]  # coefficient of x
        rest = (qx - px)[t] * (yc - py[t])
        rest += (dy * px)[t]
        rest *= sign[t]
        with np.errstate(divide="ignore", invalid="ignore"):
            np.divide(-rest, slope, out=bound)
        np.maximum(lo, bound, out=lo, where=slope > 0)
        np.minimum(hi, bound, out=hi, where=slope < 0)
        hi[(slope == 0) & (rest < 0)] = -np.inf  # a flat edge the row lies outside of
    x0 = np.clip(np.ceil(lo - 0.5), 0, w).astype(np.int64)
    x1 = np.clip(np.floor(hi - 0.5), -1, w - 1).astype(np.int64)
    span = np.maximum(x1 - x0 + 1, 0)
    frag = np.repeat(np.arange(len(t)), span)
    if len(frag) == 0:
        return
    px_ = x0[frag] + ragged_arange(span)
    # depth as a plane over the screen, per triangle: z(x, y) = zx * x + zy * y + z0, its y and
    # constant terms taken per row (each fragment's sum in the same order: zx x, + zy y, + z0)
    da, db, dc = (depth[keep, i] for i in range(3))
    zx = ((db - da) * (cy - ay) - (dc - da) * (by - ay)) / area
    zy = ((dc - da) * (bx - ax) - (db - da) * (cx - ax)) / area
    z0 = da - zx * ax - zy * ay
    z = zx[t][frag] * (px_.astype(xy.dtype) + np.float32(0.5))
    z += (zy[t] * yc)[frag]
    z += z0[t][frag]
    pix = (row_y * w)[frag] + px_
    # the nearest fragment of each pixel wins (ties: the one drawn last, the same in every process)
    zbuf = np.full(h * w, -np.inf, dtype=z.dtype)
    np.maximum.at(zbuf, pix, z)
    won = np.flatnonzero(z >= zbuf[pix])
    # the winners' triangles by pixel, then one gather of their colours: assigning 3-byte rows
    # for every winning fragment was a fifth of the rasteriser
    owner = np.full(h * w, -1, dtype=np.int64)
    owner[pix[won]] = keep[t[frag[won]]]
    drawn = np.flatnonzero(owner >= 0)
    pixels.reshape(-1, 3)[drawn] = colour[owner[drawn]]

"""Helpers for the browser tests (pixels of screenshots, multipart bodies, test meshes)."""

from __future__ import annotations

import email.parser
import email.policy
import io
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
ASSETS = Path(os.environ.get("FRACTURE_ASSETS_DIR", ROOT.parent / "shared" / "assets"))
API_KEY = "web-test-key-0123456789abcdef"
#: limits of the ``limited_service`` fixture: 100 KiB uploads, 1,000 triangles, 40 pieces
LIMITED_UPLOAD_BYTES = 100 * 1024
LIMITED_TRIANGLES = 1000
LIMITED_PIECES = 40

# The page's 3D view background (viewer.js BACKGROUND), to tell a drawn canvas from an empty one.
VIEW_BACKGROUND = (0x1B, 0x1F, 0x27)


def canvas_stats(png: bytes) -> tuple[float, tuple[int, int, int]]:
    """(fraction of pixels that are not the view background, the corner pixel) of a screenshot."""
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    diff = np.abs(img - np.array(VIEW_BACKGROUND)).sum(axis=2) > 30
    corner = tuple(int(x) for x in img[2, 2])
    return float(diff.mean()), corner  # type: ignore[return-value]


def assert_drawn(png: bytes, what: str) -> None:
    coverage, _ = canvas_stats(png)
    assert coverage > 0.02, f"{what}: the canvas is blank ({coverage:.1%} of pixels differ from the background)"
    assert coverage < 0.98, f"{what}: the background is not visible ({coverage:.1%} differ)"


def assert_no_sideways_scroll(page: Any, width: int) -> None:
    """Neither the page nor any scrolling box in it (the pieces table) scrolls horizontally."""
    assert page.evaluate("document.documentElement.scrollWidth") <= width, "the page scrolls sideways"
    scrollers = page.evaluate("""() => [...document.querySelectorAll('body *')]
        .filter((e) => e.offsetParent !== null && e.scrollWidth > e.clientWidth + 1
                       && ['auto', 'scroll'].includes(getComputedStyle(e).overflowX))
        .map((e) => `${e.id || e.className || e.tagName}: ${e.scrollWidth} > ${e.clientWidth}`)""")
    assert scrollers == [], f"boxes that scroll sideways at {width} px: {scrollers}"


def image_difference(a: bytes, b: bytes) -> float:
    """Fraction of pixels that differ between two same-sized screenshots."""
    from PIL import Image

    ia = np.asarray(Image.open(io.BytesIO(a)).convert("RGB")).astype(int)
    ib = np.asarray(Image.open(io.BytesIO(b)).convert("RGB")).astype(int)
    if ia.shape != ib.shape:
        return 1.0
    return float((np.abs(ia - ib).sum(axis=2) > 30).mean())


def multipart_fields(content_type: str, body: bytes) -> dict[str, bytes]:
    """The parts of a multipart/form-data body, by field name."""
    message = email.parser.BytesParser(policy=email.policy.HTTP).parsebytes(
        b"Content-Type: " + content_type.encode() + b"\r\n\r\n" + body
    )
    fields = {}
    for part in message.iter_parts():
        name = part.get_param("name", header="content-disposition")
        fields[str(name)] = part.get_payload(decode=True) or b""
    return fields


def request_options(request: Any) -> dict[str, Any]:
    """The ``options`` JSON of an intercepted ``POST /v1/fractures`` (Playwright Request)."""
    fields = multipart_fields(request.headers["content-type"], request.post_data_buffer or b"")
    return json.loads(fields["options"])


def open_box_glb(path: Path) -> Path:
    """A unit box with one triangle removed (one hole, three open edges), as GLB."""
    import trimesh

    box = trimesh.creation.box()
    box.update_faces(np.arange(len(box.faces)) != 0)
    box.remove_unreferenced_vertices()
    path.write_bytes(box.export(file_type="glb"))
    return path


def surface_distance(mesh: Any, point: list[float]) -> float:
    """Distance from ``point`` to the nearest triangle of a trimesh (no rtree needed)."""
    import trimesh

    triangles = mesh.triangles
    closest = trimesh.triangles.closest_point(triangles, np.repeat([point], len(triangles), axis=0))
    return float(np.linalg.norm(closest - np.asarray(point), axis=1).min())


def sphere_glb(path: Path, subdivisions: int) -> Path:
    """An icosphere (20·4^n triangles) as GLB."""
    import trimesh

    path.write_bytes(trimesh.creation.icosphere(subdivisions=subdivisions).export(file_type="glb"))
    return path


def draco_glb(path: Path) -> Path:
    """A box GLB whose primitive says it is Draco-compressed (``KHR_draco_mesh_compression`` in
    ``extensionsRequired``), as exporters write it. The shared assets hold no Draco sample, and
    only the declaration matters: a reader that cannot decode Draco must refuse the file."""
    import struct

    import trimesh

    glb = trimesh.creation.box().export(file_type="glb")
    json_len = struct.unpack_from("<I", glb, 12)[0]
    doc = json.loads(glb[20 : 20 + json_len])
    rest = glb[20 + json_len :]  # the BIN chunk, unchanged
    ext = "KHR_draco_mesh_compression"
    doc["extensionsUsed"] = [*doc.get("extensionsUsed", []), ext]
    doc["extensionsRequired"] = [*doc.get("extensionsRequired", []), ext]
    for mesh in doc["meshes"]:
        for prim in mesh["primitives"]:
            prim.setdefault("extensions", {})[ext] = {"bufferView": 0, "attributes": {"POSITION": 0}}
    text = json.dumps(doc, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    body = struct.pack("<II", len(text), 0x4E4F534A) + text + rest
    path.write_bytes(b"glTF" + struct.pack("<II", 2, 12 + len(body)) + body)
    return path

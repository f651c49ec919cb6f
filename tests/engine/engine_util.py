"""Shared helpers for the engine tests (imported by the test modules; conftest.py sets up the path).

Everything here is deliberately independent of ``fracture.validate``/``fracture.io``:
meshes are written to GLB by a small writer of our own, piece GLBs are read back by a
small reader of our own, and welding, edge counting, volumes and point-in-solid
(generalized winding numbers) are reimplemented with plain numpy.
"""

from __future__ import annotations

import io
import json
import struct
import sys
import zipfile
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
# Import the working tree's engine even when the installed editable finder is stale.
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import fracture  # noqa: E402

KHRONOS = REPO.parent / "shared" / "assets" / "khronos"
if not KHRONOS.is_dir():
    KHRONOS = Path("/work/shared/assets/khronos")
VALIDATOR = REPO / "tests" / "tools" / "validate_gltf.mjs"
VALIDATOR_MODULES = REPO / "tests" / "tools" / "node_modules" / "gltf-validator"

#: closed Khronos assets the invariants run on (no repair needed)
CLOSED_KHRONOS = ["Duck", "Fox", "CesiumMan", "BoxTextured", "Box", "AnimatedMorphSphere"]

FAST_OUTPUT = {"scene": False, "preview": False}


def khronos(name: str) -> Path:
    """Path of a Khronos sample asset, skipping the test when the shared assets are missing."""
    for candidate in (KHRONOS / f"{name}.glb", KHRONOS / f"{name}.gltf", KHRONOS / name / f"{name}.gltf"):
        if candidate.is_file():
            return candidate
    pytest.skip(f"Khronos asset {name} not available (no ../shared/assets/khronos)")


# --------------------------------------------------------------------------------------
# A minimal GLB writer (core glTF 2.0, one mesh, one node)
# --------------------------------------------------------------------------------------


def make_glb(
    positions: np.ndarray,
    faces: np.ndarray,
    *,
    uvs: np.ndarray | None = None,
    normals: np.ndarray | None = None,
    doc_patch: dict[str, Any] | None = None,
    prim_patch: dict[str, Any] | None = None,
) -> bytes:
    """A GLB holding one triangle primitive; ``*_patch`` dicts are merged into the JSON."""
    positions = np.ascontiguousarray(positions, dtype="<f4")
    idx = np.ascontiguousarray(np.asarray(faces).reshape(-1), dtype="<u4")
    binary = bytearray()
    views: list[dict[str, Any]] = []
    accessors: list[dict[str, Any]] = []

    def add(data: bytes, acc: dict[str, Any], target: int) -> int:
        while len(binary) % 4:
            binary.append(0)
        views.append({"buffer": 0, "byteOffset": len(binary), "byteLength": len(data), "target": target})
        binary.extend(data)
        acc["bufferView"] = len(views) - 1
        accessors.append(acc)
        return len(accessors) - 1

    finite = positions[np.isfinite(positions).all(axis=1)]
    pos_acc: dict[str, Any] = {"componentType": 5126, "count": len(positions), "type": "VEC3"}
    if len(finite):
        pos_acc["min"] = finite.min(axis=0).tolist()
        pos_acc["max"] = finite.max(axis=0).tolist()
    attrs = {"POSITION": add(positions.tobytes(), pos_acc, 34962)}
    if normals is not None:
        n = np.ascontiguousarray(normals, dtype="<f4")
        attrs["NORMAL"] = add(n.tobytes(), {"componentType": 5126, "count": len(n), "type": "VEC3"}, 34962)
    if uvs is not None:
        t = np.ascontiguousarray(uvs, dtype="<f4")
        attrs["TEXCOORD_0"] = add(t.tobytes(), {"componentType": 5126, "count": len(t), "type": "VEC2"}, 34962)
    ind = add(idx.tobytes(), {"componentType": 5125, "count": len(idx), "type": "SCALAR"}, 34963)
    while len(binary) % 4:
        binary.append(0)
    prim: dict[str, Any] = {"attributes": attrs, "indices": ind, "mode": 4, "material": 0}
    prim.update(prim_patch or {})
    doc: dict[str, Any] = {
        "asset": {"version": "2.0", "generator": "fracture-tests"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [prim]}],
        "materials": [{"name": "outer", "pbrMetallicRoughness": {"baseColorFactor": [0.5, 0.6, 0.7, 1.0]}}],
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": len(binary)}],
    }
    doc.update(doc_patch or {})
    return glb_from_parts(doc, bytes(binary))


def glb_from_parts(doc: dict[str, Any], binary: bytes) -> bytes:
    payload = json.dumps(doc, separators=(",", ":")).encode()
    payload += b" " * ((4 - len(payload) % 4) % 4)
    binary = binary + b"\0" * ((4 - len(binary) % 4) % 4)
    total = 12 + 8 + len(payload) + (8 + len(binary) if binary else 0)
    out = struct.pack("<4sII", b"glTF", 2, total) + struct.pack("<II", len(payload), 0x4E4F534A) + payload
    if binary:
        out += struct.pack("<II", len(binary), 0x004E4942) + binary
    return out


def glb_parts(data: bytes) -> tuple[dict[str, Any], bytes]:
    """(JSON document, BIN chunk) of a GLB."""
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    assert magic == b"glTF" and version == 2 and length == len(data)
    doc: dict[str, Any] = {}
    binary = b""
    off = 12
    while off < length:
        n, kind = struct.unpack_from("<II", data, off)
        chunk = data[off + 8 : off + 8 + n]
        if kind == 0x4E4F534A:
            doc = json.loads(chunk)
        elif kind == 0x004E4942:
            binary = chunk
        off += 8 + n
    return doc, binary


# --------------------------------------------------------------------------------------
# A minimal GLB reader (enough for the engine's piece files: float32 / uint16 / uint32)
# --------------------------------------------------------------------------------------

_DTYPES = {5121: "<u1", 5123: "<u2", 5125: "<u4", 5126: "<f4"}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}


@dataclass
class Prim:
    positions: np.ndarray  # (n, 3) float64, world space (node translation added)
    faces: np.ndarray  # (m, 3) int64
    normals: np.ndarray | None
    uvs: np.ndarray | None
    material: str


@dataclass
class GlbMesh:
    prims: list[Prim] = field(default_factory=list)
    doc: dict[str, Any] = field(default_factory=dict)

    def soup(self, material: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        """All (or one material's) triangles concatenated: (positions, faces)."""
        pos, fac, n = [], [], 0
        for p in self.prims:
            if material is not None and p.material != material:
                continue
            pos.append(p.positions)
            fac.append(p.faces + n)
            n += len(p.positions)
        if not pos:
            return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
        return np.vstack(pos), np.vstack(fac)


def read_glb(data: bytes, offset: np.ndarray | None = None) -> GlbMesh:
    """Every triangle primitive of every node of the default scene (node translations only: the engine
    writes no others; its collision-shape nodes are in no scene)."""
    doc, binary = glb_parts(data)

    def accessor(i: int) -> np.ndarray:
        acc = doc["accessors"][i]
        view = doc["bufferViews"][acc["bufferView"]]
        width = _WIDTH[acc["type"]]
        dtype = np.dtype(_DTYPES[acc["componentType"]])
        start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
        stride = view.get("byteStride", 0)
        assert not stride or stride == dtype.itemsize * width, "interleaved data not expected"
        arr = np.frombuffer(binary, dtype=dtype, count=acc["count"] * width, offset=start)
        return arr.reshape(acc["count"], width)

    mats = doc.get("materials", [])
    out = GlbMesh(doc=doc)
    nodes = doc.get("nodes", [])
    walk = [(i, np.zeros(3)) for i in doc["scenes"][doc.get("scene", 0)]["nodes"]] if doc.get("scenes") else []
    while walk:
        index, parent = walk.pop(0)
        node = nodes[index]
        assert set(node) <= {"name", "mesh", "translation", "extras", "extensions", "children"}, node
        t = parent + np.asarray(node.get("translation", [0.0, 0.0, 0.0]), dtype=np.float64)
        walk.extend((c, t) for c in node.get("children", []))
        if "mesh" not in node:
            continue
        if offset is not None:
            t = t + offset
        for prim in doc["meshes"][node["mesh"]]["primitives"]:
            assert prim.get("mode", 4) == 4
            attrs = prim["attributes"]
            pos = accessor(attrs["POSITION"]).astype(np.float64) + t
            faces = accessor(prim["indices"]).astype(np.int64).reshape(-1, 3)
            normals = accessor(attrs["NORMAL"]).astype(np.float64) if "NORMAL" in attrs else None
            uvs = accessor(attrs["TEXCOORD_0"]).astype(np.float64) if "TEXCOORD_0" in attrs else None
            name = mats[prim["material"]].get("name", "") if "material" in prim else ""
            out.prims.append(Prim(pos, faces, normals, uvs, name))
    return out


@dataclass
class Unzipped:
    files: dict[str, bytes]
    manifest: dict[str, Any]
    pieces: list[GlbMesh]


def unzip_result(zip_bytes: bytes) -> Unzipped:
    """The zip's files, its manifest and every piece GLB read back at its offset."""
    with zipfile.ZipFile(io.BytesIO(zip_bytes)) as zf:
        files = {n: zf.read(n) for n in zf.namelist()}
    manifest = json.loads(files["manifest.json"])
    pieces = [read_glb(files[p["file"]], np.asarray(p["offset"], dtype=np.float64)) for p in manifest["pieces"]]
    return Unzipped(files, manifest, pieces)


# --------------------------------------------------------------------------------------
# Geometry helpers (independent reimplementations)
# --------------------------------------------------------------------------------------


def weld(positions: np.ndarray, faces: np.ndarray, decimals: int | None = None) -> np.ndarray:
    """Faces re-indexed onto unique positions (exact, or rounded to ``decimals``)."""
    key = positions if decimals is None else np.round(positions, decimals)
    _, inverse = np.unique(key, axis=0, return_inverse=True)
    return inverse.reshape(-1)[faces]


@dataclass
class EdgeStats:
    edges: int
    boundary: int  # used by one face
    nonmanifold: int  # used by more than two faces
    misoriented: int  # used by two faces in the same direction
    degenerate_faces: int

    @property
    def closed_manifold(self) -> bool:
        return self.boundary == 0 and self.nonmanifold == 0 and self.misoriented == 0


def edge_stats(welded_faces: np.ndarray) -> EdgeStats:
    f = np.asarray(welded_faces, dtype=np.int64)
    degenerate = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
    d = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    d = d[d[:, 0] != d[:, 1]]
    und = np.sort(d, axis=1)
    keys, inv, counts = np.unique(und, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    forward = np.bincount(inv, weights=(d[:, 0] < d[:, 1]).astype(float), minlength=len(keys))
    return EdgeStats(
        edges=len(keys),
        boundary=int((counts == 1).sum()),
        nonmanifold=int((counts > 2).sum()),
        misoriented=int(((counts == 2) & (forward != 1)).sum()),
        degenerate_faces=int(degenerate.sum()),
    )


def volume(positions: np.ndarray, faces: np.ndarray) -> float:
    t = np.asarray(positions, dtype=np.float64)[faces]
    return float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6.0)


def winding_number(V: np.ndarray, F: np.ndarray, P: np.ndarray, chunk: int = 1 << 21) -> np.ndarray:
    """Generalized winding number of the triangle mesh (V, F) at the points P."""
    T = np.asarray(V, dtype=np.float64)[F]
    out = np.zeros(len(P))
    step = max(1, chunk // max(1, len(F)))
    for s in range(0, len(P), step):
        p = P[s : s + step]
        a = T[None, :, 0, :] - p[:, None, :]
        b = T[None, :, 1, :] - p[:, None, :]
        c = T[None, :, 2, :] - p[:, None, :]
        la, lb, lc = (np.linalg.norm(x, axis=2) for x in (a, b, c))
        det = np.einsum("ijk,ijk->ij", a, np.cross(b, c))
        den = (
            la * lb * lc
            + np.einsum("ijk,ijk->ij", a, b) * lc
            + np.einsum("ijk,ijk->ij", b, c) * la
            + np.einsum("ijk,ijk->ij", c, a) * lb
        )
        out[s : s + step] = np.arctan2(det, den).sum(axis=1) / (2.0 * np.pi)
    return out


def points_inside(V: np.ndarray, F: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """``count`` random points inside the closed mesh (V, F).

    Candidates are drawn in the bounding box and pre-filtered with the engine's fast
    ray-parity test (only for speed); every kept point is then confirmed independently
    by its generalized winding number.
    """
    from fracture.inside import InsideTest

    test = InsideTest(np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64))
    lo, hi = V.min(axis=0), V.max(axis=0)
    kept: list[np.ndarray] = []
    n = 0
    for _ in range(100):
        cand = lo + rng.random((max(1024, 8 * count), 3)) * (hi - lo)
        cand = cand[test(cand)][: 2 * (count - n)]
        sel = cand[winding_number(V, F, cand) > 0.5]
        kept.append(sel)
        n += len(sel)
        if n >= count:
            break
    return np.vstack(kept)[:count]


def closest_triangles(V: np.ndarray, F: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For points on the surface (V, F): the triangle each lies in, and its distance to that plane.

    A triangle qualifies when the point's projection onto its plane falls inside it; of those
    the nearest plane wins (inf distance when none qualifies).
    """
    T = np.asarray(V, dtype=np.float64)[F]
    n = np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    best = np.zeros(len(P), dtype=np.int64)
    dist = np.full(len(P), np.inf)
    step = max(1, (1 << 20) // max(1, len(F)))
    for s in range(0, len(P), step):
        p = P[s : s + step]
        d = np.abs(np.einsum("tj,ptj->pt", n, p[:, None, :] - T[None, :, 0]))  # (k, m)
        w = _bary_many(T, p[:, None, :])  # of the orthogonal projection onto each plane
        ok = w.min(axis=2) >= -1e-6
        d = np.where(ok, d, np.inf)
        best[s : s + step] = np.argmin(d, axis=1)
        dist[s : s + step] = d[np.arange(len(p)), best[s : s + step]]
    return best, dist


def _bary_many(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Barycentric coordinates (k, m, 3) of points p (k, m, 3) projected into triangles T (m, 3, 3)."""
    a, b, c = T[None, :, 0], T[None, :, 1], T[None, :, 2]
    v0, v1, v2 = b - a, c - a, p - a
    d00 = np.einsum("...j,...j->...", v0, v0)
    d01 = np.einsum("...j,...j->...", v0, v1)
    d11 = np.einsum("...j,...j->...", v1, v1)
    d20 = np.einsum("...j,...j->...", v2, v0)
    d21 = np.einsum("...j,...j->...", v2, v1)
    den = d00 * d11 - d01 * d01
    with np.errstate(divide="ignore", invalid="ignore"):
        v = (d11 * d20 - d01 * d21) / den
        w = (d00 * d21 - d01 * d20) / den
    out = np.stack([1 - v - w, v, w], axis=-1)
    return np.where(np.isfinite(out), out, -np.inf)


def barycentric(tri: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Barycentric coordinates (n, 3) of points p (n, 3) w.r.t. triangles tri (n, 3, 3)."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    v0, v1, v2 = b - a, c - a, p - a
    d00 = np.einsum("ij,ij->i", v0, v0)
    d01 = np.einsum("ij,ij->i", v0, v1)
    d11 = np.einsum("ij,ij->i", v1, v1)
    d20 = np.einsum("ij,ij->i", v2, v0)
    d21 = np.einsum("ij,ij->i", v2, v1)
    den = d00 * d11 - d01 * d01
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    return np.stack([1 - v - w, v, w], axis=1)


# --------------------------------------------------------------------------------------
# Generated test meshes
# --------------------------------------------------------------------------------------


@dataclass
class TestMesh:
    name: str
    positions: np.ndarray
    faces: np.ndarray
    uvs: np.ndarray | None
    glb: bytes

    __test__ = False  # not a pytest class

    @property
    def volume(self) -> float:
        return volume(self.positions, self.faces)


def cup_with_post(scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """An open cup (2 × 2 × 1, no top) whose bottom has a hollow post rising through the rim (to 1.5).

    One body, consistently wound, one hole (the rim, 4 edges). Any flat fill of the rim crosses
    the post's walls: with repair the closed surface would intersect itself.
    """
    outer = [(0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0)]
    inner = [(0.7, 0.75), (1.15, 0.75), (1.15, 1.3), (0.7, 1.3)]  # off-centre: no grazing contacts
    v = np.array(
        [(x, y, 0.0) for x, y in outer]
        + [(x, y, 1.0) for x, y in outer]
        + [(x, y, 0.0) for x, y in inner]
        + [(x, y, 1.5) for x, y in inner]
    )
    o, t, i, p = 0, 4, 8, 12
    quads = []
    for k in range(4):
        n = (k + 1) % 4
        quads += [(o + k, o + n, t + n, t + k), (o + n, o + k, i + k, i + n), (i + n, i + k, p + k, p + n)]
    quads.append((p + 3, p + 2, p + 1, p))
    faces = np.array([tri for a, b, c, d in quads for tri in ((a, b, c), (a, c, d))])
    return v * scale, faces


def c_cup_with_post() -> tuple[np.ndarray, np.ndarray]:
    """A C-shaped block (3 × 3 × 1 less a 2 × 1 notch) on a plate, its top open, a post rising in the notch.

    One body, one hole (the C's rim, a simple but not star-shaped polygon at z = 1). A fan from the
    rim's centroid (which lies in the notch, inside the post) folds over the notch and crosses the
    post; a fill in the rim's plane covers only the C and crosses nothing. Closed, its volume is 12.
    """
    import manifold3d as m3d

    c = [(0, 0), (3, 0), (3, 1), (1, 1), (1, 2), (3, 2), (3, 3), (0, 3)]
    block = m3d.CrossSection([np.array(c, dtype=np.float64)]).extrude(1.0)
    plate = m3d.Manifold.cube([3.0, 3.0, 0.5]).translate([0.0, 0.0, -0.5])
    post = m3d.Manifold.cube([0.5, 0.5, 2.5]).translate([1.5, 1.25, -0.5])
    mesh = (block + plate + post).to_mesh()
    v = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3]
    f = np.asarray(mesh.tri_verts, dtype=np.int64).reshape(-1, 3)
    return v, f[~np.all(v[f][:, :, 2] == 1.0, axis=1)]


def uv_sphere(radius: float = 1.0, n_u: int = 32, n_v: int = 16) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A latitude/longitude sphere with a UV seam at u = 0/1 and one pole vertex per column."""
    pos, uv = [], []
    for j in range(n_v + 1):
        theta = np.pi * j / n_v
        for i in range(n_u + 1):
            # at the poles put u in the middle of the column so the pole triangle's UVs are sane
            u = (i + 0.5) / n_u if j in (0, n_v) else i / n_u
            phi = 2 * np.pi * (i % n_u) / n_u
            if j in (0, n_v):
                pos.append((0.0, 0.0, radius * np.cos(theta)))
            else:
                pos.append(
                    (radius * np.sin(theta) * np.cos(phi), radius * np.sin(theta) * np.sin(phi), radius * np.cos(theta))
                )
            uv.append((u, j / n_v))
    faces = []
    w = n_u + 1
    for j in range(n_v):
        for i in range(n_u):
            a, b, c, d = j * w + i, j * w + i + 1, (j + 1) * w + i, (j + 1) * w + i + 1
            if j != 0:
                faces.append((a, c, b))  # outward: z decreases with j
            if j != n_v - 1:
                faces.append((b, c, d))
    return np.asarray(pos), np.asarray(faces, dtype=np.int64), np.asarray(uv)


def tree_mesh() -> tuple[np.ndarray, np.ndarray]:
    """Trunk + three branches + canopy sphere, one manifold3d union (like ../shared/peers)."""
    import manifold3d as m3d

    seg = 16
    parts = [m3d.Manifold.cylinder(1.2, 0.12, 0.09, seg)]
    for z0, ang, tilt, length in [(0.55, 0.0, 50.0, 0.6), (0.75, 120.0, 45.0, 0.55), (0.95, 240.0, 40.0, 0.5)]:
        br = m3d.Manifold.cylinder(length, 0.06, 0.04, seg)
        parts.append(br.rotate((0.0, tilt, 0.0)).rotate((0.0, 0.0, ang)).translate((0.0, 0.0, z0)))
    parts.append(m3d.Manifold.sphere(0.45, 24).translate((0.0, 0.0, 1.45)))
    u = parts[0]
    for p in parts[1:]:
        u = u + p
    mesh = u.translate((0.0, 0.0, -0.95)).to_mesh()
    v = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3]
    f = np.asarray(mesh.tri_verts, dtype=np.int64)
    return v, f


@cache
def generated(name: str) -> TestMesh:
    import trimesh

    uvs = None
    if name == "cube":
        m = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
        v, f = np.asarray(m.vertices), np.asarray(m.faces)
    elif name == "sphere":
        v, f, uvs = uv_sphere()
    elif name == "torus":
        m = trimesh.creation.torus(major_radius=1.0, minor_radius=0.35, major_sections=32, minor_sections=16)
        v, f = np.asarray(m.vertices), np.asarray(m.faces)
    elif name == "tree":
        v, f = tree_mesh()
    else:
        raise KeyError(name)
    # positions go through float32 in the GLB: keep the reference in the same precision
    v = np.asarray(v, dtype=np.float32).astype(np.float64)
    return TestMesh(name, v, np.asarray(f, dtype=np.int64), uvs, make_glb(v, f, uvs=uvs))


GENERATED = ["cube", "sphere", "torus", "tree"]


def run(source: Any, **options: Any) -> tuple[fracture.FractureResult, Unzipped]:
    """Fracture and read the zip back."""
    result = fracture.fracture(source, options)
    return result, unzip_result(result.zip_bytes())


@dataclass
class Reference:
    """The input as the tests see it: world-space triangles, UVs (glTF convention) and volume."""

    name: str
    source: Any  # what is passed to fracture.fracture
    positions: np.ndarray
    faces: np.ndarray
    uvs: np.ndarray | None

    @property
    def volume(self) -> float:
        return volume(self.positions, self.faces)

    @property
    def extent(self) -> float:
        return float(np.ptp(self.positions, axis=0).max())


@cache
def khronos_reference(name: str) -> Reference:
    """A Khronos asset read by trimesh (not by the engine's loader): transforms applied."""
    import trimesh

    path = khronos(name)
    scene = trimesh.load(str(path), process=False)
    meshes = scene.dump() if isinstance(scene, trimesh.Scene) else [scene]
    pos, fac, uv, n = [], [], [], 0
    has_uv = True
    for m in meshes:
        pos.append(np.asarray(m.vertices, dtype=np.float64))
        fac.append(np.asarray(m.faces, dtype=np.int64) + n)
        n += len(m.vertices)
        u = getattr(m.visual, "uv", None)
        if u is None:
            has_uv = False
        else:
            u = np.asarray(u, dtype=np.float64).copy()
            u[:, 1] = 1.0 - u[:, 1]  # trimesh flips V to OpenGL's convention; glTF's is top-down
            uv.append(u)
    return Reference(name, path, np.vstack(pos), np.vstack(fac), np.vstack(uv) if has_uv and uv else None)


@cache
def interior_pool(name: str, count: int = 1000) -> np.ndarray:
    """A fixed pool of random points inside a reference mesh (tests draw their samples from it)."""
    ref = reference(name)
    return points_inside(ref.positions, ref.faces, count, np.random.default_rng(12345))


def generated_reference(name: str) -> Reference:
    m = generated(name)
    return Reference(name, m.glb, m.positions, m.faces, m.uvs)


def reference(name: str) -> Reference:
    return generated_reference(name) if name in GENERATED else khronos_reference(name)

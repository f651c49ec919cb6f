"""glTF 2.0 reader: GLB, .gltf with embedded or side-car buffers, bytes in, ``Asset`` out.

We read glTF ourselves rather than through trimesh because we need what its
``force="mesh"`` path drops: every node instance (also EXT_mesh_gpu_instancing),
triangle strips and fans, the original texture bytes, and a typed error naming
the accessor when a file lies about its sizes.
"""

from __future__ import annotations

import base64
import json
import struct
from collections.abc import Callable
from typing import Any

import numpy as np

from ..errors import NoMeshError, UnreadableFileError, UnsupportedFeatureError
from ..model import F64, Asset, Image, Material, Primitive

GLB_MAGIC = b"glTF"
_CHUNK_JSON = 0x4E4F534A
_CHUNK_BIN = 0x004E4942

_COMPONENT = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_NORMALIZE = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_UNSUPPORTED_EXTENSIONS = {
    "KHR_draco_mesh_compression": "Draco-compressed geometry",
    "EXT_meshopt_compression": "meshopt-compressed buffers",
}
_TEXTURE_SLOTS = ("normalTexture", "occlusionTexture", "emissiveTexture")

Resolver = Callable[[str], bytes]


def split_glb(data: bytes) -> tuple[dict[str, Any], bytes]:
    """The JSON document and the BIN chunk of a GLB container."""
    if len(data) < 20:
        raise UnreadableFileError(f"GLB file is truncated: {len(data)} bytes, a header needs 20")
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    if magic != GLB_MAGIC:
        raise UnreadableFileError("not a GLB file: bad magic")
    if version != 2:
        raise UnsupportedFeatureError(f"GLB version {version} is not supported (only glTF 2.0)")
    if length > len(data):
        raise UnreadableFileError(
            f"GLB file is truncated: header declares {length} bytes, file has {len(data)}",
            declared=length,
            actual=len(data),
        )
    doc: dict[str, Any] | None = None
    binary = b""
    offset = 12
    while offset + 8 <= length:
        chunk_len, chunk_type = struct.unpack_from("<II", data, offset)
        start, end = offset + 8, offset + 8 + chunk_len
        if end > length:
            raise UnreadableFileError(f"GLB chunk at byte {offset} runs past the end of the file")
        if chunk_type == _CHUNK_JSON and doc is None:
            doc = _parse_json(data[start:end])
        elif chunk_type == _CHUNK_BIN and not binary:
            binary = data[start:end]
        offset = end
    if doc is None:
        raise UnreadableFileError("GLB file has no JSON chunk")
    return doc, binary


def _parse_json(raw: bytes) -> dict[str, Any]:
    try:
        doc = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UnreadableFileError(f"glTF JSON is not valid: {exc}") from None
    if not isinstance(doc, dict):
        raise UnreadableFileError("glTF JSON must be an object")
    return doc


def load_gltf(data: bytes, resolve: Resolver | None = None, *, is_glb: bool | None = None) -> Asset:
    """Read a GLB or .gltf document. ``resolve`` maps a relative URI to its bytes."""
    if is_glb is None:
        is_glb = data[:4] == GLB_MAGIC
    if is_glb:
        doc, binary = split_glb(data)
    else:
        doc, binary = _parse_json(data), b""
    try:
        return _Reader(doc, binary, resolve).read()
    except (KeyError, IndexError, TypeError, ValueError, AttributeError) as exc:
        # A structurally broken document: name what we tripped over, never a traceback.
        raise UnreadableFileError(f"glTF document is inconsistent: {type(exc).__name__}: {exc}") from None


def _quat_matrix(q: Any) -> F64:
    x, y, z, w = (float(v) for v in q)
    n = x * x + y * y + z * z + w * w
    s = 2.0 / n if n > 0 else 0.0
    return np.array(
        [
            [1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w)],
            [s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w)],
            [s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y)],
        ]
    )


def trs_matrix(t: Any = (0, 0, 0), r: Any = (0, 0, 0, 1), s: Any = (1, 1, 1)) -> F64:
    m = np.eye(4)
    m[:3, :3] = _quat_matrix(r) * np.asarray(s, dtype=np.float64)[None, :]
    m[:3, 3] = np.asarray(t, dtype=np.float64)
    return m


class _Reader:
    def __init__(self, doc: dict[str, Any], binary: bytes, resolve: Resolver | None) -> None:
        self.doc = doc
        self.glb_binary = binary
        self.resolve = resolve
        self._buffers: dict[int, bytes] = {}
        self.notes: list[str] = []

    # -- buffers and accessors -------------------------------------------------------------
    def _uri_bytes(self, uri: str, what: str) -> bytes:
        if uri.startswith("data:"):
            try:
                header, payload = uri.split(",", 1)
                if ";base64" not in header:
                    raise UnreadableFileError(f"{what}: data URI is not base64")
                return base64.b64decode(payload, validate=False)
            except (ValueError, base64.binascii.Error) as exc:  # type: ignore[attr-defined]
                raise UnreadableFileError(f"{what}: bad data URI ({exc})") from None
        if self.resolve is None:
            raise UnreadableFileError(
                f"{what} refers to an external file that was not uploaded; send a .glb, "
                "a .gltf with embedded buffers, or a .zip holding the .gltf with its files"
            )
        return self.resolve(uri)

    def buffer(self, index: int) -> bytes:
        if index not in self._buffers:
            spec = self.doc["buffers"][index]
            if "uri" in spec:
                data = self._uri_bytes(spec["uri"], f"buffer {index}")
            else:
                data = self.glb_binary
            declared = int(spec.get("byteLength", len(data)))
            if declared > len(data):
                raise UnreadableFileError(
                    f"buffer {index} declares {declared} bytes but holds {len(data)}",
                    buffer=index,
                    declared=declared,
                    actual=len(data),
                )
            self._buffers[index] = data
        return self._buffers[index]

    def view_bytes(self, index: int) -> tuple[bytes, int, int, int]:
        """(buffer, start, length, stride) of a bufferView, bounds-checked."""
        view = self.doc["bufferViews"][index]
        data = self.buffer(int(view["buffer"]))
        start = int(view.get("byteOffset", 0))
        length = int(view["byteLength"])
        if start < 0 or length < 0 or start + length > len(data):
            raise UnreadableFileError(
                f"bufferView {index} spans bytes {start}..{start + length} of a {len(data)}-byte buffer",
                buffer_view=index,
            )
        return data, start, length, int(view.get("byteStride", 0))

    def accessor(self, index: int) -> F64:
        """An accessor as float64 ``(count, width)`` (normalized integers dequantized)."""
        acc = self.doc["accessors"][index]
        ctype = int(acc["componentType"])
        if ctype not in _COMPONENT:
            raise UnreadableFileError(f"accessor {index} has unknown componentType {ctype}")
        dtype = np.dtype(_COMPONENT[ctype]).newbyteorder("<")
        width = _WIDTH[acc["type"]]
        count = int(acc["count"])
        if count < 0:
            raise UnreadableFileError(f"accessor {index} has a negative count")
        elem = dtype.itemsize * width
        if "bufferView" in acc:
            data, start, length, stride = self.view_bytes(int(acc["bufferView"]))
            stride = stride or elem
            offset = int(acc.get("byteOffset", 0))
            span = stride * (count - 1) + elem if count else 0
            need = offset + span
            if offset < 0 or need > length:
                raise UnreadableFileError(
                    f"accessor {index} declares {count} elements ({need} bytes) "
                    f"but its bufferView holds {length} bytes",
                    accessor=index,
                    declared_bytes=need,
                    available_bytes=length,
                )
            raw = np.frombuffer(data, dtype=np.uint8, count=span, offset=start + offset) if count else b""
            if count and stride == elem:
                out = np.frombuffer(raw, dtype=dtype, count=count * width).reshape(count, width)
            elif count:
                rows = np.lib.stride_tricks.as_strided(
                    np.frombuffer(raw, dtype=np.uint8), shape=(count, elem), strides=(stride, 1)
                )
                out = np.ascontiguousarray(rows).view(dtype).reshape(count, width)
            else:
                out = np.zeros((0, width), dtype=dtype)
            values = out.astype(np.float64)
        else:
            values = np.zeros((count, width), dtype=np.float64)
        if "sparse" in acc:
            sp = acc["sparse"]
            n = int(sp["count"])
            idx = self._raw_view(sp["indices"], int(sp["indices"]["componentType"]), 1, n).astype(np.int64)
            val = self._raw_view(sp["values"], ctype, width, n).astype(np.float64)
            if n and (idx.min() < 0 or idx.max() >= count):
                raise UnreadableFileError(f"accessor {index}: sparse index out of range")
            values = values.copy()
            values[idx.ravel()] = val.reshape(n, width)
        if acc.get("normalized") and ctype in _NORMALIZE:
            values = np.maximum(values / _NORMALIZE[ctype], -1.0)
        return values

    def _raw_view(self, spec: dict[str, Any], ctype: int, width: int, count: int) -> F64:
        dtype = np.dtype(_COMPONENT[ctype]).newbyteorder("<")
        data, start, length, _ = self.view_bytes(int(spec["bufferView"]))
        offset = int(spec.get("byteOffset", 0))
        need = offset + count * width * dtype.itemsize
        if need > length:
            raise UnreadableFileError("sparse accessor data runs past its bufferView")
        return np.frombuffer(data, dtype=dtype, count=count * width, offset=start + offset).reshape(count, width)

    # -- document ------------------------------------------------------------------------
    def read(self) -> Asset:
        doc = self.doc
        version = str(doc.get("asset", {}).get("version", ""))
        if not version.startswith("2"):
            raise UnsupportedFeatureError(f"glTF version {version or '(missing)'} is not supported; need 2.0")
        for name in doc.get("extensionsRequired", []):
            what = _UNSUPPORTED_EXTENSIONS.get(name)
            if what is None:
                # Material and texture extensions change how it looks, not its geometry.
                self.notes.append(f"required extension {name} ignored: only core glTF materials are kept")
                continue
            raise UnsupportedFeatureError(
                f"this file uses {what} ({name}), which the engine cannot decode; export it without compression",
                extension=name,
            )
        images = self.read_images()
        materials = self.read_materials()
        primitives: list[Primitive] = []
        instances = 0
        scene_index = doc.get("scene", 0)
        scenes = doc.get("scenes")
        if scenes:
            roots = scenes[scene_index].get("nodes", [])
        else:
            children = {c for n in doc.get("nodes", []) for c in n.get("children", [])}
            roots = [i for i in range(len(doc.get("nodes", []))) if i not in children]
        stack: list[tuple[int, F64, int]] = [(int(r), np.eye(4), 0) for r in reversed(roots)]
        while stack:
            node_index, parent, depth = stack.pop()
            if depth > 256:
                raise UnreadableFileError("node hierarchy is deeper than 256 levels (a cycle?)")
            node = doc["nodes"][node_index]
            if "matrix" in node:
                local = np.asarray(node["matrix"], dtype=np.float64).reshape(4, 4).T
            else:
                local = trs_matrix(
                    node.get("translation", (0, 0, 0)),
                    node.get("rotation", (0, 0, 0, 1)),
                    node.get("scale", (1, 1, 1)),
                )
            world = parent @ local
            if "mesh" in node:
                for m in self.instance_matrices(node, world):
                    before = len(primitives)
                    primitives.extend(self.read_mesh(int(node["mesh"]), m))
                    instances += len(primitives) > before
            for child in reversed(node.get("children", [])):
                stack.append((int(child), world, depth + 1))
        if not primitives:
            raise NoMeshError(
                "the file holds no triangle geometry" + (f" ({'; '.join(self.notes)})" if self.notes else "")
            )
        return Asset(primitives, materials, images, "gltf", self.notes, instances)

    def instance_matrices(self, node: dict[str, Any], world: F64) -> list[F64]:
        ext = node.get("extensions", {}).get("EXT_mesh_gpu_instancing")
        if not ext:
            return [world]
        attrs = ext.get("attributes", {})
        arrays = {k: self.accessor(int(v)) for k, v in attrs.items() if k in ("TRANSLATION", "ROTATION", "SCALE")}
        if not arrays:
            return [world]
        count = min(len(a) for a in arrays.values())
        t = arrays.get("TRANSLATION", np.zeros((count, 3)))
        r = arrays.get("ROTATION", np.tile([0.0, 0.0, 0.0, 1.0], (count, 1)))
        s = arrays.get("SCALE", np.ones((count, 3)))
        return [world @ trs_matrix(t[i], r[i], s[i]) for i in range(count)]

    def read_mesh(self, mesh_index: int, matrix: F64) -> list[Primitive]:
        out: list[Primitive] = []
        linear = matrix[:3, :3]
        normal_matrix = np.linalg.inv(linear).T if abs(np.linalg.det(linear)) > 1e-300 else linear
        flip = np.linalg.det(linear) < 0
        for p_index, prim in enumerate(self.doc["meshes"][mesh_index]["primitives"]):
            where = f"mesh {mesh_index} primitive {p_index}"
            if "KHR_draco_mesh_compression" in prim.get("extensions", {}):
                raise UnsupportedFeatureError(
                    f"{where} is Draco-compressed (KHR_draco_mesh_compression), which the engine "
                    "cannot decode; export it without compression",
                    extension="KHR_draco_mesh_compression",
                )
            mode = int(prim.get("mode", 4))
            if mode not in (4, 5, 6):
                kind = {0: "points", 1: "lines", 2: "a line loop", 3: "a line strip"}.get(mode, f"mode {mode}")
                self.notes.append(f"{where} skipped: it draws {kind}, not triangles")
                continue
            attrs = prim.get("attributes", {})
            if "POSITION" not in attrs:
                self.notes.append(f"{where} skipped: no POSITION")
                continue
            pos = self.accessor(int(attrs["POSITION"]))[:, :3]
            n = len(pos)
            if "indices" in prim:
                idx = self.accessor(int(prim["indices"]))[:, 0].astype(np.int64)
                if len(idx) and (idx.min() < 0 or idx.max() >= n):
                    raise UnreadableFileError(f"{where}: an index points past its {n} vertices")
            else:
                idx = np.arange(n, dtype=np.int64)
            faces = _triangulate(idx, mode)
            if len(faces) == 0:
                self.notes.append(f"{where} skipped: no triangles")
                continue
            world_pos = pos @ linear.T + matrix[:3, 3]
            normals = uvs = colors = None
            if "NORMAL" in attrs:
                nrm = self.accessor(int(attrs["NORMAL"]))[:n, :3] @ normal_matrix.T
                length = np.linalg.norm(nrm, axis=1, keepdims=True)
                normals = np.divide(nrm, length, out=np.zeros_like(nrm), where=length > 0)
            if "TEXCOORD_0" in attrs:
                uvs = self.accessor(int(attrs["TEXCOORD_0"]))[:n, :2]
            if "COLOR_0" in attrs:
                col = self.accessor(int(attrs["COLOR_0"]))[:n]
                colors = np.hstack([col[:, :3], col[:, 3:4] if col.shape[1] == 4 else np.ones((len(col), 1))])
            if flip:
                faces = faces[:, ::-1].copy()
            material = prim.get("material")
            out.append(Primitive(world_pos, faces, normals, uvs, colors, None if material is None else int(material)))
        return out

    def read_images(self) -> list[Image]:
        images: list[Image] = []
        for i, spec in enumerate(self.doc.get("images", [])):
            try:
                if "bufferView" in spec:
                    data, start, length, _ = self.view_bytes(int(spec["bufferView"]))
                    blob = bytes(data[start : start + length])
                else:
                    blob = self._uri_bytes(str(spec.get("uri", "")), f"image {i}")
            except UnreadableFileError as exc:
                self.notes.append(f"image {i} dropped: {exc.message}")
                blob = b""
            mime = spec.get("mimeType") or _sniff_mime(blob)
            images.append(Image(blob, mime, str(spec.get("name", ""))))
        return images

    def read_materials(self) -> list[Material]:
        textures = self.doc.get("textures", [])
        samplers = self.doc.get("samplers", [])

        def tex(ref: dict[str, Any] | None) -> tuple[int, dict[str, Any] | None] | None:
            if not ref or "index" not in ref:
                return None
            t = textures[int(ref["index"])]
            source = t.get("source")
            if source is None:
                return None
            sampler = samplers[int(t["sampler"])] if "sampler" in t else None
            return int(source), sampler

        out: list[Material] = []
        for spec in self.doc.get("materials", []):
            pbr = spec.get("pbrMetallicRoughness", {})
            mat = Material(
                name=str(spec.get("name", "")),
                base_color_factor=tuple(float(x) for x in pbr.get("baseColorFactor", (1, 1, 1, 1))),  # type: ignore[arg-type]
                metallic_factor=float(pbr.get("metallicFactor", 1.0)),
                roughness_factor=float(pbr.get("roughnessFactor", 1.0)),
                emissive_factor=tuple(float(x) for x in spec.get("emissiveFactor", (0, 0, 0))),  # type: ignore[arg-type]
                alpha_mode=str(spec.get("alphaMode", "OPAQUE")),
                alpha_cutoff=float(spec["alphaCutoff"]) if "alphaCutoff" in spec else None,
                double_sided=bool(spec.get("doubleSided", False)),
            )
            for slot, ref in (
                ("baseColorTexture", pbr.get("baseColorTexture")),
                ("metallicRoughnessTexture", pbr.get("metallicRoughnessTexture")),
                *((s, spec.get(s)) for s in _TEXTURE_SLOTS),
            ):
                found = tex(ref)
                if found is not None:
                    mat.textures[slot] = found
            out.append(mat)
        return out


def _triangulate(idx: np.ndarray, mode: int) -> np.ndarray:
    if mode == 4:
        m = len(idx) // 3
        return idx[: 3 * m].reshape(m, 3)
    if len(idx) < 3:
        return np.zeros((0, 3), dtype=np.int64)
    k = np.arange(len(idx) - 2)
    if mode == 5:  # strip: every other triangle is flipped to keep the winding
        a, b, c = idx[k], idx[k + 1], idx[k + 2]
        odd = (k % 2) == 1
        a2, b2 = np.where(odd, b, a), np.where(odd, a, b)
        return np.stack([a2, b2, c], axis=1)
    return np.stack([np.full(len(k), idx[0]), idx[k + 1], idx[k + 2]], axis=1)  # fan


def _sniff_mime(blob: bytes) -> str:
    if blob.startswith(b"\x89PNG"):
        return "image/png"
    if blob.startswith(b"\xff\xd8"):
        return "image/jpeg"
    if blob[:4] == b"RIFF" and blob[8:12] == b"WEBP":
        return "image/webp"
    return "application/octet-stream"

"""glTF 2.0 reader: GLB, .gltf with embedded or side-car buffers, bytes in, ``Asset`` out.

We read glTF ourselves rather than through trimesh because we need what its
``force="mesh"`` path drops: every node instance (also EXT_mesh_gpu_instancing),
triangle strips and fans, the original texture bytes, and a typed error naming
the accessor when a file lies about its sizes.
"""

from __future__ import annotations

import base64
import functools
import json
import struct
from collections.abc import Callable, Iterator
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from ..errors import NoMeshError, TooLargeError, UnreadableFileError, UnsupportedFeatureError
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
_SAMPLER_KEYS = ("magFilter", "minFilter", "wrapS", "wrapT")
_INSTANCE_ATTRIBUTES = ("TRANSLATION", "ROTATION", "SCALE")
#: values an accessor without a bufferView may declare: it is all zeros (or sparse), so its
#: bytes do not bound it, and a few bytes of JSON could otherwise ask for gigabytes
_MAX_UNBACKED_VALUES = 1 << 25

Resolver = Callable[[str], bytes]


class _Local(NamedTuple):
    """One triangle primitive of a mesh as the file stores it, before any node places it."""

    positions: F64
    faces: npt.NDArray[np.int64]
    normals: F64 | None
    uvs: F64 | None
    colors: F64 | None
    material: int | None


class _Layout(NamedTuple):
    acc: dict[str, Any]
    ctype: int
    dtype: np.dtype[Any]
    width: int
    n: int  # elements
    elem: int  # bytes per element
    data: bytes  # the buffer ("" without a bufferView)
    start: int  # the first element's byte in ``data``
    stride: int


def split_glb(data: bytes, max_nodes: int | None = None) -> tuple[dict[str, Any], bytes]:
    """The JSON document and the BIN chunk of a GLB container (``max_nodes``: see ``_parse_json``)."""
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
            doc = _parse_json(data[start:end], max_nodes)
        elif chunk_type == _CHUNK_BIN and not binary:
            binary = data[start:end]
        offset = end
    if doc is None:
        raise UnreadableFileError("GLB file has no JSON chunk")
    return doc, binary


def _parse_json(raw: bytes, max_nodes: int | None = None) -> dict[str, Any]:
    """The glTF JSON document; with ``max_nodes``, a document whose top-level ``nodes`` array holds
    more raises ``TooLargeError`` before it is parsed (Python's parser takes seconds on the 15 MB of
    700,000 nodes; counting them in the bytes, tens of milliseconds)."""
    if max_nodes is not None and len(raw) > 16 * max_nodes:  # smaller ones parse fast and are counted after
        count = _count_nodes(raw)
        if count is not None and count > max_nodes:
            raise TooLargeError(f"the file has {count} nodes; the limit is {max_nodes}", nodes=count, limit=max_nodes)
    try:
        doc = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        # ValueError: also an integer over 4300 digits; RecursionError: arrays nested past the stack
        raise UnreadableFileError(f"glTF JSON is not valid: {exc}") from None
    if not isinstance(doc, dict):
        raise UnreadableFileError("glTF JSON must be an object")
    return doc


def _count_nodes(raw: bytes) -> int | None:
    """The number of elements of the document's top-level ``nodes`` array, read from the JSON text
    without parsing it (None when there is none to be found): brackets outside strings give each
    byte its depth; the array's elements are the objects it opens one level down."""
    text = np.frombuffer(raw, dtype=np.uint8)
    is_quote = text == ord('"')
    if b"\\" in raw:
        # a quote is escaped by an odd run of backslashes before it
        quote = np.flatnonzero(is_quote)
        slash = text == ord("\\")
        last_other = np.maximum.accumulate(np.where(slash, -1, np.arange(len(text), dtype=np.int64)))
        run = quote - 1 - last_other[np.maximum(quote - 1, 0)]
        run[quote == 0] = 0
        is_quote = np.zeros(len(text), dtype=bool)
        is_quote[quote[run % 2 == 0]] = True
    # a byte is in a string when an odd number of (unescaped) quotes come before it; quotes themselves
    # are never brackets
    inside = (np.cumsum(is_quote, dtype=np.uint8) - is_quote) & 1
    step = np.zeros(len(text), dtype=np.int8)
    step[(text == ord("{")) | (text == ord("["))] = 1
    step[(text == ord("}")) | (text == ord("]"))] = -1
    step[inside.astype(bool)] = 0
    depth = np.cumsum(step, dtype=np.int32)  # depth after each byte
    key = b'"nodes"'
    at = raw.find(key)
    while at >= 0:
        if depth[at] == 1 and not inside[at]:
            rest = raw[at + len(key) :].lstrip()
            if rest[:1] == b":" and rest[1:].lstrip()[:1] == b"[":
                start = len(raw) - len(rest[1:].lstrip())  # the array's "["
                ends = np.flatnonzero(depth[start:] < 2)
                end = start + int(ends[0]) if len(ends) else len(raw)
                span = slice(start + 1, end)
                return int(((text[span] == ord("{")) & (depth[span] == 3) & (inside[span] == 0)).sum())
        at = raw.find(key, at + 1)
    return None


def load_gltf(
    data: bytes,
    resolve: Resolver | None = None,
    *,
    is_glb: bool | None = None,
    max_triangles: int | None = None,
    max_nodes: int | None = None,
) -> Asset:
    """Read a GLB or .gltf document. ``resolve`` maps a relative URI to its bytes.

    ``max_triangles``: the triangles of every node and GPU instance are counted from the
    JSON first, and more raise ``TooLargeError`` before any mesh is read (a small file can
    instance one mesh a million times). ``max_nodes``: so are the document's nodes (before they
    are walked) and the placements of meshes by nodes and GPU instances. Each mesh is read once
    and all its placements are transformed together.
    """
    if is_glb is None:
        is_glb = data[:4] == GLB_MAGIC
    if is_glb:
        doc, binary = split_glb(data, max_nodes)
    else:
        doc, binary = _parse_json(data, max_nodes), b""
    try:
        return _Reader(doc, binary, resolve, max_triangles, max_nodes).read()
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


def trs_matrices(t: F64, r: F64, s: F64) -> F64:
    """(k, 4, 4) ``trs_matrix`` of each row of translations (k, 3), quaternions (k, 4) and scales (k, 3)."""
    x, y, z, w = (np.asarray(r, dtype=np.float64)[:, i] for i in range(4))
    n = x * x + y * y + z * z + w * w
    q = np.where(n > 0, 2.0 / np.where(n > 0, n, 1.0), 0.0)
    m = np.zeros((len(x), 4, 4))
    m[:, 0, 0], m[:, 0, 1], m[:, 0, 2] = 1 - q * (y * y + z * z), q * (x * y - z * w), q * (x * z + y * w)
    m[:, 1, 0], m[:, 1, 1], m[:, 1, 2] = q * (x * y + z * w), 1 - q * (x * x + z * z), q * (y * z - x * w)
    m[:, 2, 0], m[:, 2, 1], m[:, 2, 2] = q * (x * z - y * w), q * (y * z + x * w), 1 - q * (x * x + y * y)
    m[:, :3, :3] *= np.asarray(s, dtype=np.float64)[:, None, :]
    m[:, :3, 3] = t
    m[:, 3, 3] = 1.0
    return m


def trs_matrix(t: Any = (0, 0, 0), r: Any = (0, 0, 0, 1), s: Any = (1, 1, 1)) -> F64:
    m = np.eye(4)
    m[:3, :3] = _quat_matrix(r) * np.asarray(s, dtype=np.float64)[None, :]
    m[:3, 3] = np.asarray(t, dtype=np.float64)
    return m


class _Reader:
    def __init__(
        self,
        doc: dict[str, Any],
        binary: bytes,
        resolve: Resolver | None,
        max_triangles: int | None = None,
        max_nodes: int | None = None,
    ) -> None:
        self.doc = doc
        self.glb_binary = binary
        self.resolve = resolve
        self.max_triangles = max_triangles
        self.max_nodes = max_nodes
        self._buffers: dict[int, bytes] = {}
        self._local: dict[int, list[_Local]] = {}
        self.notes: list[str] = []

    def entry(self, kind: str, ref: Any, what: str) -> dict[str, Any]:
        """``doc[kind][ref]``, or an error naming the reference that points nowhere.

        Python would take a negative index from the end, silently reading the wrong item."""
        items = self.doc.get(kind, [])
        index = _index(ref, what)
        count = len(items) if isinstance(items, list) else 0
        if not 0 <= index < count:
            raise UnreadableFileError(f"{what} refers to {kind}[{index}], but the file has {count} {kind}")
        item = items[index]
        if not isinstance(item, dict):
            raise UnreadableFileError(f"{kind}[{index}] is not a JSON object")
        return item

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
            spec = self.entry("buffers", index, f"buffer {index}")
            if "uri" in spec:
                data = self._uri_bytes(spec["uri"], f"buffer {index}")
            else:
                data = self.glb_binary
            declared = _index(spec.get("byteLength", len(data)), f"buffer {index}'s byteLength")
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
        view = self.entry("bufferViews", index, f"bufferView {index}")
        data = self.buffer(_index(view.get("buffer"), f"bufferView {index}'s buffer"))
        start = _index(view.get("byteOffset", 0), f"bufferView {index}'s byteOffset")
        length = _index(view.get("byteLength"), f"bufferView {index}'s byteLength")
        if start + length > len(data):
            raise UnreadableFileError(
                f"bufferView {index} spans bytes {start}..{start + length} of a {len(data)}-byte buffer",
                buffer_view=index,
            )
        return data, start, length, _index(view.get("byteStride", 0), f"bufferView {index}'s byteStride")

    def layout(self, index: int) -> _Layout:
        """Where accessor ``index``'s elements lie, checked against the bytes behind them (nothing is
        converted yet: the triangle count is taken from here before any mesh is read)."""
        acc = self.entry("accessors", index, f"accessor {index}")
        ctype = acc.get("componentType")
        if ctype not in _COMPONENT:
            raise UnreadableFileError(f"accessor {index} has unknown componentType {ctype!r}")
        dtype = np.dtype(_COMPONENT[ctype]).newbyteorder("<")
        if acc.get("type") not in _WIDTH:
            raise UnreadableFileError(f"accessor {index} has unknown type {acc.get('type')!r}")
        width = _WIDTH[acc["type"]]
        count = _index(acc.get("count"), f"accessor {index}'s count")
        elem = dtype.itemsize * width
        if "bufferView" not in acc:
            if count * width > _MAX_UNBACKED_VALUES:
                raise UnreadableFileError(
                    f"accessor {index} declares {count} elements with no bufferView behind them "
                    f"(at most {_MAX_UNBACKED_VALUES // width} are read)",
                    accessor=index,
                )
            return _Layout(acc, ctype, dtype, width, count, elem, b"", 0, 0)
        data, start, length, stride = self.view_bytes(_index(acc["bufferView"], f"accessor {index}'s bufferView"))
        stride = stride or elem
        offset = _index(acc.get("byteOffset", 0), f"accessor {index}'s byteOffset")
        span = stride * (count - 1) + elem if count else 0
        need = offset + span
        if need > length:
            raise UnreadableFileError(
                f"accessor {index} declares {count} elements ({need} bytes) but its bufferView holds {length} bytes",
                accessor=index,
                declared_bytes=need,
                available_bytes=length,
            )
        return _Layout(acc, ctype, dtype, width, count, elem, data, start + offset, stride)

    def accessor(self, index: int) -> F64:
        """An accessor as float64 ``(count, width)`` (normalized integers dequantized)."""
        lay = self.layout(index)
        acc, ctype, width, count, elem, stride = lay.acc, lay.ctype, lay.width, lay.n, lay.elem, lay.stride
        if "bufferView" in acc:
            span = stride * (count - 1) + elem if count else 0
            raw = np.frombuffer(lay.data, dtype=np.uint8, count=span, offset=lay.start) if count else b""
            if count and stride == elem:
                out = np.frombuffer(raw, dtype=lay.dtype, count=count * width).reshape(count, width)
            elif count:
                rows = np.lib.stride_tricks.as_strided(
                    np.frombuffer(raw, dtype=np.uint8), shape=(count, elem), strides=(stride, 1)
                )
                out = np.ascontiguousarray(rows).view(lay.dtype).reshape(count, width)
            else:
                out = np.zeros((0, width), dtype=lay.dtype)
            values = out.astype(np.float64)
        else:
            values = np.zeros((count, width), dtype=np.float64)
        if "sparse" in acc:
            sp = acc["sparse"]
            n = _index(sp.get("count"), f"accessor {index}'s sparse count")
            idx = self._raw_view(sp["indices"], sp["indices"].get("componentType"), 1, n).astype(np.int64)
            val = self._raw_view(sp["values"], ctype, width, n).astype(np.float64)
            if n and (idx.min() < 0 or idx.max() >= count):
                raise UnreadableFileError(f"accessor {index}: sparse index out of range")
            values = values.copy()
            values[idx.ravel()] = val.reshape(n, width)
        if acc.get("normalized") and ctype in _NORMALIZE:
            values = np.maximum(values / _NORMALIZE[ctype], -1.0)
        return values

    def _raw_view(self, spec: dict[str, Any], ctype: int, width: int, count: int) -> F64:
        if ctype not in _COMPONENT:
            raise UnreadableFileError(f"a sparse accessor has unknown componentType {ctype!r}")
        dtype = np.dtype(_COMPONENT[ctype]).newbyteorder("<")
        data, start, length, _ = self.view_bytes(_index(spec.get("bufferView"), "a sparse accessor's bufferView"))
        offset = _index(spec.get("byteOffset", 0), "a sparse accessor's byteOffset")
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
        nodes = doc.get("nodes", [])
        if self.max_nodes is not None and isinstance(nodes, list) and len(nodes) > self.max_nodes:
            # counted before the walk: a 15 MB file of 700,000 one-triangle nodes took a worker a minute
            raise TooLargeError(
                f"the file has {len(nodes)} nodes; the limit is {self.max_nodes}",
                nodes=len(nodes),
                limit=self.max_nodes,
            )
        images = self.read_images()
        materials = self.read_materials()
        placed = list(self.walk())
        if self.max_nodes is not None:
            count = sum(self.instance_count(node) for _, node, _, _ in placed)
            if count > self.max_nodes:
                raise TooLargeError(
                    f"the file places meshes {count} times (nodes and GPU instances); the limit is {self.max_nodes}",
                    instances=count,
                    limit=self.max_nodes,
                )
        if self.max_triangles is not None:
            # counted from the JSON first: a small file can instance one mesh a million times
            per_mesh = functools.cache(self.mesh_triangles)  # 10,000 nodes may place one mesh
            total = sum(self.instance_count(node) * per_mesh(mesh) for _, node, mesh, _ in placed)
            if total > self.max_triangles:
                raise TooLargeError(
                    f"mesh has {total} triangles (counting every node instance); the limit is {self.max_triangles}",
                    triangles=total,
                    limit=self.max_triangles,
                )
        # every placement of a mesh is transformed in one batch, then laid out in the file's order
        matrices = [self.instance_matrices(node, world) for _, node, _, world in placed]
        by_mesh: dict[int, list[int]] = {}
        for k, (_, _, mesh, _) in enumerate(placed):
            by_mesh.setdefault(mesh, []).append(k)
        placed_prims: list[list[list[Primitive]]] = [[] for _ in placed]  # placement, instance, primitive
        for mesh, ks in by_mesh.items():
            local = self.local_mesh(mesh)
            stack = np.concatenate([matrices[k] for k in ks])
            per_local = [self.place(lp, stack) for lp in local]
            start = 0
            for k in ks:
                count = len(matrices[k])
                placed_prims[k] = [[prims[start + i] for prims in per_local] for i in range(count)]
                start += count
        primitives = [p for per_node in placed_prims for per_instance in per_node for p in per_instance]
        instances = sum(1 for per_node in placed_prims for per_instance in per_node if per_instance)
        if not primitives:
            raise NoMeshError(
                "the file holds no triangle geometry" + (f" ({'; '.join(self.notes)})" if self.notes else "")
            )
        return Asset(primitives, materials, images, "gltf", self.notes, instances)

    def walk(self) -> Iterator[tuple[int, dict[str, Any], int, F64]]:
        """(node index, node, mesh index, world matrix) of every node with a mesh in the default scene."""
        doc = self.doc
        if doc.get("scenes"):
            roots = self.entry("scenes", doc.get("scene", 0), "the default scene").get("nodes", [])
        else:
            nodes = doc.get("nodes", [])
            children = {c for n in nodes if isinstance(n, dict) for c in n.get("children", [])}
            roots = [i for i in range(len(nodes)) if i not in children]
        stack: list[tuple[int, F64, int]] = [(_index(r, "a scene root"), np.eye(4), 0) for r in reversed(roots)]
        visited: set[int] = set()
        while stack:
            node_index, parent, depth = stack.pop()
            if node_index in visited:
                # glTF nodes form disjoint trees; a shared child could make the walk exponential
                raise UnreadableFileError(
                    f"node {node_index} is reached twice (a child of two parents, or a cycle); glTF nodes form trees"
                )
            visited.add(node_index)
            if depth > 256:
                raise UnreadableFileError("node hierarchy is deeper than 256 levels")
            node = self.entry("nodes", node_index, f"node {node_index}")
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
                yield node_index, node, _index(node["mesh"], f"node {node_index}'s mesh"), world
            for child in reversed(node.get("children", [])):
                stack.append((_index(child, f"a child of node {node_index}"), world, depth + 1))

    def instance_count(self, node: dict[str, Any]) -> int:
        """How many times ``instance_matrices`` places the node's mesh, from the JSON alone."""
        attrs = node.get("extensions", {}).get("EXT_mesh_gpu_instancing", {}).get("attributes", {})
        counts = [self.layout(_index(v, f"instancing {k}")).n for k, v in attrs.items() if k in _INSTANCE_ATTRIBUTES]
        return min(counts) if counts else 1

    def mesh_triangles(self, mesh_index: int) -> int:
        """The triangles ``read_mesh`` would produce, from the accessors' declared counts."""
        total = 0
        for p_index, prim in enumerate(self.entry("meshes", mesh_index, f"mesh {mesh_index}").get("primitives", [])):
            attrs = prim.get("attributes", {}) if isinstance(prim, dict) else {}
            mode = prim.get("mode", 4) if isinstance(prim, dict) else None
            if mode not in (4, 5, 6) or "POSITION" not in attrs:
                continue
            where = f"mesh {mesh_index} primitive {p_index}"
            ref = prim["indices"] if "indices" in prim else attrs["POSITION"]
            n = self.layout(_index(ref, where)).n
            total += n // 3 if mode == 4 else max(n - 2, 0)
        return total

    def instance_matrices(self, node: dict[str, Any], world: F64) -> F64:
        """(k, 4, 4): the world matrix of each GPU instance of the node (just ``world`` without any)."""
        ext = node.get("extensions", {}).get("EXT_mesh_gpu_instancing")
        if not ext:
            return world[None]
        attrs = ext.get("attributes", {})
        arrays = {k: self.accessor(_index(v, f"instancing {k}")) for k, v in attrs.items() if k in _INSTANCE_ATTRIBUTES}
        if not arrays:
            return world[None]
        count = min(len(a) for a in arrays.values())
        t = arrays.get("TRANSLATION", np.zeros((count, 3)))[:count]
        r = arrays.get("ROTATION", np.tile([0.0, 0.0, 0.0, 1.0], (count, 1)))[:count]
        s = arrays.get("SCALE", np.ones((count, 3)))[:count]
        return np.matmul(world[None], trs_matrices(t, r, s))

    def local_mesh(self, mesh_index: int) -> list[_Local]:
        """The mesh's triangle primitives as stored (read once however many nodes place it)."""
        if mesh_index in self._local:
            return self._local[mesh_index]
        out: list[_Local] = []
        for p_index, prim in enumerate(self.entry("meshes", mesh_index, f"mesh {mesh_index}").get("primitives", [])):
            where = f"mesh {mesh_index} primitive {p_index}"
            if not isinstance(prim, dict):
                raise UnreadableFileError(f"{where} is not a JSON object")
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
            pos = self.accessor(_index(attrs["POSITION"], f"{where}'s POSITION"))
            if pos.shape[1] != 3:
                raise UnreadableFileError(f"{where}: POSITION has {pos.shape[1]} components per vertex, not 3")
            n = len(pos)
            if "indices" in prim:
                idx = self.accessor(_index(prim["indices"], f"{where}'s indices"))[:, 0].astype(np.int64)
                if len(idx) and (idx.min() < 0 or idx.max() >= n):
                    raise UnreadableFileError(f"{where}: an index points past its {n} vertices")
            else:
                idx = np.arange(n, dtype=np.int64)
            faces = _triangulate(idx, mode)
            if len(faces) == 0:
                self.notes.append(f"{where} skipped: no triangles")
                continue
            normals = uvs = colors = None
            if (nrm := self.attribute(attrs, "NORMAL", 3, n, where)) is not None:
                normals = nrm[:, :3]
            if (uv := self.attribute(attrs, "TEXCOORD_0", 2, n, where)) is not None:
                uvs = uv[:, :2]
            if (col := self.attribute(attrs, "COLOR_0", 3, n, where)) is not None:
                colors = np.hstack([col[:, :3], col[:, 3:4] if col.shape[1] == 4 else np.ones((len(col), 1))])
            out.append(_Local(pos, faces, normals, uvs, colors, self.material_of(prim, where)))
        self._local[mesh_index] = out
        return out

    def place(self, local: _Local, matrices: F64) -> list[Primitive]:
        """The primitive placed by each of ``matrices`` (k, 4, 4), in world space (all at once)."""
        linear = matrices[:, :3, :3]
        det = np.linalg.det(linear)
        invertible = np.abs(det) > 1e-300
        normal_matrix = linear.copy()
        if invertible.any():
            normal_matrix[invertible] = np.linalg.inv(linear[invertible]).transpose(0, 2, 1)
        world = _transformed(local.positions, linear, matrices[:, :3, 3])
        normals = None
        if local.normals is not None:
            nrm = _transformed(local.normals, normal_matrix, np.zeros((len(matrices), 3)))
            length = np.linalg.norm(nrm, axis=2, keepdims=True)
            normals = np.divide(nrm, length, out=np.zeros_like(nrm), where=length > 0)
        flipped = local.faces[:, ::-1].copy()
        return [
            Primitive(
                world[k],
                flipped if det[k] < 0 else local.faces,
                None if normals is None else normals[k],
                local.uvs,
                local.colors,
                local.material,
            )
            for k in range(len(matrices))
        ]

    def attribute(self, attrs: dict[str, Any], name: str, width: int, n: int, where: str) -> F64 | None:
        """An optional vertex attribute, or None with a note when the file's is unusable: the
        geometry can still be cut without it (normals are then computed, UVs and colours left out)."""
        if name not in attrs:
            return None
        try:
            values = self.accessor(_index(attrs[name], f"{where}'s {name}"))
        except UnreadableFileError as exc:
            self.notes.append(f"{where}: {name} dropped: {exc.message}")
            return None
        if len(values) < n or values.shape[1] < width:
            self.notes.append(
                f"{where}: {name} dropped: {len(values)} values of {values.shape[1]} components for {n} vertices"
            )
            return None
        values = values[:n]
        if not np.isfinite(values).all():
            self.notes.append(f"{where}: {name} dropped: it holds NaN or infinite values")
            return None
        return values

    def material_of(self, prim: dict[str, Any], where: str) -> int | None:
        ref = prim.get("material")
        if ref is None:
            return None
        try:
            self.entry("materials", ref, f"{where}'s material")
        except UnreadableFileError as exc:
            self.notes.append(f"{exc.message}: the default material is used")
            return None
        return int(ref)

    def read_images(self) -> list[Image]:
        images: list[Image] = []
        for i, spec in enumerate(self.doc.get("images", [])):
            if not isinstance(spec, dict):
                self.notes.append(f"image {i} dropped: it is not a JSON object")
                spec = {}
            try:
                if "bufferView" in spec:
                    data, start, length, _ = self.view_bytes(_index(spec["bufferView"], f"image {i}'s bufferView"))
                    blob = bytes(data[start : start + length])
                else:
                    blob = self._uri_bytes(str(spec.get("uri", "")), f"image {i}")
            except UnreadableFileError as exc:
                self.notes.append(f"image {i} dropped: {exc.message}")
                blob = b""
            mime = spec.get("mimeType")
            if not isinstance(mime, str) or not mime:
                mime = _sniff_mime(blob)
            images.append(Image(blob, mime, str(spec.get("name", ""))))
        return images

    def read_materials(self) -> list[Material]:
        """The materials. A broken one never fails the job: it changes how pieces look, not their
        geometry, so what cannot be read falls back to glTF's default, with a note."""

        def tex(ref: Any, where: str) -> tuple[int, dict[str, Any] | None] | None:
            if not isinstance(ref, dict) or "index" not in ref:
                return None
            try:
                t = self.entry("textures", ref["index"], where)
                if t.get("source") is None:
                    return None
                source = _index(t["source"], f"{where}'s image")
                sampler = None
                if "sampler" in t:
                    found = self.entry("samplers", t["sampler"], f"{where}'s sampler")
                    sampler = {k: v for k, v in found.items() if k in _SAMPLER_KEYS and _is_int(v)}
            except UnreadableFileError as exc:
                self.notes.append(f"{exc.message}: that texture is left out")
                return None
            return source, sampler

        out: list[Material] = []
        for i, spec in enumerate(self.doc.get("materials", [])):
            where = f"material {i}"
            if not isinstance(spec, dict):
                self.notes.append(f"{where} is not a JSON object: the default material is used")
                spec = {}
            pbr = spec.get("pbrMetallicRoughness", {})
            if not isinstance(pbr, dict):
                self.notes.append(f"{where}'s pbrMetallicRoughness is not a JSON object: its defaults are used")
                pbr = {}
            factor = functools.partial(self.factor, where=where)
            cutoff = factor(spec, "alphaCutoff", (0.5,))[0] if "alphaCutoff" in spec else None
            mat = Material(
                name=str(spec.get("name", "")),
                base_color_factor=factor(pbr, "baseColorFactor", (1.0, 1.0, 1.0, 1.0)),  # type: ignore[arg-type]
                metallic_factor=factor(pbr, "metallicFactor", (1.0,))[0],
                roughness_factor=factor(pbr, "roughnessFactor", (1.0,))[0],
                emissive_factor=factor(spec, "emissiveFactor", (0.0, 0.0, 0.0)),  # type: ignore[arg-type]
                alpha_mode=str(spec.get("alphaMode", "OPAQUE")),
                alpha_cutoff=cutoff,
                double_sided=bool(spec.get("doubleSided", False)),
            )
            if mat.alpha_mode not in ("OPAQUE", "MASK", "BLEND"):
                self.notes.append(f"{where}'s alphaMode is {mat.alpha_mode!r}: OPAQUE is used")
                mat.alpha_mode = "OPAQUE"
            for slot, ref in (
                ("baseColorTexture", pbr.get("baseColorTexture")),
                ("metallicRoughnessTexture", pbr.get("metallicRoughnessTexture")),
                *((s, spec.get(s)) for s in _TEXTURE_SLOTS),
            ):
                found = tex(ref, f"{where}'s {slot}")
                if found is not None:
                    mat.textures[slot] = found
            out.append(mat)
        return out

    def factor(self, holder: dict[str, Any], key: str, default: tuple[float, ...], where: str) -> tuple[float, ...]:
        """A material's number or vector of numbers, or its default (with a note) when it is not one."""
        value = holder.get(key, default)
        values = value if isinstance(value, list | tuple) else [value]
        if len(values) != len(default) or not all(_is_number(x) and np.isfinite(x) for x in values):
            self.notes.append(f"{where}'s {key} is {value!r}, not {len(default)} finite numbers: {default} is used")
            return default
        return tuple(float(x) for x in values)


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _index(value: Any, what: str) -> int:
    """A JSON value used as an index or a count: a whole number ≥ 0, else an error naming ``what``."""
    if _is_int(value) and value >= 0:
        return int(value)
    if isinstance(value, float) and value.is_integer() and value >= 0:
        return int(value)
    raise UnreadableFileError(f"{what} is {value!r}, not a whole number ≥ 0")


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


def _transformed(points: F64, linear: F64, shift: F64) -> F64:
    """``points`` (n, 3) under each of ``linear`` (k, 3, 3) and ``shift`` (k, 3): (k, n, 3).

    Column by column in plain numpy arithmetic, not a matrix product: numpy hands a large one to
    BLAS, whose kernels (FMA or not) depend on the CPU, and whose threads then spin for a while
    on a busy machine (a 320k-vertex mesh: a core of CPU for as long as validation takes)."""
    out = np.empty((len(linear), len(points), 3))
    x, y, z = (np.ascontiguousarray(points[:, c])[None, :] for c in range(3))
    for row in range(3):
        a, b, c = (linear[:, row, col, None] for col in range(3))
        out[:, :, row] = x * a + y * b + z * c + shift[:, row, None]
    return out

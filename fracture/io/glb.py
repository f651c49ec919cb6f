"""A small deterministic GLB writer: core glTF 2.0, plus the nodes, meshes and document
extensions that an extension's writer (``fracture.physics``) hands it as JSON.

Same inputs give the same bytes: no timestamps, sorted JSON keys, fixed padding.

Meshes come encoded: ``encode_parts`` and ``encode_shapes`` turn the arrays of every piece's
primitives (or collision shapes) into float32 and index bytes, with their bounds, in a few numpy
calls for all of them; a GLB then only copies slices of those bytes and writes their JSON, so a
piece written into its own GLB and into the scene is encoded once.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..model import F64, I64, Image, Material

GENERATOR = "fracture-service"
#: every GLB's ``asset``, and its JSON text
ASSET = {"version": "2.0", "generator": GENERATOR}
_ASSET_JSON = json.dumps(ASSET, sort_keys=True, separators=(",", ":"))
SEPARATORS = (",", ":")

#: bytes-like: a view into an array encoded for many primitives at once, or bytes
Blob = bytes | bytearray | memoryview
#: the zeros that pad the binary chunk to 4 bytes, by their count
_PADS = (b"", b"\0", b"\0\0", b"\0\0\0")


@dataclass
class MeshPart:
    """One primitive as arrays: its own vertices, so attributes never leak between materials."""

    positions: F64
    faces: np.ndarray
    normals: F64
    material: int  # index into the writer's material list
    uvs: F64 | None = None
    colors: F64 | None = None


@dataclass(frozen=True)
class PartData:
    """One drawn primitive as a GLB stores it: float32 attributes (positions with their bounds),
    unsigned indices, and its material (an index into the writer's full material list)."""

    material: int
    count: int
    positions: Blob
    lo: list[float]
    hi: list[float]
    bounds: str  # the positions accessor's "max" and "min" members, as JSON text
    normals: Blob
    uvs: Blob | None
    colors: Blob | None
    indices: Blob
    index_count: int
    index_type: int  # 5123 (uint16) or 5125 (uint32)


@dataclass(frozen=True)
class ShapeData:
    """A collision shape's triangles as a GLB stores them: float32 positions and their bounds,
    unsigned indices."""

    positions: Blob
    count: int
    lo: list[float]
    hi: list[float]
    indices: Blob
    index_count: int
    index_type: int  # 5123 (uint16) or 5125 (uint32)
    bounds: str  # the positions accessor's "max" and "min" members, as JSON text


def _bounds_json(lo: list[float], hi: list[float]) -> str:
    """``"max":[..],"min":[..]`` as ``json.dumps`` writes them (floats by their repr)."""
    return f'"max":[{hi[0]!r},{hi[1]!r},{hi[2]!r}],"min":[{lo[0]!r},{lo[1]!r},{lo[2]!r}]'


def _bytes_of(array: np.ndarray) -> memoryview:
    return np.ascontiguousarray(array).data.cast("B")


def _bounds(data32: np.ndarray, starts: I64) -> tuple[list[list[float]], list[list[float]]]:
    """Per run of rows (each non-empty) its float32 minimum and maximum, as float64 lists: the
    same floats a per-run ``min(axis=0)`` gives."""
    if len(starts) == 0:
        return [], []
    lo = np.minimum.reduceat(data32, starts, axis=0).astype(np.float64).tolist()
    hi = np.maximum.reduceat(data32, starts, axis=0).astype(np.float64).tolist()
    return lo, hi


def _index_blobs(indices: np.ndarray, big: np.ndarray, index_counts: I64) -> list[tuple[Blob, int]]:
    """Each run's indices (the next ``index_counts`` of them) as uint16 bytes, or as uint32 where
    ``big`` (it indexes past 65535)."""
    flat = np.asarray(indices).reshape(-1)
    small16 = _bytes_of(flat.astype("<u2")) if not big.all() else memoryview(b"")
    wide32 = _bytes_of(flat.astype("<u4")) if big.any() else memoryview(b"")
    out: list[tuple[Blob, int]] = []
    at = 0
    for count, wide in zip(index_counts.tolist(), big.tolist(), strict=True):
        if wide:
            out.append((wide32[4 * at : 4 * (at + count)], 5125))
        else:
            out.append((small16[2 * at : 2 * (at + count)], 5123))
        at += count
    return out


def _positions_of_parts(
    positions: F64, counts: I64, face_counts: I64
) -> tuple[I64, I64, I64, list[list[float]], list[list[float]], memoryview]:
    """What every batch of parts starts from: the counts as int64, each part's first row, its
    float32 positions' bounds, and the positions' bytes."""
    counts = np.asarray(counts, dtype=np.int64)
    face_counts = np.asarray(face_counts, dtype=np.int64)
    starts: I64 = np.cumsum(counts) - counts
    pos32 = np.ascontiguousarray(positions, dtype="<f4")
    lo, hi = _bounds(pos32, starts)
    return counts, face_counts, starts, lo, hi, _bytes_of(pos32)


def encode_parts(
    materials: Sequence[int],
    counts: I64,
    face_counts: I64,
    positions: F64,
    normals: F64,
    uvs: F64 | None,
    colors: F64 | None,
    faces: np.ndarray,
) -> list[PartData]:
    """Many primitives at once: part ``k`` is the next ``counts[k]`` (≥ 1) rows of the attribute
    arrays and the next ``face_counts[k]`` rows of ``faces`` (indices into its own rows, every row
    used)."""
    counts, face_counts, starts, lo, hi, pos_b = _positions_of_parts(positions, counts, face_counts)
    nrm_b = _bytes_of(np.asarray(normals, dtype="<f4"))
    uv_b = _bytes_of(np.asarray(uvs, dtype="<f4")) if uvs is not None else None
    col_b = _bytes_of(np.asarray(colors, dtype="<f4")) if colors is not None else None
    # every row is used, so a part's largest index is its count less one
    index = _index_blobs(faces, counts > 65536, 3 * face_counts)
    out = []
    for k, (start, count) in enumerate(zip(starts.tolist(), counts.tolist(), strict=True)):
        a, b = start, start + count
        out.append(
            PartData(
                int(materials[k]),
                count,
                pos_b[12 * a : 12 * b],
                lo[k],
                hi[k],
                _bounds_json(lo[k], hi[k]),
                nrm_b[12 * a : 12 * b],
                uv_b[8 * a : 8 * b] if uv_b is not None else None,
                col_b[16 * a : 16 * b] if col_b is not None else None,
                index[k][0],
                3 * int(face_counts[k]),
                index[k][1],
            )
        )
    return out


def encode_part(part: MeshPart) -> PartData:
    """One primitive given as arrays (``encode_parts`` for a single part)."""
    return encode_parts(
        [part.material],
        np.array([len(part.positions)]),
        np.array([len(part.faces)]),
        part.positions,
        part.normals,
        part.uvs,
        part.colors,
        part.faces,
    )[0]


def encode_shapes(positions: F64, faces: np.ndarray, counts: I64, face_counts: I64) -> list[ShapeData]:
    """Many collision shapes at once: shape ``k`` is the next ``counts[k]`` (≥ 1) rows of
    ``positions`` and the next ``face_counts[k]`` rows of ``faces`` (indices into its own rows)."""
    counts, face_counts, starts, lo, hi, pos_b = _positions_of_parts(positions, counts, face_counts)
    flat = np.asarray(faces, dtype=np.int64).reshape(-1)
    # a shape's index type from its largest index
    top = np.zeros(len(counts), dtype=np.int64)
    has = face_counts > 0
    if has.any():
        top[has] = np.maximum.reduceat(flat, 3 * (np.cumsum(face_counts) - face_counts)[has])
    index = _index_blobs(flat, top > 65535, 3 * face_counts)
    return [
        ShapeData(
            pos_b[12 * a : 12 * (a + c)],
            c,
            lo[k],
            hi[k],
            index[k][0],
            3 * int(face_counts[k]),
            index[k][1],
            _bounds_json(lo[k], hi[k]),
        )
        for k, (a, c) in enumerate(zip(starts.tolist(), counts.tolist(), strict=True))
    ]


def encode_shape(positions: F64, faces: np.ndarray) -> ShapeData:
    """One collision shape (``encode_shapes`` for a single shape)."""
    faces = np.asarray(faces).reshape(-1, 3)
    return encode_shapes(positions, faces, np.array([len(positions)]), np.array([len(faces)]))[0]


@dataclass
class NodeSpec:
    name: str
    parts: list[PartData]
    translation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    extras: dict[str, Any] = field(default_factory=dict)


class GlbBuilder:
    """One GLB. ``materials``: every material the parts may name; the GLB keeps those its meshes
    use, in their order, and renumbers the primitives accordingly."""

    def __init__(
        self,
        materials: list[dict[str, Any]],
        images: list[Image],
        *,
        embed_images: bool,
        image_uris: list[str] | None = None,
        shared: dict[tuple[int, ...], str] | None = None,
    ) -> None:
        self.doc: dict[str, Any] = {"asset": dict(ASSET)}
        # the binary chunk as the blobs it is made of (views into arrays encoded for every GLB,
        # padding): copied once, into the GLB's bytes
        self._blobs: list[Blob] = []
        self._size = 0
        # accessors and buffer views as JSON text (json.dumps' bytes): a piece has a dozen of each
        self.accessors: list[str] = []
        self.views: list[str] = []
        self.materials = materials
        self.images = images
        self.embed_images = embed_images
        self.image_uris = image_uris or []
        self.meshes: list[dict[str, Any]] = []
        self.nodes: list[dict[str, Any]] = []
        self._drawn: list[dict[str, Any]] = []  # primitives, their "material" still the full list's
        # ``shared``: the materials' JSON text by the materials used, for GLBs of one export (the
        # same ``materials`` and ``images``) that write no texture: the pieces' GLBs repeat it
        self._shared = shared

    def _view(self, data: Blob, target: int | None) -> int:
        offset = self._size
        pad = -offset % 4
        if pad:
            self._blobs.append(_PADS[pad])
            offset += pad
        size = data.nbytes if isinstance(data, memoryview) else len(data)
        self._blobs.append(data)
        self._size = offset + size
        views = self.views
        if target is None:
            views.append(f'{{"buffer":0,"byteLength":{size},"byteOffset":{offset}}}')
        else:
            views.append(f'{{"buffer":0,"byteLength":{size},"byteOffset":{offset},"target":{target}}}')
        return len(views) - 1

    def _accessor(self, view: int, component: int, count: int, kind: str, bounds: str = "") -> int:
        accessors = self.accessors
        if bounds:
            accessors.append(
                f'{{"bufferView":{view},"componentType":{component},"count":{count},{bounds},"type":"{kind}"}}'
            )
        else:
            accessors.append(f'{{"bufferView":{view},"componentType":{component},"count":{count},"type":"{kind}"}}')
        return len(accessors) - 1

    def mesh(self, name: str, parts: Sequence[PartData]) -> int | None:
        """A drawn mesh of one primitive per part (parts without faces left out); None if none is left."""
        prims = []
        view, accessor = self._view, self._accessor
        for part in parts:
            if part.index_count == 0:
                continue
            n = part.count
            attrs = {
                "POSITION": accessor(view(part.positions, 34962), 5126, n, "VEC3", part.bounds),
                "NORMAL": accessor(view(part.normals, 34962), 5126, n, "VEC3"),
            }
            if part.uvs is not None:
                attrs["TEXCOORD_0"] = accessor(view(part.uvs, 34962), 5126, n, "VEC2")
            if part.colors is not None:
                attrs["COLOR_0"] = accessor(view(part.colors, 34962), 5126, n, "VEC4")
            index = accessor(view(part.indices, 34963), part.index_type, part.index_count, "SCALAR")
            prims.append({"attributes": attrs, "indices": index, "material": part.material, "mode": 4})
        if not prims:
            return None
        self._drawn.extend(prims)
        self.meshes.append({"name": name, "primitives": prims})
        return len(self.meshes) - 1

    def shape_mesh(self, name: str, shape: ShapeData) -> int:
        """A mesh of positions and triangles only (no normals, no material): a collision shape, which
        only an extension references. Encoded once (``encode_shape``) for every GLB it goes into."""
        position = self._accessor(self._view(shape.positions, 34962), 5126, shape.count, "VEC3", shape.bounds)
        index = self._accessor(self._view(shape.indices, 34963), shape.index_type, shape.index_count, "SCALAR")
        prim = {"attributes": {"POSITION": position}, "indices": index, "mode": 4}
        self.meshes.append({"name": name, "primitives": [prim]})
        return len(self.meshes) - 1

    def node(self, node: dict[str, Any]) -> int:
        """Add a node (its JSON, indices already resolved); its index."""
        self.nodes.append(node)
        return len(self.nodes) - 1

    def finish(
        self,
        roots: list[int],
        *,
        scene_name: str = "pieces",
        extensions: dict[str, Any] | None = None,
        extensions_used: list[str] | None = None,
    ) -> bytes:
        """The GLB: one scene of ``roots``; nodes outside it exist only for extensions to name."""
        # the materials the meshes use, in the full list's order
        used = sorted({prim["material"] for prim in self._drawn})
        remap = {m: k for k, m in enumerate(used)}
        for prim in self._drawn:
            prim["material"] = remap[prim["material"]]
        self._drawn = []
        self.materials = [self.materials[m] for m in used]
        self.doc["scene"] = 0
        self.doc["scenes"] = [{"name": scene_name, "nodes": list(roots)}]
        self.doc["nodes"] = self.nodes
        if self.meshes:
            self.doc["meshes"] = self.meshes
        if extensions:
            self.doc["extensions"] = extensions
        if extensions_used:
            self.doc["extensionsUsed"] = sorted(extensions_used)
        # materials, then the document as json.dumps(sort_keys) writes it (embedded images add views)
        shared = self._shared.get(tuple(used)) if self._shared is not None else None
        if shared is None:
            self._write_materials()
            if self._shared is not None and not any(k in self.doc for k in ("images", "textures", "samplers")):
                shared = json.dumps(self.doc.pop("materials"), sort_keys=True, separators=SEPARATORS)
                self._shared[tuple(used)] = shared
        # the accessors and views already text
        text = {"accessors": "[" + ",".join(self.accessors) + "]", "bufferViews": "[" + ",".join(self.views) + "]"}
        if shared is not None:
            text["materials"] = shared
        if self.doc["asset"] == ASSET:
            text["asset"] = _ASSET_JSON
        pad = -self._size % 4
        if pad:
            self._blobs.append(_PADS[pad])
            self._size += pad
        size = self._size
        if size:
            self.doc["buffers"] = [{"byteLength": size}]
            text["buffers"] = f'[{{"byteLength":{size}}}]'
        members = _members({**self.doc, **text}, text)
        payload = ("{" + ",".join(members) + "}").encode("utf-8")
        payload += b" " * ((4 - len(payload) % 4) % 4)
        total = 12 + 8 + len(payload) + (8 + size if size else 0)
        chunks: list[Blob] = [struct.pack("<4sIIII", b"glTF", 2, total, len(payload), 0x4E4F534A), payload]
        if size:
            chunks.append(struct.pack("<II", size, 0x004E4942))
            chunks += self._blobs
        return b"".join(chunks)  # one copy of the binary chunk, however large

    def _write_materials(self) -> None:
        """Materials with their textures; images embedded or referenced by URI, each once."""
        textures: list[dict[str, Any]] = []
        samplers: list[dict[str, Any]] = []
        images: list[dict[str, Any]] = []
        image_index: dict[int, int] = {}
        texture_index: dict[tuple[int, str], int] = {}

        def texture(img: int, sampler: dict[str, Any] | None) -> int:
            skey = json.dumps(sampler or {}, sort_keys=True)
            if (img, skey) not in texture_index:
                if img not in image_index:
                    src = self.images[img]
                    if self.embed_images:
                        view = self._view(src.data, None)
                        images.append({"bufferView": view, "mimeType": src.mime_type})
                    else:
                        images.append({"uri": self.image_uris[img], "mimeType": src.mime_type})
                    image_index[img] = len(images) - 1
                tex: dict[str, Any] = {"source": image_index[img]}
                if sampler:
                    samplers.append(
                        {k: v for k, v in sampler.items() if k in ("magFilter", "minFilter", "wrapS", "wrapT")}
                    )
                    tex["sampler"] = len(samplers) - 1
                textures.append(tex)
                texture_index[(img, skey)] = len(textures) - 1
            return texture_index[(img, skey)]

        out = []
        for spec in self.materials:
            mat = dict(spec)
            slots = mat.pop("_textures", {})
            pbr = dict(mat.get("pbrMetallicRoughness", {}))
            for slot, (img, sampler) in sorted(slots.items()):
                if img >= len(self.images) or not self.images[img].data:
                    continue
                ref = {"index": texture(img, sampler)}
                if slot in ("baseColorTexture", "metallicRoughnessTexture"):
                    pbr[slot] = ref
                else:
                    mat[slot] = ref
            if pbr:
                mat["pbrMetallicRoughness"] = pbr
            out.append(mat)
        self.doc["materials"] = out
        if images:
            self.doc["images"] = images
            self.doc["textures"] = textures
        if samplers:
            self.doc["samplers"] = samplers


def _members(doc: dict[str, Any], text: dict[str, str]) -> list[str]:
    """The members of ``doc`` as ``json.dumps(sort_keys)`` writes them, in key order; those in
    ``text`` already JSON text. Each run of keys between them is one ``json.dumps`` of a dict
    (its members are the same text, one call instead of one a key)."""
    members: list[str] = []
    run: dict[str, Any] = {}
    for key, value in sorted(doc.items()):
        if key not in text:
            run[key] = value
            continue
        if run:
            members.append(json.dumps(run, sort_keys=True, separators=SEPARATORS)[1:-1])
            run = {}
        members.append(f'"{key}":{text[key]}')
    if run:
        members.append(json.dumps(run, sort_keys=True, separators=SEPARATORS)[1:-1])
    return members


def material_json(mat: Material) -> dict[str, Any]:
    """A core glTF material dict; texture slots are kept aside under ``_textures``."""
    out: dict[str, Any] = {
        "name": mat.name or "material",
        "pbrMetallicRoughness": {
            "baseColorFactor": [float(x) for x in mat.base_color_factor],
            "metallicFactor": float(mat.metallic_factor),
            "roughnessFactor": float(mat.roughness_factor),
        },
        "_textures": dict(mat.textures),
    }
    if any(mat.emissive_factor):
        out["emissiveFactor"] = [float(x) for x in mat.emissive_factor]
    if mat.alpha_mode != "OPAQUE":
        out["alphaMode"] = mat.alpha_mode
        if mat.alpha_mode == "MASK" and mat.alpha_cutoff is not None:
            out["alphaCutoff"] = float(mat.alpha_cutoff)
    if mat.double_sided:
        out["doubleSided"] = True
    return out

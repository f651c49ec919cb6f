"""A small deterministic GLB writer: core glTF 2.0, plus the nodes, meshes and document
extensions that an extension's writer (``fracture.physics``) hands it as JSON.

Same inputs give the same bytes: no timestamps, sorted JSON keys, fixed padding.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..model import F64, Image, Material

GENERATOR = "fracture-service"


@dataclass
class MeshPart:
    """One primitive: its own vertices, so attributes never leak between materials."""

    positions: F64
    faces: np.ndarray
    normals: F64
    material: int  # index into the writer's material list
    uvs: F64 | None = None
    colors: F64 | None = None


@dataclass(frozen=True)
class ShapeData:
    """A collision shape's triangles as a GLB stores them: float32 positions and their bounds,
    unsigned indices."""

    positions: bytes
    count: int
    lo: list[float]
    hi: list[float]
    indices: bytes
    index_count: int
    index_type: int  # 5123 (uint16) or 5125 (uint32)


def encode_shape(positions: F64, faces: np.ndarray) -> ShapeData:
    data32 = np.ascontiguousarray(positions, dtype="<f4")
    flat = np.asarray(faces).reshape(-1)
    big = bool(flat.size) and int(flat.max()) > 65535
    return ShapeData(
        data32.tobytes(),
        len(data32),
        data32.min(axis=0).astype(np.float64).tolist(),
        data32.max(axis=0).astype(np.float64).tolist(),
        flat.astype("<u4" if big else "<u2").tobytes(),
        int(flat.size),
        5125 if big else 5123,
    )


@dataclass
class NodeSpec:
    name: str
    parts: list[MeshPart]
    translation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    extras: dict[str, Any] = field(default_factory=dict)


class GlbBuilder:
    def __init__(
        self,
        materials: list[dict[str, Any]],
        images: list[Image],
        *,
        embed_images: bool,
        image_uris: list[str] | None = None,
    ) -> None:
        self.doc: dict[str, Any] = {"asset": {"version": "2.0", "generator": GENERATOR}}
        self.bin = bytearray()
        self.accessors: list[dict[str, Any]] = []
        self.views: list[dict[str, Any]] = []
        self.materials = materials
        self.images = images
        self.embed_images = embed_images
        self.image_uris = image_uris or []
        self.meshes: list[dict[str, Any]] = []
        self.nodes: list[dict[str, Any]] = []

    def _view(self, data: bytes, target: int | None) -> int:
        self.bin.extend(bytes(-len(self.bin) % 4))
        view: dict[str, Any] = {"buffer": 0, "byteOffset": len(self.bin), "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        self.bin.extend(data)
        self.views.append(view)
        return len(self.views) - 1

    def _accessor(self, array: np.ndarray, kind: str, *, indices: bool = False, bounds: bool = False) -> int:
        if indices:
            flat = array.reshape(-1)
            big = flat.size and int(flat.max()) > 65535
            data = flat.astype(np.uint32 if big else np.uint16)
            ctype = 5125 if big else 5123
            view = self._view(data.tobytes(), 34963)
            acc: dict[str, Any] = {
                "bufferView": view,
                "componentType": ctype,
                "count": int(flat.size),
                "type": "SCALAR",
            }
        else:
            data32 = np.ascontiguousarray(array, dtype="<f4")
            view = self._view(data32.tobytes(), 34962)
            acc = {"bufferView": view, "componentType": 5126, "count": int(len(data32)), "type": kind}
            if bounds:
                acc["min"] = data32.min(axis=0).astype(np.float64).tolist()  # the same floats, at C speed
                acc["max"] = data32.max(axis=0).astype(np.float64).tolist()
        self.accessors.append(acc)
        return len(self.accessors) - 1

    def mesh(self, name: str, parts: list[MeshPart]) -> int | None:
        """A drawn mesh of one primitive per part (parts without faces left out); None if none is left."""
        prims = []
        for part in parts:
            if len(part.faces) == 0:
                continue
            attrs = {
                "POSITION": self._accessor(part.positions, "VEC3", bounds=True),
                "NORMAL": self._accessor(part.normals, "VEC3"),
            }
            if part.uvs is not None:
                attrs["TEXCOORD_0"] = self._accessor(part.uvs, "VEC2")
            if part.colors is not None:
                attrs["COLOR_0"] = self._accessor(part.colors, "VEC4")
            prims.append(
                {
                    "attributes": attrs,
                    "indices": self._accessor(part.faces, "SCALAR", indices=True),
                    "material": part.material,
                    "mode": 4,
                }
            )
        if not prims:
            return None
        self.meshes.append({"name": name, "primitives": prims})
        return len(self.meshes) - 1

    def shape_mesh(self, name: str, shape: ShapeData) -> int:
        """A mesh of positions and triangles only (no normals, no material): a collision shape, which
        only an extension references. Encoded once (``encode_shape``) for every GLB it goes into."""
        position: dict[str, Any] = {
            "bufferView": self._view(shape.positions, 34962),
            "componentType": 5126,
            "count": shape.count,
            "type": "VEC3",
            "min": shape.lo,
            "max": shape.hi,
        }
        index: dict[str, Any] = {
            "bufferView": self._view(shape.indices, 34963),
            "componentType": shape.index_type,
            "count": shape.index_count,
            "type": "SCALAR",
        }
        self.accessors.extend([position, index])
        n = len(self.accessors)
        prim = {"attributes": {"POSITION": n - 2}, "indices": n - 1, "mode": 4}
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
        self.doc["scene"] = 0
        self.doc["scenes"] = [{"name": scene_name, "nodes": list(roots)}]
        self.doc["nodes"] = self.nodes
        if self.meshes:
            self.doc["meshes"] = self.meshes
        if extensions:
            self.doc["extensions"] = extensions
        if extensions_used:
            self.doc["extensionsUsed"] = sorted(extensions_used)
        self._write_materials()
        self.doc["accessors"] = self.accessors
        self.doc["bufferViews"] = self.views
        self.bin.extend(bytes(-len(self.bin) % 4))
        if self.bin:
            self.doc["buffers"] = [{"byteLength": len(self.bin)}]
        payload = json.dumps(self.doc, sort_keys=True, separators=(",", ":")).encode("utf-8")
        payload += b" " * ((4 - len(payload) % 4) % 4)
        total = 12 + 8 + len(payload) + (8 + len(self.bin) if self.bin else 0)
        out = bytearray(struct.pack("<4sII", b"glTF", 2, total))
        out += struct.pack("<II", len(payload), 0x4E4F534A) + payload
        if self.bin:
            out += struct.pack("<II", len(self.bin), 0x004E4942) + self.bin
        return bytes(out)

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

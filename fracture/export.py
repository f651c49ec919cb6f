"""Export: per-piece GLBs, the in-place scene, manifest, preview, and a deterministic zip."""

from __future__ import annotations

import io
import json
import zipfile
from typing import Any

import numpy as np

from .interior import interior_corners
from .io.glb import GlbBuilder, MeshPart, NodeSpec, encode_shape, material_json
from .metadata import PieceInfo
from .model import F64, INTERIOR, Material, Piece, Surface
from .options import FractureOptions
from .physics import Body, Joint, write_glb
from .preview import render_exploded

ZIP_DATE = (1980, 1, 1, 0, 0, 0)


def _parts(piece: Piece, n_materials: int, options: FractureOptions, surface: Surface, origin: F64) -> list[MeshPart]:
    """One part per exterior material plus one for the cut faces; material n = default, n+1 = interior."""
    parts: list[MeshPart] = []
    ext_materials = sorted(set(piece.face_material.tolist()) - {INTERIOR})
    for m in ext_materials:
        sel = piece.faces[piece.face_material == m]
        used, local = np.unique(sel, return_inverse=True)
        parts.append(
            MeshPart(
                positions=piece.positions[used] - origin,
                faces=local.reshape(-1, 3),
                normals=_unit(piece.normals[used]),
                material=m if m >= 0 else n_materials,
                uvs=piece.uvs[used] if surface.has_uvs else None,
                colors=piece.colors[used] if surface.has_colors else None,
            )
        )
    interior = piece.face_material == INTERIOR
    if interior.any():
        normals, uvs = piece.interior_normals, piece.interior_uvs
        if normals is None or uvs is None:  # pieces that did not go through the interior stage
            normals, uvs = interior_corners(piece, options.interior.uv_scale)
        corners = piece.faces[interior].reshape(-1)
        pos = piece.positions[corners] - origin
        key = np.hstack([pos, normals.reshape(-1, 3)])
        uniq, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
        parts.append(
            MeshPart(
                positions=uniq[:, :3],
                faces=inverse.reshape(-1, 3),
                normals=normals.reshape(-1, 3)[first],
                material=n_materials + 1,
                uvs=uvs.reshape(-1, 2)[first],
                colors=np.tile(options.interior.color, (len(uniq), 1)) if surface.has_colors else None,
            )
        )
    return parts


def _unit(n: F64) -> F64:
    length = np.linalg.norm(n, axis=1, keepdims=True)
    out = np.divide(n, length, out=np.zeros_like(n), where=length > 1e-12)
    out[length[:, 0] <= 1e-12] = (0.0, 1.0, 0.0)
    return out


def _materials(surface: Surface, options: FractureOptions) -> list[dict[str, Any]]:
    mats = [material_json(m) for m in surface.materials]
    mats.append(material_json(Material(name="default", metallic_factor=0.0, roughness_factor=0.8)))
    interior = material_json(
        Material(
            name=options.interior.material,
            base_color_factor=tuple(options.interior.color),  # type: ignore[arg-type]
            metallic_factor=0.0,
            roughness_factor=0.9,
        )
    )
    mats.append(interior)
    return mats


def _compact(parts_per_node: list[list[MeshPart]], materials: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Keep only the materials the parts use, renumbering the parts in place."""
    used = sorted({p.material for parts in parts_per_node for p in parts})
    remap = {m: i for i, m in enumerate(used)}
    for parts in parts_per_node:
        for p in parts:
            p.material = remap[p.material]
    return [materials[m] for m in used]


def build_outputs(
    surface: Surface,
    pieces: list[Piece],
    infos: list[PieceInfo],
    options: FractureOptions,
    manifest: dict[str, Any],
) -> dict[str, bytes]:
    """Every file of the result zip, by name."""
    files: dict[str, bytes] = {}
    materials = _materials(surface, options)
    n_mat = len(surface.materials)
    texture_names = [f"texture_{i:04d}.{img.extension}" for i, img in enumerate(surface.images)]
    # embedded: each piece GLB carries its own images, and the zip needs no shared copies
    embed = options.output.textures == "embedded"
    used_images = {img for m in surface.materials for img, _ in m.textures.values()}
    for i in sorted(used_images):
        if not embed and i < len(surface.images) and surface.images[i].data:
            files[f"pieces/{texture_names[i]}"] = surface.images[i].data
    mode = options.output.physics
    scene_nodes: list[NodeSpec] = []
    bodies: list[Body | None] = [_body(info) for info in infos]
    for piece, info, body in zip(pieces, infos, bodies, strict=True):
        origin = np.asarray(info.centroid)
        parts = _parts(piece, n_mat, options, surface, origin)
        node = NodeSpec(
            name=f"piece_{info.id:04d}",
            parts=parts,
            translation=tuple(surface.world(info.centroid)),  # type: ignore[arg-type]
            extras={"piece": info.id, "volume": info.volume, "mass": info.mass, **_level_extras(info)},
        )
        own = NodeSpec(name=node.name, parts=[MeshPart(**vars(p)) for p in parts], extras=node.extras)
        builder = GlbBuilder(
            _compact([own.parts], materials), surface.images, embed_images=embed, image_uris=texture_names
        )
        files[f"pieces/piece_{info.id:04d}.glb"] = write_glb(builder, [own], [body], mode, scene_name=node.name)
        scene_nodes.append(node)
    if options.output.scene:
        nodes = [
            NodeSpec(nd.name, [MeshPart(**vars(p)) for p in nd.parts], _in_parent(nd, info, infos), nd.extras)
            for nd, info in zip(scene_nodes, infos, strict=True)
        ]
        mats = _compact([nd.parts for nd in nodes], materials)
        top = [info for info in infos if info.level == 1]
        joints = _joints(top, surface) if options.output.joints else None
        # levels: the scene's bodies (and joints) are the first level's; the pieces below ride in
        # their parent's node (a loader would otherwise simulate every level at once, one inside the
        # other); each piece's own GLB carries its body
        scene_bodies = [body if info.level == 1 else None for body, info in zip(bodies, infos, strict=True)]
        parents = [info.parent for info in infos] if len(top) < len(infos) else None
        files["scene.glb"] = write_glb(
            GlbBuilder(mats, surface.images, embed_images=True), nodes, scene_bodies, mode, joints, parents=parents
        )
    if options.output.preview:
        # levels: the preview explodes the deepest level's pieces (the finest, covering the whole)
        deepest = max((info.level for info in infos), default=1)
        shown = [k for k, info in enumerate(infos) if info.level == deepest]
        files["preview.png"] = preview([pieces[k] for k in shown], [infos[k] for k in shown], surface, options)
    # one line: json's C encoder does not indent, and its Python one took 20 ms for 100 pieces
    files["manifest.json"] = (json.dumps(manifest, sort_keys=True, separators=(",", ":")) + "\n").encode("utf-8")
    return files


def _level_extras(info: PieceInfo) -> dict[str, Any]:
    """A node's place in the chunk hierarchy (levels), in its extras: only where there are levels."""
    if info.level == 1 and not info.children:
        return {}
    return {"level": info.level, "parent": info.parent}


def _in_parent(node: NodeSpec, info: PieceInfo, infos: list[PieceInfo]) -> tuple[float, float, float]:
    """A scene node's translation: its centroid, less its parent's (levels) so that nested nodes
    land where their pieces are (world = the sum of the translations down to the node)."""
    if info.parent is None:
        return node.translation
    x, y, z = info.centroid
    px, py, pz = infos[info.parent].centroid
    return (x - px, y - py, z - pz)


def _body(info: PieceInfo) -> Body:
    """A piece's physics in its node's space (origin at its centroid): mass, inertia, hulls."""
    origin = np.asarray(info.centroid)
    hulls = [encode_shape(h.positions - origin, h.faces) for h in info.collider.hulls] if info.collider else []
    return Body(info.mass, info.principal, hulls)


def _joints(infos: list[PieceInfo], surface: Surface) -> list[Joint]:
    """Every bond once (from its lower id), as a fixed joint at its centroid."""
    out = []
    for info in infos:
        for other, bond in info.bonds:
            if other < info.id:
                continue
            (x, y, z), (ax, ay, az), (bx, by, bz) = bond.centroid, info.centroid, infos[other].centroid
            out.append(
                Joint(
                    info.id,
                    other,
                    f"bond_{info.id:04d}_{other:04d}",
                    (x - ax, y - ay, z - az),
                    (x - bx, y - by, z - bz),
                    tuple(surface.world(bond.centroid)),  # type: ignore[arg-type]
                )
            )
    return out


def preview(pieces: list[Piece], infos: list[PieceInfo], surface: Surface, options: FractureOptions) -> bytes:
    if not pieces:
        return render_exploded([], [])
    centre = np.mean([i.centroid for i in infos], axis=0)
    extent = float(np.ptp(np.array([b for i in infos for b in i.bounds]), axis=0).max())
    parts = []
    offsets = []
    textures = _PreviewTextures(surface)
    for piece, info in zip(pieces, infos, strict=True):
        tri = piece.positions[piece.faces]
        parts.append((tri, _face_colours(piece, surface, options, textures), piece.face_material))
        d = np.asarray(info.centroid) - centre
        offsets.append(d * 0.35 + 0.02 * extent * d / max(float(np.linalg.norm(d)), 1e-12))
    return render_exploded(parts, offsets)


#: base colour textures are sampled for the preview at most this size (a preview pixel spans many texels)
_PREVIEW_TEXTURE = 256
#: textures larger than this (after a JPEG's reduced decode) are not sampled: the base colour is used
_PREVIEW_TEXTURE_MAX_PIXELS = 4096 * 4096


class _PreviewTextures:
    """Base colour textures, decoded once each and small, as RGB floats in 0..1 (or None if unreadable)."""

    def __init__(self, surface: Surface) -> None:
        self._images = surface.images
        self._decoded: dict[int, F64 | None] = {}

    def get(self, index: int) -> F64 | None:
        if index not in self._decoded:
            self._decoded[index] = self._decode(index)
        return self._decoded[index]

    def _decode(self, index: int) -> F64 | None:
        from PIL import Image as PILImage

        if not 0 <= index < len(self._images):
            return None
        try:
            encoded = PILImage.open(io.BytesIO(self._images[index].data))
            encoded.draft("RGB", (_PREVIEW_TEXTURE, _PREVIEW_TEXTURE))  # JPEG decodes at a fraction of its size
            if encoded.size[0] * encoded.size[1] > _PREVIEW_TEXTURE_MAX_PIXELS:
                return None  # a huge PNG would be decoded whole: not worth a preview's colours
            rgb = encoded.convert("RGB")
            rgb.thumbnail((_PREVIEW_TEXTURE, _PREVIEW_TEXTURE))
        except (OSError, ValueError, SyntaxError, PILImage.DecompressionBombError):  # an image Pillow cannot read
            return None
        return np.asarray(rgb, dtype=np.float64) / 255.0


def _face_colours(piece: Piece, surface: Surface, options: FractureOptions, textures: _PreviewTextures) -> F64:
    """Per face: the interior colour, or the material's base colour × its texture at the face's
    centre UV × the vertex colours (textures repeat, as glTF's default sampler does)."""
    mat = piece.face_material
    rgb = np.empty((len(mat), 3))
    rgb[mat == INTERIOR] = np.asarray(options.interior.color[:3])
    default = np.array([0.75, 0.75, 0.72])
    for m in np.unique(mat[mat != INTERIOR]).tolist():
        sel = np.flatnonzero(mat == m)
        material = surface.materials[m] if 0 <= m < len(surface.materials) else None
        colour = np.broadcast_to(
            default if material is None else np.asarray(material.base_color_factor[:3]), (len(sel), 3)
        )
        texture = material.textures.get("baseColorTexture") if material is not None else None
        image = textures.get(texture[0]) if texture is not None and surface.has_uvs else None
        if image is not None:
            uv = piece.uvs[piece.faces[sel]].mean(axis=1)
            h, w = image.shape[:2]
            col = (np.floor(np.mod(uv[:, 0], 1.0) * w).astype(np.int64)).clip(0, w - 1)
            row = (np.floor(np.mod(uv[:, 1], 1.0) * h).astype(np.int64)).clip(0, h - 1)
            colour = colour * image[row, col]
        if surface.has_colors:
            colour = colour * piece.colors[piece.faces[sel]].mean(axis=1)[:, :3]
        rgb[sel] = colour
    return rgb


#: entries stored as they are: images are compressed already, and GLBs (float32 positions, normals,
#: UVs) deflate only to ~74 % of their size at ~15 % of a whole job's time (320k triangles into 100
#: pieces: 17.0 MB stored against 12.5 MB at any zlib level from 1 to 6, 0.5-0.7 s to deflate)
_STORED = (".glb", ".png", ".jpg", ".jpeg", ".webp", ".ktx2", ".bin")


def zip_files(files: dict[str, bytes]) -> bytes:
    """A zip with sorted entries, fixed timestamps and permissions: same files, same bytes."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for name in sorted(files):
            info = zipfile.ZipInfo(name, date_time=ZIP_DATE)
            info.external_attr = 0o644 << 16
            info.create_system = 3
            stored = name.endswith(_STORED)
            info.compress_type = zipfile.ZIP_STORED if stored else zipfile.ZIP_DEFLATED
            zf.writestr(info, files[name], compresslevel=None if stored else 6)
    return buf.getvalue()

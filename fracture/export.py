"""Export: per-piece GLBs, the in-place scene, manifest, preview, and a deterministic zip."""

from __future__ import annotations

import io
import json
import struct
import zipfile
import zlib
from typing import Any

import numpy as np

from .collision import weld_by_piece
from .geometry import dense_labels, exact_classes, stable_order
from .interior import interior_corners
from .io.glb import GlbBuilder, NodeSpec, PartData, ShapeData, encode_parts, encode_shapes, material_json
from .metadata import PieceInfo
from .model import F64, I64, INTERIOR, Material, Piece, Surface
from .options import FractureOptions
from .physics import Body, Joint, write_glb
from .preview import render_exploded

ZIP_DATE = (1980, 1, 1, 0, 0, 0)


def _piece_parts(
    pieces: list[Piece], origins: F64, n_materials: int, options: FractureOptions, surface: Surface
) -> list[list[PartData]]:
    """Every piece's primitives, encoded: one part per exterior material (in material order, the
    default first) and one for the cut faces last; material n = default, n+1 = interior. Positions
    are relative to the piece's ``origins`` row. All pieces at once: the per-piece work is slicing."""
    if not pieces:
        return []
    n = len(pieces)
    n_verts = np.array([len(p.positions) for p in pieces], dtype=np.int64)
    n_faces = np.array([len(p.faces) for p in pieces], dtype=np.int64)
    vert_start = np.cumsum(n_verts) - n_verts
    face_piece = np.repeat(np.arange(n), n_faces)
    vert_piece = np.repeat(np.arange(n), n_verts)
    shifted = np.concatenate([p.positions for p in pieces]).astype(np.float64, copy=False)
    shifted -= np.repeat(origins, n_verts, axis=0)
    faces = np.concatenate([p.faces for p in pieces]).astype(np.int64, copy=False)
    faces += np.repeat(vert_start, n_faces)[:, None]
    material = np.concatenate([p.face_material for p in pieces])
    outer = _exterior_parts(pieces, shifted, faces, material, face_piece, n_verts, vert_start, n_materials, surface)
    inner = _interior_parts(pieces, shifted, faces, material, face_piece, vert_piece, options, surface)
    out: list[list[PartData]] = [[] for _ in range(n)]
    for k, part in outer:
        out[k].append(part)
    for k, part in inner:
        out[k].append(part)
    return out


def _exterior_parts(
    pieces: list[Piece],
    shifted: F64,
    faces: I64,
    material: I64,
    face_piece: I64,
    n_verts: I64,
    vert_start: I64,
    n_materials: int,
    surface: Surface,
) -> list[tuple[int, PartData]]:
    """(piece, part) for each exterior material of each piece, in piece then material order; a
    part's vertices are the ones its faces use, in index order (``np.unique`` of its faces)."""
    chosen = np.flatnonzero(material != INTERIOR)
    if len(chosen) == 0:
        return []
    lowest = int(material[chosen].min())
    used, rank = dense_labels(material[chosen] - lowest)  # a few small material indices: a mark per value
    mats = used + lowest
    n_mats = len(mats)
    # faces grouped by (piece, material), in face order within a group (already, for one material)
    order: np.ndarray
    group: np.ndarray
    if n_mats == 1:
        order, group = np.arange(len(chosen)), face_piece[chosen]
    else:
        order, group = stable_order(face_piece[chosen] * n_mats + rank)
        chosen = chosen[order]
    new_group = np.concatenate([[True], group[1:] != group[:-1]])
    keys = group[new_group]
    part_piece, part_rank = keys // n_mats, keys % n_mats
    part_faces = np.diff(np.append(np.flatnonzero(new_group), len(group)))
    # each (piece, material, vertex) a slot, numbered in that order: marking the used ones and
    # counting them gives every part's vertices in index order without a sort (one material:
    # the slots are the vertices)
    corners = np.take(faces, chosen, axis=0)  # (np.take: a fancy row index gathers several times slower)
    if n_mats == 1:
        slot = corners
    else:
        piece = face_piece[chosen]
        base = vert_start * (n_mats - 1)
        slot = (base[piece] + rank[order] * n_verts[piece])[:, None] + corners
    total = int(vert_start[-1] + n_verts[-1]) * n_mats
    mark = np.zeros(total, dtype=bool)
    mark[slot] = True
    upto = np.cumsum(mark)  # used slots up to each slot, itself included
    part_lo = vert_start[part_piece] * n_mats + part_rank * n_verts[part_piece]
    part_hi = part_lo + n_verts[part_piece]
    first = np.where(part_lo > 0, upto[part_lo - 1], 0)  # used slots before each part's
    part_verts = upto[part_hi - 1] - first
    used = np.flatnonzero(mark)
    # a slot's vertex: its offset in its part's run of slots, from the piece's first vertex
    vertex = used - np.repeat(part_lo - vert_start[part_piece], part_verts) if n_mats > 1 else used
    # a corner's index in its part: the used slots before it, less those before its part
    local = upto[slot]
    local -= np.repeat(first + 1, part_faces)[:, None]
    normals = _unit(np.take(np.concatenate([p.normals for p in pieces]), vertex, axis=0))
    uvs = np.take(np.concatenate([p.uvs for p in pieces]), vertex, axis=0) if surface.has_uvs else None
    colors = np.take(np.concatenate([p.colors for p in pieces]), vertex, axis=0) if surface.has_colors else None
    m = mats[part_rank]
    encoded = encode_parts(
        np.where(m >= 0, m, n_materials).tolist(),
        part_verts,
        part_faces,
        np.take(shifted, vertex, axis=0),
        normals,
        uvs,
        colors,
        local,
    )
    return list(zip(part_piece.tolist(), encoded, strict=True))


def _interior_parts(
    pieces: list[Piece],
    shifted: F64,
    faces: I64,
    material: I64,
    face_piece: I64,
    vert_piece: I64,
    options: FractureOptions,
    surface: Surface,
) -> list[tuple[int, PartData]]:
    """(piece, part) of each piece's cut faces: one vertex per distinct (position, normal) of their
    corners, numbered in the order the faces first use them, with that first corner's UVs."""
    chosen = np.flatnonzero(material == INTERIOR)
    if len(chosen) == 0:
        return []
    normals_of, uvs_of = [], []
    for p in pieces:
        normals, uvs = p.interior_normals, p.interior_uvs
        if normals is None or uvs is None:  # pieces that did not go through the interior stage
            normals, uvs = interior_corners(p, options.interior.uv_scale)
        normals_of.append(normals.reshape(-1, 3))
        uvs_of.append(uvs.reshape(-1, 2))
    normal = np.concatenate(normals_of)
    uv = np.concatenate(uvs_of)
    corners = np.take(faces, chosen, axis=0).reshape(-1)
    piece = np.repeat(face_piece[chosen], 3)
    position = np.take(shifted, corners, axis=0)
    # corners at one position (seam copies welded, within a piece) with one normal are one vertex
    used = np.flatnonzero(np.bincount(corners, minlength=len(shifted)))
    spot = np.zeros(len(shifted), dtype=np.int64)
    spot[used] = weld_by_piece(np.take(shifted, used, axis=0), vert_piece[used])
    leader = _corner_leaders(spot[corners], normal)
    # vertices numbered by their first corner: the corners are in piece order, so are the vertices
    new = np.zeros(len(corners), dtype=bool)
    new[leader] = True
    number = np.cumsum(new) - 1
    vertex_of = number[leader]
    firsts = np.flatnonzero(new)
    counts = np.bincount(piece[firsts], minlength=len(pieces))
    has = np.flatnonzero(counts)
    start = np.cumsum(counts) - counts
    local = (vertex_of - start[piece]).reshape(-1, 3)
    colors = np.tile(options.interior.color, (len(firsts), 1)) if surface.has_colors else None
    face_counts = np.bincount(face_piece[chosen], minlength=len(pieces))[has]
    n_materials = len(surface.materials)
    at = firsts
    encoded = encode_parts(
        [n_materials + 1] * len(has),
        counts[has],
        face_counts,
        np.take(position, at, axis=0),
        np.take(normal, at, axis=0),
        np.take(uv, at, axis=0),
        colors,
        local,
    )
    return list(zip(has.tolist(), encoded, strict=True))


def _corner_leaders(spot: I64, normal: F64) -> I64:
    """Each corner's class leader: the first corner with the same ``spot`` (a position's id) and
    the bit-same normal (-0.0 and 0.0 one value).

    Each spot's first corner comes from one ``minimum.at`` over a table of spots (no sort);
    almost every spot has one normal (a flat crack's plane, or a noisy crack's smoothed normal),
    and only the spots where corners of several normals meet are split further, exactly."""
    n = len(spot)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    index = np.arange(n)
    first_at = np.full(int(spot.max()) + 1, n, dtype=np.int64)
    np.minimum.at(first_at, spot, index)
    leader = first_at[spot]
    lead = np.take(
        normal, leader, axis=0
    )  # (the columns compared one by one: np.any over rows costs several times more)
    differs = (normal[:, 0] != lead[:, 0]) | (normal[:, 1] != lead[:, 1]) | (normal[:, 2] != lead[:, 2])
    if not differs.any():
        return leader
    # spots with several normals: their corners classed again by (spot, normal), in corner order
    mixed = np.zeros(len(first_at), dtype=bool)
    mixed[spot[differs]] = True
    members = np.flatnonzero(mixed[spot])
    rows = np.empty((len(members), 4))
    rows[:, 0] = spot[members]
    rows[:, 1:] = np.take(normal, members, axis=0)
    first_of, inverse = exact_classes(rows)
    leader[members] = members[first_of][inverse]
    return leader


def _corner_classes(spot: I64, normal: F64) -> tuple[I64, I64]:
    """(first, class): ``_corner_leaders`` as the first corner of each class (ascending) and each
    corner's class."""
    first, corner_class = np.unique(_corner_leaders(spot, normal), return_inverse=True)
    return first, corner_class.reshape(-1)


def _unit(n: F64) -> F64:
    # the rows' lengths as np.linalg.norm takes them, column by column (the same floats, faster)
    length = np.sqrt(n[:, 0] * n[:, 0] + n[:, 1] * n[:, 1] + n[:, 2] * n[:, 2])[:, None]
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
    shared: dict[tuple[int, ...], str] = {}  # the materials' JSON, by the materials a GLB uses
    scene_nodes: list[NodeSpec] = []
    origins = np.array([info.centroid for info in infos], dtype=np.float64).reshape(-1, 3)
    bodies: list[Body | None] = list(_bodies(infos, origins))
    # the nodes' world translations (``Surface.world`` of each centroid: the same floats)
    world = (origins + surface.origin if surface.origin.any() else origins).tolist()
    every_parts = _piece_parts(pieces, origins, n_mat, options, surface)
    for parts, info, body, at in zip(every_parts, infos, bodies, world, strict=True):
        node = NodeSpec(
            name=f"piece_{info.id:04d}",
            parts=parts,
            translation=(at[0], at[1], at[2]),
            extras={"piece": info.id, "volume": info.volume, "mass": info.mass, **_level_extras(info)},
        )
        own = NodeSpec(name=node.name, parts=parts, extras=node.extras)
        builder = GlbBuilder(materials, surface.images, embed_images=embed, image_uris=texture_names, shared=shared)
        files[f"pieces/piece_{info.id:04d}.glb"] = write_glb(builder, [own], [body], mode, scene_name=node.name)
        scene_nodes.append(node)
    if options.output.scene:
        nodes = [
            NodeSpec(nd.name, nd.parts, _in_parent(nd, info, infos), nd.extras)
            for nd, info in zip(scene_nodes, infos, strict=True)
        ]
        mats = materials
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
    files["manifest.json"] = (_manifest_json(manifest) + "\n").encode("utf-8")
    return files


def _manifest_json(manifest: dict[str, Any]) -> str:
    """``json.dumps(manifest, sort_keys=True)`` on one line (json's C encoder does not indent, and
    its Python one took 20 ms for 100 pieces), the pieces' neighbours written here.

    Most of a manifest's floats are its bonds', each written twice (once from each piece) and
    their reprs are most of its cost: ``_neighbours_json`` writes each bond's once. The rest goes
    through json, each piece's neighbours a mark that its text then replaces; where a mark is
    not found once a piece (a string of the input holding it) json writes the whole."""
    pieces = manifest.get("pieces")
    texts = _neighbours_json(pieces) if isinstance(pieces, list) and pieces else None
    if pieces is None or texts is None:
        return json.dumps(manifest, sort_keys=True, separators=_SEPARATORS)
    marked = {**manifest, "pieces": [{**p, "neighbours": _MARK} for p in pieces]}
    parts = json.dumps(marked, sort_keys=True, separators=_SEPARATORS).split(_MARK_JSON)
    if len(parts) != len(texts) + 1:
        return json.dumps(manifest, sort_keys=True, separators=_SEPARATORS)
    out = [parts[0]]
    for text, part in zip(texts, parts[1:], strict=True):
        out += [text, part]
    return "".join(out)


_SEPARATORS = (",", ":")
_MARK = "\x00neighbours\x00"
_MARK_JSON = json.dumps(_MARK)
_NEIGHBOUR_KEYS = {"area", "centroid", "id", "normal"}


def _neighbours_json(pieces: list[Any]) -> list[str] | None:
    """Each piece's ``neighbours`` as ``json.dumps(sort_keys=True)`` writes them; None where an
    entry is not the ``metadata.attach_bonds`` kind (an int id, float area, three-float normal and
    centroid) or holds a float json writes otherwise (NaN, Infinity).

    A bond's two entries share its area and centroid floats (the very objects) and have opposite
    normals: the second reuses the first's text, its normal's signs turned (exact for nonzero
    components: -x is x with its sign bit turned, and so is its repr)."""
    first: dict[int, tuple[Any, ...]] = {}  # by the area's id: the entry written, its texts
    out = []
    for p in pieces:
        entries = p.get("neighbours") if isinstance(p, dict) else None
        if type(entries) is not list:
            return None
        texts = []
        for e in entries:
            if type(e) is not dict or e.keys() != _NEIGHBOUR_KEYS:
                return None
            a, c, n, i = e["area"], e["centroid"], e["normal"], e["id"]
            if type(a) is not float or type(i) is not int or type(c) is not list or type(n) is not list:
                return None
            seen = first.pop(id(a), None)  # held there, the area cannot have been freed and its id reused
            if seen is not None and _same_bond(seen, a, c, n):
                head, (n0, n1, n2) = seen[5], seen[6]
                normal = f"{_turned(n0)},{_turned(n1)},{_turned(n2)}"
            else:
                cs, ns = _reprs(c), _reprs(n)
                if cs is None or ns is None:
                    return None
                area, centroid, normal = repr(a), ",".join(cs), ",".join(ns)
                if "n" in area or "n" in centroid or "n" in normal:  # nan, inf: json writes NaN, Infinity
                    return None
                head = f'{{"area":{area},"centroid":[{centroid}],"id":'
                if seen is None:
                    first[id(a)] = (a, c[0], c[1], c[2], n, head, ns)
            texts.append(f'{head}{i},"normal":[{normal}]}}')
        out.append("[" + ",".join(texts) + "]")
    return out


def _same_bond(seen: tuple[Any, ...], area: float, centroid: list[Any], normal: list[Any]) -> bool:
    """Whether an entry is the other side of ``seen``'s bond: its area and centroid the very
    floats, its normal the exact opposite, no component zero (0.0 and -0.0 compare equal)."""
    a, c0, c1, c2, n = seen[:5]
    return (
        a is area
        and len(centroid) == 3
        and centroid[0] is c0
        and centroid[1] is c1
        and centroid[2] is c2
        and len(normal) == 3
        and all(type(x) is float and x != 0.0 and x == -y for x, y in zip(normal, n, strict=True))
    )


def _reprs(values: list[Any]) -> tuple[str, str, str] | None:
    """Three floats' reprs (json writes a finite float so), or None if they are not three floats."""
    if len(values) != 3:
        return None
    x, y, z = values
    if type(x) is not float or type(y) is not float or type(z) is not float:
        return None
    return repr(x), repr(y), repr(z)


def _turned(text: str) -> str:
    """The repr of -x from the repr of a nonzero x."""
    return text[1:] if text[0] == "-" else "-" + text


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


def _bodies(infos: list[PieceInfo], origins: F64) -> list[Body]:
    """Every piece's physics in its node's space (origin at its centroid): mass, inertia, hulls
    (all pieces' hulls encoded at once)."""
    hulls = [(k, h) for k, info in enumerate(infos) if info.collider is not None for h in info.collider.hulls]
    shapes = []
    if hulls:
        owner = np.array([k for k, _ in hulls], dtype=np.int64)
        counts = np.array([len(h.positions) for _, h in hulls], dtype=np.int64)
        positions = np.concatenate([h.positions for _, h in hulls]) - np.take(origins, np.repeat(owner, counts), axis=0)
        faces = np.concatenate([h.faces for _, h in hulls]).reshape(-1, 3)
        shapes = encode_shapes(positions, faces, counts, np.array([len(h.faces) for _, h in hulls]))
    per: list[list[ShapeData]] = [[] for _ in infos]
    for (k, _), shape in zip(hulls, shapes, strict=True):
        per[k].append(shape)
    return [Body(info.mass, info.principal, mine) for info, mine in zip(infos, per, strict=True)]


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
#: the rest (the manifest, text) deflates at zlib's fastest level: a 100-piece manifest (300 KB of
#: JSON, mostly bonds) took 15 ms at level 6 and takes 3 ms at level 1, for 13 % more bytes
_DEFLATE_LEVEL = 1


def zip_files(files: dict[str, bytes]) -> bytes:
    """A zip with sorted entries, fixed timestamps and permissions: same files, same bytes.

    Written here, record by record, as ``zipfile`` writes them (``_zip_by_zipfile``, the same
    bytes, kept for archives that need zip64): zipfile's ``writestr`` cost ~40 µs an entry (a
    ZipInfo, a seek back to rewrite each local header), 4 ms of a 100-piece job."""
    names = sorted(files)
    if len(names) >= 0xFFFF or sum(len(files[n]) for n in names) > _ZIP64_LIMIT // 2:
        return _zip_by_zipfile(files)
    chunks: list[bytes] = []
    directory: list[bytes] = []
    offset = 0
    for name in names:
        data = files[name]
        if name.endswith(_STORED):
            method, body = zipfile.ZIP_STORED, data
        else:
            packer = zlib.compressobj(_DEFLATE_LEVEL, zlib.DEFLATED, -15)
            method, body = zipfile.ZIP_DEFLATED, packer.compress(data) + packer.flush()
        try:
            encoded, flags = name.encode("ascii"), 0
        except UnicodeEncodeError:
            encoded, flags = name.encode("utf-8"), 0x800
        crc, size, packed = zlib.crc32(data), len(data), len(body)
        common = (flags, method, _DOS_TIME, _DOS_DATE, crc, packed, size, len(encoded))
        chunks += [_LOCAL.pack(b"PK\x03\x04", _VERSION, 0, *common, 0), encoded, body]
        directory += [_CENTRAL.pack(b"PK\x01\x02", _VERSION, 3, _VERSION, 0, *common, 0, 0, 0, 0, _MODE, offset)]
        directory.append(encoded)
        offset += _LOCAL.size + len(encoded) + packed
    size = sum(len(d) for d in directory)
    end = _END.pack(b"PK\x05\x06", 0, 0, len(names), len(names), size, offset, 0)
    return b"".join(chunks + directory + [end])


#: the records zipfile writes (its structFileHeader, structCentralDir, structEndArchive), version
#: 2.0 to create and extract, made on Unix (3), mode rw-r--r--, at ``ZIP_DATE``
_LOCAL = struct.Struct("<4s2B4HL2L2H")
_CENTRAL = struct.Struct("<4s4B4HL2L5H2L")
_END = struct.Struct("<4s4H2LH")
_VERSION = 20
_MODE = 0o644 << 16
_DOS_DATE = (ZIP_DATE[0] - 1980) << 9 | ZIP_DATE[1] << 5 | ZIP_DATE[2]
_DOS_TIME = ZIP_DATE[3] << 11 | ZIP_DATE[4] << 5 | ZIP_DATE[5] // 2
_ZIP64_LIMIT = (1 << 31) - 1


def _zip_by_zipfile(files: dict[str, bytes]) -> bytes:
    """``zip_files`` by ``zipfile`` (zip64 where an archive needs it)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for name in sorted(files):
            info = zipfile.ZipInfo(name, date_time=ZIP_DATE)
            info.external_attr = _MODE
            info.create_system = 3
            stored = name.endswith(_STORED)
            info.compress_type = zipfile.ZIP_STORED if stored else zipfile.ZIP_DEFLATED
            zf.writestr(info, files[name], compresslevel=None if stored else _DEFLATE_LEVEL)
    return buf.getvalue()

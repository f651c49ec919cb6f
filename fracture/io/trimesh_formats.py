"""OBJ, STL and PLY through trimesh, turned into the same ``Asset`` as glTF."""

from __future__ import annotations

import io

import numpy as np
import trimesh

from ..errors import NoMeshError, UnreadableFileError
from ..model import Asset, Image, Material, Primitive


def load_with_trimesh(data: bytes, fmt: str) -> Asset:
    try:
        loaded = trimesh.load(io.BytesIO(data), file_type=fmt, process=False, maintain_order=True)
    except MemoryError:
        raise  # not the file's fault: the service reports it as out-of-memory
    except Exception as exc:  # trimesh raises anything from ValueError to IndexError on bad files
        raise UnreadableFileError(f"{fmt.upper()} file could not be parsed: {type(exc).__name__}: {exc}") from None
    geoms: list[trimesh.Trimesh]
    if isinstance(loaded, trimesh.Scene):
        geoms = [g for g in loaded.dump(concatenate=False) if isinstance(g, trimesh.Trimesh)]
    elif isinstance(loaded, trimesh.Trimesh):
        geoms = [loaded]
    else:
        geoms = []
    geoms = [g for g in geoms if len(g.faces)]
    if not geoms:
        raise NoMeshError(f"the {fmt.upper()} file holds no triangles")
    asset = Asset(primitives=[], source_format=fmt)
    for g in geoms:
        prim = Primitive(
            positions=np.asarray(g.vertices, dtype=np.float64),
            faces=np.asarray(g.faces, dtype=np.int64),
        )
        # trimesh (process=False) passes both through as the file has them
        if prim.positions.ndim != 2 or prim.positions.shape[1] != 3:
            raise UnreadableFileError(f"{fmt.upper()} vertices do not have 3 coordinates each")
        n, lowest, highest = len(prim.positions), int(prim.faces.min()), int(prim.faces.max())
        if lowest < 0 or highest >= n:
            bad = lowest if lowest < 0 else highest
            raise UnreadableFileError(
                f"{fmt.upper()} face refers to vertex {bad}, but the file has {n} vertices", vertex=bad, vertices=n
            )
        # only normals the file has: asking trimesh for ``vertex_normals`` otherwise computes them from
        # the faces, warning on coordinates past float range (the engine makes its own, quietly)
        if "vertex_normals" in g._cache:
            prim.normals = np.asarray(g.vertex_normals, dtype=np.float64)
        visual = g.visual
        if isinstance(visual, trimesh.visual.TextureVisuals):
            if visual.uv is not None and len(visual.uv) == len(g.vertices):
                prim.uvs = np.asarray(visual.uv, dtype=np.float64)
                prim.uvs[:, 1] = 1.0 - prim.uvs[:, 1]  # OBJ's v points up, glTF's down
            prim.material = _material(asset, visual.material)
        elif isinstance(visual, trimesh.visual.ColorVisuals) and visual.kind == "vertex":
            prim.colors = np.asarray(visual.vertex_colors, dtype=np.float64) / 255.0
        asset.primitives.append(prim)
    return asset


def _material(asset: Asset, mat: object) -> int | None:
    if mat is None:
        return None
    pbr = mat.to_pbr() if hasattr(mat, "to_pbr") else mat
    out = Material(name=str(getattr(pbr, "name", "") or ""))
    factor = getattr(pbr, "baseColorFactor", None)
    if factor is not None:
        out.base_color_factor = tuple(float(x) / (255.0 if np.max(factor) > 1 else 1.0) for x in factor)  # type: ignore[assignment]
    image = getattr(pbr, "baseColorTexture", None)
    if image is not None:
        buf = io.BytesIO()
        image.save(buf, format="PNG")
        asset.images.append(Image(buf.getvalue(), "image/png", "baseColor"))
        out.textures["baseColorTexture"] = (len(asset.images) - 1, None)
    asset.materials.append(out)
    return len(asset.materials) - 1

"""Plain data the pipeline stages pass to each other.

Array shapes in docstrings: ``(n, 3) float64`` etc. Positions are world space
(node transforms applied) after loading.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
import numpy.typing as npt

F64 = npt.NDArray[np.float64]
F32 = npt.NDArray[np.float32]
I64 = npt.NDArray[np.int64]
U32 = npt.NDArray[np.uint32]

INTERIOR = -2  # face_material of a triangle made by the cut


@dataclass
class Image:
    """An encoded texture image, kept as the original bytes (never re-encoded)."""

    data: bytes
    mime_type: str  # "image/png" | "image/jpeg" | ...
    name: str = ""

    @property
    def extension(self) -> str:
        return {"image/png": "png", "image/jpeg": "jpg", "image/webp": "webp"}.get(self.mime_type, "bin")


@dataclass
class Material:
    """A glTF 2.0 core material. Texture slots refer to ``Asset.images`` by index."""

    name: str = ""
    base_color_factor: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    metallic_factor: float = 1.0
    roughness_factor: float = 1.0
    emissive_factor: tuple[float, float, float] = (0.0, 0.0, 0.0)
    alpha_mode: str = "OPAQUE"
    alpha_cutoff: float | None = None
    double_sided: bool = False
    #: slot ("baseColorTexture", "metallicRoughnessTexture", "normalTexture",
    #: "occlusionTexture", "emissiveTexture") -> (image index, sampler dict or None)
    textures: dict[str, tuple[int, dict[str, Any] | None]] = field(default_factory=dict)


@dataclass
class Primitive:
    """One triangle list with one material, in world space.

    positions : (n, 3) float64
    faces     : (m, 3) int64 into positions
    normals   : (n, 3) float64 or None
    uvs       : (n, 2) float64 or None (TEXCOORD_0)
    colors    : (n, 4) float64 or None (COLOR_0, linear RGBA)
    """

    positions: F64
    faces: I64
    normals: F64 | None = None
    uvs: F64 | None = None
    colors: F64 | None = None
    material: int | None = None


@dataclass
class Asset:
    """What a loader produced: triangles with attributes, materials and images."""

    primitives: list[Primitive]
    materials: list[Material] = field(default_factory=list)
    images: list[Image] = field(default_factory=list)
    source_format: str = ""
    #: things the loader skipped or changed, shown by ``fracture info`` and in the manifest
    notes: list[str] = field(default_factory=list)
    instances: int = 0

    @property
    def triangle_count(self) -> int:
        return int(sum(len(p.faces) for p in self.primitives))


@dataclass
class Surface:
    """All primitives concatenated, with per-vertex attributes of one layout.

    positions     : (n, 3) float64, seam copies still separate (as glTF stores them)
    faces         : (m, 3) int64
    normals       : (n, 3) float64
    uvs           : (n, 2) float64 (zeros where the input had none)
    colors        : (n, 4) float64 (ones where the input had none)
    face_material : (m,) int64 index into ``materials`` (-1 = default material)
    weld          : (n,) int64, the representative vertex of each vertex's position class
    origin        : (3,) float64 world position that ``positions`` are relative to (zero unless
                    the mesh lies far from the world origin; see ``validate.local_origin``)
    """

    positions: F64
    faces: I64
    normals: F64
    uvs: F64
    colors: F64
    face_material: I64
    weld: I64
    has_normals: bool
    has_uvs: bool
    has_colors: bool
    materials: list[Material]
    images: list[Image]
    notes: list[str] = field(default_factory=list)
    origin: F64 = field(default_factory=lambda: np.zeros(3))

    @property
    def triangle_count(self) -> int:
        return len(self.faces)

    def world(self, point: Any) -> list[float]:
        """An engine point (about ``origin``) in world units; the very same floats when the
        origin is zero, as it is for most meshes (``-0.0 + 0.0`` would print as ``0.0``)."""
        shifted = np.asarray(point, dtype=np.float64) + self.origin if self._shifted else point
        return [float(x) for x in shifted]

    @cached_property
    def _shifted(self) -> bool:
        # asked once: the manifest and the bonds call ``world`` ~10 times a piece (the origin is
        # never changed in place; a changed surface is a new one, by dataclasses.replace)
        return bool(self.origin.any())

    def welded_faces(self) -> I64:
        """Faces re-indexed onto position-welded vertices."""
        return self.weld[self.faces]


@dataclass
class Piece:
    """One island of mesh ∩ cell.

    positions      : (n, 3) float64
    faces          : (m, 3) int64
    normals        : (n, 3) float64
    uvs            : (n, 2) float64
    colors         : (n, 4) float64
    face_material  : (m,) int64, material index, -1 default material, INTERIOR for cut faces
    face_neighbour : (m,) int64, for cut faces the site across the plane (cells.BOX_FACE if none)
    face_normal    : (m, 3) float64, for cut faces the outward normal of their cell plane
    """

    cell: int
    positions: F64
    faces: I64
    normals: F64
    uvs: F64
    colors: F64
    face_material: I64
    face_neighbour: I64
    face_normal: F64
    volume: float
    #: per corner of each cut face, in face order (``interior`` stage): normals (k, 3, 3), UVs (k, 3, 2)
    interior_normals: F64 | None = None
    interior_uvs: F64 | None = None


@dataclass
class Solid:
    """The input's runs (one reserved original id per material) and its measures.

    The kernel's solid of the whole mesh is built only when needed: the cut
    usually gives the kernel just the band (see ``band.py``).
    """

    surface: Surface
    run_ids: U32  # original id of each run of ``order``
    run_starts: I64  # run boundaries in ``order``
    order: I64  # surface faces sorted by material
    run_material: dict[int, int]  # original id -> material index
    fan_id: int  # original id of fan triangles
    volume: float
    lo: F64
    hi: F64

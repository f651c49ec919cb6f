"""Fracture options: the JSON contract of SPEC.md, validated with field-named errors."""

from __future__ import annotations

import hashlib
import json
import math
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator
from pydantic_core import PydanticCustomError

from .errors import OptionsError

MAX_PIECES = 1000
#: levels of fracture below the first (each piece fractured again)
MAX_LEVELS = 3
#: pieces under this share of the input volume merge into a neighbour by default: specks (Duck into 24,
#: seed 7 gave one of 5e-9 with 8 triangles) whose mass makes a physics solver unstable; a thousandth
#: of the mean piece even at 1000 pieces
DEFAULT_MIN_PIECE_VOLUME = 1e-6

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Vec4 = Annotated[list[float], Field(min_length=4, max_length=4)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    @field_validator("*", mode="after")
    @classmethod
    def _finite(cls, value: Any) -> Any:
        def check(v: Any) -> None:
            if isinstance(v, float) and not math.isfinite(v):
                raise ValueError("must be a finite number")
            if isinstance(v, list):
                for x in v:
                    check(x)

        check(value)
        return value


class UniformSites(_Strict):
    """``pieces`` sites spread uniformly inside the volume."""

    mode: Literal["uniform"] = "uniform"


class ImpactSites(_Strict):
    """Sites clustered around an impact point: small pieces near it, large far away."""

    mode: Literal["impact"]
    point: Vec3 = Field(description="the impact point, world units")
    radius: float = Field(gt=0, description="radius around the point that holds the dense sites, world units")
    concentration: float = Field(
        default=0.75, ge=0, le=1, description="fraction of the sites placed within radius of point"
    )


class ExplicitSites(_Strict):
    """User-given site positions (world units); ``pieces`` is ignored."""

    mode: Literal["explicit"]
    points: list[Vec3] = Field(min_length=2, max_length=MAX_PIECES, description="one site per piece, world units")


class BrickParams(_Strict):
    """``brick``: courses in running bond along the pattern's x, stacked along y, through z."""

    size: Vec3 = Field(
        default=[0.5, 0.25, 0.25],
        description="brick length (x), height (y) and depth (z), pattern units",
    )
    mortar: float = Field(default=0.0, ge=0, description="mortar joint between bricks, pattern units (0: none)")
    bond: float = Field(default=0.5, ge=0, lt=1, description="offset of every other course, fraction of a length")

    @field_validator("size")
    @classmethod
    def _positive(cls, v: list[float]) -> list[float]:
        if any(x <= 0 for x in v):
            raise ValueError("brick sizes must be positive")
        return v


class RadialParams(_Strict):
    """``radial``: glass; sites on rays and rings around the placement point, in its xy plane."""

    rays: int = Field(default=10, ge=3, le=64, description="rays around the point")
    rings: int = Field(default=5, ge=1, le=32, description="rings out to the pattern's unit radius")
    growth: float = Field(default=1.6, ge=1, le=4, description="each ring this much wider than the one inside it")
    jitter: float = Field(
        default=0.3, ge=0, le=1, description="random displacement of each site, fraction of its spacing"
    )


class SliceParams(_Strict):
    """``slice``: full planes along the pattern's axes (planks, columns)."""

    counts: Annotated[list[int], Field(min_length=3, max_length=3)] = Field(
        default=[3, 1, 1], description="number of slices along x, y and z (1: no cut along it)"
    )
    angle_jitter: float = Field(default=5.0, ge=0, le=45, description="random tilt of each plane, degrees")
    offset_jitter: float = Field(
        default=0.2, ge=0, le=0.45, description="random shift of each plane, fraction of the spacing"
    )

    @field_validator("counts")
    @classmethod
    def _counts(cls, v: list[int]) -> list[int]:
        if any(c < 1 or c > 64 for c in v):
            raise ValueError("each count must lie in 1..64")
        if v[0] * v[1] * v[2] < 2:
            raise ValueError("at least one axis needs two or more slices")
        if v[0] * v[1] * v[2] > MAX_PIECES:
            raise ValueError(f"at most {MAX_PIECES} pieces in all")
        return v


class ClusteredParams(_Strict):
    """``clustered``: clusters of sites around random centres (Chaos' Clustered Voronoi)."""

    clusters: int = Field(default=6, ge=1, le=100, description="number of cluster centres")
    per_cluster: int = Field(default=6, ge=1, le=100, description="sites in each cluster")
    spread: float = Field(default=0.2, gt=0, le=2, description="cluster radius, pattern units")
    background: int = Field(default=8, ge=0, le=500, description="sites spread uniformly besides the clusters")


#: the parameters each parametric built-in pattern takes
PATTERN_PARAMS: dict[str, type[_Strict]] = {
    "brick": BrickParams,
    "radial": RadialParams,
    "slice": SliceParams,
    "clustered": ClusteredParams,
}
PatternParams = BrickParams | RadialParams | SliceParams | ClusteredParams


class PatternSites(_Strict):
    """A pattern placed by point, uniform scale and rotation (quaternion x, y, z, w): a built-in one
    (``GET /v1/patterns``) or a saved one (by id or name)."""

    mode: Literal["pattern"]
    name: str = Field(min_length=1, max_length=128, description="a built-in pattern, or a saved pattern's id or name")
    point: Vec3 = Field(
        default=[0.0, 0.0, 0.0], description="where the pattern's origin goes, world units"
    )
    scale: float = Field(default=1.0, gt=0, description="world units per pattern unit (patterns span about ±1)")
    rotation: Vec4 = Field(
        default=[0.0, 0.0, 0.0, 1.0], description="the pattern's orientation, a quaternion x, y, z, w"
    )
    params: PatternParams | None = Field(
        default=None,
        description="parameters of a parametric pattern (brick, radial, slice, clustered); defaults filled in",
    )

    @field_validator("rotation")
    @classmethod
    def _unit_quaternion(cls, q: list[float]) -> list[float]:
        if math.sqrt(sum(x * x for x in q)) < 1e-9:
            raise ValueError("rotation quaternion must not be zero")
        return q

    @model_validator(mode="before")
    @classmethod
    def _params_of_the_named_pattern(cls, data: Any) -> Any:
        # the params are validated by the model of the named pattern, so errors name its fields
        # (sites.params.rays) and the canonical options carry that pattern's defaults
        if not isinstance(data, dict):
            return data
        model = PATTERN_PARAMS.get(str(data.get("name")))
        params = data.get("params")
        if model is None:
            if params is not None:
                raise PydanticCustomError(
                    "params",
                    "params: only the parametric patterns take params ({names})",
                    {"names": ", ".join(sorted(PATTERN_PARAMS))},
                )
            return data
        if isinstance(params, model):
            return data
        try:
            return {**data, "params": model.model_validate(params or {})}
        except ValidationError as exc:  # the same errors, located under params
            located = [
                {"type": e["type"], "loc": ("params", *e["loc"]), "input": e["input"], "ctx": e.get("ctx", {})}
                for e in exc.errors(include_url=False)
            ]
            raise ValidationError.from_exception_data(exc.title, located) from None  # type: ignore[arg-type]


SiteOptions = Annotated[UniformSites | ImpactSites | ExplicitSites | PatternSites, Field(discriminator="mode")]


class InteriorOptions(_Strict):
    material: str = Field(
        default="interior", min_length=1, max_length=64, description="name of the cut faces' material"
    )
    color: Vec4 = Field(
        default=[0.8, 0.35, 0.25, 1.0], description="base colour of the cut faces, linear RGBA in 0..1"
    )
    uv_scale: float = Field(default=1.0, gt=0, description="cut faces' planar UVs: texture repeats per world unit")

    @field_validator("color")
    @classmethod
    def _unit_range(cls, c: list[float]) -> list[float]:
        if any(x < 0 or x > 1 for x in c):
            raise ValueError("colour components must lie in [0, 1]")
        return c


class SimplifyOptions(_Strict):
    ratio: float = Field(gt=0, le=1, description="fraction of each piece's outer triangles to keep")


class NoiseOptions(_Strict):
    """Noisy cracks: each crack becomes one displaced surface shared by both of its pieces."""

    amplitude: float = Field(
        default=0.0, ge=0, le=0.5, description="crack displacement, fraction of the mean cell size (0: flat cracks)"
    )
    frequency: float = Field(default=1.0, gt=0, le=16, description="noise features per mean cell size")
    octaves: int = Field(
        default=3, ge=1, le=8, description="fractal octaves, each twice the frequency, half the amplitude"
    )
    detail: int = Field(
        default=16,
        ge=2,
        le=64,
        description="finest subdivisions of a crack per mean cell size; coarser where the crack's surface stays "
        "within 1/8 of that spacing of its noise",
    )


class CollisionOptions(_Strict):
    """Collision shapes per piece, for physics engines."""

    mode: Literal["hull", "decompose", "none"] = Field(
        default="hull", description="hull: one convex hull per piece; decompose: convex parts of concave pieces"
    )
    max_vertices: int = Field(default=64, ge=4, le=255, description="most vertices of each convex hull")
    max_hulls: int = Field(default=8, ge=1, le=64, description="most convex parts per piece (decompose)")


class OutputOptions(_Strict):
    scene: bool = Field(default=True, description="write scene.glb, every piece in place")
    preview: bool = Field(default=True, description="write preview.png, an exploded view")
    physics: Literal["khr", "omi", "none"] = Field(
        default="khr",
        description="physics in the GLBs: KHR_physics_rigid_bodies, OMI_physics_body + OMI_physics_shape, or none",
    )
    joints: bool = Field(default=False, description="bonds as fixed joints between bonded pieces in scene.glb")
    textures: Literal["shared", "embedded"] = Field(
        default="shared",
        description="piece GLBs reference the zip's shared texture files, or embed them (self-contained pieces)",
    )


class LevelOptions(_Strict):
    """One more level of fracture: every piece of the level above is fractured again."""

    pieces: int = Field(default=8, ge=2, le=MAX_PIECES, description="sites inside each piece of the level above")
    sites: SiteOptions = Field(
        default=UniformSites(),
        description="how the sites are placed in each piece: uniform inside it; impact and explicit in world "
        "units; a pattern left at its default point and scale is centred on each piece and scaled to it",
    )


class FractureOptions(_Strict):
    pieces: int = Field(default=16, ge=2, le=MAX_PIECES, description="number of Voronoi sites (pieces)")
    seed: int = Field(default=0, ge=0, le=2**63 - 1, description="same input and options give the same bytes")
    sites: SiteOptions = Field(default=UniformSites(), description="how the sites are placed")
    interior: InteriorOptions = Field(default=InteriorOptions(), description="the cut faces' material")
    gap: float = Field(default=0.0, ge=0, description="space left between neighbouring pieces, world units")
    min_piece_volume: float = Field(
        default=DEFAULT_MIN_PIECE_VOLUME,
        ge=0,
        lt=1,
        description="pieces under this fraction of the input volume merge into a neighbour (0: keep all)",
    )
    simplify: SimplifyOptions | None = Field(default=None, description="simplify each piece's outer surface")
    density: float = Field(default=1000.0, gt=0, description="kg/m³ (glTF is in metres): masses are in kg")
    repair: bool = Field(default=False, description="weld, fix winding, fill holes and drop stray bodies first")
    output: OutputOptions = Field(default=OutputOptions(), description="which files the zip holds")
    collision: CollisionOptions = Field(default=CollisionOptions(), description="collision shapes per piece")
    levels: list[LevelOptions] = Field(
        default=[], max_length=MAX_LEVELS, description="up to three more levels: each piece fractured again"
    )
    noise: NoiseOptions | None = Field(
        default=None, description="noisy cracks; none: the saved pattern's own noise, or flat cracks"
    )

    def canonical_json(self) -> str:
        """The options as canonical JSON: sorted keys, no spaces, defaults filled in."""
        return json.dumps(self.model_dump(mode="json"), sort_keys=True, separators=(",", ":"))


class SavedPattern(_Strict):
    """A user's own fracture pattern: sites in the unit frame (about ±1), placed like a built-in one."""

    sites: list[Vec3] = Field(min_length=2, max_length=MAX_PIECES, description="the sites, pattern units (about ±1)")
    name: str | None = Field(default=None, min_length=1, max_length=64, description="a display name to use it by")
    description: str = Field(default="", max_length=500)
    noise: NoiseOptions | None = Field(default=None, description="noise used when a job gives none")

    @field_validator("sites")
    @classmethod
    def _in_frame(cls, v: list[list[float]]) -> list[list[float]]:
        if any(abs(x) > 100 for p in v for x in p):
            raise ValueError("sites must lie within ±100 pattern units (the frame is about ±1)")
        if len({tuple(p) for p in v}) != len(v):
            raise ValueError("two or more sites are identical")
        return v

    def content_json(self) -> str:
        """Canonical JSON of what the pattern cuts with (sites and noise, not its name)."""
        body = self.model_dump(mode="json", include={"sites", "noise"})
        return json.dumps(body, sort_keys=True, separators=(",", ":"))

    @property
    def id(self) -> str:
        """The content hash: the same pattern saved twice is one id, an edited one a new id."""
        return hashlib.sha256(self.content_json().encode()).hexdigest()


def options_object(text: str | bytes) -> dict[str, Any]:
    """Options JSON text as a dict, or the ``OptionsError`` that says why it is not one (the
    service reads its ``options`` field and query parameter through this too)."""
    try:
        value = json.loads(text) if text.strip() else {}
    except json.JSONDecodeError as exc:
        why = f"{exc.msg} at position {exc.pos}"
    except (ValueError, RecursionError) as exc:  # a number over 4300 digits, nesting past the stack
        why = str(exc)
    else:
        if isinstance(value, dict):
            return value
        raise OptionsError(
            "options must be a JSON object", errors=[{"field": "options", "message": "must be a JSON object"}]
        )
    raise OptionsError(f"options are not valid JSON: {why}", errors=[{"field": "options", "message": "not valid JSON"}])


def parse_options(data: FractureOptions | dict[str, Any] | str | bytes | None) -> FractureOptions:
    """Validate options from a dict or JSON text; errors name the offending field."""
    if isinstance(data, FractureOptions):
        return data
    if data is None:
        return FractureOptions()
    raw = options_object(data) if isinstance(data, str | bytes) else data
    if not isinstance(raw, dict):
        raise OptionsError("options must be a JSON object", field=None)
    try:
        return FractureOptions.model_validate(raw)
    except ValidationError as exc:
        errors = [
            # a validator's own message without pydantic's "Value error, " in front of it
            {"field": ".".join(str(p) for p in e["loc"]) or "(root)", "message": e["msg"].removeprefix("Value error, ")}
            for e in exc.errors(include_url=False)
        ]
        summary = "; ".join(f"{e['field']}: {e['message']}" for e in errors)
        raise OptionsError(f"invalid options: {summary}", errors=errors) from None

"""Fracture options: the JSON contract of SPEC.md, validated with field-named errors."""

from __future__ import annotations

import json
import math
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from .errors import OptionsError

MAX_PIECES = 1000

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
    point: Vec3
    radius: float = Field(gt=0)
    #: fraction of the sites placed within ``radius`` of ``point``
    concentration: float = Field(default=0.75, ge=0, le=1)


class ExplicitSites(_Strict):
    """User-given site positions (world units); ``pieces`` is ignored."""

    mode: Literal["explicit"]
    points: list[Vec3] = Field(min_length=2, max_length=MAX_PIECES)


class PatternSites(_Strict):
    """A built-in pattern placed by point, uniform scale and rotation (quaternion x, y, z, w)."""

    mode: Literal["pattern"]
    name: str
    point: Vec3 = Field(default_factory=lambda: [0.0, 0.0, 0.0])
    scale: float = Field(default=1.0, gt=0)
    rotation: Vec4 = Field(default_factory=lambda: [0.0, 0.0, 0.0, 1.0])

    @field_validator("rotation")
    @classmethod
    def _unit_quaternion(cls, q: list[float]) -> list[float]:
        if math.sqrt(sum(x * x for x in q)) < 1e-9:
            raise ValueError("rotation quaternion must not be zero")
        return q


SiteOptions = Annotated[UniformSites | ImpactSites | ExplicitSites | PatternSites, Field(discriminator="mode")]


class InteriorOptions(_Strict):
    material: str = Field(default="interior", min_length=1, max_length=64)
    color: Vec4 = Field(default_factory=lambda: [0.8, 0.35, 0.25, 1.0])
    uv_scale: float = Field(default=1.0, gt=0)

    @field_validator("color")
    @classmethod
    def _unit_range(cls, c: list[float]) -> list[float]:
        if any(x < 0 or x > 1 for x in c):
            raise ValueError("colour components must lie in [0, 1]")
        return c


class SimplifyOptions(_Strict):
    ratio: float = Field(gt=0, le=1, description="fraction of each piece's outer triangles to keep")


class OutputOptions(_Strict):
    scene: bool = True
    preview: bool = True


class FractureOptions(_Strict):
    pieces: int = Field(default=16, ge=2, le=MAX_PIECES)
    seed: int = Field(default=0, ge=0, le=2**63 - 1)
    sites: SiteOptions = Field(default_factory=UniformSites)
    interior: InteriorOptions = Field(default_factory=InteriorOptions)
    gap: float = Field(default=0.0, ge=0)
    min_piece_volume: float = Field(default=0.0, ge=0, lt=1)
    simplify: SimplifyOptions | None = None
    density: float = Field(default=1.0, gt=0)
    repair: bool = False
    output: OutputOptions = Field(default_factory=OutputOptions)

    def canonical_json(self) -> str:
        """The options as canonical JSON: sorted keys, no spaces, defaults filled in."""
        return json.dumps(self.model_dump(mode="json"), sort_keys=True, separators=(",", ":"))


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
            {"field": ".".join(str(p) for p in e["loc"]) or "(root)", "message": e["msg"]}
            for e in exc.errors(include_url=False)
        ]
        summary = "; ".join(f"{e['field']}: {e['message']}" for e in errors)
        raise OptionsError(f"invalid options: {summary}", errors=errors) from None

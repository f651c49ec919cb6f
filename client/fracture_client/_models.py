"""Typed models of the service's JSON: fracture options, the job resource, the result manifest.

Plain frozen dataclasses (no pydantic, so the SDK stays small). Each model names the OpenAPI
schema it mirrors in ``__schema__``; ``tests/client/test_client_models.py`` fails when the fields
here and the schemas in ``openapi/openapi.json`` drift apart.

Option fields left as ``None`` are not sent, so the service fills in its own defaults (documented
on each field) and the canonical options, hence the job id, are the same as for a request that
never mentioned them.

Responses are parsed leniently: unknown fields land in ``extra`` so that a newer service does not
break an older SDK.
"""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal, TypeAlias, Union

__all__ = [
    "Bounds",
    "EngineInfo",
    "ManifestInput",
    "Totals",
    "ExplicitSites",
    "FractureOptions",
    "ImpactSites",
    "InputInfo",
    "InteriorOptions",
    "JobState",
    "JobStatus",
    "Manifest",
    "Neighbour",
    "OutputOptions",
    "PatternSites",
    "Piece",
    "ResultSummary",
    "SiteOptions",
    "SimplifyOptions",
    "UniformSites",
    "TERMINAL_STATUSES",
]

JobStatus: TypeAlias = Literal["queued", "running", "succeeded", "failed", "cancelled"]
TERMINAL_STATUSES: frozenset[str] = frozenset({"succeeded", "failed", "cancelled"})


def _clean(value: Any) -> Any:
    """JSON-ready copy: dataclasses to dicts without None fields, tuples to lists."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        out: dict[str, Any] = {}
        for f in dataclasses.fields(value):
            if f.name == "extra":
                continue
            v = getattr(value, f.name)
            if v is not None:
                out[f.name] = _clean(v)
        extra = getattr(value, "extra", None)
        if isinstance(extra, Mapping):
            for k, v in extra.items():
                out.setdefault(k, _clean(v))
        return out
    if isinstance(value, Mapping):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    return value


def _floats(v: Any) -> tuple[float, ...]:
    return tuple(float(x) for x in v) if isinstance(v, list | tuple) else ()


# --------------------------------------------------------------------------- options


@dataclass(frozen=True)
class UniformSites:
    """``pieces`` sites spread uniformly inside the volume (the default)."""

    __schema__: ClassVar[str] = "UniformSites"
    mode: Literal["uniform"] = "uniform"


@dataclass(frozen=True)
class ImpactSites:
    """Sites clustered around an impact ``point``: small pieces near it, large ones far away.

    ``concentration``: fraction of the sites placed within ``radius`` of the point (server
    default 0.75).

    >>> ImpactSites(point=(0.0, 1.0, 0.0), radius=0.25).to_dict()
    {'point': [0.0, 1.0, 0.0], 'radius': 0.25, 'mode': 'impact'}
    """

    __schema__: ClassVar[str] = "ImpactSites"
    point: Sequence[float]
    radius: float
    concentration: float | None = None
    mode: Literal["impact"] = "impact"

    def to_dict(self) -> dict[str, Any]:
        return dict(_clean(self))


@dataclass(frozen=True)
class ExplicitSites:
    """Sites at the given positions (world units); ``pieces`` is then ignored."""

    __schema__: ClassVar[str] = "ExplicitSites"
    points: Sequence[Sequence[float]]
    mode: Literal["explicit"] = "explicit"


@dataclass(frozen=True)
class PatternSites:
    """A stored fracture pattern (``client.patterns()``) placed by point, scale and rotation.

    ``rotation`` is a quaternion ``(x, y, z, w)``; server defaults: point origin, scale 1,
    identity rotation.
    """

    __schema__: ClassVar[str] = "PatternSites"
    name: str
    point: Sequence[float] | None = None
    scale: float | None = None
    rotation: Sequence[float] | None = None
    mode: Literal["pattern"] = "pattern"


SiteOptions: TypeAlias = Union[UniformSites, ImpactSites, ExplicitSites, PatternSites]  # noqa: UP007

_SITE_CLASSES: dict[str, type[Any]] = {
    "uniform": UniformSites,
    "impact": ImpactSites,
    "explicit": ExplicitSites,
    "pattern": PatternSites,
}


@dataclass(frozen=True)
class InteriorOptions:
    """Look of the faces created by the cuts.

    Server defaults: material ``"interior"``, color ``(0.8, 0.35, 0.25, 1.0)`` (linear RGBA),
    uv_scale 1.0 (planar UVs in world units times this).
    """

    __schema__: ClassVar[str] = "InteriorOptions"
    material: str | None = None
    color: Sequence[float] | None = None
    uv_scale: float | None = None


@dataclass(frozen=True)
class SimplifyOptions:
    """Per-piece simplification keeping each piece closed; ``ratio`` of triangles kept (0, 1]."""

    __schema__: ClassVar[str] = "SimplifyOptions"
    ratio: float


@dataclass(frozen=True)
class OutputOptions:
    """Which extra files go into the zip (server default: both)."""

    __schema__: ClassVar[str] = "OutputOptions"
    scene: bool | None = None
    preview: bool | None = None


@dataclass(frozen=True)
class FractureOptions:
    """Options of one fracture; every field is optional (``None`` = the service's default).

    ========================  =============================================================
    pieces                    number of Voronoi sites, default 16
    seed                      default 0; same input + options give byte-identical results
    sites                     :class:`UniformSites` (default), :class:`ImpactSites`,
                              :class:`ExplicitSites`, :class:`PatternSites` or a dict
    interior                  :class:`InteriorOptions` for the cut faces
    gap                       space left between neighbouring pieces, default 0
    min_piece_volume          islands smaller than this fraction of the input volume merge
                              into a neighbour, default 0
    simplify                  :class:`SimplifyOptions`, or a float ratio; default off
    density                   for mass and inertia, default 1.0
    repair                    try to close / fix the mesh first, default False
    output                    :class:`OutputOptions`
    ========================  =============================================================

    >>> FractureOptions(pieces=8, sites=ImpactSites(point=(0, 0, 0), radius=0.5)).to_dict()
    {'pieces': 8, 'sites': {'point': [0, 0, 0], 'radius': 0.5, 'mode': 'impact'}}
    """

    __schema__: ClassVar[str] = "FractureOptions"
    pieces: int | None = None
    seed: int | None = None
    sites: SiteOptions | Mapping[str, Any] | None = None
    interior: InteriorOptions | Mapping[str, Any] | None = None
    gap: float | None = None
    min_piece_volume: float | None = None
    simplify: SimplifyOptions | Mapping[str, Any] | float | None = None
    density: float | None = None
    repair: bool | None = None
    output: OutputOptions | Mapping[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        """The options as the JSON object the service takes (unset fields left out)."""
        out = dict(_clean(self))
        simplify = out.get("simplify")
        if isinstance(simplify, int | float) and not isinstance(simplify, bool):
            out["simplify"] = {"ratio": float(simplify)}
        return out

    def replace(self, **changes: Any) -> FractureOptions:
        """A copy with the given fields changed; ``None`` values are ignored."""
        return dataclasses.replace(self, **{k: v for k, v in changes.items() if v is not None})

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> FractureOptions:
        """Parse options JSON (e.g. a job's canonical ``options``) into typed models."""
        d = dict(data)
        sites = d.get("sites")
        if isinstance(sites, Mapping):
            site_cls = _SITE_CLASSES.get(str(sites.get("mode", "uniform")))
            if site_cls is not None:
                names = {f.name for f in dataclasses.fields(site_cls)}
                # TypeError: keep the dict (a mode whose required fields changed)
                with contextlib.suppress(TypeError):
                    d["sites"] = site_cls(**{k: v for k, v in sites.items() if k in names})
        subs: tuple[tuple[str, type[Any]], ...] = (
            ("interior", InteriorOptions),
            ("output", OutputOptions),
            ("simplify", SimplifyOptions),
        )
        for name, sub in subs:
            value = d.get(name)
            if isinstance(value, Mapping):
                names = {f.name for f in dataclasses.fields(sub)}
                with contextlib.suppress(TypeError):
                    d[name] = sub(**{k: v for k, v in value.items() if k in names})
        known = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in known})


def merge_options(options: FractureOptions | Mapping[str, Any] | None, overrides: Mapping[str, Any]) -> dict[str, Any]:
    """``options`` (model or dict) with the non-None ``overrides`` on top, as JSON-ready dict."""
    if options is None:
        base: dict[str, Any] = {}
    elif isinstance(options, FractureOptions):
        base = options.to_dict()
    elif isinstance(options, Mapping):
        base = dict(_clean(options))
    else:
        raise TypeError(f"options must be FractureOptions or a dict, not {type(options).__name__}")
    extra = FractureOptions().replace(**overrides).to_dict()
    base.update(extra)
    return base


# --------------------------------------------------------------------------- job resource


@dataclass(frozen=True)
class InputInfo:
    """What was uploaded."""

    __schema__: ClassVar[str] = "JobInputOut"
    filename: str | None = None
    bytes: int | None = None
    format: str | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> InputInfo:
        return _lenient(cls, data)


@dataclass(frozen=True)
class ResultSummary:
    """The summary of a finished job's result (``pieces``, zip ``bytes``, ``etag``…)."""

    __schema__: ClassVar[str] = "JobResultOut"
    pieces: int | None = None
    bytes: int | None = None
    etag: str | None = None
    triangles: int | None = None
    volume: float | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ResultSummary:
        return _lenient(cls, data)


@dataclass(frozen=True)
class JobState:
    """One snapshot of the job resource (``GET /v1/fractures/{id}``)."""

    __schema__: ClassVar[str] = "JobResource"
    id: str
    status: str
    progress: float = 0.0
    stage: str | None = None
    created_at: str | None = None
    started_at: str | None = None
    finished_at: str | None = None
    options: FractureOptions | None = None
    input: InputInfo | None = None
    error: Mapping[str, Any] | None = None
    result: ResultSummary | None = None
    links: Mapping[str, str] = field(default_factory=dict)
    extra: Mapping[str, Any] = field(default_factory=dict)
    #: the raw JSON the service sent
    raw: Mapping[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @property
    def done(self) -> bool:
        return self.status in TERMINAL_STATUSES

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> JobState:
        d = dict(data)
        if not isinstance(d.get("id"), str) or not isinstance(d.get("status"), str):
            raise ValueError("a job resource needs string 'id' and 'status'")
        if isinstance(d.get("options"), Mapping):
            d["options"] = FractureOptions.from_dict(d["options"])
        if isinstance(d.get("input"), Mapping):
            d["input"] = InputInfo.from_dict(d["input"])
        if isinstance(d.get("result"), Mapping):
            d["result"] = ResultSummary.from_dict(d["result"])
        if d.get("progress") is None:
            d["progress"] = 0.0
        if not isinstance(d.get("links"), Mapping):
            d["links"] = {}
        return _lenient(cls, d, raw=dict(data))


# --------------------------------------------------------------------------- manifest


@dataclass(frozen=True)
class Bounds:
    """Axis-aligned bounds, world units."""

    min: tuple[float, ...]
    max: tuple[float, ...]

    @property
    def size(self) -> tuple[float, ...]:
        return tuple(b - a for a, b in zip(self.min, self.max, strict=False))

    @classmethod
    def parse(cls, v: Any) -> Bounds | None:
        if isinstance(v, Mapping) and "min" in v and "max" in v:
            return cls(_floats(v["min"]), _floats(v["max"]))
        if isinstance(v, list | tuple) and len(v) == 2:
            return cls(_floats(v[0]), _floats(v[1]))
        return None


@dataclass(frozen=True)
class Neighbour:
    """A piece that touches this one, with the shared contact ``area``."""

    __schema__: ClassVar[str] = "Neighbour"
    id: int
    area: float | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def parse(cls, v: Any) -> Neighbour:
        if isinstance(v, Mapping):
            return _lenient(cls, v)
        return cls(id=int(v))


@dataclass(frozen=True)
class Piece:
    """One piece of the result, as described in ``manifest.json``.

    ``centroid`` and ``offset`` are world positions (the piece's GLB has its origin at the
    centroid; place it at ``offset``), ``inertia`` the 3×3 tensor about the centroid for
    ``density``, ``neighbours`` the contact graph physics engines use for support.
    """

    __schema__: ClassVar[str] = "ManifestPiece"
    id: int
    file: str | None = None
    cell: int | None = None
    volume: float | None = None
    mass: float | None = None
    centroid: tuple[float, ...] = ()
    offset: tuple[float, ...] | None = None
    bounds: Bounds | None = None
    inertia: tuple[tuple[float, ...], ...] | None = None
    surface_area: float | None = None
    interior_area: float | None = None
    triangles: int | None = None
    site: tuple[float, ...] | None = None
    neighbours: tuple[Neighbour, ...] = ()
    extra: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Piece:
        d = dict(data)
        for key in ("centroid", "offset", "site"):
            if isinstance(d.get(key), list | tuple):
                d[key] = _floats(d[key])
        if "bounds" in d:
            d["bounds"] = Bounds.parse(d["bounds"])
        if isinstance(d.get("inertia"), list | tuple):
            d["inertia"] = tuple(_floats(row) for row in d["inertia"])
        neighbours = d.get("neighbours", d.pop("neighbors", None))
        d["neighbours"] = tuple(Neighbour.parse(n) for n in neighbours) if isinstance(neighbours, list) else ()
        return _lenient(cls, d)


@dataclass(frozen=True)
class EngineInfo:
    """The engine that produced a result."""

    __schema__: ClassVar[str] = "ManifestEngine"
    name: str | None = None
    version: str | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class ManifestInput:
    """What the engine loaded: format, size, volume and bounds of the input solid."""

    __schema__: ClassVar[str] = "ManifestInput"
    format: str | None = None
    triangles: int | None = None
    vertices: int | None = None
    volume: float | None = None
    bounds: Bounds | None = None
    materials: int | None = None
    has_uvs: bool | None = None
    has_colors: bool | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Totals:
    """Sums over the pieces; ``volume_relative_error`` against the input volume."""

    __schema__: ClassVar[str] = "ManifestTotals"
    pieces: int | None = None
    volume: float | None = None
    volume_relative_error: float | None = None
    triangles: int | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Manifest:
    """``manifest.json`` of a result: the pieces and what produced them.

    >>> m = Manifest.from_dict({"pieces": [{"id": 0, "volume": 0.5, "neighbours": [{"id": 1, "area": 1.0}]}]})
    >>> m.pieces[0].neighbours[0].id
    1
    """

    __schema__: ClassVar[str] = "Manifest"
    pieces: tuple[Piece, ...]
    engine: EngineInfo | None = None
    options: FractureOptions | None = None
    input: ManifestInput | None = None
    totals: Totals | None = None
    files: Mapping[str, str | None] = field(default_factory=dict)
    notes: tuple[str, ...] = ()
    extra: Mapping[str, Any] = field(default_factory=dict)
    raw: Mapping[str, Any] = field(default_factory=dict, repr=False, compare=False)

    def piece(self, piece_id: int) -> Piece:
        """The piece with this ``id``."""
        for p in self.pieces:
            if p.id == piece_id:
                return p
        raise KeyError(piece_id)

    @property
    def engine_version(self) -> str | None:
        return self.engine.version if self.engine else None

    @property
    def total_volume(self) -> float:
        return float(sum(p.volume or 0.0 for p in self.pieces))

    @property
    def total_mass(self) -> float:
        return float(sum(p.mass or 0.0 for p in self.pieces))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Manifest:
        d = dict(data)
        pieces = d.get("pieces")
        d["pieces"] = tuple(Piece.from_dict(p) for p in pieces) if isinstance(pieces, list) else ()
        if isinstance(d.get("options"), Mapping):
            d["options"] = FractureOptions.from_dict(d["options"])
        if isinstance(d.get("engine"), Mapping):
            d["engine"] = _lenient(EngineInfo, d["engine"])
        if isinstance(d.get("input"), Mapping):
            inp = dict(d["input"])
            inp["bounds"] = Bounds.parse(inp.get("bounds"))
            d["input"] = _lenient(ManifestInput, inp)
        if isinstance(d.get("totals"), Mapping):
            d["totals"] = _lenient(Totals, d["totals"])
        if not isinstance(d.get("files"), Mapping):
            d.pop("files", None)
        d["notes"] = tuple(str(n) for n in d["notes"]) if isinstance(d.get("notes"), list) else ()
        return _lenient(cls, d, raw=dict(data))


def _lenient(cls: type[Any], data: Mapping[str, Any], **more: Any) -> Any:
    names = {f.name for f in dataclasses.fields(cls)}
    known = {k: v for k, v in data.items() if k in names and k not in ("extra", "raw")}
    extra = {k: v for k, v in data.items() if k not in names}
    kwargs: dict[str, Any] = {**known, **more}
    if "extra" in names:
        kwargs["extra"] = extra
    return cls(**kwargs)

"""Typed models of the service's JSON: fracture options, the job resource, the result manifest.

Plain frozen dataclasses (no pydantic, so the SDK stays small). Each model names the OpenAPI
schema it mirrors in ``__schema__``; ``tests/client/test_client_models.py`` fails when the fields
here and the schemas in ``openapi/openapi.json`` drift apart.

Option fields left as ``None`` are not sent, so the service fills in its own defaults (documented
on each model; ``client.options_info()`` gives the service's own) and the canonical options, hence
the job id, are the same as for a request that never mentioned them. The option keyword
arguments of the clients' methods are the fields of :class:`FractureOptions` (``OptionFields``,
``with_option_fields``), so they cannot drift from the models either.

Responses are parsed leniently: unknown fields land in ``extra`` so that a newer service does not
break an older SDK.
"""

from __future__ import annotations

import collections.abc
import dataclasses
import inspect
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal, TypeAlias, TypedDict, TypeVar, Union

__all__ = [
    "Bounds",
    "BrickParams",
    "ClusteredParams",
    "CollisionInfo",
    "CollisionOptions",
    "EngineInfo",
    "ExplicitSites",
    "FractureOptions",
    "Hull",
    "ImpactSites",
    "InputInfo",
    "InteriorOptions",
    "JobState",
    "JobStatus",
    "LevelOptions",
    "Manifest",
    "ManifestInput",
    "Neighbour",
    "NoiseOptions",
    "OptionFields",
    "OutputOptions",
    "PatternInfo",
    "PatternParams",
    "PatternSites",
    "Piece",
    "PieceCollision",
    "RadialParams",
    "ResultSummary",
    "SavedPattern",
    "ServiceLimits",
    "ServiceOptions",
    "SimplifyOptions",
    "SiteOptions",
    "SliceParams",
    "StoredPattern",
    "TERMINAL_STATUSES",
    "Totals",
    "UniformSites",
    "Units",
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
class BrickParams:
    """``brick`` (walls): courses in running bond along the pattern's x, stacked along y.

    Server defaults: size ``(0.5, 0.25, 0.25)`` (length, height, depth in pattern units),
    mortar 0, bond 0.5 (offset of every other course, fraction of a length).
    """

    __schema__: ClassVar[str] = "BrickParams"
    size: Sequence[float] | None = None
    mortar: float | None = None
    bond: float | None = None


@dataclass(frozen=True)
class RadialParams:
    """``radial`` (glass): rays and rings around the placement point, denser near it.

    Server defaults: 10 rays, 5 rings, growth 1.6 (each ring wider than the one inside it by
    this factor), jitter 0.3 (fraction of the spacing).
    """

    __schema__: ClassVar[str] = "RadialParams"
    rays: int | None = None
    rings: int | None = None
    growth: float | None = None
    jitter: float | None = None


@dataclass(frozen=True)
class SliceParams:
    """``slice`` (planks, columns): full planes along the pattern's axes.

    Server defaults: counts ``(3, 1, 1)`` slices along x, y, z; angle_jitter 5 degrees;
    offset_jitter 0.2 (fraction of the spacing).
    """

    __schema__: ClassVar[str] = "SliceParams"
    counts: Sequence[int] | None = None
    angle_jitter: float | None = None
    offset_jitter: float | None = None


@dataclass(frozen=True)
class ClusteredParams:
    """``clustered``: clusters of sites around random centres (Chaos' Clustered Voronoi).

    Server defaults: 6 clusters of 6 sites, spread 0.2 (pattern units), 8 background sites.
    """

    __schema__: ClassVar[str] = "ClusteredParams"
    clusters: int | None = None
    per_cluster: int | None = None
    spread: float | None = None
    background: int | None = None


PatternParams: TypeAlias = Union[BrickParams, RadialParams, SliceParams, ClusteredParams]  # noqa: UP007


@dataclass(frozen=True)
class PatternSites:
    """A fracture pattern placed by point, scale and rotation: a built-in one (``client.patterns()``:
    ``shatter``, ``brick``, ``radial``…) or a saved one, by id or display name.

    ``rotation`` is a quaternion ``(x, y, z, w)``; server defaults: point origin, scale 1,
    identity rotation. ``params`` tune the parametric built-ins (:class:`BrickParams`,
    :class:`RadialParams`, :class:`SliceParams`, :class:`ClusteredParams`).

    >>> PatternSites(name="radial", point=(0, 1, 0), params=RadialParams(rays=6)).to_dict()
    {'name': 'radial', 'point': [0, 1, 0], 'params': {'rays': 6}, 'mode': 'pattern'}
    """

    __schema__: ClassVar[str] = "PatternSites"
    name: str
    point: Sequence[float] | None = None
    scale: float | None = None
    rotation: Sequence[float] | None = None
    params: PatternParams | Mapping[str, Any] | None = None
    mode: Literal["pattern"] = "pattern"

    def to_dict(self) -> dict[str, Any]:
        return dict(_clean(self))


SiteOptions: TypeAlias = Union[UniformSites, ImpactSites, ExplicitSites, PatternSites]  # noqa: UP007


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
    """What the zip holds and how its GLBs are written.

    Server defaults: ``scene`` and ``preview`` written; ``physics="khr"``
    (``KHR_physics_rigid_bodies``; ``"omi"``: ``OMI_physics_body`` + ``OMI_physics_shape``, which
    Godot 4 imports; ``"none"``); ``joints=False`` (bonds as fixed joints in scene.glb);
    ``textures="shared"`` (piece GLBs reference the zip's texture files beside them;
    ``"embedded"``: each piece GLB carries its textures, self-contained).
    """

    __schema__: ClassVar[str] = "OutputOptions"
    scene: bool | None = None
    preview: bool | None = None
    physics: Literal["khr", "omi", "none"] | None = None
    joints: bool | None = None
    textures: Literal["shared", "embedded"] | None = None


@dataclass(frozen=True)
class CollisionOptions:
    """Collision shapes per piece, for physics engines (in the manifest and the GLBs).

    Server defaults: ``mode="hull"`` (one convex hull per piece; ``"decompose"``: convex parts of
    the pieces that are not convex, at most ``max_hulls``; ``"none"``), ``max_vertices=64``
    per hull, ``max_hulls=8``.
    """

    __schema__: ClassVar[str] = "CollisionOptions"
    mode: Literal["hull", "decompose", "none"] | None = None
    max_vertices: int | None = None
    max_hulls: int | None = None


@dataclass(frozen=True)
class NoiseOptions:
    """Noisy cracks: each crack becomes one displaced surface shared by both of its pieces.

    Server defaults: amplitude 0 (flat cracks; a fraction of the mean cell size), frequency 1
    (features per mean cell size), 3 octaves, detail 16 (subdivisions per mean cell size).
    """

    __schema__: ClassVar[str] = "NoiseOptions"
    amplitude: float | None = None
    frequency: float | None = None
    octaves: int | None = None
    detail: int | None = None


@dataclass(frozen=True)
class LevelOptions:
    """One more level of fracture: every piece of the level above is fractured again into
    ``pieces`` (server default 8) with its own ``sites`` (default uniform)."""

    __schema__: ClassVar[str] = "LevelOptions"
    pieces: int | None = None
    sites: SiteOptions | Mapping[str, Any] | None = None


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
    min_piece_volume          pieces smaller than this fraction of the input volume merge
                              into a neighbour, default 1e-06 (0 keeps every piece)
    simplify                  :class:`SimplifyOptions`, or a float ratio; default off
    density                   kg/m³ for mass and inertia (glTF is in metres), default 1000
    repair                    try to close / fix the mesh first, default False
    output                    :class:`OutputOptions`: scene, preview, physics, joints, textures
    collision                 :class:`CollisionOptions`: hull (default), decompose or none
    levels                    up to three :class:`LevelOptions`: each piece fractured again
    noise                     :class:`NoiseOptions`: noisy cracks; default none (a saved
                              pattern's own noise, else flat cracks)
    ========================  =============================================================

    >>> FractureOptions(pieces=8, sites=ImpactSites(point=(0, 0, 0), radius=0.5)).to_dict()
    {'pieces': 8, 'sites': {'point': [0, 0, 0], 'radius': 0.5, 'mode': 'impact'}}
    >>> FractureOptions.from_dict({"levels": [{"pieces": 4}], "noise": {"amplitude": 0.1}}).noise
    NoiseOptions(amplitude=0.1, frequency=None, octaves=None, detail=None)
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
    collision: CollisionOptions | Mapping[str, Any] | None = None
    levels: Sequence[LevelOptions | Mapping[str, Any]] | None = None
    noise: NoiseOptions | Mapping[str, Any] | None = None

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
        """Parse options JSON (e.g. a job's canonical ``options``) into typed models; a part no
        model fits (a newer service's) stays a dict."""
        known = {f.name for f in dataclasses.fields(cls)}
        return _build(cls, {k: v for k, v in data.items() if k in known})


class OptionFields(TypedDict, total=False):
    """The option keyword arguments of ``submit`` and ``fracture`` (sync and async): exactly the
    fields of :class:`FractureOptions`, with the same types (``tests/client`` holds them equal;
    the methods' signatures are made from the dataclass, see ``with_option_fields``)."""

    pieces: int | None
    seed: int | None
    sites: SiteOptions | Mapping[str, Any] | None
    interior: InteriorOptions | Mapping[str, Any] | None
    gap: float | None
    min_piece_volume: float | None
    simplify: SimplifyOptions | Mapping[str, Any] | float | None
    density: float | None
    repair: bool | None
    output: OutputOptions | Mapping[str, Any] | None
    collision: CollisionOptions | Mapping[str, Any] | None
    levels: Sequence[LevelOptions | Mapping[str, Any]] | None
    noise: NoiseOptions | Mapping[str, Any] | None


OPTION_NAMES: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(FractureOptions))

_F = TypeVar("_F", bound=Callable[..., Any])


def with_option_fields(method: _F) -> _F:
    """Give ``method`` (which takes ``**options: Unpack[OptionFields]``) a signature that lists
    each field of :class:`FractureOptions` as a keyword-only argument, for ``help()`` and editors;
    the fields are read from the dataclass, so a new option appears in every method at once."""
    sig = inspect.signature(method)
    params = [p for p in sig.parameters.values() if p.kind is not inspect.Parameter.VAR_KEYWORD]
    params += [
        inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, default=None, annotation=f.type)
        for f in dataclasses.fields(FractureOptions)
    ]
    method.__signature__ = sig.replace(parameters=params)  # type: ignore[attr-defined]
    return method


def merge_options(options: FractureOptions | Mapping[str, Any] | None, overrides: Mapping[str, Any]) -> dict[str, Any]:
    """``options`` (model or dict) with the non-None ``overrides`` on top, as JSON-ready dict.

    ``overrides`` are option keyword arguments: a name that is no field of
    :class:`FractureOptions` is a ``TypeError``, as for any misspelt keyword argument.
    """
    unknown = sorted(set(overrides) - set(OPTION_NAMES))
    if unknown:
        raise TypeError(f"unexpected option {unknown[0]!r}; the options are: {', '.join(OPTION_NAMES)}")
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


def _alternatives(tp: Any) -> list[Any]:
    if typing.get_origin(tp) in (Union, types.UnionType):
        return [a for arg in typing.get_args(tp) for a in _alternatives(arg)]
    return [tp]


def _fits(cls: type[Any], value: Mapping[str, Any]) -> bool:
    """``value`` could be a ``cls``: every key is one of its fields, and where ``cls`` is one
    ``mode`` of a union (the site models), the same mode."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    if not set(value) <= set(fields):
        return False
    mode = fields.get("mode")
    if mode is None or not isinstance(mode.default, str):
        return True
    return bool(value.get("mode", mode.default) == mode.default)


def _convert(tp: Any, value: Any) -> Any:
    """A JSON value as the SDK type ``tp`` holds it: an object becomes the one option model that
    fits it (by fields and ``mode``), a list of objects a tuple of them; otherwise unchanged."""
    alts = _alternatives(tp)
    if isinstance(value, Mapping):
        fitting = [a for a in alts if isinstance(a, type) and dataclasses.is_dataclass(a) and _fits(a, value)]
        if len(fitting) == 1:
            return _build(fitting[0], value)
        return value
    if isinstance(value, list):
        for alt in alts:
            if typing.get_origin(alt) in (list, tuple, collections.abc.Sequence):
                item = typing.get_args(alt)[0]
                if any(dataclasses.is_dataclass(a) for a in _alternatives(item)):
                    return tuple(_convert(item, v) for v in value)
    return value


_HINTS: dict[type[Any], dict[str, Any]] = {}


def _hints(cls: type[Any]) -> dict[str, Any]:
    if cls not in _HINTS:
        _HINTS[cls] = typing.get_type_hints(cls)
    return _HINTS[cls]


def _build(cls: type[Any], value: Mapping[str, Any]) -> Any:
    hints = _hints(cls)
    kwargs = {k: _convert(hints[k], v) for k, v in value.items() if k in hints}
    try:
        return cls(**kwargs)
    except TypeError:  # a required field missing (a newer or an invalid shape): keep the dict
        return dict(value)


@dataclass(frozen=True)
class SavedPattern:
    """A fracture pattern of your own, to save with ``client.save_pattern`` and use by id or name
    in :class:`PatternSites` like a built-in one.

    ``sites`` are in the pattern's unit frame (about ±1; placed by the job's point, scale and
    rotation); ``noise`` is used by jobs that give none.

    >>> SavedPattern(sites=[(0, 0, 0), (0.5, 0, 0)], name="two").to_dict()
    {'sites': [[0, 0, 0], [0.5, 0, 0]], 'name': 'two'}
    """

    __schema__: ClassVar[str] = "SavedPattern"
    sites: Sequence[Sequence[float]]
    name: str | None = None
    description: str | None = None
    noise: NoiseOptions | Mapping[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        """The pattern as the JSON ``POST /v1/patterns`` takes (unset fields left out)."""
        return dict(_clean(self))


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
    """A piece that touches this one: a bond of the support graph, as Blast has them.

    ``area`` of the shared crack faces, ``normal`` their unit area-weighted normal pointing from
    this piece to the neighbour, ``centroid`` the contact's area centroid (world units); the
    neighbour's entry has the same area and centroid and the opposite normal. (Manifests before
    round 2 have no normal and centroid: None.)
    """

    __schema__: ClassVar[str] = "Neighbour"
    id: int
    area: float | None = None
    normal: tuple[float, ...] | None = None
    centroid: tuple[float, ...] | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def parse(cls, v: Any) -> Neighbour:
        if isinstance(v, Mapping):
            d = dict(v)
            for key in ("normal", "centroid"):
                if isinstance(d.get(key), list | tuple):
                    d[key] = _floats(d[key])
            return _lenient(cls, d)
        return cls(id=int(v))


@dataclass(frozen=True)
class Hull:
    """One convex hull of a piece's collision shape (its vertices are in the piece's GLB)."""

    __schema__: ClassVar[str] = "CollisionHull"
    vertices: int | None = None
    volume: float | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class PieceCollision:
    """A piece's collision shape: its convex ``hulls`` and ``convexity`` (piece volume / hull
    volume; 1 for a convex piece)."""

    __schema__: ClassVar[str] = "PieceCollision"
    hulls: tuple[Hull, ...] = ()
    convexity: float | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> PieceCollision:
        d = dict(data)
        hulls = d.get("hulls")
        d["hulls"] = (
            tuple(_lenient(Hull, h) for h in hulls if isinstance(h, Mapping)) if isinstance(hulls, list) else ()
        )
        return _lenient(cls, d)


@dataclass(frozen=True)
class Piece:
    """One piece of the result, as described in ``manifest.json``.

    ``centroid`` and ``offset`` are world positions (the piece's GLB has its origin at the
    centroid; place it at ``offset``), ``inertia`` the 3×3 tensor about the centroid for
    ``density`` (kg/m³: masses in kg, see ``Manifest.units``), ``principal_moments`` its
    eigenvalues and ``principal_axes`` their orientation (a unit quaternion x, y, z, w: what
    physics engines take), ``neighbours`` the bonds physics engines use for support.

    With ``levels``, ``level`` is 1 for the first fracture, ``parent`` the id of the piece this one
    was cut from (None at level 1) and ``children`` the ids cut from it. ``collision`` gives the
    convex hulls of its collision shape. Manifests before round 2 lack these fields: None / ().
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
    level: int | None = None
    parent: int | None = None
    children: tuple[int, ...] = ()
    collision: PieceCollision | None = None
    principal_moments: tuple[float, ...] | None = None
    principal_axes: tuple[float, ...] | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Piece:
        d = dict(data)
        for key in ("centroid", "offset", "site", "principal_moments", "principal_axes"):
            if isinstance(d.get(key), list | tuple):
                d[key] = _floats(d[key])
        children = d.get("children")
        d["children"] = tuple(int(c) for c in children) if isinstance(children, list) else ()
        if isinstance(d.get("collision"), Mapping):
            d["collision"] = PieceCollision.from_dict(d["collision"])
        if "bounds" in d:
            d["bounds"] = Bounds.parse(d["bounds"])
        if isinstance(d.get("inertia"), list | tuple):
            d["inertia"] = tuple(_floats(row) for row in d["inertia"])
        neighbours = d.get("neighbours", d.pop("neighbors", None))
        d["neighbours"] = tuple(Neighbour.parse(n) for n in neighbours) if isinstance(neighbours, list) else ()
        return _lenient(cls, d)


@dataclass(frozen=True)
class Units:
    """The units of a result: ``length`` (glTF's metres) and ``mass`` (kg, from ``density`` in
    kg/m³)."""

    __schema__: ClassVar[str] = "ManifestUnits"
    length: str | None = None
    mass: str | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class CollisionInfo:
    """How the collision shapes were made: each piece vertex lies at most ``tolerance`` × the
    piece's largest extent outside its hull(s)."""

    __schema__: ClassVar[str] = "ManifestCollision"
    tolerance: float | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)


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

    ``units`` (metres, kg) and ``density`` (kg/m³) say what the masses and inertias are in;
    ``collision`` how the collision shapes were made (None when ``collision.mode`` was none or the
    manifest predates them).

    >>> m = Manifest.from_dict({"pieces": [{"id": 0, "volume": 0.5, "neighbours": [{"id": 1, "area": 1.0}]}]})
    >>> m.pieces[0].neighbours[0].id
    1
    """

    __schema__: ClassVar[str] = "Manifest"
    pieces: tuple[Piece, ...]
    units: Units | None = None
    density: float | None = None
    collision: CollisionInfo | None = None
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

    def level(self, level: int) -> tuple[Piece, ...]:
        """The pieces of fracture level ``level`` (1: the first; a manifest without levels has
        only level 1)."""
        return tuple(p for p in self.pieces if (p.level or 1) == level)

    def children(self, piece_id: int) -> tuple[Piece, ...]:
        """The pieces cut from piece ``piece_id`` by the next level."""
        return tuple(self.piece(c) for c in self.piece(piece_id).children)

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
        d["units"] = _lenient(Units, d["units"]) if isinstance(d.get("units"), Mapping) else None
        d["collision"] = _lenient(CollisionInfo, d["collision"]) if isinstance(d.get("collision"), Mapping) else None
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


# --------------------------------------------------------------------------- patterns, service options


@dataclass(frozen=True)
class PatternInfo:
    """One entry of ``client.patterns()``: a built-in pattern (``kind="builtin"``, used by
    ``name``) or a saved one (``kind="saved"``, used by ``id`` or its display ``name``).

    ``sites`` is the number of sites, ``extent`` the pattern's half size along x, y, z in pattern
    units.

    >>> p = PatternInfo.from_dict({"kind": "saved", "id": "ab" * 32, "name": "wall", "sites": 12})
    >>> p.place(scale=0.5).to_dict()["name"] == p.id
    True
    """

    __schema__: ClassVar[str] = "PatternOut"
    name: str | None = None
    description: str | None = None
    sites: int | None = None
    extent: tuple[float, ...] | None = None
    kind: str | None = None
    id: str | None = None
    saved_at: str | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)

    @property
    def ref(self) -> str:
        """What :class:`PatternSites` names it by: a saved pattern's id, a built-in's name."""
        return self.id or self.name or ""

    def place(
        self,
        point: Sequence[float] | None = None,
        scale: float | None = None,
        rotation: Sequence[float] | None = None,
        params: PatternParams | Mapping[str, Any] | None = None,
    ) -> PatternSites:
        """The pattern as a job's ``sites``, placed at ``point`` with ``scale`` and ``rotation``."""
        return PatternSites(name=self.ref, point=point, scale=scale, rotation=rotation, params=params)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> PatternInfo:
        d = dict(data)
        if isinstance(d.get("extent"), list | tuple):
            d["extent"] = _floats(d["extent"])
        return _lenient(cls, d)


@dataclass(frozen=True)
class StoredPattern:
    """A saved pattern as the service keeps it (``client.save_pattern``, ``client.pattern(id)``):
    what was saved, its ``id`` (the sha256 of its sites and noise: the same pattern saved twice is
    one id, an edited one a new id) and when it was last saved.
    """

    __schema__: ClassVar[str] = "SavedPatternOut"
    id: str
    sites: tuple[tuple[float, ...], ...] = ()
    name: str | None = None
    description: str | None = None
    noise: NoiseOptions | Mapping[str, Any] | None = None
    kind: str | None = None
    saved_at: str | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)

    @property
    def pattern(self) -> SavedPattern:
        """What was saved, as a :class:`SavedPattern` (to save again, edited)."""
        return SavedPattern(sites=self.sites, name=self.name, description=self.description, noise=self.noise)

    def place(
        self, point: Sequence[float] | None = None, scale: float | None = None, rotation: Sequence[float] | None = None
    ) -> PatternSites:
        """The pattern as a job's ``sites`` (by id), placed at ``point`` with ``scale`` and ``rotation``."""
        return PatternSites(name=self.id, point=point, scale=scale, rotation=rotation)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> StoredPattern:
        d = dict(data)
        if not isinstance(d.get("id"), str):
            raise ValueError("a saved pattern needs a string 'id'")
        sites = d.get("sites")
        d["sites"] = tuple(_floats(p) for p in sites) if isinstance(sites, list) else ()
        if isinstance(d.get("noise"), Mapping):
            d["noise"] = _convert(NoiseOptions | None, d["noise"])
        return _lenient(cls, d)


@dataclass(frozen=True)
class ServiceLimits:
    """This service's limits (its ``FRACTURE_*`` settings): most pieces per level, triangles per
    input, upload bytes, levels, sites of a saved pattern and pieces over all levels."""

    __schema__: ClassVar[str] = "ServiceLimits"
    max_pieces: int | None = None
    max_triangles: int | None = None
    max_upload_bytes: int | None = None
    max_levels: int | None = None
    max_saved_pattern_sites: int | None = None
    max_pieces_total: int | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class ServiceOptions:
    """``client.options_info()``: the options this service takes (``schema``, the JSON schema of
    :class:`FractureOptions`), their ``defaults`` and its ``limits``."""

    __schema__: ClassVar[str] = "OptionsInfo"
    schema: Mapping[str, Any] = field(default_factory=dict)
    defaults: FractureOptions | None = None
    limits: ServiceLimits | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ServiceOptions:
        d = dict(data)
        if isinstance(d.get("defaults"), Mapping):
            d["defaults"] = FractureOptions.from_dict(d["defaults"])
        if isinstance(d.get("limits"), Mapping):
            d["limits"] = _lenient(ServiceLimits, d["limits"])
        if not isinstance(d.get("schema"), Mapping):
            d.pop("schema", None)
        return _lenient(cls, d)


def _lenient(cls: type[Any], data: Mapping[str, Any], **more: Any) -> Any:
    names = {f.name for f in dataclasses.fields(cls)}
    known = {k: v for k, v in data.items() if k in names and k not in ("extra", "raw")}
    extra = {k: v for k, v in data.items() if k not in names}
    kwargs: dict[str, Any] = {**known, **more}
    if "extra" in names:
        kwargs["extra"] = extra
    return cls(**kwargs)

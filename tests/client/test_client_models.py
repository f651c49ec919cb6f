"""The SDK's dataclasses must match ``openapi/openapi.json``: these tests fail when they drift.

Every model names the schema it mirrors (``__schema__``). For each one, field by field:

- the same field names as the schema's properties;
- required fields: the option models require exactly what the schema requires; the response
  models (read leniently) never require what the service may leave out;
- the JSON kinds: every kind the schema allows (integer, number, string, boolean, array,
  object, null) is one the SDK's annotation can hold, and the SDK allows no other kind beyond
  ``None`` (an unset option) and the conveniences listed in ``SDK_ONLY``; a ``$ref`` is held
  by the SDK model that names that schema; arrays are compared down to their items; literal
  ``mode`` values are equal.

The manifest schema in openapi.json is in turn checked against a manifest the engine really
writes, and the options schema against the engine's parser, so SDK, document and engine agree.
"""

from __future__ import annotations

import collections.abc
import dataclasses
import json
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal, Union

import fracture_client as fc
import pytest
from fracture_client import _models

REPO = Path(__file__).resolve().parents[2]
OPENAPI = REPO / "openapi" / "openapi.json"

OPTION_MODELS: list[type] = [
    fc.FractureOptions,
    fc.UniformSites,
    fc.ImpactSites,
    fc.ExplicitSites,
    fc.PatternSites,
    fc.BrickParams,
    fc.RadialParams,
    fc.SliceParams,
    fc.ClusteredParams,
    fc.InteriorOptions,
    fc.SimplifyOptions,
    fc.OutputOptions,
    fc.CollisionOptions,
    fc.NoiseOptions,
    fc.LevelOptions,
    fc.SavedPattern,
]
RESPONSE_MODELS: list[type] = [
    fc.JobState,
    fc.InputInfo,
    fc.ResultSummary,
    fc.Manifest,
    fc.Piece,
    fc.Neighbour,
    fc.EngineInfo,
    fc.ManifestInput,
    fc.Totals,
    fc.Units,
    fc.Hull,
    fc.PieceCollision,
    fc.CollisionInfo,
    fc.PatternInfo,
    fc.StoredPattern,
    fc.ServiceLimits,
    fc.ServiceOptions,
]
#: response fields the SDK reads before the service's schemas declare them (round 2: the manifest
#: additions of the plan, which the engine writes); checked like the others once declared.
#: Empty this as service/schemas.py catches up.
AHEAD_OF_THE_SCHEMA: dict[str, set[str]] = {}
#: SDK models of round-2 payloads whose schemas openapi.json does not have yet
MODELS_AHEAD_OF_THE_SCHEMA: set[type] = set()
#: kinds the SDK accepts beyond the schema's, on purpose: ``simplify=0.5`` is sent as {"ratio": 0.5}
SDK_ONLY: dict[str, set[str]] = {"FractureOptions.simplify": {"number"}}
#: schemas the SDK holds as a plain name -> value mapping (links and file names are looked up
#: by name); their properties are checked against the mapping's value type instead
MAPPING_STANDINS = {"JobState.links": "JobLinks", "Manifest.files": "ManifestFiles"}


# ---------------------------------------------------------------- the SDK side


def sdk_fields(cls: type) -> set[str]:
    return {f.name for f in dataclasses.fields(cls) if f.name not in ("extra", "raw")}


def sdk_required(cls: type) -> set[str]:
    return {
        f.name
        for f in dataclasses.fields(cls)
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    }


def hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls, globalns=vars(_models))


def alternatives(tp: Any) -> list[Any]:
    if typing.get_origin(tp) in (Union, types.UnionType):
        return [a for arg in typing.get_args(tp) for a in alternatives(arg)]
    return [tp]


def sdk_kind(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if tp is type(None):
        return "null"
    if tp is Any:
        return "any"
    if origin is Literal:
        return json_kind(typing.get_args(tp)[0])
    if tp in (bool, int, float, str):
        return {bool: "boolean", int: "integer", float: "number", str: "string"}[tp]
    if origin in (list, tuple, collections.abc.Sequence):
        return "array"
    if tp in (dict, Mapping) or origin in (dict, collections.abc.Mapping):
        return "object"
    if tp is _models.Bounds:
        return "array"  # parsed from [[min], [max]]
    if dataclasses.is_dataclass(tp):
        return "object"
    raise AssertionError(f"no JSON kind for the SDK type {tp!r}")


def element(tp: Any) -> Any:
    args = [a for a in typing.get_args(tp) if a is not Ellipsis]
    return args[0] if args else Any


def json_kind(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, int):
        return "integer"
    if isinstance(value, float):
        return "number"
    if isinstance(value, str):
        return "string"
    return "array" if isinstance(value, list) else "object"


# ---------------------------------------------------------------- the schema side


class Schemas:
    def __init__(self, components: dict[str, Any]) -> None:
        self.components = components

    def resolve(self, alt: dict[str, Any]) -> tuple[str | None, dict[str, Any]]:
        ref = alt.get("$ref")
        if ref is None:
            return None, alt
        name = ref.rsplit("/", 1)[1]
        return name, self.components[name]

    def alternatives(self, prop: dict[str, Any]) -> list[dict[str, Any]]:
        for key in ("anyOf", "oneOf"):
            if key in prop:
                return [a for sub in prop[key] for a in self.alternatives(sub)]
        return [prop]

    def kind(self, alt: dict[str, Any]) -> str:
        _, target = self.resolve(alt)
        if "const" in target:
            return json_kind(target["const"])
        if "enum" in target:
            return json_kind(target["enum"][0])
        if "type" in target:
            return str(target["type"])
        return "object" if "properties" in target else "any"


def check_field(schemas: Schemas, sdk_tp: Any, prop: dict[str, Any], where: str) -> list[str]:
    """Why ``sdk_tp`` cannot hold what ``prop`` allows (or allows more), or []."""
    sdk_alts = alternatives(sdk_tp)
    kinds: dict[str, list[Any]] = {}
    for alt in sdk_alts:
        kinds.setdefault(sdk_kind(alt), []).append(alt)
    if "any" in kinds:
        return []
    problems: list[str] = []
    schema_kinds: set[str] = set()
    for alt in schemas.alternatives(prop):
        kind = schemas.kind(alt)
        schema_kinds.add(kind)
        if kind == "any":
            continue
        held = kinds.get(kind) or (kinds.get("number") if kind == "integer" else None)
        if not held:
            problems.append(f"{where}: the schema allows {kind} ({alt}), the SDK's {sdk_tp} does not")
            continue
        name, target = schemas.resolve(alt)
        if name is not None and kind == "object":
            models = [t for t in held if getattr(t, "__schema__", None) == name]
            if models:
                continue
            if MAPPING_STANDINS.get(where) == name:
                mapping = next(t for t in held if sdk_kind(t) == "object")
                value_tp = typing.get_args(mapping)[1] if typing.get_args(mapping) else Any
                for key, sub in target.get("properties", {}).items():
                    problems += check_field(schemas, value_tp, sub, f"{where}[{key!r}]")
                continue
            problems.append(f"{where}: the schema refers to {name}, no SDK model with __schema__ = {name!r}")
        if kind == "array" and "items" in target:
            for arr in held:
                if arr is not _models.Bounds:
                    problems += check_field(schemas, element(arr), target["items"], f"{where}[]")
        literals = [t for t in held if typing.get_origin(t) is Literal]
        if literals and ("const" in target or "enum" in target):
            allowed = set(target.get("enum", [target.get("const")]))
            values = {v for t in literals for v in typing.get_args(t)}
            if values != allowed:
                problems.append(f"{where}: SDK literal {sorted(values)} != schema {sorted(allowed)}")
    covered = schema_kinds | ({"number"} if "integer" in schema_kinds else set())
    for kind in set(kinds) - covered - {"null"} - SDK_ONLY.get(where, set()):
        problems.append(f"{where}: the SDK allows {kind}, the schema does not ({prop})")
    return problems


# ---------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def openapi() -> dict[str, Any]:
    assert OPENAPI.is_file(), "openapi/openapi.json is missing: run `make openapi`"
    return dict(json.loads(OPENAPI.read_text()))


@pytest.fixture(scope="module")
def schemas(openapi: dict[str, Any]) -> Schemas:
    return Schemas(openapi["components"]["schemas"])


# ---------------------------------------------------------------- the tests


@pytest.mark.parametrize("cls", OPTION_MODELS + RESPONSE_MODELS, ids=lambda c: c.__name__)
def test_model_matches_its_schema_field_by_field(schemas: Schemas, cls: type) -> None:
    name = cls.__schema__  # type: ignore[attr-defined]
    if name not in schemas.components and cls in MODELS_AHEAD_OF_THE_SCHEMA:
        pytest.skip(f"openapi.json has no schema {name!r} yet (see MODELS_AHEAD_OF_THE_SCHEMA)")
    assert name in schemas.components, f"{cls.__name__}: openapi.json has no schema {name!r}"
    schema = schemas.components[name]
    props: dict[str, Any] = schema.get("properties", {})
    ahead = AHEAD_OF_THE_SCHEMA.get(name, set()) - set(props)
    fields = sdk_fields(cls) - ahead
    assert fields == set(props), f"{cls.__name__}: SDK {sorted(fields)} != {name} {sorted(props)}"
    required = set(schema.get("required", []))
    if cls in OPTION_MODELS:
        assert sdk_required(cls) == required - {"mode"}, f"{cls.__name__}: required fields drifted"
    else:
        assert sdk_required(cls) <= required, f"{cls.__name__}: the SDK requires fields the service may omit"
    types_ = hints(cls)
    problems = [p for f, prop in props.items() for p in check_field(schemas, types_[f], prop, f"{cls.__name__}.{f}")]
    assert problems == []


def test_the_checker_catches_drift(schemas: Schemas) -> None:
    """The field check is not vacuous: a changed type, a lost null, a wrong $ref all fail."""
    number = {"type": "number"}
    assert check_field(schemas, float | None, number, "x") == []
    assert check_field(schemas, int | None, number, "x")  # the service may send 0.5
    assert check_field(schemas, str, {"anyOf": [{"type": "string"}, {"type": "null"}]}, "x")  # null
    assert check_field(schemas, float, {"type": "string"}, "x")
    assert check_field(schemas, tuple[str, ...], {"type": "array", "items": number}, "x")
    assert check_field(schemas, fc.Piece, {"$ref": "#/components/schemas/ManifestEngine"}, "x")
    assert check_field(schemas, Literal["impact"], {"const": "uniform", "type": "string"}, "x")


def test_the_schemas_are_referenced_where_the_data_is(openapi: dict[str, Any]) -> None:
    """Options and manifest schemas are not loose components: the API's payloads use them."""
    ref = "#/components/schemas/"
    schemas = openapi["components"]["schemas"]
    assert schemas["JobResource"]["properties"]["options"]["$ref"] == ref + "FractureOptions"
    assert schemas["Manifest"]["properties"]["options"]["$ref"] == ref + "FractureOptions"
    manifest = openapi["paths"]["/v1/fractures/{job_id}/manifest"]["get"]["responses"]["200"]
    assert manifest["content"]["application/json"]["schema"] == {"$ref": ref + "Manifest"}
    form = openapi["paths"]["/v1/fractures"]["post"]["requestBody"]["content"]["multipart/form-data"]
    assert form["schema"]["properties"]["options"]["contentSchema"] == {"$ref": ref + "FractureOptions"}


def test_job_status_and_links_match_openapi(openapi: dict[str, Any]) -> None:
    schemas = openapi["components"]["schemas"]
    assert set(schemas["JobResource"]["properties"]["status"]["enum"]) == set(typing.get_args(_models.JobStatus))
    assert set(typing.get_args(_models.JobStatus)) >= _models.TERMINAL_STATUSES
    links = set(schemas["JobLinks"]["properties"])
    assert {"self", "result", "manifest", "preview", "events"} <= links


def test_problem_schema_fields_are_read_by_the_errors(openapi: dict[str, Any]) -> None:
    props = set(openapi["components"]["schemas"]["Problem"]["properties"])
    assert {"type", "title", "status", "detail", "code", "request_id"} <= props
    err = fc.APIStatusError("x", response=None, problem={p: f"v-{p}" for p in props} | {"status": 422})
    assert err.type == "v-type" and err.detail == "v-detail" and err.code == "v-code"
    assert err.request_id == "v-request_id" and err.status_code == 422


def test_site_modes_match(schemas: Schemas) -> None:
    sites = schemas.components["FractureOptions"]["properties"]["sites"]
    by_mode = {f.default: cls for cls in typing.get_args(_models.SiteOptions) for f in dataclasses.fields(cls)
               if f.name == "mode"}  # fmt: skip
    assert set(sites["discriminator"]["mapping"]) == set(by_mode)
    for mode, target in sites["discriminator"]["mapping"].items():
        assert by_mode[mode].__schema__ == target.rsplit("/", 1)[1]
        # and JSON of that mode is read back as that class
        assert type(fc.FractureOptions.from_dict({"sites": {"mode": mode}}).sites) in (by_mode[mode], dict)
    assert isinstance(fc.FractureOptions.from_dict({"sites": {"mode": "uniform"}}).sites, fc.UniformSites)


def test_options_round_trip_through_the_engine() -> None:
    engine_options = pytest.importorskip("fracture.options")
    opts = fc.FractureOptions(
        pieces=7,
        seed=3,
        sites=fc.PatternSites(name="radial", point=(0, 1, 0), scale=2.0, params=fc.RadialParams(rays=7)),
        interior=fc.InteriorOptions(color=(1, 0, 0, 1)),
        simplify=0.5,
        output=fc.OutputOptions(preview=False),
    )
    parsed = engine_options.parse_options(opts.to_dict())  # the engine accepts what the SDK sends
    canonical = json.loads(parsed.canonical_json())
    back = fc.FractureOptions.from_dict(canonical)  # and the SDK reads it all back, typed
    assert back.to_dict() == _without_nulls(canonical)  # None is "the service's default", not sent
    assert engine_options.parse_options(back.to_dict()).canonical_json() == parsed.canonical_json()
    assert isinstance(back.collision, fc.CollisionOptions) and isinstance(back.output, fc.OutputOptions)
    assert isinstance(back.sites, fc.PatternSites) and isinstance(back.sites.params, fc.RadialParams)


def test_round_2_options_round_trip_through_the_engine() -> None:
    engine_options = pytest.importorskip("fracture.options")
    opts = fc.FractureOptions(
        sites=fc.PatternSites(name="brick", params=fc.BrickParams(size=(0.4, 0.2, 0.2), mortar=0.01)),
        collision=fc.CollisionOptions(mode="decompose", max_hulls=4),
        output=fc.OutputOptions(physics="omi", joints=True, textures="embedded"),
        levels=[fc.LevelOptions(pieces=3, sites=fc.ImpactSites(point=(0, 0, 0), radius=0.2))],
        noise=fc.NoiseOptions(amplitude=0.05, octaves=2),
    )
    parsed = engine_options.parse_options(opts.to_dict())
    assert parsed.collision.max_hulls == 4 and parsed.output.physics == "omi" and parsed.noise.octaves == 2
    assert parsed.levels[0].sites.mode == "impact" and parsed.sites.params.mortar == 0.01
    back = fc.FractureOptions.from_dict(json.loads(parsed.canonical_json()))
    assert isinstance(back.levels, tuple) and isinstance(back.levels[0], fc.LevelOptions)
    assert isinstance(back.levels[0].sites, fc.ImpactSites) and isinstance(back.noise, fc.NoiseOptions)
    assert isinstance(back.sites, fc.PatternSites) and isinstance(back.sites.params, fc.BrickParams)
    assert engine_options.parse_options(back.to_dict()).canonical_json() == parsed.canonical_json()


def _without_nulls(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _without_nulls(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_without_nulls(v) for v in value]
    return value


def schema_violations(schemas: Schemas, value: Any, prop: dict[str, Any], where: str) -> list[str]:
    """A small validator for what these schemas use: $ref, anyOf/oneOf, type, const, properties
    (every key of an object must be a declared property), required, items and lengths."""
    alts = schemas.alternatives(prop)
    if len(alts) > 1:
        tries = [schema_violations(schemas, value, a, where) for a in alts]
        return [] if any(t == [] for t in tries) else min(tries, key=len)
    _, target = schemas.resolve(alts[0])
    if "const" in target and value != target["const"]:
        return [f"{where}: {value!r} != {target['const']!r}"]
    kind = target.get("type")
    actual = json_kind(value)
    if kind and not (actual == kind or (kind == "number" and actual == "integer")):
        return [f"{where}: {actual}, the schema says {kind}"]
    out: list[str] = []
    if isinstance(value, dict) and "properties" in target:
        out += [f"{where}.{k}: not in the schema" for k in value if k not in target["properties"]]
        out += [f"{where}.{k}: required, missing" for k in target.get("required", []) if k not in value]
        for k, v in value.items():
            if k in target["properties"]:
                out += schema_violations(schemas, v, target["properties"][k], f"{where}.{k}")
    if isinstance(value, list):
        if len(value) < target.get("minItems", 0) or len(value) > target.get("maxItems", len(value)):
            out.append(f"{where}: {len(value)} items")
        for i, v in enumerate(value):
            if "items" in target:
                out += schema_violations(schemas, v, target["items"], f"{where}[{i}]")
    return out


def test_the_engine_writes_the_manifest_openapi_describes(schemas: Schemas, box_glb: bytes) -> None:
    fracture = pytest.importorskip("fracture")
    result = fracture.fracture(box_glb, {"pieces": 3, "seed": 1, "sites": {"mode": "impact", "point": [0, 0, 0],
                                                                          "radius": 0.3}})  # fmt: skip
    raw = _undeclared_fields_left_out(schemas, json.loads(json.dumps(result.manifest)))
    assert raw["pieces"] and raw["pieces"][0]["neighbours"]
    assert schema_violations(schemas, raw, {"$ref": "#/components/schemas/Manifest"}, "manifest") == []
    # every property the schema declares is written (the schema describes no field of the past)
    for name, obj in (("Manifest", raw), ("ManifestPiece", raw["pieces"][0]), ("ManifestInput", raw["input"])):
        assert set(schemas.components[name]["properties"]) == set(obj), name
    # and the validator is not vacuous
    broken = dict(raw, totals={**raw["totals"], "pieces": "3"}, surprise=1)
    assert len(schema_violations(schemas, broken, {"$ref": "#/components/schemas/Manifest"}, "m")) == 2


def _undeclared_fields_left_out(schemas: Schemas, raw: dict[str, Any]) -> dict[str, Any]:
    """The manifest without the fields of AHEAD_OF_THE_SCHEMA that the schemas do not declare yet
    (written by the engine, read by the SDK, waiting for service/schemas.py)."""

    def strip(obj: dict[str, Any], schema: str) -> dict[str, Any]:
        declared = set(schemas.components[schema]["properties"])
        return {k: v for k, v in obj.items() if k in declared or k not in AHEAD_OF_THE_SCHEMA.get(schema, set())}

    out = strip(raw, "Manifest")
    out["pieces"] = [
        {**strip(p, "ManifestPiece"), "neighbours": [strip(n, "Neighbour") for n in p.get("neighbours", [])]}
        for p in raw["pieces"]
    ]
    return out


def _no_extra(obj: Any, path: str = "manifest") -> list[str]:
    """Paths of fields that landed in ``extra`` (written by the engine, unknown to the SDK)."""
    out: list[str] = []
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        extra = getattr(obj, "extra", None)
        if isinstance(extra, Mapping) and extra:
            out += [f"{path}.{k}" for k in extra]
        for f in dataclasses.fields(obj):
            if f.name not in ("extra", "raw"):
                out += _no_extra(getattr(obj, f.name), f"{path}.{f.name}")
    elif isinstance(obj, tuple | list):
        for i, v in enumerate(obj[:2]):
            out += _no_extra(v, f"{path}[{i}]")
    return out


def test_the_sdk_reads_every_field_the_engine_writes(box_glb: bytes) -> None:
    fracture = pytest.importorskip("fracture")
    result = fracture.fracture(box_glb, {"pieces": 3, "seed": 1})
    manifest = fc.Manifest.from_dict(json.loads(json.dumps(result.manifest)))
    assert _no_extra(manifest) == [], "the engine writes manifest fields the SDK has no model field for"
    assert len(manifest.pieces) >= 3 and manifest.options is not None and manifest.options.pieces == 3

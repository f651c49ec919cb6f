"""The SDK's dataclasses must match the service's schemas: these tests fail when they drift.

- job resource models against ``openapi/openapi.json`` (the committed artifact);
- option models against the ``FractureOptions`` schema: from openapi.json when the service
  publishes it there, else from the engine's pydantic model (the source both are built from);
- manifest models against a manifest the engine really writes (openapi.json has no manifest
  schema): every field the engine writes must have a typed home, and every typed field must
  still be written.
"""

from __future__ import annotations

import dataclasses
import json
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import fracture_client as fc
import pytest
from fracture_client import _models

REPO = Path(__file__).resolve().parents[2]
OPENAPI = REPO / "openapi" / "openapi.json"

OPTION_MODELS = [
    fc.FractureOptions,
    fc.UniformSites,
    fc.ImpactSites,
    fc.ExplicitSites,
    fc.PatternSites,
    fc.InteriorOptions,
    fc.SimplifyOptions,
    fc.OutputOptions,
]
JOB_MODELS = [fc.JobState, fc.InputInfo, fc.ResultSummary]


def sdk_fields(cls: type) -> set[str]:
    return {f.name for f in dataclasses.fields(cls) if f.name not in ("extra", "raw")}


def sdk_required(cls: type) -> set[str]:
    return {
        f.name
        for f in dataclasses.fields(cls)
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    }


@pytest.fixture(scope="module")
def openapi() -> dict[str, Any]:
    if not OPENAPI.exists():
        pytest.skip("openapi/openapi.json is not committed yet")
    return dict(json.loads(OPENAPI.read_text()))


@pytest.fixture(scope="module")
def option_schemas(openapi: dict[str, Any]) -> dict[str, Any]:
    components = openapi.get("components", {}).get("schemas", {})
    if "FractureOptions" in components:
        return dict(components)
    engine_options = pytest.importorskip("fracture.options")
    schema = engine_options.FractureOptions.model_json_schema()
    defs = dict(schema.pop("$defs", {}))
    defs["FractureOptions"] = schema
    return defs


@pytest.mark.parametrize("cls", JOB_MODELS, ids=lambda c: c.__name__)
def test_job_models_match_openapi(openapi: dict[str, Any], cls: type) -> None:
    schema = openapi["components"]["schemas"][cls.__schema__]  # type: ignore[attr-defined]
    assert sdk_fields(cls) == set(schema["properties"]), f"{cls.__name__} drifted from {cls.__schema__}"  # type: ignore[attr-defined]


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


@pytest.mark.parametrize("cls", OPTION_MODELS, ids=lambda c: c.__name__)
def test_option_models_match_the_options_schema(option_schemas: dict[str, Any], cls: type) -> None:
    schema = option_schemas[cls.__schema__]  # type: ignore[attr-defined]
    props = set(schema.get("properties", {}))
    assert sdk_fields(cls) == props, f"{cls.__name__}: SDK {sorted(sdk_fields(cls))} != schema {sorted(props)}"
    required = set(schema.get("required", [])) - {"mode"}
    assert sdk_required(cls) == required, f"{cls.__name__}: required fields drifted"


def test_site_modes_match(option_schemas: dict[str, Any]) -> None:
    modes = set()
    for name in ("UniformSites", "ImpactSites", "ExplicitSites", "PatternSites"):
        mode = option_schemas[name]["properties"]["mode"]
        modes |= set(mode.get("enum", [mode.get("const")]))
    assert modes == set(_models._SITE_CLASSES)


def test_options_round_trip_through_the_engine() -> None:
    engine_options = pytest.importorskip("fracture.options")
    opts = fc.FractureOptions(
        pieces=7,
        seed=3,
        sites=fc.PatternSites(name="radial", point=(0, 1, 0), scale=2.0),
        interior=fc.InteriorOptions(color=(1, 0, 0, 1)),
        simplify=0.5,
        output=fc.OutputOptions(preview=False),
    )
    parsed = engine_options.parse_options(opts.to_dict())  # the engine accepts what the SDK sends
    canonical = json.loads(parsed.canonical_json())
    assert fc.FractureOptions.from_dict(canonical).to_dict() == canonical  # and the SDK reads it all back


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


def test_manifest_models_match_what_the_engine_writes(box_glb: bytes) -> None:
    fracture = pytest.importorskip("fracture")
    result = fracture.fracture(box_glb, {"pieces": 3, "seed": 1})
    raw = json.loads(json.dumps(result.manifest))
    manifest = fc.Manifest.from_dict(raw)
    assert _no_extra(manifest) == [], "the engine writes manifest fields the SDK has no model field for"
    # and every SDK field is still written by the engine
    assert sdk_fields(fc.Manifest) <= set(raw)
    assert sdk_fields(fc.Piece) <= set(raw["pieces"][0])
    assert sdk_fields(fc.Neighbour) <= set(raw["pieces"][0]["neighbours"][0])
    for name, cls in (("input", _models.ManifestInput), ("totals", _models.Totals), ("engine", _models.EngineInfo)):
        assert sdk_fields(cls) <= set(raw[name]), f"manifest.{name}"

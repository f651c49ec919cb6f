"""The option keyword arguments of ``submit`` and ``fracture`` (sync and async) are the fields of
``FractureOptions``, each one reaches the request, and a misspelt one is a TypeError.

httpx.MockTransport captures the requests; what the service does with them is tested against the
real service elsewhere (test_client_service.py).
"""

from __future__ import annotations

import asyncio
import dataclasses
import inspect
import json
import re
import typing
from typing import Any

import fracture_client as fc
import httpx
import pytest
from fracture_client import _models

JOB_ID = "b" * 64
METHODS = [
    fc.FractureClient.submit,
    fc.FractureClient.fracture,
    fc.AsyncFractureClient.submit,
    fc.AsyncFractureClient.fracture,
]
#: a value for every option keyword, unlike the service's defaults (0 and False included: a falsy
#: value is an option given, not left out)
SAMPLES: dict[str, Any] = {
    "pieces": 7,
    "seed": 3,
    "sites": fc.ImpactSites(point=(0.0, 0.5, 0.0), radius=0.25),
    "interior": fc.InteriorOptions(material="stone"),
    "gap": 0.01,
    "min_piece_volume": 0,
    "simplify": 0.5,
    "density": 2500.0,
    "repair": True,
    "output": fc.OutputOptions(preview=False, physics="omi", textures="embedded"),
    "collision": fc.CollisionOptions(mode="decompose", max_hulls=4),
    "levels": [fc.LevelOptions(pieces=3)],
    "noise": fc.NoiseOptions(amplitude=0.05),
}


def option_names() -> list[str]:
    return [f.name for f in dataclasses.fields(fc.FractureOptions)]


def test_the_keyword_types_are_the_models_fields() -> None:
    model = typing.get_type_hints(fc.FractureOptions, globalns=vars(_models))
    model = {name: tp for name, tp in model.items() if name in option_names()}
    keywords = typing.get_type_hints(fc.OptionFields, globalns=vars(_models))
    assert keywords == model
    assert set(SAMPLES) == set(option_names()), "a new option needs a sample here"


@pytest.mark.parametrize("method", METHODS, ids=lambda m: m.__qualname__)
def test_every_method_takes_every_option_as_a_keyword(method: Any) -> None:
    params = inspect.signature(method).parameters
    for name in option_names():
        assert name in params, f"{method.__qualname__} lacks {name}"
        assert params[name].kind is inspect.Parameter.KEYWORD_ONLY and params[name].default is None
    assert not any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())


def captured_options(request: httpx.Request) -> dict[str, Any]:
    body = request.read().decode("latin-1")
    match = re.search(r'name="options"\r\n\r\n(.*?)\r\n--', body, flags=re.DOTALL)
    assert match, "no options field in the upload"
    return dict(json.loads(match.group(1)))


def _done_job() -> dict[str, Any]:
    return {"id": JOB_ID, "status": "succeeded", "progress": 1.0, "links": {}, "result": {"pieces": 1}}


def _handler(seen: list[dict[str, Any]]) -> Any:
    import io
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("manifest.json", json.dumps({"pieces": []}))

    def handle(request: httpx.Request) -> httpx.Response:
        if request.method == "POST":
            seen.append(captured_options(request))
            return httpx.Response(200, json=_done_job())
        if request.url.path.endswith("/result"):
            return httpx.Response(200, content=buf.getvalue(), headers={"content-type": "application/zip"})
        return httpx.Response(200, json=_done_job())

    return handle


def test_each_keyword_reaches_the_request_sync_and_async() -> None:
    expected = fc.FractureOptions(**SAMPLES).to_dict()
    assert expected["min_piece_volume"] == 0 and set(expected) == set(SAMPLES)
    seen: list[dict[str, Any]] = []
    http = httpx.Client(base_url="http://test", transport=httpx.MockTransport(_handler(seen)))
    with fc.FractureClient("http://test", http_client=http) as client:
        client.submit(b"glTF....", **SAMPLES)
        client.fracture(b"glTF....", **SAMPLES).close()
        # keywords go over ``options``, field by field
        client.submit(b"glTF....", options={"pieces": 4, "seed": 9}, pieces=5)

    async def run() -> None:
        transport = httpx.MockTransport(_handler(seen))
        async with fc.AsyncFractureClient("http://test", http_client=httpx.AsyncClient(transport=transport)) as ac:
            await ac.submit(b"glTF....", **SAMPLES)
            (await ac.fracture(b"glTF....", **SAMPLES)).close()

    asyncio.run(run())
    assert seen[0] == seen[1] == seen[3] == seen[4] == expected
    assert seen[2] == {"pieces": 5, "seed": 9}


def test_the_samples_are_options_the_engine_takes() -> None:
    engine_options = pytest.importorskip("fracture.options")
    parsed = engine_options.parse_options(fc.FractureOptions(**SAMPLES).to_dict())
    assert parsed.collision.mode == "decompose" and parsed.min_piece_volume == 0


def test_a_misspelt_option_is_a_type_error_naming_it() -> None:
    http = httpx.Client(base_url="http://test", transport=httpx.MockTransport(_handler([])))
    client = fc.FractureClient("http://test", http_client=http)
    with pytest.raises(TypeError, match="'peices'"):
        client.submit(b"glTF....", peices=4)  # type: ignore[call-arg]

    async def run() -> None:
        transport = httpx.MockTransport(_handler([]))
        async with fc.AsyncFractureClient("http://test", http_client=httpx.AsyncClient(transport=transport)) as ac:
            await ac.fracture(b"glTF....", noize={"amplitude": 0.1})  # type: ignore[call-arg]

    with pytest.raises(TypeError, match="'noize'"):
        asyncio.run(run())


def _docstring_rows(doc: str) -> dict[str, str]:
    """The rows of the ``=====`` table in a docstring: field name -> its text."""
    rows: dict[str, str] = {}
    current = None
    for line in doc.splitlines():
        m = re.match(r"^    (\w+)\s{2,}(.*)$", line)
        if m and not line.startswith("    " + " " * 10):
            current = m.group(1)
            rows[current] = m.group(2)
        elif current and line.startswith(" " * 20) and line.strip() and not line.strip().startswith("="):
            rows[current] += " " + line.strip()
        elif line.strip().startswith("=") and rows:
            current = None
    return rows


def test_the_documented_defaults_are_the_services() -> None:
    """The FractureOptions docstring says each field's default; openapi.json (the engine's model)
    is the truth (density's default of 1 once drifted to the engine's 1000 unnoticed)."""
    from pathlib import Path

    spec = json.loads((Path(__file__).resolve().parents[2] / "openapi" / "openapi.json").read_text())
    props = spec["components"]["schemas"]["FractureOptions"]["properties"]
    rows = _docstring_rows(fc.FractureOptions.__doc__ or "")
    assert set(rows) == set(option_names()), "every option has its row in the table"
    checked = 0
    for name, text in rows.items():
        m = re.search(r"default (\S+?)(?:[,;)]|\s|$)", text)
        if not m or "default" not in props[name]:
            continue
        said, default = m.group(1), props[name]["default"]
        if said in ("off", "none"):
            assert default is None, name
        elif isinstance(default, bool):
            assert said == str(default), name
        elif isinstance(default, int | float):
            assert float(said) == default, f"{name}: the docstring says {said}, the service {default}"
        checked += 1
    assert checked >= 6

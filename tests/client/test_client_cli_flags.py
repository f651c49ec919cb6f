"""``fracture-client submit``'s option flags come from the options' schemas packaged with the SDK:
the package's copy is openapi.json's, every option has a flag with help, each flag sets its field
and nothing else, the names are ``fracture run``'s, and the old spellings still work."""

from __future__ import annotations

import argparse
import io
import json
from pathlib import Path
from typing import Any

import pytest
from fracture_client import _schema, cli

REPO = Path(__file__).resolve().parents[2]
OPENAPI = json.loads((REPO / "openapi" / "openapi.json").read_text())


def submit_parser() -> argparse.ArgumentParser:
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices["submit"]


def options(*args: str) -> dict[str, Any]:
    ns = cli.build_parser().parse_args(["submit", "in.glb", *args])
    return cli._options_from_args(ns)


def test_the_packaged_schemas_are_openapis() -> None:
    packaged = _schema.load()
    assert packaged == _schema.extract(OPENAPI), "stale: run `python -m fracture_client._schema openapi/openapi.json`"
    path = Path(_schema.__file__).with_name(_schema.FILENAME)
    assert path.read_text(encoding="utf-8") == _schema.render(OPENAPI)
    assert {"FractureOptions", "CollisionOptions", "NoiseOptions", "LevelOptions"} <= set(packaged)


def expected_paths() -> list[tuple[tuple[str, ...], dict[str, Any]]]:
    """Every option a flag must set, from openapi.json (X or X | null objects one level deep)."""
    components = OPENAPI["components"]["schemas"]
    out: list[tuple[tuple[str, ...], dict[str, Any]]] = []
    for name, prop in components["FractureOptions"]["properties"].items():
        alts = [a for a in prop.get("anyOf", [prop]) if a.get("type") != "null"]
        ref = alts[0].get("$ref") if len(alts) == 1 and "oneOf" not in prop else None
        target = components[ref.rsplit("/", 1)[1]] if ref else {}
        if target.get("type") == "object" and "properties" in target:
            out += [((name, sub), sp) for sub, sp in target["properties"].items()]
        else:
            out.append(((name,), prop))
    return out


def flag_of(path: tuple[str, ...]) -> str:
    return "--" + "-".join(path).replace("_", "-")


def test_every_option_has_a_flag_with_help() -> None:
    strings = {s: a for a in submit_parser()._actions for s in a.option_strings}
    missing = [flag_of(p) for p, _ in expected_paths() if flag_of(p) not in strings]
    assert missing == []
    no_help = [a.option_strings or a.dest for a in submit_parser()._actions if not a.help]
    assert no_help == []
    for path, prop in expected_paths():
        text = strings[flag_of(path)].help or ""
        assert prop.get("description", "") in text
        if "default" in prop:
            assert "default: " + json.dumps(prop["default"], separators=(",", ":")) in text, text


def test_the_names_are_fracture_runs() -> None:
    engine_cli = pytest.importorskip("fracture.cli")
    parser = engine_cli.build_parser()
    run = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices["run"]
    engine = {s for a in run._actions for s in a.option_strings}
    assert {flag_of(p) for p, _ in expected_paths()} <= engine


SAMPLE_ARGS: dict[tuple[str, ...], tuple[list[str], Any]] = {
    ("sites",): (['{"mode": "uniform"}'], {"mode": "uniform"}),
    ("levels",): (['[{"pieces": 3, "sites": {"mode": "uniform"}}]'], [{"pieces": 3, "sites": {"mode": "uniform"}}]),
    ("interior", "color"): (["0.5,0.5,0.5,1"], [0.5, 0.5, 0.5, 1.0]),
}


def _sample(path: tuple[str, ...], prop: dict[str, Any]) -> tuple[list[str], Any]:
    if path in SAMPLE_ARGS:
        return SAMPLE_ARGS[path]
    components = OPENAPI["components"]["schemas"]
    target = prop if "$ref" not in prop else components[prop["$ref"].rsplit("/", 1)[1]]
    if "enum" in target:
        value = next(v for v in target["enum"] if v != prop.get("default"))
        return [value], value
    kind = target.get("type")
    if kind == "boolean":
        return [], not prop.get("default", False)
    if kind == "string":
        return ["stone"], "stone"
    lo = target.get("minimum", target.get("exclusiveMinimum", 0))
    hi = target.get("maximum", target.get("exclusiveMaximum", 4))
    value = (lo + hi) / 2
    value = int(value) if kind == "integer" else value
    return [str(value)], value


@pytest.mark.parametrize("path", [p for p, _ in expected_paths()], ids=lambda p: ".".join(p))
def test_each_flag_sets_its_field_and_nothing_else(path: tuple[str, ...]) -> None:
    prop = dict(expected_paths())[path]
    args, value = _sample(path, prop)
    flag = flag_of(path)
    if args == [] and value is False:
        flag = "--no-" + flag[2:]
    expected: Any = value
    for key in reversed(path):
        expected = {key: expected}
    assert options(flag, *args) == expected
    engine_options = pytest.importorskip("fracture.options")
    parsed: Any = engine_options.parse_options(expected).model_dump(mode="json")
    for key in path:
        parsed = parsed[key]
    assert parsed == value


def test_unset_flags_send_nothing_and_old_spellings_still_work() -> None:
    assert options() == {}
    assert options("--no-scene", "--no-preview", "--uv-scale", "2", "--simplify", "0.5", "--repair") == {
        "output": {"scene": False, "preview": False},
        "interior": {"uv_scale": 2.0},
        "simplify": {"ratio": 0.5},
        "repair": True,
    }


def test_flags_go_over_options_field_by_field() -> None:
    got = options("--options", '{"pieces": 6, "output": {"scene": false}}', "--no-preview", "--pieces", "8")
    assert got == {"pieces": 8, "output": {"scene": False, "preview": False}}


def test_sites_shortcuts_and_their_conflicts() -> None:
    assert options("--impact", "0,1,0", "--radius", "0.3")["sites"] == {"mode": "impact", "point": [0, 1, 0],
                                                                        "radius": 0.3}  # fmt: skip
    sites = options("--pattern", "radial", "--pattern-scale", "2", "--pattern-params", '{"rays": 5}')["sites"]
    assert sites == {"mode": "pattern", "name": "radial", "scale": 2.0, "params": {"rays": 5}}
    for bad in (
        ["--impact", "0,0,0"],  # no radius
        ["--radius", "0.3"],  # no impact
        ["--impact", "0,0,0", "--radius", "1", "--pattern", "shatter"],
        ["--pattern", "shatter", "--sites", '{"mode": "uniform"}'],
        ["--options", "[1, 2]"],
    ):
        with pytest.raises(argparse.ArgumentTypeError):
            options(*bad)


def test_a_closed_stdout_in_process_is_exit_141() -> None:
    class Closed(io.StringIO):
        def write(self, s: str) -> int:
            raise BrokenPipeError(32, "Broken pipe")

    # no service needed: --version goes through argparse, a bad id's error through the JSON report
    code = cli.main(["--url", "http://127.0.0.1:9", "--max-retries", "0", "--json", "status", "0" * 64],
                    stdout=Closed(), stderr=io.StringIO())  # fmt: skip
    assert code == cli.EXIT_BROKEN_PIPE

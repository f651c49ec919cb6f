"""``fracture run``'s flags come from the options model: every field has a flag with help, each
flag sets its field and nothing else, unset flags leave the model's defaults; the CLI ends
quietly on a closed pipe and shows no numpy warnings."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from engine_util import REPO, generated, unzip_result

import fracture
from fracture import cli
from fracture.errors import OptionsError
from fracture.options import FractureOptions, SavedPattern, parse_options

SCHEMA = FractureOptions.model_json_schema()


def run_parser() -> argparse.ArgumentParser:
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices["run"]


def _resolve(prop: dict[str, Any]) -> dict[str, Any]:
    if "$ref" in prop:
        return dict(SCHEMA["$defs"][prop["$ref"].rsplit("/", 1)[1]])
    return prop


def _nested(prop: dict[str, Any]) -> dict[str, Any] | None:
    """The object schema of a nested model (``X`` or ``X | null``), else None."""
    alts = [a for a in prop.get("anyOf", [prop]) if a.get("type") != "null"]
    if len(alts) != 1:
        return None
    target = _resolve(alts[0])
    return target if target.get("type") == "object" and "properties" in target else None


def expected_fields() -> list[tuple[tuple[str, ...], dict[str, Any]]]:
    """Every option a flag must set, read from the JSON schema (not from the CLI's own walk)."""
    out: list[tuple[tuple[str, ...], dict[str, Any]]] = []
    for name, prop in SCHEMA["properties"].items():
        nested = _nested(prop)
        if nested is None:
            out.append(((name,), prop))
        else:
            out += [((name, sub), sub_prop) for sub, sub_prop in nested["properties"].items()]
    return out


def flag_of(path: tuple[str, ...]) -> str:
    return "--" + "-".join(path).replace("_", "-")


def test_every_option_field_has_a_flag_and_every_flag_has_help() -> None:
    parser = run_parser()
    strings = {s: a for a in parser._actions for s in a.option_strings}
    fields = expected_fields()
    paths = {p for p, _ in fields}
    assert {("collision", "max_vertices"), ("noise", "amplitude"), ("output", "physics"), ("levels",)} <= paths
    missing = [flag_of(p) for p, _ in fields if flag_of(p) not in strings]
    assert missing == [], f"option fields without a flag: {missing}"
    no_help = [a.option_strings or a.dest for a in parser._actions if not a.help or a.help == argparse.SUPPRESS]
    assert no_help == [], f"flags without help: {no_help}"
    for path, prop in fields:
        text = strings[flag_of(path)].help or ""
        assert prop.get("description", "") in text, flag_of(path)
        if "default" in prop:
            shown = json.dumps(prop["default"], separators=(",", ":"))
            assert f"default: {shown}" in text, (flag_of(path), text)


def _sample(prop: dict[str, Any], default: Any) -> tuple[list[str], Any]:
    """Arguments for a flag and the value they must set: valid, and unlike the default."""
    target = _resolve([a for a in prop.get("anyOf", [prop]) if a.get("type") != "null"][0])
    kind = target.get("type")
    if "enum" in target:
        value = next(v for v in target["enum"] if v != default)
        return [str(value)], value
    if kind == "boolean":
        return [], not default
    if kind == "string":
        return ["stone"], "stone"
    if kind in ("integer", "number"):
        lo = target.get("minimum", target.get("exclusiveMinimum", 0))
        hi = target.get("maximum", target.get("exclusiveMaximum", (default or 1) * 4))
        value: float = (lo + hi) / 2
        value = int(value) if kind == "integer" else value
        assert value != default
        return [str(value)], value
    if kind == "array" and target.get("items", {}).get("type") == "number":
        value = [0.5] * target["minItems"]
        return [str(v) for v in value], value
    raise AssertionError(f"no sample for {prop}")


JSON_SAMPLES: dict[tuple[str, ...], Any] = {
    ("sites",): {"mode": "impact", "point": [0.1, 0.2, 0.3], "radius": 0.4, "concentration": 0.75},
    ("levels",): [{"pieces": 3, "sites": {"mode": "uniform"}}],
}


@pytest.mark.parametrize("path", [p for p, _ in expected_fields()], ids=lambda p: ".".join(p))
def test_each_flag_sets_its_field_and_nothing_else(path: tuple[str, ...]) -> None:
    prop = dict(expected_fields())[path]
    defaults = FractureOptions().model_dump(mode="json")
    default = defaults
    for key in path:
        default = (default or {}).get(key) if isinstance(default, dict) else None
    if path in JSON_SAMPLES:
        args, value = [json.dumps(JSON_SAMPLES[path])], JSON_SAMPLES[path]
    else:
        args, value = _sample(prop, prop.get("default", default))
    flag = flag_of(path)
    if args == [] and value is False:
        flag = "--no-" + flag[2:]
    ns = run_parser().parse_args(["in.glb", flag, *args])
    options = cli.run_options(ns)
    expected: dict[str, Any] = {path[-1]: value}
    for key in reversed(path[:-1]):
        expected = {key: expected}
    assert options == expected
    parsed = parse_options(options).model_dump(mode="json")  # the engine accepts it
    got = parsed
    for key in path:
        got = got[key]
    assert got == value


def test_unset_flags_leave_the_models_defaults() -> None:
    ns = run_parser().parse_args(["in.glb"])
    assert cli.run_options(ns) == {}
    ns = run_parser().parse_args(["in.glb", "-n", "5", "--simplify", "0.5", "--no-repair"])
    assert cli.run_options(ns) == {"pieces": 5, "simplify": {"ratio": 0.5}, "repair": False}


def test_options_json_goes_over_the_flags_field_by_field() -> None:
    ns = run_parser().parse_args(
        ["in.glb", "-n", "4", "--noise-amplitude", "0.1", "--options", '{"pieces": 6, "noise": {"octaves": 2}}']
    )
    assert cli.run_options(ns) == {"pieces": 6, "noise": {"amplitude": 0.1, "octaves": 2}}


def test_sites_shortcuts() -> None:
    def options(*args: str) -> dict[str, Any]:
        return cli.run_options(run_parser().parse_args(["in.glb", *args]))

    assert options("--impact", "0", "1", "0", "0.5")["sites"] == {"mode": "impact", "point": [0, 1, 0], "radius": 0.5}
    sites = options("--pattern", "radial", "--at", "0", "1", "0", "--params", '{"rays": 6}')["sites"]
    assert sites == {"mode": "pattern", "name": "radial", "point": [0, 1, 0], "params": {"rays": 6}}
    assert parse_options({"sites": sites}).sites.params.rays == 6  # type: ignore[union-attr]
    assert options("--points", "[[0,0,0],[1,1,1]]")["sites"]["points"] == [[0, 0, 0], [1, 1, 1]]
    with pytest.raises(OptionsError, match="--sites"):
        options("--sites", '{"mode": "uniform"}', "--impact", "0", "0", "0", "1")
    with pytest.raises(OptionsError, match="--pattern"):
        options("--at", "0", "0", "0")
    with pytest.raises(SystemExit):  # argparse: one placement only
        options("--impact", "0", "0", "0", "1", "--pattern", "shatter")


def _cli(*args: str, cwd: Path, stdout: Any = subprocess.PIPE) -> subprocess.CompletedProcess[str]:
    """The ``fracture`` command as installed: ``service.cli.entry`` (``python -m service``), which
    hands run/info to ``fracture.cli`` and ends their process with ``os._exit`` once flushed."""
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "service", *args], cwd=cwd, env=env, stdout=stdout,
                          stderr=subprocess.PIPE, text=True, timeout=120)  # fmt: skip


def test_run_with_generated_flags_gives_the_librarys_bytes(tmp_path: Path) -> None:
    src = tmp_path / "cube.glb"
    src.write_bytes(generated("cube").glb)
    out = tmp_path / "out.zip"
    proc = _cli("run", str(src), "-n", "4", "--seed", "2", "--density", "500", "--collision-mode", "none",
                "--no-output-preview", "-o", str(out), "--json", cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    manifest = unzip_result(out.read_bytes()).manifest
    opts = manifest["options"]
    assert opts["density"] == 500 and opts["collision"]["mode"] == "none" and opts["output"]["preview"] is False
    assert opts["min_piece_volume"] == FractureOptions().min_piece_volume  # the model's default, untouched
    same = {"pieces": 4, "seed": 2, "density": 500, "collision": {"mode": "none"}, "output": {"preview": False}}
    assert out.read_bytes() == fracture.fracture(generated("cube").glb, same).zip_bytes()


def test_run_and_info_print_their_whole_json_before_the_process_ends(tmp_path: Path) -> None:
    """The command skips the interpreter's teardown (``os._exit``): what it printed must be whole,
    and its status the command's, on success and on a refusal alike."""
    src = tmp_path / "cube.glb"
    src.write_bytes(generated("cube").glb)
    with open(tmp_path / "summary.json", "w") as stdout:
        proc = _cli("run", str(src), "-n", "3", "-o", str(tmp_path / "o.zip"), "--json", cwd=tmp_path, stdout=stdout)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["pieces"] == 3 == unzip_result((tmp_path / "o.zip").read_bytes()).manifest["totals"]["pieces"]
    proc = _cli("info", str(tmp_path / "missing.glb"), "--json", cwd=tmp_path)
    assert proc.returncode == 2 and "error" in json.loads(proc.stdout), (proc.stdout, proc.stderr)


def test_a_bad_flag_value_is_one_line_naming_the_field(tmp_path: Path) -> None:
    src = tmp_path / "cube.glb"
    src.write_bytes(generated("cube").glb)
    proc = _cli("run", str(src), "--collision-max-vertices", "2", "-o", str(tmp_path / "o.zip"), cwd=tmp_path)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and len(lines) == 1 and "collision.max_vertices" in lines[0]


def test_a_saved_pattern_file_is_used_by_name_or_by_default(tmp_path: Path) -> None:
    src = tmp_path / "cube.glb"
    src.write_bytes(generated("cube").glb)
    pattern = {"sites": [[0.3, 0.3, 0.3], [-0.3, -0.3, -0.3], [0.3, -0.3, 0.3], [-0.3, 0.3, -0.3]], "name": "four"}
    (tmp_path / "four.json").write_text(json.dumps(pattern))
    pid = SavedPattern.model_validate(pattern).id
    for extra in ((), ("--pattern", "four", "--scale", "0.8")):
        out = tmp_path / f"out{len(extra)}.zip"
        proc = _cli("run", str(src), "--pattern-file", "four.json", *extra, "-o", str(out), "--json", cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
        manifest = unzip_result(out.read_bytes()).manifest
        assert manifest["totals"]["pieces"] == 4
        assert manifest["options"]["sites"]["name"] == (extra[1] if extra else pid)
    (tmp_path / "bad.json").write_text(json.dumps({"sites": [[0, 0, 0]]}))
    proc = _cli("run", str(src), "--pattern-file", "bad.json", cwd=tmp_path)
    assert proc.returncode == 2 and "sites" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.parametrize("verb", ["info", "run"])
def test_a_closed_stdout_ends_quietly(verb: str, tmp_path: Path) -> None:
    """``fracture … | head``: the reader went away before the output came (a real pipe whose read
    end is closed): no BrokenPipeError traceback, the status of a process ended by SIGPIPE."""
    src = tmp_path / "cube.glb"
    src.write_bytes(generated("cube").glb)
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        args = ["-n", "3", "-o", str(tmp_path / "o.zip")] if verb == "run" else []
        proc = _cli(verb, str(src), *args, "--json", cwd=tmp_path, stdout=write_end)
    finally:
        os.close(write_end)
    assert proc.stderr == "" and proc.returncode == cli.EXIT_BROKEN_PIPE
    if verb == "run":
        assert (tmp_path / "o.zip").stat().st_size > 0  # the work itself was done


def test_info_on_an_obj_with_infinite_coordinates_shows_no_numpy_warnings(tmp_path: Path) -> None:
    # trimesh's face normals overflow on it while loading (RuntimeWarning x 2 before the fix)
    src = tmp_path / "inf.obj"
    src.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nv inf 0 0\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\nf 5 2 3\n")
    proc = _cli("info", str(src), cwd=tmp_path)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert "Warning" not in proc.stderr and len(lines) == 1, proc.stderr
    assert "NaN or infinite" in lines[0]


def test_the_fracture_commands_own_help_on_a_closed_stdout_ends_quietly(tmp_path: Path) -> None:
    """``fracture --help`` is printed by ``service.cli`` (which hands run/info to fracture.cli)."""
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        proc = subprocess.run([sys.executable, "-m", "service", "--help"], cwd=REPO, stdout=write_end,
                              stderr=subprocess.PIPE, text=True, timeout=60)  # fmt: skip
    finally:
        os.close(write_end)
    assert proc.stderr == "" and proc.returncode == cli.EXIT_BROKEN_PIPE

"""The README and docs/ say what the code does: every option with its default and range, every
``FRACTURE_*`` variable with its default, the stages in order, commands that exist, links that
resolve, and example files that are what the text says they are.

The options tables are checked against ``fracture.options.FractureOptions`` (the one source):
``.venv/bin/python tests/docs/test_docs.py options`` prints the rows the model implies (with the
model's descriptions as the meaning), to paste over a table after the model changed.
"""

from __future__ import annotations

import json
import re
import sys
import types
import typing
from pathlib import Path
from typing import Any, Literal

import annotated_types
import pytest
from pydantic import BaseModel
from pydantic.fields import FieldInfo

REPO = Path(__file__).resolve().parents[2]
README = REPO / "README.md"
DOCS = REPO / "docs"
#: the options table of the pattern parameters lives with the fracture types
PATTERN_PAGE = DOCS / "fracture-types.md"

Row = tuple[str, str | None, str, str, str]  # path, site mode, default, allowed, meaning


# ---- the options tables, from the model ---------------------------------------------------------


def _strip_none(annotation: Any) -> tuple[Any, bool]:
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        nullable = len(args) < len(typing.get_args(annotation))
        return (args[0] if len(args) == 1 else typing.Union[tuple(args)]), nullable  # noqa: UP007
    return annotation, False


def _model(annotation: Any) -> type[BaseModel] | None:
    return annotation if isinstance(annotation, type) and issubclass(annotation, BaseModel) else None


def _union_models(annotation: Any) -> list[type[BaseModel]]:
    """The models of a union (the site modes, the pattern parameters), or []."""
    if typing.get_origin(annotation) is typing.Annotated:
        annotation = typing.get_args(annotation)[0]
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        models = [_model(a) for a in typing.get_args(annotation)]
        return [m for m in models if m is not None]
    return []


def _mode(model: type[BaseModel]) -> str:
    return str(typing.get_args(model.model_fields["mode"].annotation)[0])


def _number(value: float) -> str:
    if value == 2**63 - 1:
        return "2^63 − 1"
    return str(int(value)) if float(value).is_integer() else str(value)


def _allowed(field: FieldInfo, annotation: Any) -> str:
    """The values a field takes, in words: choices, bounds or lengths."""
    annotation, nullable = _strip_none(annotation)
    models = _union_models(annotation)
    if models and all("mode" in m.model_fields for m in models):
        text = ", ".join(_mode(m) for m in models)
    elif typing.get_origin(annotation) is Literal:
        text = ", ".join(str(a) for a in typing.get_args(annotation))
    elif annotation is bool:
        text = "true, false"
    elif _model(annotation) is not None or models:
        text = "object"
    else:
        low: Any = None
        high: Any = None
        low_sign = high_sign = ""
        length: list[int | None] = [None, None]
        for m in field.metadata:
            if isinstance(m, annotated_types.Ge):
                low, low_sign = m.ge, "≥"
            elif isinstance(m, annotated_types.Gt):
                low, low_sign = m.gt, ">"
            elif isinstance(m, annotated_types.Le):
                high, high_sign = m.le, "≤"
            elif isinstance(m, annotated_types.Lt):
                high, high_sign = m.lt, "<"
            elif isinstance(m, annotated_types.MinLen):
                length[0] = m.min_length
            elif isinstance(m, annotated_types.MaxLen):
                length[1] = m.max_length
        if typing.get_origin(annotation) is list or annotation is str:
            unit = "characters" if annotation is str else "items"
            item = typing.get_args(annotation)[0] if annotation is not str else None
            if item is not None and typing.get_origin(item) is typing.Annotated:
                unit = "points"  # a list of Vec3
            if item in (float, int) and length[0] == length[1] and length[0] is not None:
                text = f"{length[0]} numbers"
            elif length[0] is not None and length[1] is not None:
                text = f"{length[0]} … {length[1]} {unit}"
            elif length[1] is not None:
                text = f"at most {length[1]} {unit}"
            else:
                text = "list"
        elif low is not None and high is not None and low_sign == "≥" and high_sign == "≤":
            text = f"{_number(low)} … {_number(high)}"
        else:
            bounds = [f"{s} {_number(v)}" for s, v in ((low_sign, low), (high_sign, high)) if v is not None]
            text = ", ".join(bounds) or "number"
    return f"{text}, or null" if nullable else text


def _default(field: FieldInfo) -> str:
    if field.is_required():
        return "required"
    value = field.get_default(call_default_factory=True)
    if isinstance(value, BaseModel):
        value = value.model_dump(mode="json")
    elif isinstance(value, list):
        value = [v.model_dump(mode="json") if isinstance(v, BaseModel) else v for v in value]
    return json.dumps(value, separators=(",", ":"))


def option_rows(model: type[BaseModel], prefix: str = "", mode: str | None = None) -> list[Row]:
    """One row per option the user can set, in the model's order.

    A nested object with a default object (``interior``, ``output``, ``collision``) is listed by
    its fields; a nullable one (``simplify``, ``noise``) or a list (``levels``) by itself and its
    fields; the site modes by each mode's fields (``mode`` given in the row); the pattern
    parameters of each parametric pattern by their fields.
    """
    rows: list[Row] = []
    for name, field in model.model_fields.items():
        if name == "mode" and mode is not None:
            continue
        path = f"{prefix}{name}"
        annotation, nullable = _strip_none(field.annotation)
        sub = _model(annotation)
        unions = _union_models(annotation)
        row = (path, mode, _default(field), _allowed(field, field.annotation), field.description or "")
        if sub is not None and not nullable:
            rows += option_rows(sub, f"{path}.", mode)
        elif sub is not None:
            rows.append(row)
            rows += option_rows(sub, f"{path}.", mode)
        elif unions and all("mode" in m.model_fields for m in unions):
            rows.append(row)
            if not prefix:  # levels[].sites takes the same modes: not repeated
                for variant in unions:
                    rows += option_rows(variant, f"{path}.", _mode(variant))
        elif unions:  # the pattern parameters: one group per parametric pattern
            rows.append(row)
            from fracture.options import PATTERN_PARAMS

            for pattern, params in PATTERN_PARAMS.items():
                rows += option_rows(params, f"{path}.", pattern)
        elif typing.get_origin(annotation) is list and _model(typing.get_args(annotation)[0]) is not None:
            rows.append(row)
            rows += option_rows(typing.get_args(annotation)[0], f"{path}[].", mode)
        else:
            rows.append(row)
    return rows


def model_rows() -> list[Row]:
    from fracture.options import FractureOptions

    return option_rows(FractureOptions)


def _is_pattern_param(row: Row) -> bool:
    return row[0].startswith("sites.params.")


_KEY = re.compile(r"^`([^`]+)`(?: \(([\w-]+)\))?$")


def table_rows(text: str) -> dict[tuple[str, str | None], tuple[str, str, str]]:
    """The rows of every options table in ``text``: ``| `path` (mode) | `default` | allowed | meaning |``."""
    found: dict[tuple[str, str | None], tuple[str, str, str]] = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split(" | ")]
        if len(cells) != 4 or not (key := _KEY.match(cells[0])):
            continue
        default = cells[1].strip("`") if cells[1].startswith("`") else cells[1]
        found[(key.group(1), key.group(2))] = (default, cells[2], cells[3])
    return found


def _format(rows: list[Row]) -> str:
    lines = ["| option | default | allowed | meaning |", "|---|---|---|---|"]
    for path, mode, default, allowed, meaning in rows:
        key = f"`{path}`" + (f" ({mode})" if mode else "")
        value = default if default == "required" else f"`{default}`"
        lines.append(f"| {key} | {value} | {allowed} | {meaning} |")
    return "\n".join(lines)


def _check_table(where: Path, expected: list[Row]) -> None:
    documented = table_rows(where.read_text())
    keys = [(r[0], r[1]) for r in expected]
    missing = [k for k in keys if k not in documented]
    extra = [k for k in documented if k not in keys]
    assert not missing, f"{where.name} lacks options of the model: {missing}"
    assert not extra, f"{where.name} lists options the model does not have: {extra}"
    for path, mode, default, allowed, _ in expected:
        got_default, got_allowed, meaning = documented[(path, mode)]
        assert got_default == default, f"{where.name}: {path} ({mode}) default {got_default!r}, the model {default!r}"
        assert got_allowed == allowed, f"{where.name}: {path} ({mode}) allows {got_allowed!r}, the model {allowed!r}"
        assert meaning, f"{where.name}: {path} ({mode}) has no meaning"


def test_the_readme_options_table_is_the_model() -> None:
    _check_table(README, [r for r in model_rows() if not _is_pattern_param(r)])


def test_the_pattern_parameters_table_is_the_model() -> None:
    _check_table(PATTERN_PAGE, [r for r in model_rows() if _is_pattern_param(r)])


def test_the_options_check_fails_on_a_changed_default(tmp_path: Path) -> None:
    """The check above reads what it claims to: a wrong default, a missing and an extra row fail."""
    rows = [r for r in model_rows() if not _is_pattern_param(r)]
    table = tmp_path / "README.md"
    table.write_text(_format(rows))
    _check_table(table, rows)
    wrong = [(p, m, "17" if p == "pieces" else d, a, t) for p, m, d, a, t in rows]
    table.write_text(_format(wrong))
    with pytest.raises(AssertionError, match="pieces"):
        _check_table(table, rows)
    table.write_text(_format(rows[1:]))
    with pytest.raises(AssertionError, match="lacks"):
        _check_table(table, rows)
    table.write_text(_format([*rows, ("pieces.extra", None, "0", "number", "x")]))
    with pytest.raises(AssertionError, match="does not have"):
        _check_table(table, rows)


# ---- FRACTURE_* variables -----------------------------------------------------------------------


def _section(text: str, heading: str) -> str:
    start = text.index(heading)
    end = text.find("\n## ", start + len(heading))
    return text[start : end if end >= 0 else len(text)]


def _variable_rows(text: str) -> dict[str, str]:
    rows = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 3 and cells[0].startswith("`FRACTURE_"):
            for name in re.findall(r"`(FRACTURE_[A-Z0-9_]+)`", cells[0]):
                rows[name] = cells[1]
    return rows


def _plain_default(field: FieldInfo) -> str | None:
    """The default as the README writes it (`300`, `info`, `data`), or None where it is computed."""
    if field.default_factory is not None or field.default is None:
        return None
    value = field.default
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return _number(value)
    return str(value)


def _check_settings(settings: type[BaseModel], rows: dict[str, str], where: str) -> None:
    from service.config import ENV_PREFIX

    for name, field in settings.model_fields.items():
        var = f"{ENV_PREFIX}{name.upper()}"
        assert var in rows, f"{var} is not in the README's {where} table"
        assert rows[var], f"{var} has no default in the README"
        plain = _plain_default(field)
        if plain is not None:
            assert f"`{plain}`" in rows[var], f"{var}: README says {rows[var]!r}, the default is {plain}"


def test_every_service_variable_is_in_the_configuration_table_with_its_default() -> None:
    from service.config import Settings

    rows = _variable_rows(_section(README.read_text(), "### Configuration (environment variables)"))
    _check_settings(Settings, rows, "configuration")


def test_every_scaleout_variable_is_in_the_scaleout_table_with_its_default() -> None:
    pytest.importorskip("service.scaleout.settings")
    from service.scaleout.settings import ScaleoutSettings

    rows = _variable_rows(_section(README.read_text(), "## Scale-out"))
    _check_settings(ScaleoutSettings, rows, "scale-out")


def test_the_variable_check_fails_on_a_wrong_default() -> None:
    from service.config import Settings

    rows = _variable_rows(_section(README.read_text(), "### Configuration (environment variables)"))
    _check_settings(Settings, rows, "configuration")
    with pytest.raises(AssertionError, match="QUEUE_MAX"):
        _check_settings(Settings, {**rows, "FRACTURE_QUEUE_MAX": "`99`"}, "configuration")
    with pytest.raises(AssertionError, match="FRACTURE_PORT is not"):
        _check_settings(Settings, {k: v for k, v in rows.items() if k != "FRACTURE_PORT"}, "configuration")


def _code_files() -> list[Path]:
    files = []
    for pattern in ("**/*.py", "**/*.sh", "**/*.yaml", "**/Dockerfile", "**/*.js"):
        files += [p for p in REPO.glob(pattern) if not {".venv", "node_modules", "vendor", "docs"} & set(p.parts)]
    return [p for p in files if p.resolve() != Path(__file__).resolve()]


def test_every_variable_the_docs_name_is_read_somewhere() -> None:
    """No stale or misspelt name: each ``FRACTURE_*`` in README/docs is a setting or occurs in code."""
    from service.config import Settings

    known = {f"FRACTURE_{n.upper()}" for n in Settings.model_fields}
    try:
        from service.scaleout.settings import ScaleoutSettings

        known |= {f"FRACTURE_{n.upper()}" for n in ScaleoutSettings.model_fields}
    except ImportError:
        pass
    code = "\n".join(p.read_text(errors="replace") for p in _code_files())
    for doc in [README, *DOCS.glob("*.md")]:
        for var in sorted(set(re.findall(r"\bFRACTURE_[A-Z0-9_]*[A-Z0-9]\b", doc.read_text()))):
            assert var in known or var in code, f"{doc.name} names {var}, which nothing reads"


# ---- stages, commands, links, examples ----------------------------------------------------------


def test_the_contract_lists_the_stages_in_the_order_the_engine_reports_them() -> None:
    import fracture

    text = (DOCS / "contract.md").read_text()
    line = next(line for line in text.splitlines() if line.startswith("Stages reported to `progress`"))
    assert re.findall(r"`(\w+)`", line.split(":", 1)[1]) == list(fracture.STAGES), line


def test_make_targets_and_console_scripts_the_readme_uses_exist() -> None:
    readme = README.read_text()
    makefile = (REPO / "Makefile").read_text()
    targets = set(re.findall(r"^([\w-]+):", makefile, flags=re.MULTILINE))
    used = set(re.findall(r"\bmake ([a-z][\w-]*)", readme))
    assert {"serve", "test"} <= used
    assert used <= targets, f"README runs make targets the Makefile lacks: {sorted(used - targets)}"
    for variable in re.findall(r"\b(HOST|PORT|PYTEST_ARGS)=", readme):
        assert f"$({variable})" in makefile, variable
    scripts = set()
    for pyproject in (REPO / "pyproject.toml", REPO / "client" / "pyproject.toml"):
        section = pyproject.read_text().split("[project.scripts]", 1)[1].split("\n[", 1)[0]
        scripts |= set(re.findall(r"^([\w-]+)\s*=", section, flags=re.MULTILINE))
    for command in set(re.findall(r"\.venv/bin/([\w-]+)", readme)):
        assert command in scripts or command in {"python", "pip", "pytest", "activate"}, command


def _markdown_files() -> list[Path]:
    # not the licence files copied beside the example assets: those are the sources' own text
    return [README, *DOCS.glob("*.md"), REPO / "examples" / "README.md"]


def test_docs_stand_on_their_own() -> None:
    """Relative links and images resolve inside the repository; nothing points outside it."""
    for doc in _markdown_files():
        text = doc.read_text()
        assert "../shared" not in text and "/work/" not in text, f"{doc.name} refers outside the repository"
        for target in re.findall(r"\]\(([^)\s]+)\)", text):
            if re.match(r"[a-z]+:", target) or target.startswith("#"):
                continue
            path = (doc.parent / target.split("#", 1)[0]).resolve()
            assert path.is_relative_to(REPO) and path.exists(), f"{doc.name}: broken link {target}"


def test_the_readme_stays_short() -> None:
    assert len(README.read_text().splitlines()) <= 380


EXAMPLES = REPO / "examples"


def test_copied_example_assets_carry_their_licence() -> None:
    generated = {"rock.glb", "open-box.stl"}
    meshes = [p for p in EXAMPLES.iterdir() if p.suffix in {".glb", ".gltf", ".obj", ".stl", ".ply"}]
    assert meshes
    for mesh in meshes:
        if mesh.name in generated:
            continue
        licence = EXAMPLES / f"{mesh.stem}.LICENSE.md"
        assert licence.is_file(), f"{mesh.name} has no {licence.name} beside it"
        assert re.search(r"CC0-1\.0|CC-BY-4\.0", licence.read_text()), licence.name
        assert mesh.stat().st_size <= 256 * 1024, f"{mesh.name} is not a small file"


def test_the_example_meshes_are_what_the_docs_say() -> None:
    import fracture

    for name in ("rock.glb", "Fox.glb", "BoxVertexColors.glb"):
        assert fracture.inspect(EXAMPLES / name)["fracturable"], name
    report = fracture.inspect(EXAMPLES / "open-box.stl")["topology"]
    assert not report["closed"] and report["holes"] == 1, report
    result = fracture.fracture(EXAMPLES / "open-box.stl", {"pieces": 3, "repair": True, "output": {"preview": False}})
    assert result.manifest["totals"]["pieces"] >= 3
    assert any("filled 1 hole" in n for n in result.manifest["notes"]), result.manifest["notes"]


def test_the_generator_writes_the_committed_meshes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``examples/make_examples.py`` makes meshes with the same geometry as the committed ones."""
    import importlib.util

    import numpy as np

    import fracture

    spec = importlib.util.spec_from_file_location("make_examples", EXAMPLES / "make_examples.py")
    assert spec and spec.loader
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    monkeypatch.setattr(module, "HERE", tmp_path)
    module.main()
    for name in ("rock.glb", "open-box.stl"):
        made, committed = fracture.inspect(tmp_path / name), fracture.inspect(EXAMPLES / name)
        assert made["triangles"] == committed["triangles"], name
        for key in ("closed", "holes", "bodies"):
            assert made["topology"][key] == committed["topology"][key], (name, key)
        assert np.isclose(made["topology"]["volume"], committed["topology"]["volume"], rtol=1e-9), name


if __name__ == "__main__":
    if sys.argv[1:] == ["options"]:
        rows = model_rows()
        print(_format([r for r in rows if not _is_pattern_param(r)]))
        print()
        print(_format([r for r in rows if _is_pattern_param(r)]))
    else:
        sys.exit(f"usage: {sys.argv[0]} options")

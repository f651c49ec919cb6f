"""The engine's command line: ``fracture run`` and ``fracture info``.

(``fracture serve`` lives in ``service.cli``, which delegates the other verbs here,
so importing the engine never pulls in the web stack.)

``fracture run``'s option flags are generated from ``fracture.options.FractureOptions``, the one
source of the options: each field gives a flag with its description, default and bounds as help.
Scalar fields are ``--name`` (``--gap``), the fields of a nested model ``--model-field``
(``--collision-max-vertices``, ``--noise-amplitude``, ``--output-physics``), booleans also take
``--no-…``, and union or list fields (``sites``, ``levels``) take JSON. A flag not given sets
nothing, so the defaults live in the model alone. ``--impact``, ``--pattern``, ``--points`` and
``-n`` are shortcuts for common ``sites`` and ``pieces``; ``--options`` (JSON) is applied last.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time
import types
import typing
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import annotated_types
from pydantic import BaseModel, ValidationError
from pydantic.fields import FieldInfo

from .errors import FractureError, OptionsError
from .options import PATTERN_PARAMS, FractureOptions, SavedPattern
from .patterns import PATTERNS
from .pipeline import STAGES, fracture, inspect

#: what a process killed by SIGPIPE reports (128 + 13); a closed stdout ends the command quietly
EXIT_BROKEN_PIPE = 141

#: extra option strings for generated flags (kept from the hand-written CLI)
_ALIASES: dict[tuple[str, ...], tuple[str, ...]] = {("pieces",): ("-n",), ("simplify", "ratio"): ("--simplify",)}
_DEST_PREFIX = "option:"


@dataclass(frozen=True)
class OptionFlag:
    """One generated flag: the options path it sets (``("collision", "max_vertices")``)."""

    path: tuple[str, ...]
    flag: str
    json: bool

    @property
    def dest(self) -> str:
        return _DEST_PREFIX + ".".join(self.path)


def _without_none(annotation: Any) -> Any:
    """``X | None`` -> ``X``; anything else unchanged."""
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return annotation


def nested_model(field: FieldInfo) -> type[BaseModel] | None:
    """The model whose fields get flags of their own (``collision``, ``noise``…), or None."""
    annotation = _without_none(field.annotation)
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    return None


def _bounds(field: FieldInfo) -> str:
    parts = []
    for m in field.metadata:
        for cls, sign in ((annotated_types.Ge, ">="), (annotated_types.Gt, ">"), (annotated_types.Le, "<="),
                          (annotated_types.Lt, "<")):  # fmt: skip
            if isinstance(m, cls):
                parts.append(f"{sign} {getattr(m, cls.__name__.lower())}")
        fixed = any(isinstance(n, annotated_types.MinLen) and n.min_length == getattr(m, "max_length", -1)
                    for n in field.metadata)  # fmt: skip
        if isinstance(m, annotated_types.MaxLen) and not fixed:
            unit = "characters" if field.annotation is str else "items"
            parts.append(f"at most {m.max_length} {unit}")
    return ", ".join(parts)


def _default_text(field: FieldInfo, path: tuple[str, ...]) -> str:
    if field.is_required():
        return f"none, {path[0]} is off without it" if len(path) > 1 else "none, required"
    value = field.get_default(call_default_factory=True)
    if isinstance(value, BaseModel):
        value = value.model_dump(mode="json")
    return "none" if value is None else json.dumps(value, separators=(",", ":"))


def _help(field: FieldInfo, path: tuple[str, ...], *, json_value: bool) -> str:
    text = field.description or ""
    if json_value:
        text += " (JSON, or @FILE)"
    extra = [f"default: {_default_text(field, path)}"]
    bounds = _bounds(field)
    if bounds:
        extra.append(bounds)
    # argparse expands %-formats in help texts
    return f"{text} [{'; '.join(extra)}]".replace("%", "%%")


def _json_value(text: str) -> Any:
    """JSON text, or ``@FILE`` holding JSON."""
    try:
        if text.startswith("@"):
            text = Path(text[1:]).read_text(encoding="utf-8")
        return json.loads(text)
    except OSError as exc:
        raise argparse.ArgumentTypeError(f"cannot read {text[1:]}: {exc.strerror}") from None
    except (json.JSONDecodeError, RecursionError, ValueError) as exc:
        raise argparse.ArgumentTypeError(f"not valid JSON: {exc}") from None


def _add_flag(group: argparse._ArgumentGroup, path: tuple[str, ...], field: FieldInfo) -> OptionFlag:
    flag = "--" + "-".join(path).replace("_", "-")
    names = (*_ALIASES.get(path, ()), flag)
    annotation = _without_none(field.annotation)
    origin = typing.get_origin(annotation)
    dest = OptionFlag(path, flag, False).dest
    common: dict[str, Any] = {"dest": dest, "default": argparse.SUPPRESS, "metavar": path[-1].upper()}
    if annotation is bool:
        common.pop("metavar")
        group.add_argument(
            *names, action=argparse.BooleanOptionalAction, help=_help(field, path, json_value=False), **common
        )
    elif annotation in (int, float, str):
        group.add_argument(*names, type=annotation, help=_help(field, path, json_value=False), **common)
    elif origin is Literal:
        choices = list(typing.get_args(annotation))
        common.pop("metavar")
        group.add_argument(*names, choices=choices, type=type(choices[0]), help=_help(field, path, json_value=False),
                           **common)  # fmt: skip
    elif origin is list and typing.get_args(annotation) and typing.get_args(annotation)[0] in (int, float):
        lengths = {getattr(m, "min_length", None) for m in field.metadata} | {
            getattr(m, "max_length", None) for m in field.metadata
        }
        lengths.discard(None)
        item = typing.get_args(annotation)[0]
        nargs: Any = lengths.pop() if len(lengths) == 1 else "+"
        group.add_argument(*names, nargs=nargs, type=item, help=_help(field, path, json_value=False), **common)
    else:  # unions, lists of models, anything richer: JSON
        common["metavar"] = "JSON"
        group.add_argument(*names, type=_json_value, help=_help(field, path, json_value=True), **common)
        return OptionFlag(path, flag, True)
    return OptionFlag(path, flag, False)


def add_option_flags(parser: argparse.ArgumentParser) -> list[OptionFlag]:
    """A flag for every field of ``FractureOptions`` (one level into nested models): the
    top-level fields in one group, each nested model's in a group of its own."""
    flags: list[OptionFlag] = []
    top = parser.add_argument_group("fracture options")
    for name, field in FractureOptions.model_fields.items():
        model = nested_model(field)
        if model is None:
            flags.append(_add_flag(top, (name,), field))
            continue
        group = parser.add_argument_group(f"{name}: {field.description}" if field.description else name)
        for sub_name, sub_field in model.model_fields.items():
            flags.append(_add_flag(group, (name, sub_name), sub_field))
    return flags


def options_from_flags(args: argparse.Namespace, flags: list[OptionFlag]) -> dict[str, Any]:
    """The options the given flags set (nested), nothing for a flag not given."""
    options: dict[str, Any] = {}
    for f in flags:
        if hasattr(args, f.dest):
            target = options
            for key in f.path[:-1]:
                target = target.setdefault(key, {})
            target[f.path[-1]] = getattr(args, f.dest)
    return options


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def _pattern_names() -> str:
    return ", ".join(sorted(set(PATTERNS) | set(PATTERN_PARAMS)))


def _shortcut_sites(args: argparse.Namespace) -> dict[str, Any] | None:
    if args.impact:
        x, y, z, r = args.impact
        return {"mode": "impact", "point": [x, y, z], "radius": r}
    if args.points is not None:
        return {"mode": "explicit", "points": args.points}
    if args.pattern or args.pattern_file:
        name = args.pattern or args.pattern_file[0].id
        spec: dict[str, Any] = {"mode": "pattern", "name": name}
        for key, value in (("point", args.at), ("scale", args.scale), ("rotation", args.rotation),
                           ("params", args.params)):  # fmt: skip
            if value is not None:
                spec[key] = list(value) if isinstance(value, tuple) else value
        return spec
    return None


def _saved_patterns(text: str) -> list[SavedPattern]:
    """``--pattern-file``: a saved pattern's JSON (or a list of them)."""
    data = _json_value(text if text.startswith("@") else "@" + text)
    items = data if isinstance(data, list) else [data]
    try:
        return [SavedPattern.model_validate(item) for item in items]
    except ValidationError as exc:
        first = exc.errors(include_url=False)[0]
        where = ".".join(str(p) for p in first["loc"]) or "(root)"
        raise argparse.ArgumentTypeError(f"not a saved pattern: {where}: {first['msg']}") from None


class _Bar:
    """A one-line progress bar on stderr (only when stderr is a terminal or forced)."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self.start = time.perf_counter()

    def __call__(self, stage: str, fraction: float) -> None:
        if not self.enabled:
            return
        done = (STAGES.index(stage) + fraction) / len(STAGES) if stage in STAGES else fraction
        width = 30
        fill = int(round(done * width))
        sys.stderr.write(
            f"\r[{'#' * fill}{'.' * (width - fill)}] {done * 100:5.1f}% {stage:<9} "
            f"{time.perf_counter() - self.start:6.1f}s"
        )
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


RUN_EPILOG = """\
Unset flags leave the options' own defaults (shown above). Precedence: the flags, then the
shortcuts (--impact, --pattern, --points), then --options on top of both.
Saved patterns: --pattern-file FILE.json (a saved pattern, or a list of them) makes them usable
by id or name in --pattern; with no --pattern the file's (first) pattern is used.
"""


def build_parser(prog: str = "fracture") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description="Voronoi fracture of glTF/OBJ/STL/PLY meshes.")
    sub = p.add_subparsers(dest="command", required=True)
    # no abbreviations: a flag added to the options later must not change what a short form means
    run = sub.add_parser(
        "run",
        usage="%(prog)s INPUT [-o OUT.zip] [--json] [options]",
        help="fracture a mesh into a zip of pieces",
        description="Fracture a mesh into a zip of closed pieces (GLBs, scene.glb, manifest.json).",
        epilog=RUN_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        allow_abbrev=False,
    )
    run.add_argument("input", help="the mesh: .glb, .gltf, .zip holding a .gltf, .obj, .stl or .ply")
    run.add_argument("-o", "--output", default=None, help="output zip (default: INPUT-pieces.zip)")
    run.add_argument("--json", action="store_true", help="print the manifest summary as JSON")
    run.add_argument("--progress", action="store_true", help="force the progress bar")
    flags = add_option_flags(run)
    short = run.add_argument_group("shortcuts for sites (instead of --sites JSON)")
    placement = short.add_mutually_exclusive_group()
    placement.add_argument(
        "--impact", nargs=4, type=float, metavar=("X", "Y", "Z", "R"), help="impact point and radius, world units"
    )
    placement.add_argument(
        "--pattern", metavar="NAME", help=f"a pattern: {_pattern_names()}, or a saved one's id or name"
    )
    placement.add_argument(
        "--points", type=_json_value, metavar="JSON", help="explicit sites [[x,y,z],...], world units"
    )
    short.add_argument("--at", nargs=3, type=float, metavar=("X", "Y", "Z"), help="where to place the pattern")
    short.add_argument("--scale", type=float, help="pattern scale: world units per pattern unit")
    short.add_argument(
        "--rotation", nargs=4, type=float, metavar=("X", "Y", "Z", "W"), help="pattern rotation quaternion"
    )
    short.add_argument("--params", type=_json_value, metavar="JSON", help=f"parameters of {', '.join(PATTERN_PARAMS)}")
    short.add_argument(
        "--pattern-file", type=_saved_patterns, metavar="FILE.json", help="saved pattern(s) this run may use"
    )
    run.add_argument(
        "--options", type=_json_value, metavar="JSON", help="the options as JSON, or @FILE (applied over the flags)"
    )
    run.set_defaults(option_flags=flags)
    info = sub.add_parser("info", help="what a file holds and whether it can be fractured")
    info.add_argument("input")
    info.add_argument("--json", action="store_true", help="print the report as JSON")
    return p


def run_options(args: argparse.Namespace) -> dict[str, Any]:
    """The options of a ``fracture run``: flags, then shortcuts, then ``--options``."""
    options = options_from_flags(args, args.option_flags)
    if "sites" in options and (args.impact or args.pattern or args.points is not None):
        raise OptionsError(
            "--sites and a sites shortcut (--impact, --pattern, --points) were both given", field="sites"
        )
    placed = any(v is not None for v in (args.at, args.scale, args.rotation, args.params))
    if placed and not (args.pattern or args.pattern_file):
        raise OptionsError("--at, --scale, --rotation and --params place a --pattern", field="sites")
    sites = _shortcut_sites(args)
    if sites is not None:
        options["sites"] = sites
    if args.options is not None:
        if not isinstance(args.options, dict):
            raise OptionsError("--options must be a JSON object", field="options")
        options = _merge(options, args.options)
    return options


def _print_info(args: argparse.Namespace) -> int:
    report = inspect(args.input)
    if args.json:
        print(json.dumps(report, indent=1))
    else:
        t = report["topology"]
        print(
            f"{args.input}: {report['format']}, {report['triangles']} triangles, "
            f"{report['primitives']} primitives, {report['materials']} materials, "
            f"uv={report['has_uvs']} colours={report['has_colors']}"
        )
        print(
            f"  closed={t['closed']} boundary_edges={t['boundary_edges']} holes={t['holes']} "
            f"nonmanifold_edges={t['nonmanifold_edges']} bodies={t['bodies']} volume={t['volume']:.6g}"
        )
        for note in report["notes"]:
            print(f"  note: {note}")
        print("  fracturable" if report["fracturable"] else f"  not fracturable: {report['problem']['message']}")
    return 0 if report["fracturable"] else 1


def _run(args: argparse.Namespace) -> int:
    options = run_options(args)
    saved = {p.id: p for p in args.pattern_file or []}
    bar = _Bar(args.progress or (sys.stderr.isatty() and not args.json))
    try:
        result = fracture(args.input, options, progress=bar, patterns=saved or None)
    finally:
        bar.close()
    out = args.output or (args.input.rsplit(".", 1)[0] + "-pieces.zip")
    result.write_zip(out)
    m = result.manifest
    summary = {
        "output": out,
        "pieces": m["totals"]["pieces"],
        "volume": m["totals"]["volume"],
        "volume_relative_error": m["totals"]["volume_relative_error"],
        "triangles": m["totals"]["triangles"],
        "notes": m["notes"],
    }
    if args.json:
        print(json.dumps(summary, indent=1))
    else:
        print(
            f"{out}: {summary['pieces']} pieces, {summary['triangles']} triangles, "
            f"volume error {summary['volume_relative_error']:.1e}"
        )
    return 0


@contextlib.contextmanager
def quiet_numerics() -> Iterator[None]:
    """numpy's RuntimeWarnings (overflow, invalid value) from inside the loader and the geometry
    are noise to a user: the report or the typed error already says what is wrong with the mesh
    (an OBJ with ``inf`` or 1e308 coordinates makes trimesh's face normals overflow)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        yield


def exit_on_broken_pipe(stream: Any = None) -> int:
    """The reader of stdout went away (``fracture … | head``): point stdout at /dev/null so the
    interpreter's last flush cannot raise again, and end like a process killed by SIGPIPE."""
    target = stream or sys.stdout
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, target.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):
        pass
    return EXIT_BROKEN_PIPE


def _main(argv: list[str] | None) -> int:
    args = build_parser().parse_args(argv)
    try:
        with quiet_numerics():
            return _print_info(args) if args.command == "info" else _run(args)
    except FractureError as exc:
        if getattr(args, "json", False):
            print(json.dumps({"error": exc.to_dict()}))
        print(f"fracture: error: {exc.message}", file=sys.stderr)
        return 2


def main(argv: list[str] | None = None) -> int:
    """Run ``fracture run`` / ``fracture info``; returns the exit status."""
    try:
        status = _main(argv)
        sys.stdout.flush()  # here, not at exit, so that a closed pipe is caught below
        return status
    except SystemExit:  # argparse's --help and usage errors
        try:
            sys.stdout.flush()
        except BrokenPipeError:
            raise SystemExit(exit_on_broken_pipe()) from None
        raise
    except BrokenPipeError:
        return exit_on_broken_pipe()


if __name__ == "__main__":
    raise SystemExit(main())

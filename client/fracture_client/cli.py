"""``fracture-client``: the command-line face of the SDK.

    fracture-client submit rock.glb --pieces 24 --seed 7 --wait -o rock.zip
    fracture-client submit rock.glb --impact 0,1,0 --radius 0.3 --json
    fracture-client status <id>
    fracture-client wait <id> -o rock.zip
    fracture-client download <id> -o rock.zip
    fracture-client cancel <id>
    fracture-client patterns
    fracture-client save-pattern wall.json --name wall-grid
    fracture-client submit wall.glb --pattern wall-grid --pattern-scale 2 --collision-mode decompose

``submit``'s option flags are made from the options' schemas packaged with the SDK (the service's
own, see ``_schema``): ``--gap``, ``--collision-max-hulls``, ``--noise-amplitude``,
``--output-physics``… with their descriptions, defaults and bounds as help, the same names as
``fracture run``'s; a flag not given sets nothing (the service's default applies).

Progress goes to stderr (a bar on a terminal, one line per stage otherwise); results and
``--json`` output go to stdout. Exit status: 0 done, 1 the service refused or the job failed,
2 bad usage, 3 ``--timeout`` ran out, 4 the service could not be reached, 130 interrupted,
141 stdout was closed early (``| head``), as for a process ended by SIGPIPE.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any

from ._client import FractureClient
from ._constants import DEFAULT_MAX_RETRIES
from ._exceptions import (
    APIConnectionError,
    FractureAPIError,
    FractureClientError,
    InvalidMeshError,
    InvalidOptionsError,
    MeshNotClosedError,
    WaitTimeoutError,
)
from ._jobs import Job
from ._models import SavedPattern, StoredPattern
from ._schema import load as load_schemas
from ._version import __version__

_COMMON_DEFAULTS: dict[str, Any] = {
    "url": None,
    "api_key": None,
    "request_timeout": None,
    "max_retries": None,
    "json": False,
    "quiet": False,
}

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_TIMEOUT, EXIT_UNREACHABLE = 0, 1, 2, 3, 4
EXIT_BROKEN_PIPE = 141


class ProgressBar:
    """Job progress on a stream: a redrawn bar on a terminal, a line per change otherwise."""

    def __init__(self, stream: IO[str], *, enabled: bool = True, width: int = 30) -> None:
        self.stream = stream
        self.enabled = enabled
        self.width = width
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self._last: tuple[str, str | None, int] | None = None
        self._drawn = False

    def __call__(self, job: Job) -> None:
        if not self.enabled:
            return
        pct = int(round(job.progress * 100))
        key = (job.status, job.stage, pct if self.tty else -1)
        if key == self._last:
            return
        self._last = key
        label = job.stage if job.status == "running" and job.stage else job.status
        if self.tty:
            filled = int(self.width * job.progress)
            bar = "#" * filled + "-" * (self.width - filled)
            self.stream.write(f"\r[{bar}] {pct:3d}% {label:<12}")
            self._drawn = True
        else:
            self.stream.write(f"{job.id[:12]} {label} {pct}%\n")
        self.stream.flush()

    def close(self) -> None:
        if self._drawn:
            self.stream.write("\n")
            self.stream.flush()
            self._drawn = False


def _floats(text: str, n: int, what: str) -> list[float]:
    try:
        values = [float(x) for x in text.replace(" ", "").split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what}: expected {n} comma-separated numbers, got {text!r}") from None
    if len(values) != n:
        raise argparse.ArgumentTypeError(f"{what}: expected {n} comma-separated numbers, got {text!r}")
    return values


def _vec3(text: str) -> list[float]:
    return _floats(text, 3, "point")


def _vec4(text: str) -> list[float]:
    return _floats(text, 4, "value")


def _json_arg(text: str) -> Any:
    """JSON text, or ``@file`` holding JSON."""
    try:
        if text.startswith("@"):
            text = Path(text[1:]).read_text(encoding="utf-8")
        return json.loads(text)
    except OSError as exc:
        raise argparse.ArgumentTypeError(f"cannot read {text[1:]}: {exc.strerror}") from None
    except (json.JSONDecodeError, RecursionError, ValueError) as exc:
        raise argparse.ArgumentTypeError(f"not valid JSON: {exc}") from None


# ---------------------------------------------------------------- submit's option flags

#: older spellings kept beside the generated flags (a boolean's alias gets its --no- form too)
_ALIASES: dict[tuple[str, ...], tuple[str, ...]] = {
    ("simplify", "ratio"): ("--simplify",),
    ("interior", "uv_scale"): ("--uv-scale",),
    ("output", "scene"): ("--scene",),
    ("output", "preview"): ("--preview",),
}
_DEST_PREFIX = "option:"
#: flags the shortcuts build ``sites`` from (besides --sites JSON)
_SITE_SHORTCUTS = ("impact", "radius", "concentration", "pattern", "pattern_point", "pattern_scale",
                   "pattern_rotation", "pattern_params", "pattern_file")  # fmt: skip


def _resolve(schemas: dict[str, Any], prop: dict[str, Any]) -> dict[str, Any]:
    ref = prop.get("$ref")
    return dict(schemas[ref.rsplit("/", 1)[1]]) if isinstance(ref, str) else prop


def _non_null(prop: dict[str, Any]) -> list[dict[str, Any]]:
    return [a for a in prop.get("anyOf", [prop]) if a.get("type") != "null"]


def _nested(schemas: dict[str, Any], prop: dict[str, Any]) -> dict[str, Any] | None:
    """The object schema of a nested model (``X`` or ``X | null``), else None."""
    alts = _non_null(prop)
    if len(alts) != 1 or "oneOf" in prop:
        return None
    target = _resolve(schemas, alts[0])
    return target if target.get("type") == "object" and "properties" in target else None


def _bounds(target: dict[str, Any]) -> str:
    signs = (("minimum", ">="), ("exclusiveMinimum", ">"), ("maximum", "<="), ("exclusiveMaximum", "<"))
    parts = [f"{sign} {target[key]}" for key, sign in signs if key in target]
    if "maxItems" in target and target.get("minItems") != target["maxItems"]:
        parts.append(f"at most {target['maxItems']} items")
    return ", ".join(parts)


def _help(prop: dict[str, Any], target: dict[str, Any], path: tuple[str, ...], required: bool, json_value: bool) -> str:
    text = prop.get("description") or target.get("description") or ""
    if json_value:
        text += " (JSON, or @FILE)"
    if "default" in prop:
        default = "none" if prop["default"] is None else json.dumps(prop["default"], separators=(",", ":"))
    elif required:
        default = f"none, {path[0]} is off without it" if len(path) > 1 else "none, required"
    else:
        default = "the service's"
    extra = [f"default: {default}"] + ([_bounds(target)] if _bounds(target) else [])
    return f"{text} [{'; '.join(extra)}]".replace("%", "%%")


def _numbers(kind: type, n: int, what: str) -> Any:
    def parse(text: str) -> list[Any]:
        values = _floats(text, n, what)
        return [int(v) for v in values] if kind is int else values

    return parse


def _add_option_flag(group: Any, schemas: dict[str, Any], path: tuple[str, ...], prop: dict[str, Any],
                     required: bool) -> tuple[str, ...]:  # fmt: skip
    alts = _non_null(prop)
    target = _resolve(schemas, alts[0]) if len(alts) == 1 and "oneOf" not in prop else {}
    names = (*_ALIASES.get(path, ()), "--" + "-".join(path).replace("_", "-"))
    kw: dict[str, Any] = {"dest": _DEST_PREFIX + ".".join(path), "default": argparse.SUPPRESS}
    kind = target.get("type")
    items = target.get("items", {}).get("type") if kind == "array" else None
    if kind == "boolean":
        kw["action"] = argparse.BooleanOptionalAction
    elif "enum" in target:
        kw["choices"] = target["enum"]
    elif kind in ("integer", "number", "string"):
        kw["type"] = {"integer": int, "number": float, "string": str}[kind]
        kw["metavar"] = path[-1].upper()
    elif items in ("integer", "number") and target.get("minItems") == target.get("maxItems") is not None:
        n = int(target["minItems"])
        kw["type"] = _numbers(int if items == "integer" else float, n, "--" + "-".join(path).replace("_", "-"))
        kw["metavar"] = ",".join(["N"] * n)
    else:  # unions, lists of objects: JSON
        kw["type"] = _json_arg
        kw["metavar"] = "JSON"
    json_value = kw.get("type") is _json_arg
    group.add_argument(*names, help=_help(prop, target, path, required, json_value), **kw)
    return path


def add_option_flags(parser: argparse.ArgumentParser) -> list[tuple[str, ...]]:
    """A flag for every field of the packaged ``FractureOptions`` schema (one level into nested
    objects), as ``fracture run`` has them; returns the option paths they set."""
    schemas = load_schemas()
    root = schemas["FractureOptions"]
    paths: list[tuple[str, ...]] = []
    top = parser.add_argument_group("fracture options (unset: the service's defaults)")
    for name, prop in root["properties"].items():
        nested = _nested(schemas, prop)
        if nested is None:
            paths.append(_add_option_flag(top, schemas, (name,), prop, name in root.get("required", [])))
            continue
        title = f"{name}: {prop.get('description', '')}".rstrip(": ")
        group = parser.add_argument_group(title)
        for sub, sub_prop in nested["properties"].items():
            paths.append(_add_option_flag(group, schemas, (name, sub), sub_prop, sub in nested.get("required", [])))
    return paths


def options_from_flags(args: argparse.Namespace, paths: Sequence[tuple[str, ...]]) -> dict[str, Any]:
    """The options the given flags set (nested), nothing for a flag not given."""
    options: dict[str, Any] = {}
    for path in paths:
        dest = _DEST_PREFIX + ".".join(path)
        if hasattr(args, dest):
            target = options
            for key in path[:-1]:
                target = target.setdefault(key, {})
            target[path[-1]] = getattr(args, dest)
    return options


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        out[key] = _merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def build_parser() -> argparse.ArgumentParser:
    # SUPPRESS: these may come before or after the command without the subparser's defaults
    # overwriting what was given before it; _COMMON_DEFAULTS fills them in after parsing
    common = argparse.ArgumentParser(add_help=False, argument_default=argparse.SUPPRESS)
    g = common.add_argument_group("connection")
    g.add_argument("--url", help="service URL (default $FRACTURE_URL or http://127.0.0.1:8000)")
    g.add_argument("--api-key", help="API key (default $FRACTURE_API_KEY)")
    g.add_argument("--request-timeout", type=float, metavar="S", help="per-request timeout")
    g.add_argument(
        "--max-retries", type=int, metavar="N", help=f"retries of a request that failed (default {DEFAULT_MAX_RETRIES})"
    )
    out = common.add_argument_group("output")
    out.add_argument("--json", action="store_true", help="print the job resource (or the error) as JSON")
    out.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")

    parser = argparse.ArgumentParser(
        prog="fracture-client",
        description="Fracture glTF/GLB meshes into destructible pieces with the fracture service.",
        parents=[common],
    )
    parser.add_argument("--version", action="version", version=f"fracture-client {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser(
        "submit",
        parents=[common],
        help="upload a mesh and start a fracture job",
        usage="%(prog)s FILE [--wait] [-o OUT.zip] [options]",
        allow_abbrev=False,
    )
    p.add_argument("file", help="glTF/GLB, .zip with a .gltf, OBJ, STL or PLY")
    p.set_defaults(option_paths=add_option_flags(p))
    o = p.add_argument_group("shortcuts for sites (instead of --sites JSON)")
    o.add_argument("--impact", type=_vec3, metavar="X,Y,Z", help="impact point: small pieces near it")
    o.add_argument("--radius", type=float, help="impact radius (with --impact)")
    o.add_argument("--concentration", type=float, help="fraction of sites within the impact radius")
    o.add_argument("--pattern", metavar="NAME", help="a pattern by name (fracture-client patterns) or a saved one's id")
    o.add_argument("--pattern-point", type=_vec3, metavar="X,Y,Z", help="where the pattern's origin goes")
    o.add_argument("--pattern-scale", type=float, metavar="S", help="world units per pattern unit")
    o.add_argument("--pattern-rotation", type=_vec4, metavar="X,Y,Z,W", help="the pattern's rotation, a quaternion")
    o.add_argument("--pattern-params", type=_json_arg, metavar="JSON", help="params of brick, radial, slice, clustered")
    o.add_argument(
        "--pattern-file", type=_json_arg, metavar="@FILE.json", help="save this pattern (SavedPattern JSON) and use it"
    )
    p.add_argument("--options", type=_json_arg, metavar="JSON|@FILE", help="options object; flags override it")
    w = p.add_argument_group("waiting")
    w.add_argument("--wait", action="store_true", help="wait for the job to finish")
    w.add_argument("--timeout", type=float, default=None, metavar="S", help="give up waiting after S seconds")
    w.add_argument("-o", "--output", metavar="OUT.zip", help="download the result zip here (implies --wait)")
    w.add_argument("--extract", metavar="DIR", help="extract the result here (implies --wait)")

    p = sub.add_parser("status", parents=[common], help="show a job")
    p.add_argument("id")

    p = sub.add_parser("wait", parents=[common], help="wait for a job, optionally download it")
    p.add_argument("id")
    p.add_argument("--timeout", type=float, default=None, metavar="S")
    p.add_argument("-o", "--output", metavar="OUT.zip")

    p = sub.add_parser("download", parents=[common], help="download a finished job's zip")
    p.add_argument("id")
    p.add_argument("-o", "--output", required=True, metavar="OUT.zip")
    p.add_argument("--wait", action="store_true", help="wait for the job first")
    p.add_argument("--timeout", type=float, default=None, metavar="S")

    p = sub.add_parser("cancel", parents=[common], help="cancel a queued or running job")
    p.add_argument("id")

    p = sub.add_parser("manifest", parents=[common], help="print a finished job's manifest.json")
    p.add_argument("id")

    sub.add_parser("patterns", parents=[common], help="list the fracture patterns, built-in and saved")

    p = sub.add_parser("pattern", parents=[common], help="print a saved pattern (JSON)")
    p.add_argument("id")

    p = sub.add_parser(
        "save-pattern",
        parents=[common],
        help="save a fracture pattern of your own",
        description="Save a pattern (sites in the unit frame, about ±1) to use by id or name in any job.",
    )
    p.add_argument("file", nargs="?", metavar="FILE.json", help='a pattern: {"sites": [[x,y,z],...], "name": ...}')
    p.add_argument("--sites", type=_json_arg, metavar="JSON", help="the sites [[x,y,z],...] (over FILE's)")
    p.add_argument("--name", help="a display name to use it by (over FILE's)")
    p.add_argument("--description", help="what it is for (over FILE's)")
    p.add_argument("--noise", type=_json_arg, metavar="JSON", help="noise for jobs that give none (over FILE's)")
    return parser


def _options_from_args(args: argparse.Namespace, client: FractureClient | None = None) -> dict[str, Any]:
    """The options of ``submit``: ``--options``, then the flags over it (field by field), then the
    sites shortcuts. ``--pattern-file`` saves its pattern first (hence the client)."""
    base = args.options if args.options is not None else {}
    if not isinstance(base, dict):
        raise argparse.ArgumentTypeError("--options must be a JSON object")
    options = _merge(base, options_from_flags(args, args.option_paths))
    given = [name for name in ("impact", "pattern", "pattern_file") if getattr(args, name) is not None]
    if len(given) > 1 or (given and "sites" in options_from_flags(args, args.option_paths)):
        flags = ["--" + n.replace("_", "-") for n in given] + (["--sites"] if len(given) == 1 else [])
        raise argparse.ArgumentTypeError(f"{' and '.join(flags)}: give one way of placing the sites")
    if args.impact is not None:
        if args.radius is None:
            raise argparse.ArgumentTypeError("--impact needs --radius")
        sites: dict[str, Any] = {"mode": "impact", "point": args.impact, "radius": args.radius}
        if args.concentration is not None:
            sites["concentration"] = args.concentration
        options["sites"] = sites
    elif args.pattern is not None or args.pattern_file is not None:
        name = args.pattern
        if args.pattern_file is not None:
            if client is None:
                raise argparse.ArgumentTypeError("--pattern-file needs the service")
            name = _save(client, args.pattern_file, args).id
        sites = {"mode": "pattern", "name": name}
        for key, value in (
            ("point", args.pattern_point),
            ("scale", args.pattern_scale),
            ("rotation", args.pattern_rotation),
            ("params", args.pattern_params),
        ):
            if value is not None:
                sites[key] = value
        options["sites"] = sites
    elif any(getattr(args, n) is not None for n in _SITE_SHORTCUTS):
        raise argparse.ArgumentTypeError("--radius, --concentration and --pattern-* go with --impact or --pattern")
    return options


def _save(client: FractureClient, data: Any, args: argparse.Namespace) -> StoredPattern:
    """Save the pattern ``data`` (SavedPattern JSON) with the flags of ``save-pattern`` over it."""
    if not isinstance(data, dict):
        raise argparse.ArgumentTypeError('a pattern is a JSON object: {"sites": [[x, y, z], ...], ...}')
    body = dict(data)
    for key in ("sites", "name", "description", "noise"):
        value = getattr(args, key, None) if args.command == "save-pattern" else None
        if value is not None:
            body[key] = value
    if "sites" not in body:
        raise argparse.ArgumentTypeError("a pattern needs sites (in FILE.json or --sites)")
    known = {"sites", "name", "description", "noise"}
    unknown = sorted(set(body) - known)
    if unknown:
        raise argparse.ArgumentTypeError(
            f"unknown pattern field {unknown[0]!r} (a pattern has {', '.join(sorted(known))})"
        )
    return client.save_pattern(SavedPattern(**body))


def _print_job(job: Job, args: argparse.Namespace, stdout: IO[str]) -> None:
    if args.json:
        json.dump(job.to_dict(), stdout, indent=2, sort_keys=True)
        stdout.write("\n")
        return
    line = f"{job.id}  {job.status}"
    if not job.done:
        line += f"  {job.progress:.0%}" + (f"  {job.stage}" if job.stage else "")
    if job.cached:
        line += "  (cached)"
    summary = job.result_summary
    if summary is not None and job.succeeded:
        line += f"  {summary.pieces} pieces, {summary.bytes} bytes"
    stdout.write(line + "\n")


def _report_error(exc: FractureClientError, args: argparse.Namespace, stdout: IO[str], stderr: IO[str]) -> int:
    if args.json and isinstance(exc, FractureAPIError):
        body = exc.problem or {"title": str(exc), "code": exc.code}
        json.dump(body, stdout, indent=2, sort_keys=True)
        stdout.write("\n")
    stderr.write(f"fracture-client: error: {exc}\n")
    if isinstance(exc, InvalidOptionsError):
        for err in exc.errors:
            stderr.write(f"  {err.get('field')}: {err.get('message')}\n")
    if isinstance(exc, MeshNotClosedError | InvalidMeshError):
        stderr.write("  hint: --repair tries to weld, fix winding and fill small holes first\n")
    if isinstance(exc, WaitTimeoutError):
        return EXIT_TIMEOUT
    if isinstance(exc, APIConnectionError):
        return EXIT_UNREACHABLE
    return EXIT_FAILED


def _finish(client: FractureClient, job: Job, args: argparse.Namespace, bar: ProgressBar, stderr: IO[str]) -> None:
    """Wait (with the bar), then download / extract what was asked for."""
    try:
        job.wait(args.timeout, on_progress=bar)
    finally:
        bar.close()
    output = getattr(args, "output", None)
    extract = getattr(args, "extract", None)
    if output:
        path = client.download(job.id, output)
        if not args.quiet:
            stderr.write(f"saved {path}\n")
    if extract:
        with job.result(output) as result:
            result.save(extract)
        if not args.quiet:
            stderr.write(f"extracted into {extract}\n")


def _print_patterns(client: FractureClient, args: argparse.Namespace, stdout: IO[str]) -> None:
    patterns = client.patterns()
    if args.json:
        rows = [{**p.extra, **{k: v for k, v in dataclasses.asdict(p).items() if k != "extra" and v is not None}}
                for p in patterns]  # fmt: skip
        json.dump(rows, stdout, indent=2, sort_keys=True)
        stdout.write("\n")
        return
    for p in patterns:
        # a saved pattern is named by its id in jobs (its name works too); a built-in by its name
        stdout.write(f"{p.kind or 'builtin':<8} {p.name or '-':<24} {p.sites or 0:>5} sites  {p.id or ''}\n")
        if p.description:
            stdout.write(f"         {p.description}\n")


def _print_pattern(stored: StoredPattern, args: argparse.Namespace, stdout: IO[str], *, saved: bool) -> None:
    if args.json or not saved:
        body = {k: v for k, v in dataclasses.asdict(stored).items() if k != "extra" and v is not None}
        json.dump({**stored.extra, **body}, stdout, indent=2, sort_keys=True)
        stdout.write("\n")
    else:
        stdout.write(f"{stored.id}  {stored.name or ''}  {len(stored.sites)} sites\n")


def _run(client: FractureClient, parser: argparse.ArgumentParser, args: argparse.Namespace, bar: ProgressBar,
         stdout: IO[str], stderr: IO[str]) -> None:  # fmt: skip
    if args.command == "submit":
        if not os.path.isfile(args.file):
            parser.error(f"no such file: {args.file}")
        try:
            options = _options_from_args(args, client)
        except argparse.ArgumentTypeError as exc:
            parser.error(str(exc))
        job = client.submit(args.file, options=options)
        if not args.quiet and not args.json:
            stderr.write(f"submitted {job.id}{' (cached)' if job.cached else ''}\n")
        if args.wait or args.output or args.extract:
            _finish(client, job, args, bar, stderr)
        _print_job(job, args, stdout)
    elif args.command == "status":
        _print_job(client.retrieve(args.id), args, stdout)
    elif args.command == "wait":
        job = client.retrieve(args.id)
        args.extract = None
        _finish(client, job, args, bar, stderr)
        _print_job(job, args, stdout)
    elif args.command == "download":
        job = client.retrieve(args.id)
        if args.wait:
            args.extract = None
            _finish(client, job, args, bar, stderr)
        else:
            path = client.download(args.id, args.output)
            if not args.quiet:
                stderr.write(f"saved {path}\n")
        if args.json:
            _print_job(job, args, stdout)
    elif args.command == "cancel":
        _print_job(client.cancel(args.id), args, stdout)
    elif args.command == "manifest":
        json.dump(dict(client.manifest(args.id).raw), stdout, indent=2, sort_keys=True)
        stdout.write("\n")
    elif args.command == "patterns":
        _print_patterns(client, args, stdout)
    elif args.command == "pattern":
        _print_pattern(client.pattern(args.id), args, stdout, saved=False)
    elif args.command == "save-pattern":
        try:
            data = _json_arg("@" + args.file) if args.file else {}
            stored = _save(client, data, args)
        except argparse.ArgumentTypeError as exc:
            parser.error(str(exc))
        _print_pattern(stored, args, stdout, saved=True)


def _broken_pipe(stdout: IO[str]) -> int:
    """The reader of stdout went away (``… | head``): point the descriptor at /dev/null, so that
    the interpreter's last flush cannot raise again, and end as a process killed by SIGPIPE."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):  # a StringIO in tests, an already closed stream
        pass
    return EXIT_BROKEN_PIPE


def main(argv: Sequence[str] | None = None, *, stdout: IO[str] | None = None, stderr: IO[str] | None = None) -> int:
    """Run the command line; returns the exit status."""
    stdout = stdout or sys.stdout
    stderr = stderr or sys.stderr
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit:  # --help, --version and usage errors: their output may meet a closed pipe too
        try:
            sys.stdout.flush()
        except BrokenPipeError:
            raise SystemExit(_broken_pipe(sys.stdout)) from None
        raise
    for key, value in _COMMON_DEFAULTS.items():
        if not hasattr(args, key):
            setattr(args, key, value)
    bar = ProgressBar(stderr, enabled=not args.quiet)
    try:
        with FractureClient(
            args.url, args.api_key, timeout=args.request_timeout, max_retries=args.max_retries
        ) as client:
            _run(client, parser, args, bar, stdout, stderr)
        stdout.flush()  # here, not at exit, so that a closed pipe is caught below
    except BrokenPipeError:
        return _broken_pipe(stdout)
    except FractureClientError as exc:
        bar.close()
        try:
            return _report_error(exc, args, stdout, stderr)
        except BrokenPipeError:
            return _broken_pipe(stdout)
    except KeyboardInterrupt:
        bar.close()
        stderr.write("interrupted (the job keeps running on the service)\n")
        return 130
    return EXIT_OK


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())

"""``fracture-client``: the command-line face of the SDK.

    fracture-client submit rock.glb --pieces 24 --seed 7 --wait -o rock.zip
    fracture-client submit rock.glb --impact 0,1,0 --radius 0.3 --json
    fracture-client status <id>
    fracture-client wait <id> -o rock.zip
    fracture-client download <id> -o rock.zip
    fracture-client cancel <id>

Progress goes to stderr (a bar on a terminal, one line per stage otherwise); results and
``--json`` output go to stdout. Exit status: 0 done, 1 the service refused or the job failed,
2 bad usage, 3 ``--timeout`` ran out, 4 the service could not be reached, 130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any

from ._client import FractureClient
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
    if text.startswith("@"):
        text = Path(text[1:]).read_text(encoding="utf-8")
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise argparse.ArgumentTypeError(f"not valid JSON: {exc}") from None


def build_parser() -> argparse.ArgumentParser:
    # SUPPRESS: these may come before or after the command without the subparser's defaults
    # overwriting what was given before it; _COMMON_DEFAULTS fills them in after parsing
    common = argparse.ArgumentParser(add_help=False, argument_default=argparse.SUPPRESS)
    g = common.add_argument_group("connection")
    g.add_argument("--url", help="service URL (default $FRACTURE_URL or http://127.0.0.1:8000)")
    g.add_argument("--api-key", help="API key (default $FRACTURE_API_KEY)")
    g.add_argument("--request-timeout", type=float, metavar="S", help="per-request timeout")
    g.add_argument("--max-retries", type=int, metavar="N")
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

    p = sub.add_parser("submit", parents=[common], help="upload a mesh and start a fracture job")
    p.add_argument("file", help="glTF/GLB, .zip with a .gltf, OBJ, STL or PLY")
    o = p.add_argument_group("fracture options (see the service's SPEC)")
    o.add_argument("--pieces", type=int, help="number of Voronoi sites (default 16)")
    o.add_argument("--seed", type=int)
    o.add_argument("--impact", type=_vec3, metavar="X,Y,Z", help="impact point: small pieces near it")
    o.add_argument("--radius", type=float, help="impact radius (with --impact)")
    o.add_argument("--concentration", type=float, help="fraction of sites within the impact radius")
    o.add_argument("--pattern", metavar="NAME", help="built-in fracture pattern")
    o.add_argument("--pattern-point", type=_vec3, metavar="X,Y,Z")
    o.add_argument("--pattern-scale", type=float)
    o.add_argument("--pattern-rotation", type=_vec4, metavar="X,Y,Z,W")
    o.add_argument("--sites", type=_json_arg, metavar="JSON", help='sites object, e.g. \'{"mode":"explicit",...}\'')
    o.add_argument("--gap", type=float)
    o.add_argument("--min-piece-volume", type=float, metavar="FRACTION")
    o.add_argument("--simplify", type=float, metavar="RATIO", help="keep this fraction of triangles per piece")
    o.add_argument("--density", type=float)
    o.add_argument("--repair", action="store_true", default=None, help="try to close/fix the mesh first")
    o.add_argument("--interior-material", metavar="NAME")
    o.add_argument("--interior-color", type=_vec4, metavar="R,G,B,A")
    o.add_argument("--uv-scale", type=float)
    o.add_argument("--no-scene", action="store_true", help="leave scene.glb out of the zip")
    o.add_argument("--no-preview", action="store_true", help="leave preview.png out of the zip")
    o.add_argument("--options", type=_json_arg, metavar="JSON|@FILE", help="options object; flags override it")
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
    return parser


def _options_from_args(args: argparse.Namespace) -> tuple[dict[str, Any], dict[str, Any]]:
    """(base options dict, keyword overrides) from the submit flags."""
    base = dict(args.options or {})
    if not isinstance(base, dict):
        raise argparse.ArgumentTypeError("--options must be a JSON object")
    sites: Any = args.sites
    if args.impact is not None:
        if args.radius is None:
            raise argparse.ArgumentTypeError("--impact needs --radius")
        sites = {"mode": "impact", "point": args.impact, "radius": args.radius}
        if args.concentration is not None:
            sites["concentration"] = args.concentration
    elif args.pattern is not None:
        sites = {"mode": "pattern", "name": args.pattern}
        for key, value in (
            ("point", args.pattern_point),
            ("scale", args.pattern_scale),
            ("rotation", args.pattern_rotation),
        ):
            if value is not None:
                sites[key] = value
    interior = dict(base.get("interior") or {})
    for key, value in (
        ("material", args.interior_material),
        ("color", args.interior_color),
        ("uv_scale", args.uv_scale),
    ):
        if value is not None:
            interior[key] = value
    output = dict(base.get("output") or {})
    if args.no_scene:
        output["scene"] = False
    if args.no_preview:
        output["preview"] = False
    overrides = {
        "pieces": args.pieces,
        "seed": args.seed,
        "sites": sites,
        "interior": interior or None,
        "gap": args.gap,
        "min_piece_volume": args.min_piece_volume,
        "simplify": args.simplify,
        "density": args.density,
        "repair": args.repair,
        "output": output or None,
    }
    return base, overrides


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


def main(argv: Sequence[str] | None = None, *, stdout: IO[str] | None = None, stderr: IO[str] | None = None) -> int:
    """Run the command line; returns the exit status."""
    stdout = stdout or sys.stdout
    stderr = stderr or sys.stderr
    parser = build_parser()
    args = parser.parse_args(argv)
    for key, value in _COMMON_DEFAULTS.items():
        if not hasattr(args, key):
            setattr(args, key, value)
    bar = ProgressBar(stderr, enabled=not args.quiet)
    try:
        with FractureClient(
            args.url, args.api_key, timeout=args.request_timeout, max_retries=args.max_retries
        ) as client:
            if args.command == "submit":
                try:
                    base, overrides = _options_from_args(args)
                except argparse.ArgumentTypeError as exc:
                    parser.error(str(exc))
                if not os.path.isfile(args.file):
                    parser.error(f"no such file: {args.file}")
                job = client.submit(args.file, options=base, **overrides)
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
    except FractureClientError as exc:
        bar.close()
        return _report_error(exc, args, stdout, stderr)
    except KeyboardInterrupt:
        bar.close()
        stderr.write("interrupted (the job keeps running on the service)\n")
        return 130
    return EXIT_OK


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())

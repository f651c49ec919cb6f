"""The engine's command line: ``fracture run`` and ``fracture info``.

(``fracture serve`` lives in ``service.cli``, which delegates the other verbs here,
so importing the engine never pulls in the web stack.)
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

from .errors import FractureError
from .pipeline import STAGES, fracture, inspect


def _sites(args: argparse.Namespace) -> dict[str, Any] | None:
    if args.impact:
        x, y, z, r = args.impact
        return {"mode": "impact", "point": [x, y, z], "radius": r}
    if args.pattern:
        spec: dict[str, Any] = {"mode": "pattern", "name": args.pattern}
        if args.at:
            spec["point"] = list(args.at)
        if args.scale:
            spec["scale"] = args.scale
        return spec
    if args.points:
        try:
            pts = json.loads(args.points)
        except json.JSONDecodeError as exc:
            raise FractureError(f"--points is not JSON: {exc.msg}") from None
        return {"mode": "explicit", "points": pts}
    return None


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


def build_parser(prog: str = "fracture") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description="Voronoi fracture of glTF/OBJ/STL/PLY meshes.")
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="fracture a mesh into a zip of pieces")
    run.add_argument("input")
    run.add_argument("-n", "--pieces", type=int, default=16)
    run.add_argument("--seed", type=int, default=0)
    run.add_argument("-o", "--output", default=None, help="output zip (default: INPUT-pieces.zip)")
    run.add_argument("--impact", nargs=4, type=float, metavar=("X", "Y", "Z", "R"), help="impact point and radius")
    run.add_argument("--pattern", help="built-in pattern name (shatter, splinter, chunks, slabs)")
    run.add_argument("--at", nargs=3, type=float, metavar=("X", "Y", "Z"), help="where to place the pattern")
    run.add_argument("--scale", type=float, help="pattern scale (world units)")
    run.add_argument("--points", help="explicit sites as JSON [[x,y,z],...]")
    run.add_argument("--repair", action="store_true", help="try to close open meshes first")
    run.add_argument("--gap", type=float, default=0.0)
    run.add_argument("--min-piece-volume", type=float, default=0.0)
    run.add_argument("--simplify", type=float, default=None, metavar="RATIO")
    run.add_argument("--density", type=float, default=1.0)
    run.add_argument("--options", help="full options as JSON (overrides the flags)")
    run.add_argument("--json", action="store_true", help="print the manifest summary as JSON")
    run.add_argument("--progress", action="store_true", help="force the progress bar")
    info = sub.add_parser("info", help="what a file holds and whether it can be fractured")
    info.add_argument("input")
    info.add_argument("--json", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "info":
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
                print(
                    "  fracturable" if report["fracturable"] else f"  not fracturable: {report['problem']['message']}"
                )
            return 0 if report["fracturable"] else 1
        if args.options:
            options: Any = args.options
        else:
            options = {
                "pieces": args.pieces,
                "seed": args.seed,
                "repair": args.repair,
                "gap": args.gap,
                "min_piece_volume": args.min_piece_volume,
                "density": args.density,
            }
            if args.simplify is not None:
                options["simplify"] = {"ratio": args.simplify}
            sites = _sites(args)
            if sites:
                options["sites"] = sites
        bar = _Bar(args.progress or (sys.stderr.isatty() and not args.json))
        try:
            result = fracture(args.input, options, progress=bar)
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
    except FractureError as exc:
        if getattr(args, "json", False):
            print(json.dumps({"error": exc.to_dict()}))
        print(f"fracture: error: {exc.message}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())

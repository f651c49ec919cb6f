"""Levels benchmark: a two-deep chunk hierarchy against one level of as many pieces, in one run.

Usage: python bench/bench_levels.py [--reps N]

The 20k-triangle sphere (icosphere, 5 subdivisions) into ``8 × 6`` (``pieces: 8, levels:
[{"pieces": 6}]``: 8 pieces, each cut into 6, 56 GLBs) against ``48`` in one level, and the 8 alone
(the first level of the hierarchy), the whole job in process (load to zip bytes, scene and preview
included). Runs alternate between the variants, each round in another order, so that a busy
machine slows all alike; the ratios are of their medians (wall and CPU time). Where the time goes
is read from the progress reports: the levels below the first are cut in the ``cleanup`` stage.
"""

from __future__ import annotations

import argparse
import gc
import statistics
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from bench_engine import make_mesh  # noqa: E402

import fracture  # noqa: E402

VARIANTS: dict[str, dict[str, Any]] = {
    "48": {"pieces": 48, "seed": 0},
    "8 x 6": {"pieces": 8, "seed": 0, "levels": [{"pieces": 6}]},
    "8": {"pieces": 8, "seed": 0},
}


def _job(source: Any, options: dict[str, Any]) -> tuple[float, float, dict[str, float], int]:
    """(wall, CPU) seconds of one whole job, the wall seconds of each stage, and its pieces."""
    marks: list[tuple[str, float]] = []

    def progress(stage: str, fraction: float) -> None:
        if not marks or marks[-1][0] != stage:
            marks.append((stage, time.perf_counter()))

    wall, cpu = time.perf_counter(), time.process_time()
    result = fracture.fracture(source, options, progress=progress)
    result.zip_bytes()
    end = time.perf_counter()
    stages = {s: (marks[k + 1][1] if k + 1 < len(marks) else end) - t for k, (s, t) in enumerate(marks)}
    return end - wall, time.process_time() - cpu, stages, len(result.manifest["pieces"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=7)
    args = parser.parse_args()
    sphere = make_mesh("ico5")
    for options in VARIANTS.values():  # warm up: imports, caches
        _job(sphere, options)
    walls: dict[str, list[float]] = {name: [] for name in VARIANTS}
    cpus: dict[str, list[float]] = {name: [] for name in VARIANTS}
    stages: dict[str, list[dict[str, float]]] = {name: [] for name in VARIANTS}
    pieces: dict[str, int] = {}
    names = list(VARIANTS)
    for rep in range(args.reps):
        # each round in another order: the first job of a round is the slow one on a busy machine
        for name in names[rep % len(names) :] + names[: rep % len(names)]:
            gc.collect()
            wall, cpu, staged, count = _job(sphere, VARIANTS[name])
            walls[name].append(wall)
            cpus[name].append(cpu)
            stages[name].append(staged)
            pieces[name] = count
    wall_m = {name: statistics.median(t) for name, t in walls.items()}
    cpu_m = {name: statistics.median(t) for name, t in cpus.items()}
    print(f"sphere20k ({len(sphere.faces)} triangles), whole job, median of {args.reps} (alternating):")
    for name in VARIANTS:
        staged = {s: statistics.median(run.get(s, 0.0) for run in stages[name]) for s in fracture.STAGES}
        parts = "  ".join(f"{s} {staged[s] * 1000:.0f}" for s in fracture.STAGES if staged[s] >= 0.0005)
        print(
            f"  {name:6s} {pieces[name]:3d} pieces   wall {wall_m[name] * 1000:7.1f} ms   "
            f"cpu {cpu_m[name] * 1000:7.1f} ms\n         stages, wall ms: {parts}"
        )
    for a, b in (("8 x 6", "48"), ("8 x 6", "8")):
        print(f"  {a + ' / ' + b:10s} wall {wall_m[a] / wall_m[b]:.3f}   cpu {cpu_m[a] / cpu_m[b]:.3f}")


if __name__ == "__main__":
    main()

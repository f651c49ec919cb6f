"""Physics benchmark: what collision shapes cost, as ratios measured in one run.

Usage: python bench/bench_physics.py [--reps N] [--quick] [--skip-decompose]

1. ``hull`` against ``none`` on the 20k-triangle sphere into 100 pieces, the whole job in process
   (load to zip bytes, scene and preview included): runs alternate between the variants, each
   round in another order, so that a busy machine slows all alike; the ratio is of their medians.
   Also against ``output.physics: none`` (no extension at all), and ``omi`` with joints.
2. ``decompose`` (CoACD) on the engine benchmark's meshes and on three Khronos assets: the whole job
   against the same job with ``hull``, how many pieces were concave, how many hulls they became,
   and the seconds per decomposed piece (what ``Limits.collision_seconds`` budgets).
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

KHRONOS = HERE.parent.parent / "shared" / "assets" / "khronos"
if not KHRONOS.is_dir():
    KHRONOS = Path("/work/shared/assets/khronos")


def _job(source: Any, options: dict[str, Any]) -> float:
    start = time.perf_counter()
    fracture.fracture(source, options).zip_bytes()
    return time.perf_counter() - start


def _job_times(source: Any, options: dict[str, Any]) -> tuple[float, float]:
    """(wall, CPU) seconds of one whole job; CPU time (this process, all its threads) is the steadier
    of the two on a shared machine."""
    wall, cpu = time.perf_counter(), time.process_time()
    fracture.fracture(source, options).zip_bytes()
    return time.perf_counter() - wall, time.process_time() - cpu


def hull_overhead(reps: int) -> None:
    sphere = make_mesh("ico5")
    base = {"pieces": 100, "seed": 0}
    variants = {
        "none": {**base, "collision": {"mode": "none"}},
        "no physics": {**base, "collision": {"mode": "none"}, "output": {"physics": "none"}},
        "hull": base,
        "hull omi+joints": {**base, "output": {"physics": "omi", "joints": True}},
    }
    for options in variants.values():  # warm up: imports, caches
        _job(sphere, options)
    walls: dict[str, list[float]] = {name: [] for name in variants}
    cpus: dict[str, list[float]] = {name: [] for name in variants}
    names = list(variants)
    for rep in range(reps):
        # each round in another order: the first job of a round is the slow one on a busy machine
        for name in names[rep % len(names) :] + names[: rep % len(names)]:
            gc.collect()
            wall, cpu = _job_times(sphere, variants[name])
            walls[name].append(wall)
            cpus[name].append(cpu)
    wall_m = {name: statistics.median(t) for name, t in walls.items()}
    cpu_m = {name: statistics.median(t) for name, t in cpus.items()}
    print(f"sphere20k × 100 pieces, whole job, median of {reps} (alternating):")
    for name in variants:
        print(f"  {name:16s} wall {wall_m[name] * 1000:8.1f} ms   cpu {cpu_m[name] * 1000:8.1f} ms")
    for a, b in (("hull", "none"), ("hull", "no physics"), ("hull omi+joints", "none")):
        print(f"  {a + ' / ' + b:26s} wall {wall_m[a] / wall_m[b]:.3f}   cpu {cpu_m[a] / cpu_m[b]:.3f}")
    print("  (target: hull / none ≤ 1.15)")


def decompose_costs(quick: bool) -> None:
    cases: list[tuple[str, Any, int]] = [
        ("cube", make_mesh("cube"), 10),
        ("tree1k", make_mesh("tree"), 10),
        ("torus", make_mesh("torus"), 16 if quick else 50),
        ("sphere20k", make_mesh("ico5"), 16 if quick else 100),
    ]
    for name in ("Duck", "Fox", "CesiumMan"):
        path = KHRONOS / f"{name}.glb"
        if path.is_file():
            cases.append((name, path, 16))
        else:
            print(f"  ({name}: ../shared/assets/khronos missing, skipped)")
    print("decompose against hull, whole job (one run each):")
    heads = ("pieces", "concave", "hulls", "hull s", "decomp s", "ratio", "s/piece")
    print(f"  {'mesh':10s} " + " ".join(f"{h:>8s}" for h in heads))
    for name, source, pieces in cases:
        options = {"pieces": pieces, "seed": 0, "output": {"preview": False}}
        hull = _job(source, options)
        start = time.perf_counter()
        result = fracture.fracture(source, {**options, "collision": {"mode": "decompose"}})
        decomposed = time.perf_counter() - start
        infos = result.manifest["pieces"]
        concave = [p for p in infos if p["collision"]["convexity"] < 0.98]
        hulls = sum(len(p["collision"]["hulls"]) for p in concave)
        per = (decomposed - hull) / len(concave) if concave else 0.0
        row = (f"{len(infos):8d}", f"{len(concave):8d}", f"{hulls:8d}", f"{hull:8.2f}", f"{decomposed:8.2f}")
        print(f"  {name:10s} " + " ".join(row) + f" {decomposed / hull:8.1f} {per:8.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=7)
    parser.add_argument("--quick", action="store_true", help="fewer pieces for the decompose cases")
    parser.add_argument("--skip-decompose", action="store_true")
    args = parser.parse_args()
    hull_overhead(args.reps)
    if not args.skip_decompose:
        decompose_costs(args.quick)


if __name__ == "__main__":
    main()

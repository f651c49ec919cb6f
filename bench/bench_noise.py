"""Noisy cracks against flat ones: whole jobs in process, the ratio from one run.

    .venv/bin/python bench/bench_noise.py [--reps N] [--detail D]

Cases: a 20k-triangle sphere into 50 pieces, and a Khronos asset (Duck, when
../shared/assets/khronos has it) into 24. Each job goes from the GLB's bytes to the zip's
bytes with the defaults (scene, preview, collision hulls), noise off and on
(``{"amplitude": 0.05, "detail": 16}``), interleaved; medians of ``--reps`` runs. The target
is noise on ≤ 3× noise off. For each case it also prints the output's triangles and where the
noisy job's time goes, stage by stage, against the flat job's.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(REPO))

import fracture  # noqa: E402

KHRONOS = REPO.parent / "shared" / "assets" / "khronos"


def sphere_glb() -> bytes:
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=5, radius=1.0)  # 20480 triangles
    return bytes(mesh.export(file_type="glb"))


def cases() -> list[tuple[str, bytes, int]]:
    out = [("sphere20k-50", sphere_glb(), 50)]
    duck = KHRONOS / "Duck.glb"
    if duck.is_file():
        out.append(("duck-24", duck.read_bytes(), 24))
    else:
        print(f"(no {duck}: the Khronos case is skipped)")
    return out


def job(source: bytes, options: dict[str, Any]) -> tuple[float, dict[str, float], int]:
    """Seconds for the whole job, seconds per stage, triangles out."""
    stages: dict[str, float] = {}
    last = [time.perf_counter(), "load"]

    def progress(stage: str, fraction: float) -> None:
        now = time.perf_counter()
        if stage != last[1]:
            stages[str(last[1])] = stages.get(str(last[1]), 0.0) + now - float(last[0])
            last[0], last[1] = now, stage

    start = time.perf_counter()
    result = fracture.fracture(source, options, progress=progress)
    result.zip_bytes()
    end = time.perf_counter()
    stages[str(last[1])] = stages.get(str(last[1]), 0.0) + end - float(last[0])
    return end - start, stages, int(result.manifest["totals"]["triangles"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--reps", type=int, default=3)
    parser.add_argument("--detail", type=int, default=16)
    parser.add_argument("--amplitude", type=float, default=0.05)
    args = parser.parse_args()
    noise = {"amplitude": args.amplitude, "detail": args.detail}
    print(f"noise {noise}, medians of {args.reps} interleaved runs, whole jobs in process (defaults)\n")
    rows = []
    for name, source, pieces in cases():
        flat_opts = {"pieces": pieces, "seed": 1}
        noisy_opts = {**flat_opts, "noise": noise}
        job(source, flat_opts)  # warm up imports and caches
        flat_t, noisy_t = [], []
        flat_st: list[dict[str, float]] = []
        noisy_st: list[dict[str, float]] = []
        tris = (0, 0)
        for _ in range(args.reps):
            t, st, tf = job(source, flat_opts)
            flat_t.append(t)
            flat_st.append(st)
            t, st, tn = job(source, noisy_opts)
            noisy_t.append(t)
            noisy_st.append(st)
            tris = (tf, tn)
        f, n = statistics.median(flat_t), statistics.median(noisy_t)
        rows.append((name, f, n, tris))
        print(
            f"{name}: flat {f:.2f} s, noisy {n:.2f} s, ratio {n / f:.2f} (target ≤ 3); triangles {tris[0]} -> {tris[1]}"
        )
        print(f"  {'stage':<10} {'flat s':>8} {'noisy s':>8}")
        for stage in fracture.STAGES:
            fs = statistics.median([s.get(stage, 0.0) for s in flat_st])
            ns = statistics.median([s.get(stage, 0.0) for s in noisy_st])
            print(f"  {stage:<10} {fs:8.3f} {ns:8.3f}")
        print()
    ratios = [n / f for _, f, n, _ in rows]
    print("ratios:", ", ".join(f"{name} {r:.2f}" for (name, *_), r in zip(rows, ratios, strict=True)))
    print(f"geometric mean {float(np.exp(np.mean(np.log(ratios)))):.2f}")


if __name__ == "__main__":
    main()

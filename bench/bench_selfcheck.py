"""What the self-crossing check costs: its time as a fraction of a 320k-triangle × 100-piece job,
both measured in this run (the machine is shared and noisy: only the ratios mean anything).

Usage: python bench/bench_selfcheck.py [--reps N]

Also timed, on the same mesh: the geometry kernel's way to notice a self-crossing solid (build it,
unite it with itself, compare the union's volume with the divergence-theorem volume), and the
check on the Khronos assets that cross themselves (when ../shared/assets/khronos exists).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import manifold3d as m3d  # noqa: E402
import trimesh  # noqa: E402

import fracture  # noqa: E402
from fracture.crossings import crossing_pairs  # noqa: E402
from fracture.geometry import volume  # noqa: E402
from fracture.pipeline import load_asset, validate_surface  # noqa: E402
from fracture.validate import Limits, topology  # noqa: E402

KHRONOS = REPO.parent / "shared" / "assets" / "khronos"
CROSSING_ASSETS = ["Duck.glb", "SheenChair/SheenChair.gltf", "BrainStem.glb", "DamagedHelmet.glb"]


def timed(fn: Callable[[], object], reps: int) -> float:
    """Median wall time of ``fn`` over ``reps`` runs."""
    times = []
    for _ in range(reps):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def kernel_check(positions: np.ndarray, faces: np.ndarray) -> bool:
    """The kernel's way: a solid that crosses itself changes volume when united with itself."""
    solid = m3d.Manifold(
        m3d.Mesh64(
            vert_properties=np.ascontiguousarray(positions), tri_verts=np.ascontiguousarray(faces, dtype=np.uint64)
        )
    )
    union = m3d.Manifold.batch_boolean([solid, solid], m3d.OpType.Add)
    return abs(union.volume() - volume(positions, faces)) > 1e-12 * abs(union.volume())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=3)
    args = parser.parse_args()

    sphere = trimesh.creation.icosphere(subdivisions=7)  # 327,680 triangles
    surface = validate_surface(load_asset(sphere, Limits()), False, Limits())
    welded = surface.welded_faces()
    options = {"pieces": 100, "seed": 0}
    job = timed(lambda: fracture.fracture(sphere, options), args.reps)
    check = timed(lambda: crossing_pairs(surface.positions, welded), args.reps)
    # as the pipeline runs it: the half-edge twins come from the topology's edge sort (its
    # own cost there is the few lines that read the twins off the sorted runs)
    twins = topology(surface.positions, welded).twins
    in_job = timed(lambda: crossing_pairs(surface.positions, welded, twins), args.reps)
    kernel = timed(lambda: kernel_check(surface.positions[surface.weld], welded), 1)
    print(f"sphere, {len(welded):,} triangles, {options['pieces']} pieces (medians of {args.reps})")
    print(f"  whole job (fracture.fracture, check included) {job:8.3f} s")
    print(f"  self-crossing check (crossings.crossing_pairs)  {check:8.3f} s  = {check / job:6.1%} of the job")
    print(f"  the same given the topology's twins (the job's)  {in_job:8.3f} s  = {in_job / job:6.1%} of the job")
    print(f"  kernel: solid ∪ solid vs its volume (one run)   {kernel:8.3f} s  = {kernel / job:6.1%} of the job")
    if KHRONOS.is_dir():
        print("Khronos assets that cross themselves (after repair), the check alone:")
        for name in CROSSING_ASSETS:
            path = KHRONOS / name
            if not path.is_file():
                continue
            asset = validate_surface_before_resolve(path)
            pairs = crossing_pairs(asset.positions, asset.welded_faces())
            t = timed(lambda a=asset: crossing_pairs(a.positions, a.welded_faces()), args.reps)
            print(f"  {name:32s} {len(asset.faces):7,} triangles  {len(pairs):3d} pairs  {t:7.3f} s = {t / job:6.1%}")


def validate_surface_before_resolve(path: Path) -> fracture.model.Surface:
    """The repaired surface as the cut would see it before the crossings are resolved."""
    from fracture import pipeline

    resolve = pipeline.resolve_crossings
    pipeline.resolve_crossings = lambda s, **_: s  # type: ignore[assignment]
    try:
        return validate_surface(load_asset(path, Limits()), True, Limits())
    finally:
        pipeline.resolve_crossings = resolve  # type: ignore[assignment]


if __name__ == "__main__":
    main()

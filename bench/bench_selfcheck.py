"""What validation and the self-crossing check cost: their times as fractions of a 320k-triangle ×
100-piece job, all measured in this run (the machine is shared and noisy: only the ratios mean
anything; CPU times, which a neighbour's load disturbs less, are given beside the wall times).

Usage: python bench/bench_selfcheck.py [--reps N]

The validate stage (issue 13: at most 0.2 s at 320k) in its parts: ``to_surface`` (the weld by
position and the vertex normals), ``check`` (the topology) and ``resolve_crossings`` (the check,
which the sphere passes by the star-shaped certificate; also timed without it, through its
patches). Also timed, on the same mesh: the geometry kernel's way to notice a self-crossing solid
(build it, unite it with itself, compare the union's volume with the divergence-theorem volume),
and the check on the Khronos assets that cross themselves (when ../shared/assets/khronos exists).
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
from fracture import crossings  # noqa: E402
from fracture.crossings import crossing_pairs  # noqa: E402
from fracture.geometry import volume  # noqa: E402
from fracture.pipeline import load_asset, validate_surface  # noqa: E402
from fracture.selfcrossing import resolve_crossings  # noqa: E402
from fracture.validate import Limits, check, to_surface, topology  # noqa: E402

KHRONOS = REPO.parent / "shared" / "assets" / "khronos"
CROSSING_ASSETS = ["Duck.glb", "SheenChair/SheenChair.gltf", "BrainStem.glb", "DamagedHelmet.glb"]


def timed(fn: Callable[[], object], reps: int) -> float:
    """Median wall time of ``fn`` over ``reps`` runs."""
    return timed_both(fn, reps)[0]


def timed_both(fn: Callable[[], object], reps: int) -> tuple[float, float]:
    """Median wall and CPU time of ``fn`` over ``reps`` runs."""
    wall, cpu = [], []
    for _ in range(reps):
        start, start_cpu = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return statistics.median(wall), statistics.median(cpu)


def without_certificate(fn: Callable[[], object]) -> Callable[[], object]:
    """``fn`` with ``crossings.star_shaped`` saying no: the check goes through its patches."""

    def run() -> object:
        keep = crossings.star_shaped
        crossings.star_shaped = lambda *_: False  # type: ignore[assignment]
        try:
            return fn()
        finally:
            crossings.star_shaped = keep  # type: ignore[assignment]

    return run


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
    glb = bytes(sphere.export(file_type="glb"))  # as bench_engine.py hands it to a job
    asset = load_asset(glb, Limits())
    surface = validate_surface(asset, False, Limits())
    welded = surface.welded_faces()
    options = {"pieces": 100, "seed": 0}
    job = timed(lambda: fracture.fracture(glb, options), args.reps)
    checked = check(surface, Limits())
    stages = {
        "to_surface (weld, normals)": lambda: to_surface(asset),
        "check (topology)": lambda: check(surface, Limits()),
        "resolve_crossings (the check)": lambda: resolve_crossings(surface, bodies=checked.bodies, twins=checked.twins),
        "validate_surface (all of it)": lambda: validate_surface(asset, False, Limits()),
    }
    print(f"sphere GLB, {len(welded):,} triangles, {options['pieces']} pieces (medians of {args.reps})")
    print(f"  whole job (fracture.fracture, check included) {job:8.3f} s")
    print("  the validate stage:                              wall       CPU")
    for name, fn in stages.items():
        wall, cpu = timed_both(fn, args.reps)
        print(f"    {name:44s} {wall:8.3f} s {cpu:8.3f} s  = {wall / job:6.1%} of the job")
    check_alone = timed(lambda: crossing_pairs(surface.positions, welded), args.reps)
    # as the pipeline runs it: the half-edge twins come from the topology's edge sort
    twins = topology(surface.positions, welded).twins
    in_job = timed(lambda: crossing_pairs(surface.positions, welded, twins), args.reps)
    patches = timed(without_certificate(lambda: crossing_pairs(surface.positions, welded, twins)), args.reps)
    kernel = timed(lambda: kernel_check(surface.positions[surface.weld], welded), 1)
    print(
        f"  self-crossing check (crossings.crossing_pairs)  {check_alone:8.3f} s  = {check_alone / job:6.1%} of the job"
    )
    print(f"  the same given the topology's twins (the job's)  {in_job:8.3f} s  = {in_job / job:6.1%} of the job")
    print(f"  ... without the star-shaped certificate (patches) {patches:7.3f} s  = {patches / job:6.1%} of the job")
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

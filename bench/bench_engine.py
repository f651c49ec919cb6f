"""Engine benchmark: whole jobs against the naive script and Blender, every ratio from one run.

    .venv/bin/python bench/bench_engine.py [--reps N] [--quick] [--no-process] [--no-blender]

1. **In process** (each case in a fresh subprocess, so its peak RSS is its own): a whole job from
   the GLB's bytes to the zip's bytes, ours (`fracture.fracture(...).zip_bytes()`) against the naive
   script (`bench/naive_job.py`: trimesh load, one manifold3d boolean per Voronoi cell, trimesh GLB
   writes, a deflated zip), on the same sites. Two columns of ours: ``job`` is what the naive script
   also does (pieces and manifest; scene and preview off), ``full`` is the defaults (scene.glb,
   preview.png, collision hulls). Also the kernel floor: the booleans our kernel path would make
   (band + fans, the cells that need one), which bounds any design that keeps one boolean per cell.
   Stages of ``full`` at the largest case: where the time goes.
2. **Whole processes** (what a user waits for): ``fracture run`` with its defaults, ``python
   bench/naive_job.py``, and Blender 3.4's Cell Fracture add-on (``blender -b``, import, fracture,
   export; the peer scripts in ../shared/peers/, skipped when missing or with --no-blender), all on
   the same seed points, medians, in the same run.

Medians of interleaved repetitions; the machine is shared and noisy, so compare the ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
PEERS = REPO.parent / "shared" / "peers"
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(HERE))

CASES = [
    # name, mesh, pieces
    ("cube", "cube", 10),
    ("tree1k", "tree", 10),
    ("sphere20k", "ico5", 100),
    ("sphere320k", "ico7", 100),
    ("torus", "torus", 50),
    ("cube-100", "cube", 100),
    ("ico3-100", "ico3", 100),
    ("sphere20k-50", "ico5", 50),
    ("torus-100", "torus", 100),
    ("tree-100", "tree", 100),
]
#: whole-process rows: (case, with Blender)
PROCESS_CASES = [("cube", True), ("sphere20k", True), ("sphere320k", False)]
JOB_OUTPUT = {"scene": False, "preview": False}


def make_mesh(kind: str):  # type: ignore[no-untyped-def]
    import manifold3d as m3d
    import trimesh

    if kind == "cube":
        return trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    if kind.startswith("ico"):
        return trimesh.creation.icosphere(subdivisions=int(kind[3:]), radius=1.0)
    if kind == "torus":
        return trimesh.creation.torus(major_radius=1.0, minor_radius=0.35, major_sections=64, minor_sections=64)
    # tree: trunk + 3 branches + canopy (as ../shared/peers/make_meshes.py), ~1k triangles
    parts = [m3d.Manifold.cylinder(1.2, 0.12, 0.09, 20)]
    for z0, ang, tilt, length in [(0.55, 0.0, 50.0, 0.6), (0.75, 120.0, 45.0, 0.55), (0.95, 240.0, 40.0, 0.5)]:
        parts.append(
            m3d.Manifold.cylinder(length, 0.06, 0.04, 20)
            .rotate((0.0, tilt, 0.0))
            .rotate((0.0, 0.0, ang))
            .translate((0.0, 0.0, z0))
        )
    parts.append(m3d.Manifold.sphere(0.45, 36).translate((0.0, 0.0, 1.45)))
    u = parts[0]
    for p in parts[1:]:
        u = u + p
    mg = u.translate((0.0, 0.0, -0.95)).to_mesh()
    return trimesh.Trimesh(np.asarray(mg.vert_properties)[:, :3], np.asarray(mg.tri_verts), process=True)


def glb_of(kind: str) -> bytes:
    return bytes(make_mesh(kind).export(file_type="glb"))


def sites_for(glb: bytes, pieces: int, seed: int = 1) -> np.ndarray:
    """The same sites for every side: the peers' own sampler where it exists, else ours."""
    if (PEERS / "peer_common.py").exists():
        sys.path.insert(0, str(PEERS))
        import peer_common

        with tempfile.NamedTemporaryFile(suffix=".glb") as fh:
            fh.write(glb)
            fh.flush()
            v, f = peer_common.load_glb_triangles(fh.name)
        return np.asarray(peer_common.sample_seed_points(v, f, pieces, seed), dtype=np.float64)
    import fracture
    from fracture.inside import InsideTest
    from fracture.sites import sample_inside

    surface = fracture.pipeline.validate_surface(
        fracture.pipeline.load_asset(glb, fracture.Limits()), False, fracture.Limits()
    )
    inside = InsideTest(surface.positions, surface.welded_faces())
    lo, hi = surface.positions.min(0), surface.positions.max(0)
    return sample_inside(inside, lo, hi, pieces, np.random.default_rng(seed)) + surface.origin


def kernel_floor(glb: bytes, sites: np.ndarray) -> float:
    """Seconds of the booleans a one-boolean-per-cell design cannot avoid (band + fans, live cells)."""
    import fracture
    from fracture import kernel
    from fracture.band import find_band
    from fracture.cells import voronoi_cells
    from fracture.cut import build_solid, cells_for_the_kernel, kernel_solid
    from fracture.tolerances import TOL

    limits = fracture.Limits()
    surface = fracture.pipeline.validate_surface(fracture.pipeline.load_asset(glb, limits), False, limits)
    local = sites - surface.origin
    solid = build_solid(surface)
    extent = float(np.ptp(surface.positions, axis=0).max())
    pad = TOL.box_pad * extent
    cells = voronoi_cells(local, np.minimum(solid.lo, local.min(0)) - pad, np.maximum(solid.hi, local.max(0)) + pad)
    band = find_band(surface, cells, TOL.on_plane * extent)
    band_solid = kernel_solid(solid, band)
    band_solid.status()
    _, live, _ = cells_for_the_kernel(solid, band, cells, band_solid)
    t = time.perf_counter()
    for cell in live:
        (band_solid ^ kernel.hull(cell.vertices)).status()
    return time.perf_counter() - t


def run_case(name: str, kind: str, pieces: int, reps: int) -> dict[str, object]:
    import naive_job

    import fracture

    glb = glb_of(kind)
    sites = sites_for(glb, pieces)
    explicit = {"mode": "explicit", "points": sites.tolist()}
    job_opts = {"sites": explicit, "output": JOB_OUTPUT}
    full_opts = {"sites": explicit}
    # warm-up: imports and first-call costs are not part of a job in a long-lived worker
    fracture.fracture(glb, job_opts).zip_bytes()
    naive_job.job(glb, sites)
    ours, full, base = [], [], []
    result = None
    for _ in range(reps):
        t = time.perf_counter()
        result = fracture.fracture(glb, job_opts)
        result.zip_bytes()
        ours.append(time.perf_counter() - t)
        t = time.perf_counter()
        naive_job.job(glb, sites)
        base.append(time.perf_counter() - t)
        t = time.perf_counter()
        fracture.fracture(glb, full_opts).zip_bytes()
        full.append(time.perf_counter() - t)
    floor = [kernel_floor(glb, sites) for _ in range(max(1, reps // 2))]
    assert result is not None
    totals = result.manifest["totals"]
    stages: dict[str, float] = {}
    marks: list[tuple[str, float]] = []
    t0 = time.perf_counter()
    staged = fracture.fracture(glb, full_opts, progress=lambda s, f: marks.append((s, time.perf_counter())))
    t1 = time.perf_counter()
    staged.zip_bytes()
    marks.append(("zip", t1))
    for (stage, a), (_, b) in zip(marks, marks[1:], strict=False):
        stages[stage] = stages.get(stage, 0.0) + (b - a)
    stages["zip"] = time.perf_counter() - t1
    return {
        "case": name,
        "triangles": int(result.manifest["input"]["triangles"]),
        "pieces_requested": pieces,
        "pieces": int(totals["pieces"]),
        "ours_ms": 1000 * statistics.median(ours),
        "full_ms": 1000 * statistics.median(full),
        "naive_ms": 1000 * statistics.median(base),
        "floor_ms": 1000 * statistics.median(floor),
        "volume_rel_err": abs(float(totals["volume_relative_error"])),
        "stages_ms": {k: round(1000 * v, 1) for k, v in stages.items()},
        "stages_total_ms": round(1000 * (time.perf_counter() - t0), 1),
    }


def peak_of(name: str, side: str) -> float:
    """Peak RSS (MB) of a fresh process that runs one whole job of ``side`` (ours with the
    defaults, or the naive script) on case ``name``: its memory, not the benchmark's."""
    out = subprocess.run(
        [sys.executable, __file__, "--peak", side, "--case", name], capture_output=True, text=True, check=True
    )
    return float(out.stdout.strip().splitlines()[-1])


def _peak_main(side: str, name: str) -> None:
    import naive_job

    import fracture

    _, kind, pieces = next(c for c in CASES if c[0] == name)
    glb = glb_of(kind)
    sites = sites_for(glb, pieces)
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    if side == "ours":
        fracture.fracture(glb, {"sites": {"mode": "explicit", "points": sites.tolist()}}).zip_bytes()
    else:
        naive_job.job(glb, sites)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(max(peak, base) / 1024)


def in_process(reps: int, quick: bool) -> list[dict[str, object]]:
    print("In process: a whole job, GLB bytes to zip bytes (medians)")
    print(
        f"{'case':<14}{'tris':>8}{'K':>5}{'pieces':>7}{'ours job':>10}{'naive':>9}{'naive/ours':>11}"
        f"{'ours full':>10}{'naive/full':>11}{'floor':>8}{'vol err':>9}{'MB ours':>8}{'naive':>7}"
    )
    rows = []
    for name, _, _ in CASES:
        if quick and name == "sphere320k":
            continue
        n = max(1, reps // 2) if name == "sphere320k" else reps
        out = subprocess.run(
            [sys.executable, __file__, "--case", name, "--reps", str(n)], capture_output=True, text=True, check=True
        )
        r = json.loads(out.stdout.strip().splitlines()[-1])
        rows.append(r)
        ours, full, naive = float(r["ours_ms"]), float(r["full_ms"]), float(r["naive_ms"])
        r["peak_ours_mb"], r["peak_naive_mb"] = peak_of(name, "ours"), peak_of(name, "naive")
        print(
            f"{name:<14}{r['triangles']:>8}{r['pieces_requested']:>5}{r['pieces']:>7}{ours:>10.1f}{naive:>9.1f}"
            f"{naive / ours:>10.2f}x{full:>10.1f}{naive / full:>10.2f}x{float(r['floor_ms']):>8.1f}"
            f"{float(r['volume_rel_err']):>9.1e}{float(r['peak_ours_mb']):>8.0f}{float(r['peak_naive_mb']):>7.0f}",
            flush=True,
        )
    big = rows[-1] if quick else next(r for r in rows if r["case"] == "sphere320k")
    total = float(big["stages_total_ms"])
    parts = ", ".join(f"{k} {v:.0f} ({100 * v / total:.0f} %)" for k, v in big["stages_ms"].items())  # type: ignore[union-attr]
    print(f"stages of the full job at {big['case']} ({total:.0f} ms): {parts}")
    return rows


#: whole processes run as an installed package does: with its bytecode cached (pip compiles it
#: at install; a PYTHONDONTWRITEBYTECODE environment would compile our modules on every start)
_PROCESS_ENV = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}


def _timed(cmd: list[str], cwd: Path) -> tuple[float, int]:
    """Wall seconds and peak RSS (MB) of a whole child process."""
    t = time.perf_counter()
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, env=_PROCESS_ENV)
    wall = time.perf_counter() - t
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd[:3])} failed:\n{proc.stderr[-2000:]}")
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    return wall, int(peak)


def whole_processes(reps: int, blender: bool, quick: bool) -> None:
    print("\nWhole processes: what a user waits for (medians of wall time)")
    have_blender = blender and shutil.which("blender") is not None and (PEERS / "run_blender_peer.sh").exists()
    fracture_cmd = str(Path(sys.executable).parent / "fracture")
    print(f"{'case':<14}{'fracture run':>13}{'naive':>8}{'naive/ours':>11}{'blender':>9}{'blender/ours':>13}")
    for name, with_blender in PROCESS_CASES:
        if quick and name == "sphere320k":
            continue
        _, kind, pieces = next(c for c in CASES if c[0] == name)
        with tempfile.TemporaryDirectory() as tmp:
            work = Path(tmp)
            glb = glb_of(kind)
            (work / "in.glb").write_bytes(glb)
            sites = sites_for(glb, pieces)
            (work / "sites.json").write_text(json.dumps(sites.tolist()))
            options = json.dumps({"sites": {"mode": "explicit", "points": sites.tolist()}})
            ours_cmd = [fracture_cmd, "run", "in.glb", "--options", options, "-o", "ours.zip"]
            naive_cmd = [sys.executable, str(HERE / "naive_job.py"), "in.glb", "sites.json", "naive.zip"]
            blender_cmd = ["bash", str(PEERS / "run_blender_peer.sh"), "in.glb", str(pieces), "1", str(work / "bl")]
            ours, naive, blend = [], [], []
            _timed(ours_cmd, work)  # writes the bytecode, as an install would have
            _timed(naive_cmd, work)
            n = max(1, reps // 2) if name == "sphere320k" else reps
            for _ in range(n):
                ours.append(_timed(ours_cmd, work)[0])
                naive.append(_timed(naive_cmd, work)[0])
                if have_blender and with_blender:
                    blend.append(_timed(blender_cmd, work)[0])
            o, nv = statistics.median(ours), statistics.median(naive)
            b = (
                f"{statistics.median(blend):>8.2f}s{statistics.median(blend) / o:>12.1f}x"
                if blend
                else f"{'-':>9}{'-':>13}"
            )
            print(f"{name:<14}{o:>12.2f}s{nv:>7.2f}s{nv / o:>10.2f}x{b}", flush=True)


def import_time() -> None:
    probe = (
        "import time; t = time.perf_counter(); import fracture; a = time.perf_counter() - t; "
        "fracture.fracture; print(a, time.perf_counter() - t)"
    )

    def once() -> list[float]:
        out = subprocess.run(
            [sys.executable, "-c", probe], capture_output=True, text=True, check=True, env=_PROCESS_ENV
        )
        return [float(x) for x in out.stdout.split()]

    once()  # writes the bytecode
    runs = [once() for _ in range(5)]
    print(
        f"\nimport fracture: {statistics.median(r[0] for r in runs):.3f} s; with the engine's modules (first use of "
        f"fracture.fracture): {statistics.median(r[1] for r in runs):.3f} s (medians of 5 fresh processes)"
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--case", help=argparse.SUPPRESS)
    ap.add_argument("--peak", choices=["ours", "naive"], help=argparse.SUPPRESS)
    ap.add_argument("--quick", action="store_true", help="skip the 320k-triangle case")
    ap.add_argument("--no-process", action="store_true", help="skip the whole-process rows")
    ap.add_argument("--no-blender", action="store_true", help="skip Blender in the whole-process rows")
    a = ap.parse_args()
    if a.peak:
        _peak_main(a.peak, a.case)
        return
    if a.case:
        name, kind, pieces = next(c for c in CASES if c[0] == a.case)
        print(json.dumps(run_case(name, kind, pieces, a.reps)))
        return
    os.environ.setdefault("PYTHONHASHSEED", "0")
    in_process(a.reps, a.quick)
    import_time()
    if not a.no_process:
        whole_processes(max(1, a.reps // 2), not a.no_blender, a.quick)


if __name__ == "__main__":
    main()

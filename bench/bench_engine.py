"""Engine benchmark: our fracture vs a naive one-boolean-per-cell baseline, in the same run.

Usage: python bench/bench_engine.py [--reps N] [--quick]

Both sides start from the same validated mesh and the same sites and end with
every piece as arrays; ours also computes the metadata (mass properties,
contact graph). Each case runs in a fresh subprocess so its peak RSS is its own.
Also printed: the thesis's C++ figures (18 ms cube ×10, ~74 ms 1k tree ×10) and
Blender Cell Fracture's fracture-call times from ../shared/peers/results/table.md
(measured on this machine kind; the ratio is against those published medians).
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time

import numpy as np

CASES = [
    # name, mesh, pieces
    ("cube", "cube", 10),
    ("tree1k", "tree", 10),
    ("sphere20k", "ico5", 100),
    ("sphere300k", "ico7", 100),
    ("torus", "torus", 50),
    # the Blender peer's grid
    ("peer-cube-100", "cube", 100),
    ("peer-ico3-100", "ico3", 100),
    ("peer-ico5-50", "ico5", 50),
    ("peer-torus-100", "torus", 100),
    ("peer-tree-100", "tree", 100),
]
THESIS_MS = {"cube": 18.0, "tree1k": 74.0}
# Blender 3.4 Cell Fracture, fracture call only, median of 3 (../shared/peers/results/table.md)
BLENDER_S = {
    "cube": 0.035,
    "tree1k": 0.315,
    "sphere20k": 9.694,
    "torus": 2.844,
    "peer-cube-100": 0.397,
    "peer-ico3-100": 0.553,
    "peer-ico5-50": 6.748,
    "peer-torus-100": 4.227,
    "peer-tree-100": 0.911,
}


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


def naive(vertices: np.ndarray, faces: np.ndarray, sites: np.ndarray) -> int:
    """One full manifold3d boolean per Voronoi cell (scipy HalfspaceIntersection cells)."""
    import manifold3d as m3d
    from scipy.spatial import Delaunay, HalfspaceIntersection

    mesh = m3d.Manifold(
        m3d.Mesh(
            vert_properties=np.ascontiguousarray(vertices, dtype=np.float32),
            tri_verts=np.ascontiguousarray(faces, dtype=np.uint32),
        )
    )
    lo, hi = vertices.min(axis=0) - 0.05, vertices.max(axis=0) + 0.05
    box = np.array(
        [
            [1, 0, 0, -hi[0]],
            [-1, 0, 0, lo[0]],
            [0, 1, 0, -hi[1]],
            [0, -1, 0, lo[1]],
            [0, 0, 1, -hi[2]],
            [0, 0, -1, lo[2]],
        ],
        dtype=np.float64,
    )
    tri = Delaunay(sites)
    indptr, nbrs = tri.vertex_neighbor_vertices
    total = 0
    for i in range(len(sites)):
        nb = nbrs[indptr[i] : indptr[i + 1]]
        n = sites[nb] - sites[i]
        off = -np.einsum("ij,ij->i", n, 0.5 * (sites[nb] + sites[i]))
        hs = np.vstack([np.hstack([n, off[:, None]]), box])
        cell = m3d.Manifold.hull_points(HalfspaceIntersection(hs, sites[i]).intersections)
        total += len(np.asarray((mesh ^ cell).to_mesh().tri_verts))
    return total


def kernel_floor(surface, sites: np.ndarray) -> float:  # type: ignore[no-untyped-def]
    """Seconds for the kernel calls the cut cannot avoid: one hull and one boolean per cell that needs one.

    The same band and fans our cut gives the kernel, and the same cells: those the cut decides
    without the kernel (clear of it, or wholly inside) are left out, as the cut leaves them out.
    No grouping, no reading back, nothing else; what is left of our time above this is Python.
    """
    import manifold3d as m3d

    from fracture.band import find_band
    from fracture.cells import voronoi_cells
    from fracture.cut import build_solid, cells_for_the_kernel, kernel_solid
    from fracture.tolerances import TOL

    solid = build_solid(surface)
    extent = float(np.ptp(surface.positions, axis=0).max())
    pad = TOL.box_pad * extent
    cells = voronoi_cells(sites, np.minimum(solid.lo, sites.min(0)) - pad, np.maximum(solid.hi, sites.max(0)) + pad)
    band = find_band(surface, cells, TOL.on_plane * extent)
    kernel = kernel_solid(solid, band)
    kernel.status()
    _, live, _ = cells_for_the_kernel(solid, band, cells, kernel)
    t = time.perf_counter()
    for cell in live:
        (kernel ^ m3d.Manifold.hull_points(np.ascontiguousarray(cell.vertices))).status()
    return time.perf_counter() - t


def run_case(name: str, kind: str, pieces: int, reps: int) -> dict[str, object]:
    from fracture.options import parse_options
    from fracture.pipeline import compute, load_asset, validate_surface
    from fracture.validate import Limits

    mesh = make_mesh(kind)
    surface = validate_surface(load_asset(mesh, Limits()), False, Limits())
    # identical sites for both sides: sample once with our uniform sampler
    from fracture.inside import InsideTest
    from fracture.sites import sample_inside

    inside = InsideTest(surface.positions, surface.welded_faces())
    sites = sample_inside(inside, surface.positions.min(0), surface.positions.max(0), pieces, np.random.default_rng(1))
    opts = parse_options({"sites": {"mode": "explicit", "points": sites.tolist()}})
    compute(surface, opts)  # warm-up (imports, first-call costs)
    ours, base = [], []
    for _ in range(reps):
        t = time.perf_counter()
        result = compute(surface, opts)
        ours.append(time.perf_counter() - t)
        t = time.perf_counter()
        naive(np.asarray(mesh.vertices), np.asarray(mesh.faces), sites)
        base.append(time.perf_counter() - t)
    floor = [kernel_floor(surface, sites) for _ in range(reps)]
    vol = sum(i.volume for i in result.infos)
    return {
        "case": name,
        "triangles": int(len(mesh.faces)),
        "pieces_requested": pieces,
        "pieces": len(result.pieces),
        "ours_ms": 1000 * statistics.median(ours),
        "naive_ms": 1000 * statistics.median(base),
        "floor_ms": 1000 * statistics.median(floor),
        "volume_rel_err": abs(vol - result.solid.volume) / result.solid.volume,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--case", help=argparse.SUPPRESS)
    ap.add_argument("--quick", action="store_true", help="skip the 300k-triangle case")
    a = ap.parse_args()
    if a.case:
        name, kind, pieces = next(c for c in CASES if c[0] == a.case)
        print(json.dumps(run_case(name, kind, pieces, a.reps)))
        return
    print(
        f"{'case':<16}{'tris':>8}{'K':>5}{'pieces':>7}{'ours ms':>10}{'naive ms':>10}{'naive/ours':>11}"
        f"{'floor ms':>9}{'thesis/ours':>12}{'blender/ours':>13}{'vol err':>10}{'peak MB':>9}"
    )
    for name, _, _ in CASES:
        if a.quick and name == "sphere300k":
            continue
        reps = max(1, a.reps // 2) if name == "sphere300k" else a.reps
        out = subprocess.run(
            [sys.executable, __file__, "--case", name, "--reps", str(reps)], capture_output=True, text=True, check=True
        )
        r = json.loads(out.stdout.strip().splitlines()[-1])
        ours = float(r["ours_ms"])
        thesis = f"{THESIS_MS[name] / ours:.1f}x" if name in THESIS_MS else "-"
        blender = f"{1000 * BLENDER_S[name] / ours:.1f}x" if name in BLENDER_S else "-"
        print(
            f"{name:<16}{r['triangles']:>8}{r['pieces_requested']:>5}{r['pieces']:>7}{ours:>10.1f}"
            f"{float(r['naive_ms']):>10.1f}{float(r['naive_ms']) / ours:>10.2f}x{float(r['floor_ms']):>9.1f}"
            f"{thesis:>12}{blender:>13}"
            f"{float(r['volume_rel_err']):>10.1e}{float(r['peak_rss_mb']):>9.0f}",
            flush=True,
        )


if __name__ == "__main__":
    main()

"""The naive fracture job a user would script: the baseline the benchmarks divide by.

Load the GLB with trimesh, one manifold3d boolean per Voronoi cell (scipy's Delaunay for the
neighbours, HalfspaceIntersection for the cell, a hull for the kernel), each piece written as a
positions-only GLB by trimesh, all of them deflated into a zip. No attributes, no interior
material, no metadata, no checks: what "fracture with a script" costs.

    python bench/naive_job.py IN.glb SITES.json OUT.zip     # a whole process (sites: [[x,y,z],...])

``job(glb_bytes, sites)`` is the same thing in process.
"""

from __future__ import annotations

import io
import json
import sys
import zipfile

import manifold3d as m3d
import numpy as np
import trimesh
from scipy.spatial import Delaunay, HalfspaceIntersection


def cells(sites: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> list[np.ndarray]:
    """Corners of each Voronoi cell of ``sites``, clipped to the box [lo, hi]."""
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
    indptr, nbrs = Delaunay(sites).vertex_neighbor_vertices
    out = []
    for i in range(len(sites)):
        nb = nbrs[indptr[i] : indptr[i + 1]]
        n = sites[nb] - sites[i]
        off = -np.einsum("ij,ij->i", n, 0.5 * (sites[nb] + sites[i]))
        out.append(HalfspaceIntersection(np.vstack([np.hstack([n, off[:, None]]), box]), sites[i]).intersections)
    return out


def job(glb: bytes, sites: np.ndarray) -> bytes:
    mesh = trimesh.load(io.BytesIO(glb), file_type="glb", force="mesh")
    solid = m3d.Manifold(
        m3d.Mesh(
            vert_properties=np.ascontiguousarray(mesh.vertices, dtype=np.float32),
            tri_verts=np.ascontiguousarray(mesh.faces, dtype=np.uint32),
        )
    )
    pad = 1e-3 * float(np.linalg.norm(mesh.extents))
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for k, corners in enumerate(cells(sites, mesh.bounds[0] - pad, mesh.bounds[1] + pad)):
            piece = (solid ^ m3d.Manifold.hull_points(corners)).to_mesh()
            faces = np.asarray(piece.tri_verts)
            if len(faces):
                glb_piece = trimesh.Trimesh(np.asarray(piece.vert_properties)[:, :3], faces, process=False)
                zf.writestr(f"piece_{k:04d}.glb", glb_piece.export(file_type="glb"))
    return buf.getvalue()


def main() -> None:
    src, sites_path, out = sys.argv[1:4]
    with open(src, "rb") as fh:
        glb = fh.read()
    with open(sites_path) as fh:
        sites = np.asarray(json.load(fh), dtype=np.float64)
    with open(out, "wb") as fh:
        fh.write(job(glb, sites))


if __name__ == "__main__":
    main()

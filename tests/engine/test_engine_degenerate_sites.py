"""Sites placed so that cell planes meet the mesh exactly: on its faces, through its vertices and
edges, along its diagonals, and regular lattices (what ``pattern`` sites and hand-placed points
produce). Random sites almost never do this; a cut that is only right in general position fails
here with open pieces or a volume that does not add up."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from engine_checks import check_closed_pieces, check_neighbours, check_pieces_disjoint, check_volume_sum
from engine_util import FAST_OUTPUT, generated_reference, run

SITES: dict[str, list[tuple[float, ...]]] = {
    # bisector planes x, y, z = 0 cross every edge of the cube at its middle
    "lattice-2": list(itertools.product([-0.5, 0.5], repeat=3)),
    # planes at x, y, z = ±1/3: 27 cells, a corner cell holds a cube vertex
    "lattice-3": list(itertools.product([-2 / 3, 0.0, 2 / 3], repeat=3)),
    "lattice-4": list(itertools.product([-0.75, -0.25, 0.25, 0.75], repeat=3)),
    # the bisector x + y = 0 passes through two of the cube's vertical edges
    "plane-through-edges": [(-0.5, -0.5, 0.0), (0.5, 0.5, 0.0)],
    # the bisector y = x lies along the diagonals of the top and bottom faces' triangles
    "plane-along-diagonals": [(0.5, -0.5, 0.9), (-0.5, 0.5, 0.9)],
    # the bisector x = 1 is the cube's face itself: one piece, nothing cut
    "plane-on-a-face": [(0.5, 0.0, 0.0), (1.5, 0.0, 0.0)],
    # collinear sites: parallel planes, several of them through the cube's vertices' x
    "collinear": [(float(x), 0.0, 0.0) for x in np.linspace(-0.9, 0.9, 7)],
}


@pytest.mark.parametrize("mesh", ["cube", "sphere"])
@pytest.mark.parametrize("layout", sorted(SITES))
def test_planes_through_the_mesh_features_still_give_exact_pieces(mesh: str, layout: str) -> None:
    ref = generated_reference(mesh)
    points = [list(map(float, p)) for p in SITES[layout]]
    result, unz = run(ref.source, sites={"mode": "explicit", "points": points}, output=FAST_OUTPUT)
    check_closed_pieces(unz)
    check_volume_sum(unz, ref)
    check_neighbours(unz)
    check_pieces_disjoint(unz, np.random.default_rng(7), count=500)
    # every site strictly inside the mesh owns a piece (some layouts put sites outside the sphere)
    depth = [1.0 - max(abs(c) for c in p) if mesh == "cube" else 1.0 - float(np.linalg.norm(p)) for p in points]
    owners = {tuple(p["site"]) for p in unz.manifest["pieces"]}
    assert all(tuple(p) in owners for p, d in zip(points, depth, strict=True) if d > 0.05)

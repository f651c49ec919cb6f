"""repair.fix_winding: trimesh.repair.fix_winding's rule, vectorised, checked against trimesh itself."""

from __future__ import annotations

import numpy as np
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from fracture.repair import fix_winding
from fracture.validate import face_bodies, topology


def _bodies(count: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A few closed bodies (spheres, boxes, a torus) apart from each other, as one vertex/face list."""
    rng = np.random.default_rng(seed)
    makers = [
        lambda: trimesh.creation.icosphere(subdivisions=2),
        lambda: trimesh.creation.box(),
        lambda: trimesh.creation.torus(1.0, 0.3, major_sections=16, minor_sections=8),
        lambda: trimesh.creation.cylinder(0.5, 1.0, sections=12),
    ]
    verts, faces, offset = [], [], 0
    for k in range(count):
        mesh = makers[int(rng.integers(len(makers)))]()
        verts.append(mesh.vertices + [4.0 * k, 0.0, 0.0])
        # shuffle the faces so a body's lowest face is not always the same one
        faces.append(mesh.faces[rng.permutation(len(mesh.faces))] + offset)
        offset += len(mesh.vertices)
    return np.vstack(verts), np.vstack(faces).astype(np.int64)


def _scramble(faces: np.ndarray, rng: np.random.Generator, share: float) -> np.ndarray:
    """Reverse a random share of the faces and rotate the corners of others (same face, same winding)."""
    out = faces.copy()
    flip = rng.random(len(faces)) < share
    out[flip] = out[flip][:, ::-1]
    roll = rng.integers(0, 3, len(faces))
    rows = np.arange(len(faces))[:, None]
    return out[rows, (np.arange(3)[None] + roll[:, None]) % 3]


def _trimesh_fixed(verts: np.ndarray, faces: np.ndarray, fixed: np.ndarray | None = None) -> np.ndarray:
    """trimesh's fix_winding (unless ``fixed`` is given), then fix_inversion, as the repair uses them."""
    mesh = trimesh.Trimesh(verts, faces if fixed is None else fixed, process=False, validate=False)
    if fixed is None:
        trimesh.repair.fix_winding(mesh)
    trimesh.repair.fix_inversion(mesh, multibody=True)
    return np.asarray(mesh.faces, dtype=np.int64)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(count=st.integers(1, 4), seed=st.integers(0, 2**31), share=st.sampled_from([0.0, 0.01, 0.3, 0.5, 0.9]))
def test_closed_bodies_come_out_exactly_as_with_trimesh(count: int, seed: int, share: float) -> None:
    verts, faces = _bodies(count, seed)
    scrambled = _scramble(faces, np.random.default_rng(seed + 1), share)
    ours = fix_winding(scrambled)
    # each face is kept or reversed, never changed otherwise
    kept = (ours == scrambled).all(axis=1)
    reversed_ = (ours == scrambled[:, ::-1]).all(axis=1)
    assert (kept | reversed_).all()
    assert topology(verts, ours).misoriented_edges == 0
    # with the orientation settled by volume, the faces are trimesh's to the corner
    assert np.array_equal(_trimesh_fixed(verts, scrambled, ours), _trimesh_fixed(verts, scrambled))
    assert topology(verts, _trimesh_fixed(verts, scrambled, ours)).volume > 0


@settings(max_examples=30, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**31), share=st.sampled_from([0.1, 0.5]))
def test_open_surfaces_get_one_winding_per_body(seed: int, share: float) -> None:
    """Open bodies have no volume to settle their side: each comes out as trimesh's or reversed whole."""
    verts, faces = _bodies(3, seed)
    rng = np.random.default_rng(seed)
    opened = faces[rng.random(len(faces)) > 0.05]  # holes punched in every body
    scrambled = _scramble(opened, rng, share)
    ours = fix_winding(scrambled)
    theirs = _trimesh_fixed(verts, scrambled)
    labels = face_bodies(ours)
    for body in np.unique(labels):
        idx = labels == body
        same = np.array_equal(ours[idx], theirs[idx])
        opposite = np.array_equal(ours[idx][:, ::-1], theirs[idx])
        assert same or opposite, body
        first = np.flatnonzero(idx)[0]
        assert np.array_equal(ours[first], scrambled[first])  # a body's lowest face keeps its order
    assert topology(verts, ours).misoriented_edges == 0


def test_a_moebius_strip_keeps_some_edges_misoriented_and_does_not_fail() -> None:
    n = 24
    angle = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = []
    for t in angle:
        centre = np.array([np.cos(t), np.sin(t), 0.0])
        # the strip's cross-section turns by half a turn around the loop
        across = 0.2 * (np.cos(t / 2) * centre + np.sin(t / 2) * np.array([0.0, 0.0, 1.0]))
        ring.append([centre + across, centre - across])
    verts = np.array(ring).reshape(-1, 3)
    faces = []
    for i in range(n):
        a, b = 2 * i, 2 * i + 1
        c, d = (2 * (i + 1), 2 * (i + 1) + 1) if i < n - 1 else (1, 0)  # the half twist joins 0 to 1
        faces += [[a, b, c], [b, d, c]]
    faces_arr = np.array(faces, dtype=np.int64)
    ours = fix_winding(_scramble(faces_arr, np.random.default_rng(3), 0.5))
    assert len(ours) == len(faces_arr)
    assert topology(verts, ours).misoriented_edges >= 1  # no winding of a Möbius strip is consistent


def test_consistent_faces_are_returned_unchanged() -> None:
    verts, faces = _bodies(3, 7)
    assert np.array_equal(fix_winding(faces), faces)
    assert fix_winding(np.zeros((0, 3), dtype=np.int64)).shape == (0, 3)


def test_an_open_inside_out_body_is_repaired_facing_out() -> None:
    """A sphere with holes, all its faces facing in: no winding to fix, so only the volume of the
    filled body can say it faces in. It used to be left out, and the input refused as flat."""
    import fracture

    sphere = trimesh.creation.icosphere(subdivisions=2)
    holes = np.zeros(len(sphere.faces), dtype=bool)
    holes[[0, 57, 133, 201]] = True
    inside_out = sphere.faces[~holes][:, ::-1]
    data = trimesh.Trimesh(sphere.vertices, inside_out, process=False).export(file_type="glb")
    result = fracture.fracture(data, fracture.parse_options({"pieces": 6, "seed": 2, "repair": True}))
    totals = result.manifest["totals"]
    assert totals["pieces"] == 6
    assert abs(totals["volume"] - sphere.volume) < 0.02 * sphere.volume  # the holes' fans flatten it a little
    assert any("filled 4 holes" in note for note in result.manifest["notes"])

"""Reading the physics the engine writes into its GLBs, from the glTF alone (no manifest), for the
physics tests: each body's motion and collider hulls under ``KHR_physics_rigid_bodies`` or
``OMI_physics_body`` + ``OMI_physics_shape``, and the joints."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from engine_util import glb_parts

_DTYPES = {5123: "<u2", 5125: "<u4", 5126: "<f4"}
_WIDTH = {"SCALAR": 1, "VEC3": 3}


@dataclass
class Body:
    node: int
    name: str
    translation: np.ndarray  # (3,) world position of the body's node (its parents' included)
    motion: dict[str, Any]
    #: each hull: positions (k, 3) in the body's node space, faces (m, 3)
    hulls: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)

    @property
    def world_hulls(self) -> list[tuple[np.ndarray, np.ndarray]]:
        return [(p + self.translation, f) for p, f in self.hulls]


def _accessor(doc: dict[str, Any], binary: bytes, index: int) -> np.ndarray:
    acc = doc["accessors"][index]
    view = doc["bufferViews"][acc["bufferView"]]
    width = _WIDTH[acc["type"]]
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    arr = np.frombuffer(binary, dtype=np.dtype(_DTYPES[acc["componentType"]]), count=acc["count"] * width, offset=start)
    return arr.reshape(acc["count"], width)


def _mesh(doc: dict[str, Any], binary: bytes, mesh: int) -> tuple[np.ndarray, np.ndarray]:
    positions, faces, n = [], [], 0
    for prim in doc["meshes"][mesh]["primitives"]:
        pos = _accessor(doc, binary, prim["attributes"]["POSITION"]).astype(np.float64)
        positions.append(pos)
        faces.append(_accessor(doc, binary, prim["indices"]).astype(np.int64).reshape(-1, 3) + n)
        n += len(pos)
    return np.vstack(positions), np.vstack(faces)


def scene_nodes(doc: dict[str, Any]) -> list[tuple[int, np.ndarray]]:
    """Every node of the default scene with its world translation (the engine writes no rotation or scale)."""
    out = []
    walk = [(i, np.zeros(3)) for i in doc["scenes"][doc.get("scene", 0)]["nodes"]]
    while walk:
        index, parent = walk.pop(0)
        node = doc["nodes"][index]
        assert "rotation" not in node and "scale" not in node and "matrix" not in node
        t = parent + np.asarray(node.get("translation", [0.0, 0.0, 0.0]))
        out.append((index, t))
        walk.extend((c, t) for c in node.get("children", []))
    return out


def bodies(glb: bytes) -> list[Body]:
    """The rigid bodies of a GLB, in node order, each with its collider hulls."""
    doc, binary = glb_parts(glb)
    used = set(doc.get("extensionsUsed", []))
    key = "KHR_physics_rigid_bodies" if "KHR_physics_rigid_bodies" in used else "OMI_physics_body"
    shapes = doc.get("extensions", {}).get("OMI_physics_shape", {}).get("shapes", [])
    placed = dict(scene_nodes(doc))
    out: list[Body] = []
    for index, t in placed.items():
        node = doc["nodes"][index]
        ext = node.get("extensions", {}).get(key, {})
        if "motion" not in ext:
            continue
        body = Body(index, node.get("name", ""), t, ext["motion"])
        # the body's own collider, or its children's (a compound); children carry no transform
        holders = [ext] + [doc["nodes"][c].get("extensions", {}).get(key, {}) for c in node.get("children", [])]
        for holder in holders:
            collider = holder.get("collider")
            if collider is None:
                continue
            if key == "KHR_physics_rigid_bodies":
                geometry = collider["geometry"]
                assert geometry["convexHull"] is True
                assert geometry["node"] not in placed, "a hull's node must not be drawn"
                mesh = doc["nodes"][geometry["node"]]["mesh"]
            else:
                shape = shapes[collider["shape"]]
                assert shape["type"] == "convex"
                mesh = shape["convex"]["mesh"]
            body.hulls.append(_mesh(doc, binary, mesh))
        out.append(body)
    return out


def drawn_meshes(glb: bytes) -> set[int]:
    """The meshes some node of the scene draws."""
    doc, _ = glb_parts(glb)
    return {doc["nodes"][i]["mesh"] for i, _ in scene_nodes(doc) if "mesh" in doc["nodes"][i]}


def rotation(q: Any) -> np.ndarray:
    """A unit quaternion (x, y, z, w) as a rotation matrix (written here again, not the engine's)."""
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def outside(points: np.ndarray, hull: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """How far each point lies outside the convex hull of a hull mesh's vertices (≤ 0: inside).

    The planes are Qhull's for the vertex set (what a loader builds for ``convexHull``), not the
    mesh's triangles: a sliver triangle's float32 normal is too rough to measure against."""
    from scipy.spatial import ConvexHull

    eq = ConvexHull(hull[0]).equations
    return (points @ eq[:, :3].T + eq[:, 3]).max(axis=1)


def hull_volume(hull: tuple[np.ndarray, np.ndarray]) -> float:
    positions, faces = hull
    t = positions[faces]
    return float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6.0)


def convex_solid(points: np.ndarray) -> Any:
    """The convex hull of ``points`` as a manifold3d solid, built from Qhull's facets (the kernel's
    own ``hull_points`` folds on some point sets)."""
    import manifold3d as m3d
    from scipy.spatial import ConvexHull

    points = np.ascontiguousarray(points, dtype=np.float64)
    hull = ConvexHull(points)
    simplices = hull.simplices.copy()
    tri = points[simplices]
    flip = np.einsum("ij,ij->i", np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), hull.equations[:, :3]) < 0
    simplices[flip] = simplices[flip][:, ::-1]
    used, inverse = np.unique(simplices, return_inverse=True)
    mesh = m3d.Mesh64(
        vert_properties=np.ascontiguousarray(points[used]),
        tri_verts=np.ascontiguousarray(inverse.reshape(-1, 3), dtype=np.uint64),
    )
    solid = m3d.Manifold(mesh)
    assert solid.status() == m3d.Error.NoError, solid.status()
    return solid

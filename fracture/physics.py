"""Rigid-body physics of the pieces: principal inertia, and the glTF physics extensions that carry it.

A piece's inertia tensor (about its centroid, kg·m²) is diagonalised once: its eigenvalues are the
principal moments and its eigenvectors, as a rotation, the inertia's orientation. Physics loaders
take exactly that pair (``inertiaDiagonal`` + ``inertiaOrientation``), not the tensor.

The glTF side follows two drafts, chosen by ``output.physics``:

- ``khr``: ``KHR_physics_rigid_bodies`` (Khronos draft, the layout of its schema with
  ``collider.geometry``). The piece's node carries ``motion``; a collider's ``geometry`` names a
  node (``node``) whose mesh is the hull, with ``convexHull: true``. Those hull nodes are in no
  scene, so nothing draws them (the draft allows a geometry node outside the scene hierarchy). A
  piece with one hull carries its collider on its own node; a decomposed piece carries one child
  node per hull (a compound collider, as the draft builds one). Bonds become fixed joints:
  ``physicsJoints`` holds one joint whose limits fix all three linear and angular axes, and each
  bond is a pair of attachment nodes at the bond's centroid, one child of each piece, the first
  carrying ``joint: {connectedNode, joint}``.
- ``omi``: ``OMI_physics_body`` + ``OMI_physics_shape`` (what Godot 4 imports). The document's
  ``OMI_physics_shape.shapes`` lists each hull as ``{"type": "convex", "convex": {"mesh": m}}``;
  meshes referenced only there are never drawn. The piece's node carries ``motion`` (type
  ``dynamic``) and, for one hull, ``collider: {shape}``; a decomposed piece has one child node per
  hull with its collider. Bonds become ``OMI_physics_joint`` nodes at the bond centroid with
  ``nodeA``/``nodeB`` and one document-level constraint that fixes every axis.

Every length is in metres (glTF's unit), masses in kg (``density`` is kg/m³).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .io.glb import GlbBuilder, NodeSpec, ShapeData
from .model import F64

KHR = "KHR_physics_rigid_bodies"
OMI_BODY = "OMI_physics_body"
OMI_SHAPE = "OMI_physics_shape"
OMI_JOINT = "OMI_physics_joint"

#: moments below this share of a piece's largest moment are raised to it: the drafts read 0 as
#: "infinitely hard to turn", and a sliver's smallest eigenvalue can round to 0 or below
MIN_MOMENT_RATIO = 1e-9


@dataclass(frozen=True)
class Principal:
    """A piece's inertia diagonalised: ``tensor = R diag(moments) Rᵀ`` with ``R`` the rotation of
    ``orientation`` (x, y, z, w), which turns principal-axis space into the piece's node space."""

    moments: tuple[float, float, float]
    orientation: tuple[float, float, float, float]


def principal(inertia: Any) -> Principal:
    """Principal moments (ascending) and their orientation as a unit quaternion, of a symmetric
    3 × 3 inertia tensor. The same tensor always gives the same floats (a canonical sign for each
    axis, a right-handed frame, ``w ≥ 0``)."""
    return principal_many(np.asarray(inertia, dtype=np.float64).reshape(1, 3, 3))[0]


def principal_many(inertia: F64) -> list[Principal]:
    """``principal`` of every tensor of a stack (k, 3, 3), in one pass (the same floats)."""
    tensor = np.asarray(inertia, dtype=np.float64).reshape(-1, 3, 3)
    tensor = 0.5 * (tensor + tensor.transpose(0, 2, 1))
    if len(tensor) == 0:
        return []
    moments, axes = np.linalg.eigh(tensor)
    # each axis points where its largest component is positive; then the frame is made right-handed
    largest = np.argmax(np.abs(axes), axis=1)  # (k, 3): the row of each column's largest component
    flip = np.take_along_axis(axes, largest[:, None, :], axis=1)[:, 0, :] < 0
    axes = np.where(flip[:, None, :], -axes, axes)
    left = np.linalg.det(axes) < 0
    axes[left, :, 2] = -axes[left, :, 2]
    top = np.maximum(moments.max(axis=1), 0.0)
    floor = np.where(top > 0, top * MIN_MOMENT_RATIO, np.finfo(np.float64).tiny)
    moments = np.maximum(moments, floor[:, None])
    quats = quaternions(axes)
    return [Principal((m[0], m[1], m[2]), q) for m, q in zip(moments.tolist(), quats, strict=True)]


def quaternion(rotation: F64) -> tuple[float, float, float, float]:
    """The unit quaternion (x, y, z, w), ``w ≥ 0``, of a 3 × 3 rotation matrix (Shepperd's method)."""
    return quaternions(np.asarray(rotation, dtype=np.float64).reshape(1, 3, 3))[0]


#: Shepperd's cases (trace, then the largest diagonal entry x, y or z): each quaternion component
#: (x, y, z, w) as (m[i, j] + sign · m[k, l]) / s, or None for s / 4
_SHEPPERD: tuple[tuple[tuple[int, int, int, int, float] | None, ...], ...] = (
    ((2, 1, 1, 2, -1.0), (0, 2, 2, 0, -1.0), (1, 0, 0, 1, -1.0), None),
    (None, (0, 1, 1, 0, 1.0), (0, 2, 2, 0, 1.0), (2, 1, 1, 2, -1.0)),
    ((0, 1, 1, 0, 1.0), None, (1, 2, 2, 1, 1.0), (0, 2, 2, 0, -1.0)),
    ((0, 2, 2, 0, 1.0), (1, 2, 2, 1, 1.0), None, (1, 0, 0, 1, -1.0)),
)


def quaternions(rotations: F64) -> list[tuple[float, float, float, float]]:
    """``quaternion`` of every matrix of a stack (k, 3, 3): Shepperd's four cases, each row taking
    the one its diagonal picks (the same floats as one matrix at a time)."""
    m = np.asarray(rotations, dtype=np.float64).reshape(-1, 3, 3)
    m00, m11, m22 = m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]
    trace = m00 + m11 + m22
    case = np.where(trace > 0, 0, np.where((m00 > m11) & (m00 > m22), 1, np.where(m11 > m22, 2, 3)))
    q = np.empty((len(m), 4))
    radicands = (1.0 + trace, 1.0 + m00 - m11 - m22, 1.0 + m11 - m00 - m22, 1.0 + m22 - m00 - m11)
    for c, radicand in enumerate(radicands):
        rows = np.flatnonzero(case == c)
        if len(rows) == 0:
            continue
        r = m[rows]
        s = 2.0 * np.sqrt(radicand[rows])
        terms = _SHEPPERD[c]
        q[rows] = np.stack(
            [0.25 * s if t is None else (r[:, t[0], t[1]] + t[4] * r[:, t[2], t[3]]) / s for t in terms], axis=1
        )
    # each row's length as np.linalg.norm takes it (a dot product of the row with itself)
    q /= np.sqrt([row.dot(row) for row in q])[:, None] if len(q) else 1.0
    q = np.where(q[:, 3:4] < 0, -q, q)
    return [(a, b, c, d) for a, b, c, d in q.tolist()]


def rotation(q: Any) -> F64:
    """The 3 × 3 rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = (float(c) for c in q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def motion(mode: str, mass: float, center_of_mass: Any, inertia: Principal) -> dict[str, Any]:
    """The ``motion`` object of a piece's node (``center_of_mass`` in the node's space, metres)."""
    out: dict[str, Any] = {
        "mass": float(mass),
        "centerOfMass": [float(c) for c in center_of_mass],
        "inertiaDiagonal": list(inertia.moments),
        "inertiaOrientation": list(inertia.orientation),
    }
    if mode == "omi":
        out["type"] = "dynamic"
    return out


#: the joint description of a bond: no relative motion along or about any axis
FIXED_KHR_JOINT: dict[str, Any] = {
    "limits": [
        {"linearAxes": [0, 1, 2], "min": 0.0, "max": 0.0},
        {"angularAxes": [0, 1, 2], "min": 0.0, "max": 0.0},
    ]
}
FIXED_OMI_CONSTRAINT: dict[str, Any] = {
    "linearAxes": [0, 1, 2],
    "angularAxes": [0, 1, 2],
    "lowerLimit": 0.0,
    "upperLimit": 0.0,
}


@dataclass
class Body:
    """What a GLB says about one piece's physics: in its node's space (origin at its centroid)."""

    mass: float
    inertia: Principal
    hulls: list[ShapeData]  # each hull, encoded once for all the GLBs it goes into


@dataclass
class Joint:
    """A bond as a fixed joint between the pieces at ``a`` and ``b`` (indices into the nodes written),
    at its centroid: ``at_a``/``at_b`` in each piece's node space, ``world`` in the scene's."""

    a: int
    b: int
    name: str
    at_a: tuple[float, float, float]
    at_b: tuple[float, float, float]
    world: tuple[float, float, float]


def write_glb(
    builder: GlbBuilder,
    nodes: list[NodeSpec],
    bodies: list[Body | None],
    mode: str,
    joints: list[Joint] | None = None,
    *,
    scene_name: str = "pieces",
    parents: list[int | None] | None = None,
) -> bytes:
    """A GLB of the pieces' nodes (the scene's roots), each with its body as ``mode``'s extension,
    and the bonds as joints when ``joints`` is given. ``parents`` (levels): the index of each
    node's parent among ``nodes`` (an earlier one), or None for a root; a child's translation is
    relative to its parent's."""
    writer = _Writer(builder, mode)
    roots = []
    written: list[int] = []  # levels: each spec's node (roots are the first level's)
    for k, (spec, body) in enumerate(zip(nodes, bodies, strict=True)):
        node: dict[str, Any] = {"name": spec.name}
        mesh = builder.mesh(spec.name, spec.parts)
        if mesh is not None:
            node["mesh"] = mesh
        if any(spec.translation):
            node["translation"] = [float(x) for x in spec.translation]
        if spec.extras:
            node["extras"] = spec.extras
        index = builder.node(node)
        written.append(index)
        parent = parents[k] if parents is not None else None
        if parent is None:
            roots.append(index)
        else:
            above = builder.nodes[written[parent]]
            above["children"] = above.get("children", []) + [index]
        if body is not None:
            writer.body(index, spec.name, body)
    for joint in joints or []:
        roots.extend(writer.joint(written[joint.a], written[joint.b], joint))
    extensions, used = writer.document()
    return builder.finish(roots, scene_name=scene_name, extensions=extensions, extensions_used=used)


class _Writer:
    """One GLB's physics: the extension objects it adds to nodes, and the document-level ones."""

    def __init__(self, builder: GlbBuilder, mode: str) -> None:
        self.builder = builder
        self.mode = mode
        self.shapes: list[dict[str, Any]] = []  # OMI_physics_shape's
        self.joints = False
        self.bodies = False

    @property
    def key(self) -> str:
        return KHR if self.mode == "khr" else OMI_BODY

    def body(self, index: int, name: str, body: Body) -> None:
        if self.mode == "none":
            return
        self.bodies = True
        ext: dict[str, Any] = {"motion": motion(self.mode, body.mass, (0.0, 0.0, 0.0), body.inertia)}
        colliders = [self._collider(f"{name}_hull_{k}", hull) for k, hull in enumerate(body.hulls)]
        node = self.builder.nodes[index]
        if len(colliders) == 1:
            ext["collider"] = colliders[0]
        elif colliders:
            # a compound: one collider node per hull, children of the body (no transform of their own)
            children = [
                self.builder.node({"name": f"{name}_collider_{k}", "extensions": {self.key: {"collider": collider}}})
                for k, collider in enumerate(colliders)
            ]
            node["children"] = node.get("children", []) + children
        node.setdefault("extensions", {})[self.key] = ext

    def _collider(self, name: str, hull: ShapeData) -> dict[str, Any]:
        mesh = self.builder.shape_mesh(name, hull)
        if self.mode == "khr":
            # the geometry's node is in no scene: only this reference reaches its mesh, nothing draws it
            return {"geometry": {"convexHull": True, "node": self.builder.node({"name": name, "mesh": mesh})}}
        self.shapes.append({"type": "convex", "convex": {"mesh": mesh}})
        return {"shape": len(self.shapes) - 1}

    def joint(self, a: int, b: int, joint: Joint) -> list[int]:
        """Write one bond; the new scene roots it needs (OMI's joint nodes stand on their own)."""
        if self.mode == "none":
            return []
        self.joints = True
        nodes = self.builder.nodes
        if self.mode == "khr":
            # two attachment frames at the centroid, one in each body; the first names the second
            other = self.builder.node({"name": f"{joint.name}_b", "translation": list(joint.at_b)})
            first = self.builder.node(
                {
                    "name": f"{joint.name}_a",
                    "translation": list(joint.at_a),
                    "extensions": {KHR: {"joint": {"connectedNode": other, "joint": 0}}},
                }
            )
            nodes[a]["children"] = nodes[a].get("children", []) + [first]
            nodes[b]["children"] = nodes[b].get("children", []) + [other]
            return []
        ext = {"constraints": [0], "nodeA": a, "nodeB": b}
        return [
            self.builder.node({"name": joint.name, "translation": list(joint.world), "extensions": {OMI_JOINT: ext}})
        ]

    def document(self) -> tuple[dict[str, Any], list[str]]:
        """The document-level extension objects and the ``extensionsUsed`` names."""
        extensions: dict[str, Any] = {}
        used: list[str] = []
        if self.mode == "khr" and (self.bodies or self.joints):
            used.append(KHR)
            if self.joints:
                extensions[KHR] = {"physicsJoints": [FIXED_KHR_JOINT]}
        elif self.mode == "omi" and (self.bodies or self.joints):
            used.append(OMI_BODY)
            if self.shapes:
                used.append(OMI_SHAPE)
                extensions[OMI_SHAPE] = {"shapes": self.shapes}
            if self.joints:
                used.append(OMI_JOINT)
                extensions[OMI_JOINT] = {"constraints": [FIXED_OMI_CONSTRAINT]}
        return extensions, used

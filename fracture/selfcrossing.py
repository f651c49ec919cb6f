"""The solid that goes into the cut crosses itself nowhere: each crossing is resolved, left out or refused.

A closed surface that passes through itself counts the region inside both sheets twice; cut
as it is, the pieces overlap there. ``resolve_crossings`` runs on the surface the cut will see
(as loaded, or as the repair made it), after overlapping bodies have been united
(``validate.unite_bodies``). When ``crossings.crossing_pairs`` finds no pair, the surface is
returned untouched. Otherwise, in this order:

1. A body that crosses itself (a fold where a triangle passes through its neighbours' sheet,
   a tube swept along a figure eight) is replaced by its union with itself, computed by the
   kernel; or, where that union still crosses, its crossing triangles and a few rings around
   them are taken out and the holes refilled (fans, else fills in the rim's plane), while that
   moves at most ``REFILL_SHARE`` of the volume.
2. Bodies that cross one another (what ``unite_bodies`` could not unite, as when one of them is
   a cavity) are replaced by the union of the outward ones less the inward ones.
3. Every replacement is kept only if it is closed and crosses itself nowhere (checked again by
   ``crossing_pairs``), so no step can make things worse.
4. Bodies that still cross are left out, smallest first, while together they hold at most
   ``SELF_CROSSING_SHARE`` of the volume (noted); otherwise the input is refused with
   ``SelfIntersectingError`` and the counts.
5. Where a cavity is among the bodies, a body that lies inside solid material (or in the open
   inside a cavity's cavity) counts its region twice without crossing anything: it is left out
   (``_drop_nested``; without cavities ``unite_bodies`` has already united such bodies).

A surface that leaves this module is closed and no two of its triangles cross, so every region
inside it is counted once, and the pieces the cut makes of it cannot overlap.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from . import kernel
from .crossings import crossing_pairs
from .errors import SelfIntersectingError
from .geometry import components, edge_key, near_pairs, unique_ints, volume
from .holes import boundary_loops, dominant, flat_fill
from .kernel import mesh_arrays, run_faces
from .model import F64, I64, Surface
from .validate import body_manifold, face_bodies, label_groups, topology, weld_by_position

#: bodies that cross (themselves or each other) and cannot be resolved are left out while together
#: they hold at most this share of the volume; above it the input is refused (repair's bodies whose
#: fills cross their own surface follow the same rule)
SELF_CROSSING_SHARE = 0.05
#: a local refill of a fold may move at most this share of the volume
REFILL_SHARE = 0.01
#: faces (all bodies together) the kernel may unite with themselves: a union of two coincident
#: copies is slow (DamagedHelmet's 7k took 1.4 s); beyond it bodies go straight to the refill
_SELF_UNION_FACES = 20_000
#: rings of triangles around a fold taken out with it, tried in turn
_REFILL_RINGS = (0, 1, 2, 3)
#: bodies a union splits off that hold less than this share of it are left out (the option
#: ``min_piece_volume`` cannot merge a piece that touches no other)
_SPECK = 1e-6
#: distinct vertices the kernel leaves at one position (two parts of a union touching at an edge)
#: are moved this far (× the extent) into their own faces, so that the pieces keep them apart
_PINCH_STEP = 1e-6


def resolve_crossings(
    surface: Surface, bodies: int | None = None, twins: I64 | None = None, crossing_free: bool | None = None
) -> Surface:
    """``surface`` with no two triangles crossing (see the module docstring), or ``SelfIntersectingError``;
    ``bodies``: how many the surface has, where the caller counted them (one body nests in nothing);
    ``twins``: its welded faces' half-edge twins, where the caller has them (``Topology.twins``);
    ``crossing_free``: the caller's topology's star-shaped certificate (``Topology.crossing_free``:
    True, certified; False, tried and failed, so the check does not try it again; None, not tried)."""
    if crossing_free and bodies == 1:
        return surface
    pairs = crossing_pairs(surface.positions, surface.welded_faces(), twins, certify=crossing_free is None)
    notes: list[str] = []
    if len(pairs) == 0:
        if bodies == 1:
            return surface
        nested = _drop_nested(surface, notes)
        return replace(nested, notes=[*nested.notes, *notes]) if nested is not surface else surface
    for step in (_fix_folds, _fix_bodies):
        fixed = step(surface, pairs, notes)
        if fixed is not surface:
            surface = fixed
            pairs = crossing_pairs(surface.positions, surface.welded_faces())
            if len(pairs) == 0:
                break
    if len(pairs):
        surface = _leave_out(surface, pairs, notes)
    surface = _drop_nested(surface, notes)
    return replace(surface, notes=[*surface.notes, *notes])


def _drop_nested(surface: Surface, notes: list[str]) -> Surface:
    """Step 5, for bodies that cross nowhere but lie inside one another where one of them is a
    cavity (``unite_bodies`` unites outward bodies only: a union would fill the cavity in).

    The solid is where the bodies wind at least once about a point. A body that crosses no other
    lies wholly inside or outside each other one, so the others wind a fixed number of times w
    about it; its surface bounds the solid only if it faces out with w = 0 (a body in the open,
    or in a cavity) or faces in with w = 1 (a cavity in solid material). Any other body (a ball in
    the wall of a hollow box) lies inside solid material or in the open and is left out, noted."""
    welded = surface.welded_faces()
    labels = face_bodies(welded)
    n = int(labels.max()) + 1 if len(labels) else 0
    if n < 2:
        return surface
    parts = label_groups(labels, n)
    signed = np.array([volume(surface.positions, welded[f]) for f in parts])
    if not (signed < 0).any():
        return surface
    tri = surface.positions[welded]
    winding = np.array([_winding_about(tri, labels, b, parts[b]) for b in range(n)])
    bounds = ((signed > 0) & (winding == 0)) | ((signed < 0) & (winding == 1))
    if bounds.all():
        return surface
    gone = int((~bounds).sum())
    share = float(np.abs(signed[~bounds]).sum() / signed.sum())
    notes.append(
        f"left out {gone} of {n} closed bodies that add nothing to the solid (they lie inside solid "
        f"material, as a ball in the wall of a hollow box): the pieces would have counted their {share:.2g} "
        "of the volume twice"
    )
    return _without(surface, ~bounds[labels])[0]


def _winding_about(tri: F64, labels: I64, body: int, faces: I64) -> int:
    """How many times the other bodies wind about body ``body``: the signed count of their faces a
    ray up from a point of it passes (a face facing up counts 1, down -1), the majority of three
    points (the centroids of its largest faces, off any other face's edge in the view from below)."""
    others = labels != body
    other = tri[others]
    area = np.linalg.norm(np.cross(tri[faces, 1] - tri[faces, 0], tri[faces, 2] - tri[faces, 0]), axis=1)
    votes = []
    for f in faces[np.argsort(-area, kind="stable")[:3]]:
        q = tri[f].mean(axis=0)
        a, b, c = other[:, 0, :2] - q[:2], other[:, 1, :2] - q[:2], other[:, 2, :2] - q[:2]
        s1 = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
        s2 = b[:, 0] * c[:, 1] - b[:, 1] * c[:, 0]
        s3 = c[:, 0] * a[:, 1] - c[:, 1] * a[:, 0]
        over = ((s1 > 0) & (s2 > 0) & (s3 > 0)) | ((s1 < 0) & (s2 < 0) & (s3 < 0))
        hit = np.flatnonzero(over)
        t = other[hit]
        normal = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        # the height of each face above q (plane through its first corner)
        z = t[:, 0, 2] - (normal[:, 0] * (q[0] - t[:, 0, 0]) + normal[:, 1] * (q[1] - t[:, 0, 1])) / normal[:, 2]
        above = z > q[2]
        votes.append(int(np.sign(normal[above, 2]).sum()))
    return max(set(votes), key=votes.count)


def _fix_folds(surface: Surface, pairs: I64, notes: list[str]) -> Surface:
    """Step 1 for every body that crosses itself."""
    labels = face_bodies(surface.welded_faces())
    same = labels[pairs[:, 0]] == labels[pairs[:, 1]]
    total = abs(volume(surface.positions[surface.weld], surface.faces))
    drop = np.zeros(len(surface.faces), dtype=bool)
    additions: list[_Addition] = []
    budget = _SELF_UNION_FACES  # faces the kernel may unite with themselves, all bodies together
    for body in unique_ints(labels[pairs[same, 0]]):
        faces = np.flatnonzero(labels == body)
        mine = same & (labels[pairs[:, 0]] == body)
        fixed, how = None, "replaced by its union with itself"
        if len(faces) <= budget:
            budget -= len(faces)
            fixed = _self_union(surface, faces)
        if fixed is None:
            fixed, how = (
                _refill(surface, faces, unique_ints(pairs[mine]), REFILL_SHARE * total),
                "refilled where it folds",
            )
        if fixed is not None:
            drop |= fixed[0]
            additions.append(fixed[1])
            after = _Addition.volume_of(fixed[1], surface)
            moved = abs(after - volume(surface.positions, surface.welded_faces()[fixed[0]]))
            notes.append(
                f"a body crossing itself ({int(mine.sum())} intersecting triangle pairs) was {how} "
                f"(the volume moved by {moved / total:.2g} of the whole)"
            )
    return _apply(surface, drop, additions) if additions else surface


def _fix_bodies(surface: Surface, pairs: I64, notes: list[str]) -> Surface:
    """Step 2 for every set of bodies that cross one another."""
    labels = face_bodies(surface.welded_faces())
    other = labels[pairs[:, 0]] != labels[pairs[:, 1]]
    if not other.any():
        return surface
    drop = np.zeros(len(surface.faces), dtype=bool)
    additions: list[_Addition] = []
    for group in _crossing_groups(labels, pairs[other]):
        fixed = _unite(surface, labels, group)
        if fixed is not None:
            drop |= fixed[0]
            additions.append(fixed[1])
            notes.append(f"{len(group)} closed bodies crossing each other were replaced by their union")
    return _apply(surface, drop, additions) if additions else surface


def _crossing_groups(labels: I64, pairs: I64) -> list[I64]:
    """The sets of bodies joined by crossings between them."""
    a, b = labels[pairs[:, 0]], labels[pairs[:, 1]]
    n = int(labels.max()) + 1
    _, comp = components(n, a, b)
    involved = unique_ints(np.concatenate([a, b]))
    return [involved[comp[involved] == c] for c in unique_ints(comp[involved])]


@dataclass
class _Addition:
    """New vertices (numbered after the surface's) and faces, which may also use the surface's vertices."""

    positions: F64
    normals: F64
    uvs: F64
    colors: F64
    weld: I64  # among the new vertices
    faces: I64
    material: I64

    @staticmethod
    def volume_of(add: _Addition, surface: Surface) -> float:
        """The signed volume of the added faces (on the surface's vertices and the added ones)."""
        positions = np.vstack([surface.positions, add.positions])
        weld = np.concatenate([surface.weld, add.weld + len(surface.positions)])
        return volume(positions, weld[add.faces])

    @classmethod
    def of(cls, body: Surface, offset: int) -> _Addition:
        """A surface of its own (a kernel result) as an addition to one of ``offset`` vertices."""
        return cls(
            body.positions, body.normals, body.uvs, body.colors, body.weld, body.faces + offset, body.face_material
        )


def _apply(surface: Surface, drop: npt.NDArray[np.bool_], additions: list[_Addition]) -> Surface:
    """``surface`` less the faces ``drop`` plus every addition (each made against ``surface`` alone:
    its new vertices are renumbered after the ones added before it)."""
    n = len(surface.positions)
    shifted, offset = [], 0
    for add in additions:
        faces = np.where(add.faces >= n, add.faces + offset, add.faces)
        shifted.append(replace(add, faces=faces, weld=add.weld + offset))
        offset += len(add.positions)
    if not shifted:
        return _without(surface, drop)[0]
    merged = _Addition(
        positions=np.vstack([a.positions for a in shifted]),
        normals=np.vstack([a.normals for a in shifted]),
        uvs=np.vstack([a.uvs for a in shifted]),
        colors=np.vstack([a.colors for a in shifted]),
        weld=np.concatenate([a.weld for a in shifted]),
        faces=np.vstack([a.faces for a in shifted]),
        material=np.concatenate([a.material for a in shifted]),
    )
    return _without(surface, drop, merged)[0]


def _without(surface: Surface, drop: npt.NDArray[np.bool_], add: _Addition | None = None) -> tuple[Surface, I64]:
    """``surface`` less the faces ``drop``, plus ``add``; and the indices of the added faces."""
    if add is None:
        kept = replace(surface, faces=surface.faces[~drop], face_material=surface.face_material[~drop])
        return kept, np.zeros(0, dtype=np.int64)
    n = len(surface.positions)
    out = replace(
        surface,
        positions=np.vstack([surface.positions, add.positions]),
        faces=np.vstack([surface.faces[~drop], add.faces]),
        normals=np.vstack([surface.normals, add.normals]),
        uvs=np.vstack([surface.uvs, add.uvs]),
        colors=np.vstack([surface.colors, add.colors]),
        face_material=np.concatenate([surface.face_material[~drop], add.material]),
        weld=np.concatenate([surface.weld, add.weld + n]),
    )
    start = len(surface.faces) - int(drop.sum())
    return out, start + np.arange(len(add.faces))


def _sound(surface: Surface, faces: I64 | None = None) -> bool:
    """Whether the surface (or its faces ``faces``) is closed, wound one way, of positive volume,
    and crosses itself nowhere."""
    welded = surface.welded_faces() if faces is None else surface.weld[surface.faces[faces]]
    t = topology(surface.positions, welded)
    if not (t.closed and t.misoriented_edges == 0 and t.volume > 0):
        return False
    return len(crossing_pairs(surface.positions, welded)) == 0


def _kernel_solid(surface: Surface, parts: list[I64]) -> tuple[list[kernel.Manifold], dict[int, int]]:
    """Each part (face indices of one closed body) as a kernel solid with its attributes."""
    materials = unique_ints(surface.face_material)
    first_id = kernel.reserve_ids(len(materials))
    run_material = {first_id + k: int(m) for k, m in enumerate(materials)}
    return [body_manifold(surface, f, materials, first_id, face_ids=True) for f in parts], run_material


def _self_union(surface: Surface, faces: I64) -> tuple[npt.NDArray[np.bool_], _Addition] | None:
    """The surface with the body ``faces`` replaced by the kernel's union of it with itself, where
    that is sound."""
    try:
        (solid,), run_material = _kernel_solid(surface, [faces])
        union = kernel.union([solid, solid], "uniting a body with itself")
    except Exception:  # the kernel refusing the body is a reason to try the next step, not to fail
        return None
    body = _read_exact(union, surface, run_material)
    if len(body.faces) == 0:
        return None
    body = _apart(_without_specks(body))
    if not _sound(body) or not _far_apart(body):
        return None
    drop = np.zeros(len(surface.faces), dtype=bool)
    drop[faces] = True
    return drop, _Addition.of(body, len(surface.positions))


def _far_apart(body: Surface) -> bool:
    """Whether no two vertices that share no edge lie within ``_PINCH_STEP / 4`` (× the extent) of
    each other: closer ones could be joined when the pieces are written in float32 (SheenChair's
    union left such a pair, and a piece came out with edges of four faces)."""
    welded = body.welded_faces()
    reps = unique_ints(welded)
    extent = float(np.ptp(body.positions[reps], axis=0).max())
    close = near_pairs(body.positions[reps], 0.25 * _PINCH_STEP * extent)
    if len(close) == 0:
        return True
    n = int(reps.max()) + 1
    a, b = reps[close[:, 0]], reps[close[:, 1]]
    edges = welded[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    joined = np.isin(edge_key(a, b, n), edge_key(edges[:, 0], edges[:, 1], n))
    return bool(joined.all())


def _without_specks(body: Surface) -> Surface:
    """The kernel's result less the bodies it split off that hold under ``_SPECK`` of it (the tip of a
    fold: Duck's union left one of 4 triangles and 2e-10 of the volume, a piece no solver can use)."""
    labels = face_bodies(body.welded_faces())
    n = int(labels.max()) + 1 if len(labels) else 0
    if n < 2:
        return body
    parts = label_groups(labels, n)
    sizes = np.array([volume(body.positions, body.welded_faces()[f]) for f in parts])
    small = np.abs(sizes) < _SPECK * float(np.abs(sizes).sum())
    return _without(body, small[labels])[0] if small.any() and not small.all() else body


def _read_exact(result: kernel.Manifold, like: Surface, run_material: dict[int, int]) -> Surface:
    """A kernel result as a surface joined as the kernel joins it (distinct vertices at one position
    stay apart, as where two parts of a union touch at an edge), each triangle corner with the
    attributes of ``like``'s face it lies on at that point (the face id the kernel reports): the
    kernel's own interpolation of a union of coincident copies was seen to give a corner a
    neighbour's texture coordinates."""
    mesh = kernel.read(result)
    props, tri = mesh_arrays(mesh)
    material, _ = run_faces(mesh, run_material, unknown=-1)
    joined = np.arange(len(props), dtype=np.int64)
    joined[np.asarray(mesh.merge_from_vert, dtype=np.int64)] = np.asarray(mesh.merge_to_vert, dtype=np.int64)
    corner = tri.reshape(-1)
    positions = props[joined[corner], :3]
    normals, uvs, colors = props[corner, 3:6], props[corner, 6:8], props[corner, 8:12]
    source = np.repeat(np.asarray(mesh.face_id, dtype=np.int64), 3)
    known = (source >= 0) & (source < len(like.faces))
    a, b, c = (like.faces[source[known], k] for k in range(3))
    weights = _barycentric(like.positions[a], like.positions[b], like.positions[c], positions[known])
    fine = np.isfinite(weights).all(axis=1)
    at = np.flatnonzero(known)[fine]
    w, a, b, c = weights[fine], a[fine], b[fine], c[fine]
    for values, out in ((like.normals, normals), (like.uvs, uvs), (like.colors, colors)):
        out[at] = w[:, :1] * values[a] + w[:, 1:2] * values[b] + w[:, 2:] * values[c]
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)
    # corners of one kernel vertex are one vertex of the surface
    _, first = np.unique(joined[corner], return_index=True)
    weld = first[np.searchsorted(unique_ints(joined[corner]), joined[corner])]
    return replace(
        like,
        positions=positions,
        faces=np.arange(len(corner), dtype=np.int64).reshape(-1, 3),
        normals=normals,
        uvs=uvs,
        colors=colors,
        face_material=material,
        weld=weld.astype(np.int64),
        notes=list(like.notes),
    )


def _barycentric(a: F64, b: F64, c: F64, p: F64) -> F64:
    """(k, 3) barycentric coordinates of the points p in the triangles (a, b, c) (rows; nan where the
    triangle has no area)."""
    v0, v1, v2 = b - a, c - a, p - a
    d00, d01, d11 = (v0 * v0).sum(1), (v0 * v1).sum(1), (v1 * v1).sum(1)
    d20, d21 = (v2 * v0).sum(1), (v2 * v1).sum(1)
    den = d00 * d11 - d01 * d01
    with np.errstate(divide="ignore", invalid="ignore"):
        v = (d11 * d20 - d01 * d21) / den
        w = (d00 * d21 - d01 * d20) / den
    return np.stack([1 - v - w, v, w], axis=1)


def _apart(body: Surface) -> Surface:
    """Distinct vertices at one position (where two parts of a union touch) moved a step towards
    the middle of their own neighbours, so that a weld by position (a float32 file, an importer)
    cannot join what the kernel keeps apart. (The caller checks that this crosses nothing.)"""
    classes = weld_by_position(body.positions)
    reps = unique_ints(body.welded_faces())
    counts = np.bincount(classes[reps], minlength=len(body.positions))
    pinched = reps[counts[classes[reps]] > 1]
    if len(pinched) == 0:
        return body
    welded = body.welded_faces()
    step = _PINCH_STEP * float(np.ptp(body.positions[reps], axis=0).max())
    positions = body.positions.copy()
    for v in pinched:
        ring = unique_ints(welded[(welded == v).any(axis=1)])
        toward = body.positions[ring[ring != v]].mean(axis=0) - body.positions[v]
        length = float(np.linalg.norm(toward))
        if length > 0:
            positions[v] += toward * min(step / length, 0.25)
    return replace(body, positions=positions[body.weld])


def _refill(
    surface: Surface, faces: I64, crossing: I64, allowed: float
) -> tuple[npt.NDArray[np.bool_], _Addition] | None:
    """The surface with the crossing triangles of the body ``faces`` (and a few rings around them)
    taken out and the holes closed again, where that is sound and moves at most ``allowed`` volume."""
    welded = surface.welded_faces()
    before = volume(surface.positions, welded[faces])
    in_body = np.zeros(len(surface.faces), dtype=bool)
    in_body[faces] = True
    region = np.zeros(len(surface.faces), dtype=bool)
    region[crossing] = True
    for rings in range(max(_REFILL_RINGS) + 1):
        if rings:
            touched = np.zeros(len(surface.positions), dtype=bool)
            touched[welded[region]] = True
            region |= in_body & touched[welded].any(axis=1)
        if rings not in _REFILL_RINGS:
            continue
        rest = in_body & ~region
        fills = _close(surface, np.flatnonzero(rest))
        if fills is None:
            continue
        candidate, added = _without(surface, region, fills)
        body = np.concatenate([np.flatnonzero(rest[~region]), added])
        after = volume(candidate.positions, candidate.welded_faces()[body])
        if abs(after - before) <= allowed and _sound(candidate, body):
            return region, fills
    return None


def _close(surface: Surface, rest: I64) -> _Addition | None:
    """What closes the holes of the faces ``rest``: a fan from each rim's centroid (a new vertex with
    the rim's mean attributes), or where that fan crosses the faces, a fill in the rim's plane."""
    welded = surface.welded_faces()[rest]
    loops = boundary_loops(welded)
    if not loops:
        return None
    n = len(surface.positions)
    edges = {(int(a), int(b)) for a, b in welded[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2).tolist()}
    fans: list[I64] = []
    tris: list[I64] = []
    for loop in loops:
        fan = np.stack([np.roll(loop, -1), loop, np.full(len(loop), n + len(fans))], axis=1)
        points = np.vstack([surface.positions, np.zeros((len(fans), 3)), surface.positions[loop].mean(axis=0)[None]])
        if not _crosses(points, welded, fan):
            fans.append(loop)
            tris.append(fan)
            continue
        flat = flat_fill(surface.positions, loop, edges)
        if flat is None:
            return None
        tris.append(flat)

    def mean(values: F64) -> F64:
        return np.array([values[lp].mean(axis=0) for lp in fans]).reshape(len(fans), values.shape[1])

    out = np.vstack(tris)
    return _Addition(
        positions=mean(surface.positions),
        normals=mean(surface.normals),
        uvs=mean(surface.uvs),
        colors=mean(surface.colors),
        weld=np.arange(len(fans), dtype=np.int64),
        faces=out,
        material=np.full(len(out), dominant(surface.face_material[rest]), dtype=np.int64),
    )


def _crosses(positions: F64, faces: I64, new: I64) -> bool:
    """Whether a triangle of ``new`` crosses one of ``faces`` or another of ``new`` (only the faces
    whose boxes meet the new ones' box are looked at)."""
    tri = positions[faces]
    lo, hi = positions[new].min(axis=(0, 1)), positions[new].max(axis=(0, 1))
    near = np.all((tri.max(axis=1) >= lo) & (tri.min(axis=1) <= hi), axis=1)
    candidates = np.vstack([faces[near], new])
    pairs = crossing_pairs(positions, candidates)
    return bool((pairs >= int(near.sum())).any())


def _unite(surface: Surface, labels: I64, group: I64) -> tuple[npt.NDArray[np.bool_], _Addition] | None:
    """The surface with the bodies ``group`` replaced by the union of the outward ones less the
    inward ones (cavities), where that is sound."""
    parts = label_groups(labels, int(labels.max()) + 1)
    chosen = [parts[int(b)] for b in group]
    signs = [volume(surface.positions[surface.weld], surface.faces[f]) for f in chosen]
    outward = [f for f, v in zip(chosen, signs, strict=True) if v > 0]
    inward = [f for f, v in zip(chosen, signs, strict=True) if v < 0]
    if not outward:
        return None
    turned = replace(surface, faces=surface.faces.copy())
    for f in inward:
        turned.faces[f] = turned.faces[f][:, ::-1]
    try:
        solids, run_material = _kernel_solid(turned, outward + inward)
        result = kernel.union(solids[: len(outward)], "uniting bodies that cross")
        if inward:
            result = kernel.subtract(result, solids[len(outward) :], "cutting cavities out of bodies that cross")
    except Exception:  # as in _self_union: the next step decides
        return None
    body = _read_exact(result, surface, run_material)
    if len(body.faces) == 0:
        return None
    body = _apart(body)
    if not _sound(body) or not _far_apart(body):
        return None
    return np.isin(labels, group), _Addition.of(body, len(surface.positions))


def _leave_out(surface: Surface, pairs: I64, notes: list[str]) -> Surface:
    """Step 4: the bodies that still cross left out, smallest first, or the refusal."""
    welded = surface.welded_faces()
    labels = face_bodies(welded)
    n = int(labels.max()) + 1
    parts = label_groups(labels, n)
    body_volume = np.array([abs(volume(surface.positions[surface.weld], surface.faces[f])) for f in parts])
    total = float(body_volume.sum()) or 1.0
    involved = unique_ints(labels[pairs.ravel()])
    left = set()
    remaining = pairs
    for body in involved[np.argsort(body_volume[involved], kind="stable")]:
        if not len(remaining):
            break
        if not ((labels[remaining[:, 0]] == body) | (labels[remaining[:, 1]] == body)).any():
            continue
        left.add(int(body))
        keep = ~np.isin(labels[remaining[:, 0]], list(left)) & ~np.isin(labels[remaining[:, 1]], list(left))
        remaining = remaining[keep]
    share = float(body_volume[list(left)].sum()) / total
    if len(remaining) or share > SELF_CROSSING_SHARE:
        bodies = len(involved)
        share_all = float(body_volume[involved].sum()) / total
        raise SelfIntersectingError(
            f"mesh crosses itself: {len(pairs)} intersecting triangle pair{'s' if len(pairs) != 1 else ''} in "
            f"{bodies} bod{'y' if bodies == 1 else 'ies'} holding {share_all:.0%} of the volume, which neither "
            "their exact union nor a local refill resolves (the pieces would overlap there); fix the mesh where "
            "its surface passes through itself",
            intersecting_pairs=int(len(pairs)),
            bodies=bodies,
            volume_share=share_all,
        )
    drop = np.isin(labels, sorted(left))
    notes.append(
        f"left out {len(left)} of {n} bod{'y' if n == 1 else 'ies'} crossing "
        f"{'itself' if len(left) == 1 else 'themselves'} or each other ({len(pairs)} intersecting triangle "
        f"pairs, {share:.2g} of the volume)"
    )
    return _without(surface, drop)[0]

"""Writes the generated example meshes of this folder: ``rock.glb`` and ``open-box.stl``.

``rock.glb`` is a closed, lumpy rock about a metre across (an icosphere whose vertices are pushed
in and out by a fixed random field), so masses in the manifest come out in plausible kilograms.
``open-box.stl`` is a half-metre box with one triangle missing: the input a user meets most, one
that ``repair`` closes. Run from the repository root: ``.venv/bin/python examples/make_examples.py``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

HERE = Path(__file__).resolve().parent


def rock(seed: int = 7) -> trimesh.Trimesh:
    """A closed rock: each vertex of a subdivided icosphere moved along its direction by a sum of
    a few random low-frequency waves (smooth, so no face folds over)."""
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    rng = np.random.default_rng(seed)
    directions = sphere.vertices / np.linalg.norm(sphere.vertices, axis=1, keepdims=True)
    bump = np.zeros(len(directions))
    for _ in range(6):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        bump += rng.uniform(0.03, 0.08) * np.sin(rng.uniform(2.0, 4.0) * directions @ axis + rng.uniform(0, 6.3))
    vertices = directions * (0.5 + bump)[:, None] * np.array([1.2, 0.8, 1.0])
    mesh = trimesh.Trimesh(vertices, sphere.faces, process=False)
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.tile([128, 118, 104, 255], (len(vertices), 1)))
    return mesh


def open_box() -> trimesh.Trimesh:
    """A closed box less one triangle: a hole of 3 boundary edges."""
    box = trimesh.creation.box(extents=(0.5, 0.5, 0.5))
    return trimesh.Trimesh(box.vertices, box.faces[1:], process=False)


def main() -> None:
    for name, mesh in (("rock.glb", rock()), ("open-box.stl", open_box())):
        data = mesh.export(file_type=name.rsplit(".", 1)[1])
        assert isinstance(data, bytes)
        (HERE / name).write_bytes(data)


if __name__ == "__main__":
    main()

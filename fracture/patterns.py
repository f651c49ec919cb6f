"""Built-in fracture patterns: stored, reusable site sets in a unit frame.

The thesis's idea: artists make a few fracture patterns instead of
pre-fractured models, then place them on any mesh by point, scale and
rotation. Each pattern is generated once from its own fixed seed, so it is the
same set of points in every request, process and release.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cache

import numpy as np

from .model import F64


@dataclass(frozen=True)
class Pattern:
    name: str
    description: str
    build: Callable[[np.random.Generator], F64]

    @property
    def points(self) -> F64:
        return _points(self.name)

    def describe(self) -> dict[str, object]:
        pts = self.points
        return {
            "name": self.name,
            "description": self.description,
            "sites": len(pts),
            "extent": [round(float(x), 6) for x in np.abs(pts).max(axis=0)],
        }


def _shatter(rng: np.random.Generator) -> F64:
    # Concentric shells: many small shards near the hit at the origin, few large ones outside.
    shells = [(0.06, 8), (0.18, 14), (0.4, 16), (0.75, 12), (1.0, 8)]
    pts = [np.zeros((1, 3))]
    for radius, count in shells:
        d = rng.normal(size=(count, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        pts.append(d * radius * rng.uniform(0.85, 1.15, size=(count, 1)))
    return np.vstack(pts)


def _splinter(rng: np.random.Generator) -> F64:
    # Sites on a tight hexagonal lattice across the grain (x, y), sparse along it (z):
    # the Voronoi cells come out long and thin along z, like splintered wood.
    pts = []
    for i in range(-3, 4):
        for j in range(-3, 4):
            x = (i + 0.5 * (j % 2)) * 0.28
            y = j * 0.28 * np.sqrt(3) / 2
            if x * x + y * y > 1.0:
                continue
            for k in range(3):
                z = (k - 1) * 0.9 + rng.uniform(-0.25, 0.25)
                pts.append((x + rng.uniform(-0.05, 0.05), y + rng.uniform(-0.05, 0.05), z))
    return np.asarray(pts, dtype=np.float64)


def _chunks(rng: np.random.Generator) -> F64:
    # A jittered 3×3×3 grid: blocky, similar-sized chunks, like stone.
    g = np.linspace(-0.67, 0.67, 3)
    base = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    return base + rng.uniform(-0.18, 0.18, size=base.shape)


def _slabs(rng: np.random.Generator) -> F64:
    # Layers along y with a few sites each: plates, like slate or a cracked floor.
    pts = []
    for layer, y in enumerate(np.linspace(-0.8, 0.8, 5)):
        for _ in range(4 + layer % 2):
            pts.append((rng.uniform(-0.9, 0.9), y + rng.uniform(-0.04, 0.04), rng.uniform(-0.9, 0.9)))
    return np.asarray(pts, dtype=np.float64)


PATTERNS: dict[str, Pattern] = {
    p.name: p
    for p in (
        Pattern("shatter", "radial shards around the placement point (glass, ceramics, impacts)", _shatter),
        Pattern("splinter", "long thin pieces along the pattern's z axis (wood, bone)", _splinter),
        Pattern("chunks", "blocky, similar-sized chunks (stone, concrete)", _chunks),
        Pattern("slabs", "plates stacked along the pattern's y axis (slate, floors)", _slabs),
    )
}


@cache
def _points(name: str) -> F64:
    seed = sum(ord(c) * 131**i for i, c in enumerate(name)) % (2**32)
    pts = PATTERNS[name].build(np.random.default_rng(seed))
    pts.setflags(write=False)
    return pts

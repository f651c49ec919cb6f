"""Tolerances, in one place (relative to the mesh's largest extent unless said otherwise)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Tolerances:
    #: vertices closer than this (× extent) are one position: glTF seam copies differ by ~1e-16
    weld: float = 1e-9
    #: |volume| below this × extent³ is "no volume"
    zero_volume: float = 1e-12
    #: cut triangles whose centroid is within this (× extent) of a cell plane lie on it
    on_plane: float = 1e-6
    #: pieces whose volume is below this × input volume are numerical dust and dropped
    dust_volume: float = 1e-12
    #: padding of the Voronoi bounding box around mesh and sites (× extent)
    box_pad: float = 0.05
    #: a piece's vertex lies at most this far outside its collider (× the piece's largest extent),
    #: read back from the float32 GLB; the colliders are built to hold them exactly, up to rounding
    collider: float = 1e-5


TOL = Tolerances()

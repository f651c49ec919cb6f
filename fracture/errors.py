"""The engine's typed error hierarchy.

Every failure the engine can report is one of these classes. Each carries a
stable machine-readable ``code`` (the service maps it to a problem+json ``type``
and an HTTP status exactly once, in ``service/problems.py``), a human message
that says what is wrong, and a ``details`` dict with the counts behind it.

    FractureError
    ├── InputError                 the caller's input is unusable
    │   ├── OptionsError           an option is unknown or out of range
    │   ├── UnsupportedFormatError the bytes are not a format we read
    │   ├── UnreadableFileError    a known format, but truncated or inconsistent
    │   ├── UnsupportedFeatureError a valid file using something we cannot decode (Draco…)
    │   ├── NoMeshError            a valid file with no triangles in it
    │   ├── TooLargeError          over the triangle limit
    │   └── MeshError              triangles, but not a closed solid
    │       ├── NonFiniteError     NaN / Inf coordinates, or beyond ±1e15
    │       ├── NotClosedError     open boundary edges (holes)
    │       ├── NonManifoldError   edges shared by more than two faces
    │       ├── InsideOutError     negative volume (inverted winding)
    │       ├── ZeroVolumeError    flat or empty solid
    │       └── SelfIntersectingError the surface crosses itself (or repair's fills would cross it)
    └── EngineError                our fault: a geometry kernel failure
"""

from __future__ import annotations

from typing import Any


class FractureError(Exception):
    """Base of every error the engine raises on purpose."""

    code = "fracture-error"

    def __init__(self, message: str, **details: Any) -> None:
        super().__init__(message)
        self.message = message
        self.details: dict[str, Any] = details

    def to_dict(self) -> dict[str, Any]:
        return {"code": self.code, "message": self.message, "details": self.details}


class InputError(FractureError):
    code = "invalid-input"


class OptionsError(InputError):
    code = "invalid-options"


class UnsupportedFormatError(InputError):
    code = "unsupported-format"


class UnreadableFileError(InputError):
    code = "unreadable-file"


class UnsupportedFeatureError(InputError):
    code = "unsupported-feature"


class NoMeshError(InputError):
    code = "no-mesh"


class TooLargeError(InputError):
    code = "too-large"


class MeshError(InputError):
    code = "invalid-mesh"


class NonFiniteError(MeshError):
    code = "non-finite-coordinates"


class NotClosedError(MeshError):
    code = "mesh-not-closed"


class NonManifoldError(MeshError):
    code = "mesh-not-manifold"


class InsideOutError(MeshError):
    code = "mesh-inside-out"


class ZeroVolumeError(MeshError):
    code = "zero-volume"


class SelfIntersectingError(MeshError):
    """The surface passes through itself (as loaded, or where repair's fills would cross it) in a
    way that is neither resolved nor small enough to leave out: no exact solid to cut."""

    code = "mesh-self-intersecting"


class EngineError(FractureError):
    code = "engine-error"

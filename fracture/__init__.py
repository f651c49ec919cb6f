"""fracture: Voronoi fracture of meshes into closed, attribute-preserving pieces.

A pure library: bytes or arrays in, bytes out, no environment, network or globals.

    >>> import fracture
    >>> result = fracture.fracture("rock.glb", {"pieces": 24, "seed": 7})
    >>> result.write_zip("rock-pieces.zip")

Importing the package loads only the options; the engine's modules (manifold3d, numpy stages,
the glTF reader) load on first use of ``fracture.fracture`` and the rest, so a tool that only
validates options, or the service's web process, does not pay for them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

__version__ = "0.2.0"
#: part of every job's content hash: bump when the output bytes may change
ENGINE_VERSION = __version__

from .options import FractureOptions, parse_options  # noqa: E402

if TYPE_CHECKING:
    from .patterns import PATTERNS
    from .pipeline import STAGES, FractureResult, fracture, inspect
    from .validate import Limits

#: name -> the module that defines it, imported on first access
_LAZY = {
    "PATTERNS": "patterns",
    "STAGES": "pipeline",
    "FractureResult": "pipeline",
    "fracture": "pipeline",
    "inspect": "pipeline",
    "Limits": "validate",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        from importlib import import_module

        value = getattr(import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "ENGINE_VERSION",
    "PATTERNS",
    "STAGES",
    "FractureOptions",
    "FractureResult",
    "Limits",
    "fracture",
    "inspect",
    "parse_options",
]

"""fracture: Voronoi fracture of meshes into closed, attribute-preserving pieces.

A pure library: bytes or arrays in, bytes out, no environment, network or globals.

    >>> import fracture
    >>> result = fracture.fracture("rock.glb", {"pieces": 24, "seed": 7})
    >>> result.write_zip("rock-pieces.zip")
"""

from __future__ import annotations

__version__ = "0.1.0"
#: part of every job's content hash: bump when the output bytes may change
ENGINE_VERSION = __version__

from .options import FractureOptions, parse_options  # noqa: E402
from .patterns import PATTERNS  # noqa: E402
from .pipeline import STAGES, FractureResult, fracture, inspect  # noqa: E402
from .validate import Limits  # noqa: E402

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

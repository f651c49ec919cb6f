"""Python SDK for the fracture service: Voronoi fracture of glTF meshes into destructible pieces.

Example::

    from fracture_client import FractureClient

    with FractureClient() as client:                      # $FRACTURE_URL, $FRACTURE_API_KEY
        result = client.fracture("rock.glb", pieces=24, seed=7)
        result.save("build/rock")
        for piece in result.manifest.pieces:
            print(piece.id, piece.mass, piece.centroid, [n.id for n in piece.neighbours])

The same methods exist on :class:`AsyncFractureClient` as coroutines. Errors are typed (see
``fracture_client._exceptions`` for the tree): catch :class:`FractureAPIError` for all of them.
"""

from ._client import AsyncFractureClient, FractureClient
from ._exceptions import (
    APIConnectionError,
    APIResponseValidationError,
    APIStatusError,
    APITimeoutError,
    AuthenticationError,
    BadRequestError,
    DownloadIntegrityError,
    FractureAPIError,
    FractureClientError,
    InternalServerError,
    InvalidMeshError,
    InvalidOptionsError,
    JobCancelledError,
    JobFailedError,
    MeshInsideOutError,
    MeshNotClosedError,
    MeshNotManifoldError,
    MissingDependencyError,
    NoMeshError,
    NonFiniteCoordinatesError,
    NotFoundError,
    NotReadyError,
    PayloadTooLargeError,
    QueueFullError,
    RateLimitError,
    ServiceUnavailableError,
    TooLargeError,
    UnprocessableEntityError,
    UnreadableFileError,
    UnsupportedFeatureError,
    UnsupportedFileError,
    UnsupportedFormatError,
    WaitTimeoutError,
    ZeroVolumeError,
)
from ._jobs import AsyncJob, Job
from ._models import (
    Bounds,
    EngineInfo,
    ExplicitSites,
    FractureOptions,
    ImpactSites,
    InputInfo,
    InteriorOptions,
    JobState,
    Manifest,
    ManifestInput,
    Neighbour,
    OutputOptions,
    PatternSites,
    Piece,
    ResultSummary,
    SimplifyOptions,
    SiteOptions,
    Totals,
    UniformSites,
)
from ._result import FractureResult
from ._version import __version__

__all__ = [
    "APIConnectionError",
    "APIResponseValidationError",
    "APIStatusError",
    "APITimeoutError",
    "AsyncFractureClient",
    "AsyncJob",
    "AuthenticationError",
    "BadRequestError",
    "Bounds",
    "DownloadIntegrityError",
    "EngineInfo",
    "ExplicitSites",
    "FractureAPIError",
    "FractureClient",
    "FractureClientError",
    "FractureOptions",
    "FractureResult",
    "ImpactSites",
    "InputInfo",
    "InteriorOptions",
    "InternalServerError",
    "InvalidMeshError",
    "InvalidOptionsError",
    "Job",
    "JobCancelledError",
    "JobFailedError",
    "JobState",
    "Manifest",
    "ManifestInput",
    "MeshInsideOutError",
    "MeshNotClosedError",
    "MeshNotManifoldError",
    "MissingDependencyError",
    "Neighbour",
    "NoMeshError",
    "NonFiniteCoordinatesError",
    "NotFoundError",
    "NotReadyError",
    "OutputOptions",
    "PatternSites",
    "PayloadTooLargeError",
    "Piece",
    "QueueFullError",
    "RateLimitError",
    "ResultSummary",
    "ServiceUnavailableError",
    "SimplifyOptions",
    "SiteOptions",
    "TooLargeError",
    "Totals",
    "UniformSites",
    "UnprocessableEntityError",
    "UnreadableFileError",
    "UnsupportedFeatureError",
    "UnsupportedFileError",
    "UnsupportedFormatError",
    "WaitTimeoutError",
    "ZeroVolumeError",
    "__version__",
]

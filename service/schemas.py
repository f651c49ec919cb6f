"""Response models (they document the API) and the job resource built from a ``Job``."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from fracture.options import FractureOptions, NoiseOptions, SavedPattern

from .jobs.model import Job
from .logs import request_id_var
from .problems import problem_dict

#: where the OpenAPI document keeps the schemas below and those they refer to
REF_TEMPLATE = "#/components/schemas/{model}"

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
BoundsOut = Annotated[list[Vec3], Field(min_length=2, max_length=2, description="[[min x, y, z], [max x, y, z]]")]


class JobInputOut(BaseModel):
    filename: str | None = Field(description="the client's file name, for display only")
    bytes: int
    format: str = Field(examples=["glb"])


class JobResultOut(BaseModel):
    pieces: int
    bytes: int = Field(description="size of the result zip")
    etag: str = Field(description="the result zip's ETag: its quoted sha256")
    triangles: int
    volume: float | None


class JobLinks(BaseModel):
    self: str
    result: str
    manifest: str
    preview: str
    scene: str
    events: str


class JobResource(BaseModel):
    id: str = Field(description="sha256 of the upload, the canonical options JSON and the engine version")
    status: Literal["queued", "running", "succeeded", "failed", "cancelled"]
    progress: float = Field(ge=0, le=1)
    stage: str | None
    created_at: str
    started_at: str | None
    finished_at: str | None
    options: dict[str, Any] = Field(description="the canonical options the job runs with (all defaults filled in)")
    input: JobInputOut
    error: dict[str, Any] | None = Field(description="a problem object (see the Problem schema)")
    result: JobResultOut | None
    links: JobLinks


class Neighbour(BaseModel):
    """A bond: a piece touching this one across a crack (Blast's support graph)."""

    id: int
    area: float = Field(description="the contact's area (the same in the neighbour's entry)")
    normal: Vec3 = Field(description="unit, area-weighted normal of the contact, from this piece to the neighbour")
    centroid: Vec3 = Field(description="the contact's area centroid (the same in the neighbour's entry)")


class CollisionHull(BaseModel):
    """One convex hull of a piece's collider (its mesh is in the piece's GLB, referenced by the
    physics extension)."""

    vertices: int
    volume: float


class PieceCollision(BaseModel):
    hulls: list[CollisionHull]
    convexity: float = Field(description="the piece's volume / its convex hull's volume (1: convex)")


class ManifestUnits(BaseModel):
    length: Literal["m"] = "m"
    mass: Literal["kg"] = "kg"


class ManifestCollision(BaseModel):
    tolerance: float = Field(description="every piece vertex lies within this × the piece's extent of its collider")


class ManifestPiece(BaseModel):
    id: int
    file: str = Field(description="the piece's GLB in the zip", examples=["pieces/piece_0000.glb"])
    cell: int = Field(description="the Voronoi cell it came from (several islands may share one)")
    site: Vec3
    volume: float
    mass: float = Field(description="volume × density")
    centroid: Vec3
    offset: Vec3 = Field(description="where to place the piece's GLB (its origin is the centroid)")
    bounds: BoundsOut
    inertia: list[Vec3] = Field(min_length=3, max_length=3, description="3×3 tensor about the centroid")
    surface_area: float
    interior_area: float
    triangles: int
    neighbours: list[Neighbour]
    collision: PieceCollision | None = Field(description="the piece's collider (null: collision.mode none)")
    principal_moments: Vec3 = Field(description="the inertia's eigenvalues, ascending (kg m²)")
    principal_axes: list[float] = Field(
        min_length=4, max_length=4, description="the inertia's orientation: a unit quaternion x, y, z, w"
    )
    # levels (the chunk hierarchy; fracture/levels.py): ids run level by level, each parent's
    # children in order, a parent's id below its children's
    level: int = Field(ge=1, description="fracture level: 1 for the first fracture, 2 for its pieces' pieces, …")
    parent: int | None = Field(description="the id of the piece this one was cut from (null at level 1)")
    children: list[int] = Field(description="the ids of the pieces cut from this one by the next level")


class ManifestEngine(BaseModel):
    name: str
    version: str


class ManifestInput(BaseModel):
    format: str
    triangles: int
    vertices: int
    volume: float
    bounds: BoundsOut
    materials: int
    has_uvs: bool
    has_colors: bool


class ManifestTotals(BaseModel):
    pieces: int = Field(description="pieces over all levels")
    volume: float = Field(description="the first level's pieces' volume (each level's adds up to it)")
    volume_relative_error: float
    triangles: int


class ManifestFiles(BaseModel):
    scene: str | None
    preview: str | None


class Manifest(BaseModel):
    """``manifest.json`` of a result (what ``fracture.pipeline.manifest_of`` writes)."""

    engine: ManifestEngine
    options: FractureOptions
    units: ManifestUnits
    density: float = Field(description="kg/m³, as the options gave it")
    collision: ManifestCollision | None
    input: ManifestInput
    notes: list[str]
    totals: ManifestTotals
    files: ManifestFiles
    pieces: list[ManifestPiece]


def document_payloads(schemas: dict[str, Any]) -> None:
    """Put the options and manifest schemas into the OpenAPI ``components.schemas`` and type
    ``JobResource.options`` with them; the options schema is the engine's own model, so the
    document cannot drift from what the service accepts (``JobResource`` keeps a plain dict
    so that serving a job never re-validates its stored options)."""
    manifest = Manifest.model_json_schema(ref_template=REF_TEMPLATE)
    schemas.update(manifest.pop("$defs"))
    schemas["Manifest"] = manifest
    options = schemas["JobResource"]["properties"]["options"]
    schemas["JobResource"]["properties"]["options"] = {
        "$ref": REF_TEMPLATE.format(model="FractureOptions"),
        "description": options.get("description", ""),
    }
    pattern = SavedPattern.model_json_schema(ref_template=REF_TEMPLATE)
    schemas.update(pattern.pop("$defs", {}))
    schemas["SavedPattern"] = pattern
    for name in ("OptionsInfo",):  # the engine's options model, by reference, as everywhere else
        if name in schemas:
            schemas[name]["properties"]["defaults"] = {"$ref": REF_TEMPLATE.format(model="FractureOptions")}


class PatternOut(BaseModel):
    """A pattern as ``GET /v1/patterns`` lists it: built-in (by ``name``) or saved (by ``id``)."""

    model_config = ConfigDict(extra="allow", json_schema_extra={"additionalProperties": True})

    kind: Literal["builtin", "saved"]
    id: str | None = Field(description="a saved pattern's id (its content hash); null for a built-in one")
    name: str | None = Field(description="the built-in pattern's name, or the saved one's display name")
    description: str
    sites: int = Field(description="number of sites (a parametric pattern: with its default params)")
    extent: list[float] = Field(description="the sites' largest |x|, |y|, |z|, pattern units")
    saved_at: str | None = None


class PatternList(BaseModel):
    patterns: list[PatternOut] = Field(description="the built-in patterns, then the saved ones, newest first")


class SavedPatternOut(BaseModel):
    """A saved pattern: what was saved, with its id. Use it as ``sites: {"mode": "pattern", "name": <id>}``."""

    kind: Literal["saved"]
    id: str = Field(description="sha256 of the pattern's sites and noise: the same pattern saved twice is one id")
    name: str | None
    description: str
    sites: list[Vec3] = Field(description="the sites, pattern units (about ±1)")
    noise: NoiseOptions | None
    saved_at: str


class ServiceLimits(BaseModel):
    max_pieces: int = Field(description="pieces (sites) of one job, and of each level")
    max_triangles: int = Field(description="triangles of an input mesh, counting every node instance")
    max_upload_bytes: int
    max_levels: int = Field(description="levels of fracture below the first")
    max_saved_pattern_sites: int
    max_pieces_total: int = Field(description="pieces of one job over all its levels")


class OptionsInfo(BaseModel):
    """What a client needs to build options: their schema, their defaults and this server's limits."""

    options_schema: dict[str, Any] = Field(alias="schema", description="JSON Schema of the options (self-contained)")
    defaults: dict[str, Any] = Field(description="the options with every default filled in")
    limits: ServiceLimits


class Health(BaseModel):
    status: Literal["ok"]
    version: str
    engine_version: str


class Readiness(BaseModel):
    status: Literal["ready", "not-ready"]
    checks: dict[str, bool]


def job_resource(job: Job) -> dict[str, Any]:
    base = f"/v1/fractures/{job.id}"
    error = None
    if job.error is not None:
        # a Problem like every other: the worker made it outside any request, so it carries the id of
        # the request that reports it (the one to look up in the logs)
        error = {
            **problem_dict(job.error.code, job.error.message, job.error.details),
            "request_id": request_id_var.get(),
        }
    result = None
    if job.result is not None and job.status == "succeeded":
        r = job.result
        result = {
            "pieces": r.pieces,
            "bytes": r.bytes,
            "etag": r.etag,
            "triangles": r.triangles,
            "volume": r.volume,
        }
    return {
        "id": job.id,
        "status": job.status,
        "progress": round(job.progress, 4),
        "stage": job.stage,
        "created_at": job.created_at,
        "started_at": job.started_at,
        "finished_at": job.finished_at,
        "options": job.options,
        "input": {"filename": job.input.filename, "bytes": job.input.bytes, "format": job.input.format},
        "error": error,
        "result": result,
        "links": {
            "self": base,
            "result": f"{base}/result",
            "manifest": f"{base}/manifest",
            "preview": f"{base}/preview.png",
            "scene": f"{base}/scene.glb",
            "events": f"{base}/events",
        },
    }

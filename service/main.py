"""Builds the FastAPI app: ``create_app(settings)``."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware

from . import __version__
from .config import Settings
from .jobs.backend import JobBackend, make_backend
from .metrics import Metrics
from .middleware import RequestContext
from .problems import Problem, install_handlers, problem_responses
from .routes import fractures, health, options, patterns, web
from .schemas import document_payloads

DESCRIPTION = """Voronoi fracture of glTF/GLB (and OBJ/STL/PLY) meshes into closed pieces.

Submit a mesh to `POST /v1/fractures`; the job id is the content hash of the upload, the
canonical options and the engine version, so the same submission is computed once. Errors are
`application/problem+json` with a stable `type` (`/problems/<code>`).
"""


def create_app(settings: Settings, backend: JobBackend | None = None) -> FastAPI:
    """The app; the backend (workers, store) starts with the app's lifespan, not here."""
    metrics = Metrics()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if app.state.backend is None:
            app.state.backend = make_backend(settings, metrics)
        await app.state.backend.start()
        watcher = asyncio.create_task(metrics.watch_loop(), name="fracture-loop-lag")
        try:
            yield
        finally:
            watcher.cancel()
            await app.state.backend.stop()

    app = FastAPI(
        title="fracture",
        version=__version__,
        description=DESCRIPTION,
        lifespan=lifespan,
        docs_url=None,
        redoc_url=None,
        # operation ids are the handler names: submit, get_job, get_result, …
        generate_unique_id_function=lambda route: route.name,
    )
    app.state.settings = settings
    app.state.metrics = metrics
    app.state.backend = backend
    install_handlers(app)
    app.include_router(fractures.router)
    app.include_router(patterns.router)
    app.include_router(options.router)
    app.include_router(health.router)
    app.include_router(web.router)
    web.mount_static(app)
    if settings.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origins,
            allow_methods=["GET", "HEAD", "POST", "DELETE", "OPTIONS"],
            allow_headers=["Authorization", "Content-Type", "Prefer", "If-None-Match", "X-Request-ID"],
            expose_headers=["Location", "ETag", "Retry-After", "X-Request-ID", "Preference-Applied"],
            max_age=600,
        )
    app.add_middleware(RequestContext, metrics=metrics)
    _document_problems(app)
    return app


def _document_problems(app: FastAPI) -> None:
    """Add the Problem, options and manifest schemas to the OpenAPI components, and declare
    FastAPI's own validation errors (422) as the problems they are answered with."""
    build = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = build()
            schemas = schema.setdefault("components", {}).setdefault("schemas", {})
            schemas["Problem"] = Problem.model_json_schema()
            document_payloads(schemas)
            for ops in schema["paths"].values():
                for op in ops.values():
                    response = op.get("responses", {}).get("422", {})
                    if "HTTPValidationError" in str(response.get("content", "")):
                        op["responses"]["422"] = problem_responses(422)[422]
            for name in ("HTTPValidationError", "ValidationError"):
                schemas.pop(name, None)
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]

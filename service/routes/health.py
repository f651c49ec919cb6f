"""Liveness, readiness and Prometheus metrics."""

from __future__ import annotations

from fastapi import APIRouter, Response
from fastapi.responses import JSONResponse
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

import fracture

from .. import __version__
from ..deps import BackendDep, MetricsDep, call
from ..problems import problem_response, problem_responses
from ..schemas import Health, Readiness

router = APIRouter(tags=["operations"])


@router.get("/healthz", response_model=Health, summary="Liveness: the process answers")
async def healthz() -> dict[str, str]:
    return {"status": "ok", "version": __version__, "engine_version": fracture.ENGINE_VERSION}


@router.get(
    "/readyz",
    response_model=Readiness,
    summary="Readiness: workers, store and cache usable",
    responses=problem_responses(503),
)
async def readyz(backend: BackendDep) -> Response:
    checks = await call(backend, backend.readiness)
    if all(checks.values()):
        return JSONResponse({"status": "ready", "checks": checks})
    failing = ", ".join(name for name, ok in checks.items() if not ok)
    return problem_response(
        "service-unavailable", f"not ready: {failing}", {"checks": checks}, headers={"Retry-After": "2"}
    )


@router.get(
    "/metrics",
    response_class=Response,
    summary="Prometheus metrics",
    responses={
        200: {
            "description": "Prometheus text format",
            "content": {"text/plain": {"schema": {"type": "string"}}},
        }
    },
)
async def metrics(m: MetricsDep, backend: BackendDep) -> Response:
    # the gauges read the backend's state (Redis in scale-out mode)
    return Response(await call(backend, generate_latest, m.registry), media_type=CONTENT_TYPE_LATEST)

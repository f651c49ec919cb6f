"""``/v1/patterns``: the engine's built-in fracture patterns and the ones users save.

A saved pattern is stored under its content id (``POST``) and used in a job like a built-in one,
by id or display name (see ``service.jobs.patterns``).
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends, Request
from fastapi.responses import JSONResponse

import fracture

from ..deps import BackendDep, call, require_api_key
from ..jobs.patterns import read_pattern
from ..problems import NotFound, PayloadTooLarge, problem_responses
from ..schemas import REF_TEMPLATE, PatternList, SavedPatternOut
from ..uploads import MAX_FIELD_BYTES

router = APIRouter(prefix="/v1/patterns", tags=["patterns"], dependencies=[Depends(require_api_key)])

SAVE_BODY: dict[str, Any] = {
    "requestBody": {
        "required": True,
        "description": "the pattern: `sites` in the pattern's unit frame (about ±1), optional `name`, "
        "`description` and `noise`",
        "content": {"application/json": {"schema": {"$ref": REF_TEMPLATE.format(model="SavedPattern")}}},
    }
}


@router.get(
    "", response_model=PatternList, summary="Built-in and saved fracture patterns", responses=problem_responses(401)
)
async def list_patterns(backend: BackendDep) -> dict[str, object]:
    builtin = [
        {"kind": "builtin", "id": None, **pattern.describe(), "saved_at": None}
        for _, pattern in sorted(fracture.PATTERNS.items())
    ]
    saved = [stored.summary() for stored in await call(backend, backend.saved_patterns)]
    return {"patterns": builtin + saved}


@router.post(
    "",
    status_code=201,
    response_model=SavedPatternOut,
    summary="Save a fracture pattern (the same pattern saved again: 200, the same id)",
    responses={
        200: {
            "model": SavedPatternOut,
            "description": "the pattern was saved before: its name and description updated",
        },
        201: {"description": "saved", "headers": {"Location": {"schema": {"type": "string"}}}},
        **problem_responses(401, 413, 422),
    },
    openapi_extra=SAVE_BODY,
)
async def save_pattern(request: Request, backend: BackendDep) -> JSONResponse:
    body = bytearray()
    async for chunk in request.stream():
        body += chunk
        if len(body) > MAX_FIELD_BYTES:
            raise PayloadTooLarge(f"a pattern is at most {MAX_FIELD_BYTES} bytes of JSON", limit=MAX_FIELD_BYTES)
    pattern = read_pattern(bytes(body))
    stored, created = await call(backend, backend.save_pattern, pattern)
    return JSONResponse(
        stored.resource(), status_code=201 if created else 200, headers={"Location": f"/v1/patterns/{stored.id}"}
    )


@router.get(
    "/{pattern_id}",
    response_model=SavedPatternOut,
    summary="A saved pattern, by id",
    responses=problem_responses(401, 404),
)
async def get_pattern(pattern_id: str, backend: BackendDep) -> JSONResponse:
    stored = await call(backend, backend.pattern, pattern_id) if _looks_like_an_id(pattern_id) else None
    if stored is None:
        raise NotFound(f"no saved pattern {pattern_id[:80]!r}")
    return JSONResponse(stored.resource())


def _looks_like_an_id(text: str) -> bool:
    return len(text) == 64 and all(c in "0123456789abcdef" for c in text)

"""``/v1/patterns``: the engine's built-in fracture patterns."""

from __future__ import annotations

from fastapi import APIRouter, Depends

import fracture

from ..deps import require_api_key
from ..problems import problem_responses
from ..schemas import PatternList

router = APIRouter(prefix="/v1/patterns", tags=["patterns"], dependencies=[Depends(require_api_key)])


@router.get("", response_model=PatternList, summary="Built-in fracture patterns", responses=problem_responses(401))
async def list_patterns() -> dict[str, object]:
    return {"patterns": [pattern.describe() for _, pattern in sorted(fracture.PATTERNS.items())]}

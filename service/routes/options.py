"""``/v1/options``: the options' schema and defaults (the engine's one model) and this server's limits.

The page and the SDK read their limits and defaults here instead of keeping copies.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends

from fracture.options import MAX_LEVELS, FractureOptions

from ..deps import SettingsDep, require_api_key
from ..problems import problem_responses
from ..schemas import OptionsInfo

router = APIRouter(prefix="/v1/options", tags=["options"], dependencies=[Depends(require_api_key)])


@router.get(
    "",
    response_model=OptionsInfo,
    summary="The options' JSON Schema, their defaults and this server's limits",
    responses=problem_responses(401),
)
async def get_options(settings: SettingsDep) -> dict[str, Any]:
    return {
        "schema": FractureOptions.model_json_schema(),
        "defaults": FractureOptions().model_dump(mode="json"),
        "limits": {
            "max_pieces": settings.max_pieces,
            "max_triangles": settings.max_triangles,
            "max_upload_bytes": settings.max_upload_bytes,
            "max_levels": MAX_LEVELS,
            "max_saved_pattern_sites": settings.max_pieces,
            "max_pieces_total": settings.max_pieces_total,
        },
    }

"""The browser page (``service/web/``) and the offline API docs."""

from __future__ import annotations

import html
import logging
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
from fastapi import APIRouter, Depends, FastAPI, Request
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse, Response
from fastapi.staticfiles import StaticFiles

import fracture
from fracture.errors import OptionsError
from fracture.options import PatternSites, options_object
from fracture.sites import pattern_tiling
from fracture.tiling import BOX

from ..deps import require_api_key
from ..logs import event
from ..problems import NotFound

log = logging.getLogger("fracture.web")
WEB_DIR = Path(__file__).resolve().parent.parent / "web"

router = APIRouter(include_in_schema=False)


def swagger_assets() -> Path | None:
    """Swagger UI's files from the ``swagger-ui-bundle-v2`` package, when installed."""
    try:
        import swagger_ui_bundle  # type: ignore[import-not-found]
    except ImportError:
        return None
    path = Path(swagger_ui_bundle.swagger_ui_path)
    return path if (path / "swagger-ui-bundle.js").is_file() else None


@router.get("/")
async def index() -> Response:
    page = WEB_DIR / "index.html"
    if page.is_file():
        return FileResponse(page, media_type="text/html", headers={"Cache-Control": "no-cache"})
    return HTMLResponse(
        "<!doctype html><title>fracture</title><h1>fracture service</h1>"
        '<p>The upload page is not installed. See <a href="/docs">/docs</a>.</p>'
    )


@router.get("/docs")
async def docs(request: Request) -> Response:
    if request.app.state.swagger_assets:
        return get_swagger_ui_html(
            openapi_url="/openapi.json",
            title="fracture API",
            swagger_js_url="/docs-assets/swagger-ui-bundle.js",
            swagger_css_url="/docs-assets/swagger-ui.css",
            swagger_favicon_url="/docs-assets/favicon-32x32.png",
        )
    return _plain_docs(request.app)


def _plain_docs(app: FastAPI) -> HTMLResponse:
    """A minimal, dependency-free list of the operations (when Swagger UI is not installed)."""
    rows = []
    for path, ops in app.openapi()["paths"].items():
        for method, op in ops.items():
            rows.append(
                f"<tr><td><code>{method.upper()}</code></td><td><code>{html.escape(path)}</code></td>"
                f"<td>{html.escape(op.get('summary', ''))}</td></tr>"
            )
    return HTMLResponse(
        "<!doctype html><meta charset=utf-8><title>fracture API</title><h1>fracture API</h1>"
        '<p>The full description: <a href="/openapi.json">openapi.json</a>.</p><table>' + "".join(rows) + "</table>"
    )


#: the most cut polygons one preview answers (a brick wall over a large mesh has thousands)
MAX_PREVIEW_POLYGONS = 4000


def _numbers(text: str, count: int, name: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise OptionsError(f"{name}: {count} comma-separated finite numbers", field=name)
    return values


@router.get("/web/pattern-preview", dependencies=[Depends(require_api_key)])
def pattern_preview(
    name: str,
    params: str = "",
    seed: int = 0,
    point: str = "0,0,0",
    scale: float = 1.0,
    rotation: str = "0,0,0,1",
    box: str = "",
) -> dict[str, Any]:
    """What the page previews of a built-in pattern before it submits, made by the engine's own
    generators with the job's params and seed: a site pattern's sites in its unit frame (the page
    places them as ``fracture.sites.place`` does), and for the patterns whose cells are built
    directly (slice, brick) the faces between their cells over the mesh's box (``box``: min x, y, z,
    max x, y, z, world units), placed by ``point``, ``scale`` and ``rotation``. Saved patterns'
    sites come from ``GET /v1/patterns/{id}``. A sync route: FastAPI runs it in a worker thread."""
    pattern = fracture.PATTERNS.get(name)
    if pattern is None:
        raise NotFound(f"no built-in pattern {name!r}; built-in patterns: {', '.join(sorted(fracture.PATTERNS))}")
    raw: dict[str, Any] = {
        "mode": "pattern",
        "name": name,
        "point": _numbers(point, 3, "sites.point"),
        "scale": scale,
        "rotation": _numbers(rotation, 4, "sites.rotation"),
    }
    if params:
        raw["params"] = options_object(params)
    options = fracture.parse_options({"seed": seed, "sites": raw})
    spec = options.sites
    assert isinstance(spec, PatternSites)
    out: dict[str, Any] = {"name": name, "sites": [], "polygons": [], "params": None}
    if spec.params is not None:
        out["params"] = spec.params.model_dump(mode="json")
    tile = getattr(pattern, "tile", None)
    generate = getattr(pattern, "generate", None)
    if tile is None:
        sites = generate(spec.params, np.random.default_rng(options.seed)) if generate is not None else pattern.points
        out["sites"] = np.asarray(sites).tolist()
        return out
    corners = _numbers(box, 6, "box") if box else [-1.0, -1.0, -1.0, 1.0, 1.0, 1.0]
    lo, hi = np.array(corners[:3]), np.array(corners[3:])
    if np.any(hi <= lo):
        raise OptionsError("box: the max corner must lie above the min corner", field="box")
    tiling = pattern_tiling(options, lo, hi, np.zeros(3))
    polygons = [
        [tiling.points[v].tolist() for v in face.ring] for face in tiling.faces if face is not None and face.b != BOX
    ]
    out["cells"] = len(tiling.cells)
    out["polygons"] = polygons[:MAX_PREVIEW_POLYGONS]
    out["polygons_total"] = len(polygons)
    return out


#: what ``service/web/`` holds besides the page's own files: never served (nor packaged)
NOT_SERVED_DIRS = frozenset({"node_modules", "tests", "test", "__pycache__"})
NOT_SERVED_FILES = frozenset({"install.sh", "package.json", "package-lock.json"})


class PageFiles(StaticFiles):
    """The page's files at ``/static``: revalidated on every use, never the tooling around them.

    ``Cache-Control: no-cache`` makes a browser revalidate (``ETag`` / ``Last-Modified`` give a
    304 when nothing changed), so a redeploy is picked up at once. ``node_modules``, npm's files,
    the install script and dotfiles answer 404.
    """

    def lookup_path(self, path: str) -> tuple[str, os.stat_result | None]:
        parts = Path(path).parts
        if any(p.startswith(".") or p in NOT_SERVED_DIRS for p in parts) or (parts and parts[-1] in NOT_SERVED_FILES):
            return "", None  # answered 404
        return super().lookup_path(path)

    def file_response(self, *args: object, **kwargs: object) -> Response:
        response = super().file_response(*args, **kwargs)  # type: ignore[arg-type]
        response.headers["Cache-Control"] = "no-cache"
        return response


def mount_static(app: FastAPI) -> None:
    if not (WEB_DIR / "vendor" / "three.module.js").is_file():
        event(
            log,
            "page vendor files missing: the page works without its 3D view; service/web/vendor/ is "
            "committed and packaged, so this install is incomplete (reinstall, or bash service/web/install.sh)",
            logging.WARNING,
            path=str(WEB_DIR / "vendor"),
        )
    app.mount("/static", PageFiles(directory=WEB_DIR, check_dir=False), name="static")
    assets = swagger_assets()
    app.state.swagger_assets = assets is not None
    if assets is not None:
        app.mount("/docs-assets", StaticFiles(directory=assets), name="docs-assets")

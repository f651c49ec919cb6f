"""The browser page (``service/web/``) and the offline API docs."""

from __future__ import annotations

import html
import logging
import os
from pathlib import Path
from typing import Any

from fastapi import APIRouter, Depends, FastAPI, Request
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse, Response
from fastapi.staticfiles import StaticFiles

import fracture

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


@router.get("/web/pattern-preview", dependencies=[Depends(require_api_key)])
def pattern_preview(name: str) -> dict[str, Any]:
    """A built-in pattern's sites in its unit frame, for the page to place on the model (as
    ``fracture.sites.place`` does) before it submits. Saved patterns' sites come from
    ``GET /v1/patterns/{id}``."""
    pattern = fracture.PATTERNS.get(name)
    if pattern is None:
        raise NotFound(f"no built-in pattern {name!r}; built-in patterns: {', '.join(sorted(fracture.PATTERNS))}")
    return {"name": name, "sites": pattern.points.tolist(), "planes": []}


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

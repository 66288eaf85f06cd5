"""The interactive API documentation at ``/docs`` (Swagger UI) and ``/redoc`` (ReDoc), served with
no network: their scripts and styles come from the ``fastapi-offline`` package (FastAPI's own pages
fetch them from a CDN, a blank page on a robot's closed network), and the pages hold no inline
script, so they run under a Content-Security-Policy that allows scripts from this origin only."""
from __future__ import annotations

from html import escape
from importlib.resources import files
from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import HTMLResponse, Response
from fastapi.staticfiles import StaticFiles

#: where the pages' scripts and styles are served
ASSETS_URL = "/docs-assets"
#: what the pages may load: their own origin (the assets, the OpenAPI document); ReDoc runs a worker
#: from a blob and both set inline styles
CSP = ("default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data:; "
       "worker-src 'self' blob:; connect-src 'self'; object-src 'none'; base-uri 'none'; frame-ancestors 'none'")

SWAGGER_INIT = """// Swagger UI for this server's OpenAPI document (kept out of the page so that no inline script runs).
window.ui = SwaggerUIBundle({
  url: document.body.dataset.openapi,
  dom_id: "#swagger-ui",
  deepLinking: true,
  persistAuthorization: true,
  presets: [SwaggerUIBundle.presets.apis, SwaggerUIBundle.SwaggerUIStandalonePreset],
  layout: "BaseLayout",
});
"""


def assets_dir() -> Path:
    return Path(str(files("fastapi_offline") / "static"))


def _page(title: str, head: str, body: str) -> HTMLResponse:
    html = (f'<!doctype html>\n<html lang="en"><head><meta charset="utf-8"><title>{escape(title)}</title>'
            f'<meta name="viewport" content="width=device-width, initial-scale=1">'
            f'<link rel="icon" href="{ASSETS_URL}/favicon.png">{head}</head>{body}</html>')
    return HTMLResponse(html, headers={"Content-Security-Policy": CSP})


def install_api_docs(app: FastAPI, openapi_url: str = "/openapi.json") -> None:
    """Add ``/docs``, ``/redoc`` and their assets to ``app`` (made with ``docs_url=None, redoc_url=None``)."""
    spec = escape(openapi_url, quote=True)

    @app.get("/docs", include_in_schema=False)
    async def swagger_ui() -> HTMLResponse:
        return _page(f"{app.title} - API", f'<link rel="stylesheet" href="{ASSETS_URL}/swagger-ui.css">',
                     f'<body data-openapi="{spec}"><div id="swagger-ui"></div>'
                     f'<script src="{ASSETS_URL}/swagger-ui-bundle.js"></script>'
                     f'<script src="/docs/init.js"></script></body>')

    @app.get("/docs/init.js", include_in_schema=False)
    async def swagger_init() -> Response:
        return Response(SWAGGER_INIT, media_type="text/javascript")

    @app.get("/redoc", include_in_schema=False)
    async def redoc() -> HTMLResponse:
        return _page(f"{app.title} - API", "",
                     f'<body style="margin:0"><redoc spec-url="{spec}"></redoc>'
                     f'<script src="{ASSETS_URL}/redoc.standalone.js"></script></body>')

    app.mount(ASSETS_URL, StaticFiles(directory=assets_dir()), name="api-docs-assets")

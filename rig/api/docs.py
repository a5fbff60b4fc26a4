"""``/docs``: Swagger UI served from the installed ``swagger-ui-bundle-v2`` package, nothing from a CDN.

FastAPI's own ``/docs`` loads Swagger UI from a CDN, which an offline lab network cannot reach. Here the same page (``get_swagger_ui_html``) points at the package's files under
``/docs/static/``. Its one inline script (the Swagger UI start-up) is allowed by its SHA-256 in
the page's Content-Security-Policy, so the strict policy of rig.api.guards holds here too.
"""

from __future__ import annotations

import base64
import hashlib
import re
from pathlib import Path

from fastapi import FastAPI, HTTPException
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse

from rig.api.guards import CSP

DOCS_STATIC = "/docs/static"
FILES = {
    "swagger-ui-bundle.js": "text/javascript",
    "swagger-ui.css": "text/css",
    "favicon-32x32.png": "image/png",
}


def swagger_ui_dir() -> Path:
    from swagger_ui_bundle import swagger_ui_path

    path = Path(str(swagger_ui_path))
    missing = [f for f in FILES if not (path / f).is_file()]
    if missing:
        raise RuntimeError(f"the installed swagger-ui-bundle-v2 package lacks {missing} in {path}")
    return path


def docs_page(app: FastAPI) -> tuple[bytes, str]:
    """The /docs HTML and the CSP that allows exactly its inline script."""
    html = bytes(get_swagger_ui_html(
        openapi_url=app.openapi_url or "/openapi.json", title=f"{app.title} – API",
        swagger_js_url=f"{DOCS_STATIC}/swagger-ui-bundle.js", swagger_css_url=f"{DOCS_STATIC}/swagger-ui.css",
        swagger_favicon_url=f"{DOCS_STATIC}/favicon-32x32.png",
    ).body)
    hashes = [base64.b64encode(hashlib.sha256(m.group(1)).digest()).decode()
              for m in re.finditer(rb"<script>(.*?)</script>", html, re.S)]
    csp = CSP.replace("script-src 'self'", "script-src 'self' " + " ".join(f"'sha256-{h}'" for h in hashes))
    return html, csp


def mount_docs(app: FastAPI) -> None:
    """Serve /docs offline; create the app with ``docs_url=None, redoc_url=None`` (ReDoc would need a CDN too)."""
    folder = swagger_ui_dir()
    html, csp = docs_page(app)

    @app.get("/docs", include_in_schema=False)
    def docs() -> HTMLResponse:
        return HTMLResponse(html, headers={"Content-Security-Policy": csp})

    @app.get(DOCS_STATIC + "/{name}", include_in_schema=False)
    def docs_static(name: str) -> FileResponse:
        if name not in FILES:
            raise HTTPException(404, f"no docs file {name!r}")
        return FileResponse(folder / name, media_type=FILES[name])

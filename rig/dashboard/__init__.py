"""The operator dashboard: static HTML/JS served by the service at ``/``.

plotly.js comes from the installed plotly package's bundled
``plotly.min.js`` (the rig network is offline: nothing is loaded from the
internet). Live updates arrive over the service's SSE stream.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from fastapi import FastAPI, HTTPException
from fastapi.responses import FileResponse, HTMLResponse

STATIC = Path(__file__).parent / "static"


def plotly_js_path() -> Path:
    path = Path(str(resources.files("plotly") / "package_data" / "plotly.min.js"))
    if not path.is_file():
        raise RuntimeError(f"plotly.min.js is not in the installed plotly package ({path})")
    return path


def mount_dashboard(app: FastAPI) -> None:
    plotly_js = plotly_js_path()
    files = {"app.js": "text/javascript", "models.js": "text/javascript", "presence.js": "text/javascript",
             "style.css": "text/css"}

    @app.get("/", response_class=HTMLResponse, include_in_schema=False)
    def index() -> HTMLResponse:
        return HTMLResponse((STATIC / "index.html").read_text(encoding="utf-8"))

    @app.get("/static/plotly.min.js", include_in_schema=False)
    def plotly() -> FileResponse:
        return FileResponse(plotly_js, media_type="text/javascript")

    @app.get("/static/{name}", include_in_schema=False)
    def static(name: str) -> FileResponse:
        if name not in files:
            raise HTTPException(404, f"no static file {name!r}")
        return FileResponse(STATIC / name, media_type=files[name])

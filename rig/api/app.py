"""FastAPI application: REST calls that start and steer sweeps, the SSE stream, the dashboard."""

from __future__ import annotations

import asyncio
import json
import logging

from fastapi import Depends, FastAPI, HTTPException, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response, StreamingResponse
from pydantic import BaseModel, Field
from starlette.middleware.base import BaseHTTPMiddleware

from rig import __version__
from rig.api.auth import TokenGuard
from rig.errors import ConfigError, RigError, TableError
from rig.store import StoreError
from rig.sweep.request import SweepRequest
from rig.sweep.runner import SweepConflict
from rig.sweep.service import NotFound, PathOutsideRoot, RigService

log = logging.getLogger(__name__)
SSE_PING_S = 15.0


class ImportRequest(BaseModel):
    folder: str = Field(..., min_length=1, max_length=500, description="folder name inside the configured sweep root")


class RotateRequest(BaseModel):
    token: str | None = Field(None, min_length=8, max_length=200)


class BodyLimit(BaseHTTPMiddleware):
    def __init__(self, app, max_bytes: int):
        super().__init__(app)
        self.max_bytes = max_bytes

    async def dispatch(self, request: Request, call_next):
        if request.method in ("POST", "PUT", "PATCH"):
            length = request.headers.get("content-length")
            if length is not None and (not length.isdigit() or int(length) > self.max_bytes):
                return JSONResponse({"detail": f"request body exceeds {self.max_bytes} bytes"}, status_code=413)
            body = await request.body()
            if len(body) > self.max_bytes:
                return JSONResponse({"detail": f"request body exceeds {self.max_bytes} bytes"}, status_code=413)
        return await call_next(request)


def _validation_message(err: RequestValidationError) -> str:
    parts = []
    for e in err.errors():
        loc = ".".join(str(p) for p in e.get("loc", ()) if p != "body")
        msg = str(e.get("msg", "invalid")).removeprefix("Value error, ")
        parts.append(f"{loc}: {msg}" if loc else msg)
    return "; ".join(parts) or "invalid request"


def create_app(service: RigService, guard: TokenGuard) -> FastAPI:
    app = FastAPI(
        title="EHES rig service",
        version=__version__,
        description="Controls the dual-valve EHES rig: sweeps, live simulated-vs-measured bias gain, e-stop.",
    )
    app.add_middleware(BodyLimit, max_bytes=service.settings.service.max_body_bytes)
    app.state.service = service
    app.state.guard = guard
    auth = Depends(guard.check)

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, err: RequestValidationError):
        return JSONResponse({"detail": _validation_message(err), "errors": json.loads(json.dumps(err.errors(), default=str))}, status_code=422)

    @app.exception_handler(RigError)
    async def _rig_error(request: Request, err: RigError):
        if isinstance(err, NotFound):
            code = 404
        elif isinstance(err, SweepConflict):
            code = 409
        elif isinstance(err, (TableError, ConfigError, PathOutsideRoot, ValueError)):
            code = 422 if not isinstance(err, PathOutsideRoot) else 403
        elif isinstance(err, StoreError):
            code = 507 if err.sqlite_error in ("SQLITE_FULL",) else 503
        else:
            code = 503
        return JSONResponse({"detail": str(err), "error": type(err).__name__}, status_code=code)

    @app.get("/api/health")
    def health() -> dict:
        return service.health()

    @app.post("/api/sweeps", status_code=202, dependencies=[auth])
    def start_sweep(req: SweepRequest) -> dict:
        return {"id": service.start_sweep(req)}

    @app.get("/api/sweeps")
    def list_sweeps() -> list[dict]:
        return service.list_sweeps()

    @app.get("/api/sweeps/{sweep_id}")
    def get_sweep(sweep_id: int) -> dict:
        return service.sweep(sweep_id)

    @app.get("/api/sweeps/{sweep_id}/events")
    def sweep_events(sweep_id: int) -> list[dict]:
        service.sweep(sweep_id)
        return service.events(sweep_id)

    @app.post("/api/sweeps/{sweep_id}/pause", dependencies=[auth])
    def pause(sweep_id: int) -> dict:
        service.pause(sweep_id)
        return {"id": sweep_id, "requested": "pause"}

    @app.post("/api/sweeps/{sweep_id}/resume", dependencies=[auth])
    def resume(sweep_id: int) -> dict:
        service.resume(sweep_id)
        return {"id": sweep_id, "requested": "resume"}

    @app.post("/api/sweeps/{sweep_id}/abort", dependencies=[auth])
    def abort(sweep_id: int) -> dict:
        service.abort(sweep_id)
        return {"id": sweep_id, "requested": "abort"}

    @app.post("/api/estop")
    def estop() -> dict:
        # No token: an e-stop must always work.
        return service.estop()

    @app.post("/api/reset", dependencies=[auth])
    def reset() -> dict:
        service.reset()
        return {"reset": True}

    @app.get("/api/sweeps/{sweep_id}/export")
    def export(sweep_id: int) -> Response:
        data = service.export_zip(sweep_id)
        return Response(data, media_type="application/zip",
                        headers={"Content-Disposition": f'attachment; filename="sweep_{sweep_id:04d}.zip"'})

    @app.post("/api/sweeps/import", status_code=201, dependencies=[auth])
    def import_folder(req: ImportRequest) -> dict:
        return {"id": service.import_folder(req.folder)}

    @app.post("/api/sweeps/{sweep_id}/diagnose", dependencies=[auth])
    def diagnose(sweep_id: int) -> dict:
        return service.diagnose(sweep_id)

    @app.post("/api/token/rotate", dependencies=[auth])
    def rotate(req: RotateRequest) -> dict:
        return {"token": guard.rotate(req.token)}

    @app.get("/api/events")
    async def events(request: Request, after: int = 0) -> StreamingResponse:
        last = request.headers.get("last-event-id")
        after_id = int(last) if last and last.isdigit() else after
        queue, backlog = service.bus.subscribe(after_id)

        async def stream():
            try:
                yield f"retry: 2000\n: connected, last id {service.bus.last_id}\n\n"
                for ev in backlog:
                    yield _sse(ev)
                while True:
                    try:
                        ev = await asyncio.wait_for(queue.get(), SSE_PING_S)
                    except asyncio.TimeoutError:
                        if await request.is_disconnected():
                            return
                        yield ": ping\n\n"
                        continue
                    yield _sse(ev)
            finally:
                service.bus.unsubscribe(queue)

        return StreamingResponse(stream(), media_type="text/event-stream", headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})

    from rig.dashboard import mount_dashboard

    mount_dashboard(app)
    return app


def _sse(ev) -> str:
    return f"id: {ev.id}\nevent: {ev.kind}\ndata: {json.dumps({**ev.data, 'ts': ev.ts}, default=str)}\n\n"

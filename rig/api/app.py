"""FastAPI application: REST calls that start and steer sweeps, the SSE stream, the dashboard."""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
from typing import Annotated

import anyio.to_thread
import pydantic_core
from fastapi import Depends, FastAPI, HTTPException, Request
from fastapi import Path as PathParam
from fastapi import Query
from fastapi.middleware.gzip import GZipMiddleware
from fastapi.responses import Response, StreamingResponse
from starlette.background import BackgroundTask
from pydantic import BaseModel, Field

from rig import __version__
from rig.auth.token_guard import TokenGuard
from rig.api.connections import STREAMS
from rig.api.errors import install_error_handlers, parse_event_id
from rig.api.fast_reads import GZIP_MIN_BYTES, FastReads, GzipCache, conditional_parts
from rig.api.guards import install_guards
from rig.api.heavy_reads import HeavyReads
from rig.api.model_versions import StartRequest, model_router, resolve_start
from rig.errors import RigError
from rig.protocol.errors import catalogue as errors_catalogue
from rig.protocol.errors import http_status
from rig.protocol.events import event_catalogue, event_roles
from rig.protocol.states import catalogue as states_catalogue
from rig.sweep.events import sse_control
from rig.api.service import RigService, etag_of
from rig.protocol.wire import error_kind
from rig.api.views import Aborted, EstopDone, PointDetail, Requested, Started, SweepListItem, SweepView

log = logging.getLogger(__name__)
SSE_PING_S = 15.0
API_THREADS = 8  # worker threads for the synchronous endpoints


SweepId = Annotated[int, PathParam(ge=1, le=2**63 - 1, description="sweep id")]
PointIndex = Annotated[int, PathParam(ge=0, le=2**31 - 1, description="point index within the sweep")]


def _status_of(err: RigError) -> int:
    """HTTP status of a refused call: its kind's, from the one table (rig.protocol.errors)."""
    return http_status(error_kind(err), getattr(err, "sqlite_error", None))


class ImportRequest(BaseModel):
    folder: str = Field(..., min_length=1, max_length=500, description="folder name inside the configured sweep root")


class RotateRequest(BaseModel):
    token: str | None = Field(None, min_length=8, max_length=200)


class ApiGZip:
    """gzip for the API's JSON answers of 1 KB and more, not for the static files: compressing
    plotly.js (4.8 MB) took 2.6 s of a core on the shared machine. (Starlette's GZipMiddleware never compresses the event stream.)"""

    def __init__(self, app, minimum_size: int):
        self.plain = app
        self.gzip = GZipMiddleware(app, minimum_size=minimum_size, compresslevel=6)

    async def __call__(self, scope, receive, send):
        if scope["type"] == "http" and scope.get("path", "").startswith("/api/"):
            return await self.gzip(scope, receive, send)
        return await self.plain(scope, receive, send)


def create_app(service: RigService, guard: TokenGuard) -> FastAPI:
    @contextlib.asynccontextmanager
    async def lifespan(app):
        # Fewer worker threads than anyio's 40: 8 serve the API as fast (measured in
        # bench/bench_load.py) with less contention for the interpreter lock. (The PLC heartbeat
        # is no longer here: it lives in the rig process, rig.sweep.rig_process.)
        anyio.to_thread.current_default_thread_limiter().total_tokens = API_THREADS
        yield

    app = FastAPI(
        lifespan=lifespan,
        title="EHES rig service",
        version=__version__,
        description="Controls the dual-valve EHES rig: sweeps, live simulated-vs-measured bias gain, e-stop.",
        docs_url=None, redoc_url=None, swagger_ui_oauth2_redirect_url=None,  # /docs offline: rig.api.docs
    )
    app.add_middleware(ApiGZip, minimum_size=GZIP_MIN_BYTES)  # passes the bodies gzipped already (GzipCache)
    gz = GzipCache()
    # the polled GETs of an unchanged store, from the cache on the event loop (rig.api.fast_reads)
    app.add_middleware(FastReads, service=service, gz=gz)
    # exports and re-simulations: a few at once, so that they cannot take every worker thread
    app.add_middleware(HeavyReads)
    app.state.gzip_cache = gz
    # POST /api/estop is answered by the outermost guard, before any check could refuse it (rig.api.guards)
    install_guards(app, service.settings.service, estop=service.estop_async, status_of=_status_of,
                   estop_port=service.known_estop_port)
    install_error_handlers(app, _status_of)
    app.state.service = service
    app.state.guard = guard
    # the e-stop listener of the rig process checks the same token, as its hash (rig.sweep.estop_http):
    # the shared token record under `rig serve` (rig.auth.token_record), else sent over the channel
    if guard.shared is None:
        service.share_estop_auth(guard.estop_auth)
        guard.on_rotate(lambda: service.share_estop_auth(guard.estop_auth))
    service.rig_status()  # its e-stop port, for the dashboard's CSP (SecurityHeaders)
    auth = Depends(guard.check)

    @app.get("/api/health")
    def health() -> dict:
        return service.health()

    @app.post("/api/sweeps", status_code=202, dependencies=[auth], response_model=Started)
    def start_sweep(req: StartRequest) -> dict:
        request, confirms = resolve_start(service, req)  # "confirms": a model version
        return {"id": service.start_sweep(request, confirms=confirms)}

    @app.get("/api/sweeps", response_model=list[SweepListItem])
    def list_sweeps(request: Request) -> Response:
        body, etag = service.list_json_etag()
        return _conditional(request, body, etag)

    @app.get("/api/sweeps/{sweep_id}", response_model=SweepView)
    def get_sweep(request: Request, sweep_id: SweepId) -> Response:
        # state, progress and the points' figures; built once per stored change (RigService.sweep_json)
        body, etag = service.sweep_json(sweep_id)
        return _conditional(request, body, etag)

    @app.get("/api/sweeps/{sweep_id}/points/{index}", response_model=PointDetail)
    def get_point(request: Request, sweep_id: SweepId, index: PointIndex,
                  model: Annotated[int | None, Query(ge=0, le=2**62, description="re-simulate against this model version")] = None) -> Response:
        if model is not None:  # the stored INT tables run again through another version
            return _resimulated(request, service, sweep_id, index, model)
        body, etag = service.point_json(sweep_id, index)
        return _conditional(request, body, etag)

    @app.get("/api/sweeps/{sweep_id}/diagnosis")
    def get_diagnosis(request: Request, sweep_id: SweepId) -> Response:
        d = service.full_diagnosis(sweep_id)
        body = pydantic_core.to_json(d)
        return _conditional(request, body, etag_of(body))

    @app.get("/api/sweeps/{sweep_id}/events")
    def sweep_events(request: Request, sweep_id: SweepId) -> Response:
        body = pydantic_core.to_json(service.events(sweep_id))
        return _conditional(request, body, etag_of(body))

    @app.post("/api/sweeps/{sweep_id}/pause", dependencies=[auth], response_model=Requested)
    def pause(sweep_id: SweepId) -> dict:
        service.pause(sweep_id)
        return {"id": sweep_id, "requested": "pause"}

    @app.post("/api/sweeps/{sweep_id}/resume", dependencies=[auth], response_model=Requested)
    def resume(sweep_id: SweepId) -> dict:
        service.resume(sweep_id)
        return {"id": sweep_id, "requested": "resume"}

    @app.post("/api/sweeps/{sweep_id}/abort", dependencies=[auth], response_model=Aborted)
    def abort(sweep_id: SweepId) -> dict:
        # outputs to 0 V at once; the answer comes when the sweep has ended (or says it has not yet)
        return service.abort(sweep_id)

    @app.post("/api/estop", response_model=EstopDone)
    async def estop() -> dict:
        # Documents the call; rig.api.guards.EstopFirst answers POST /api/estop before it gets here.
        # No token: an e-stop must always work. On the event loop itself, not in the worker
        # threads: a crowd of slow GETs holding every worker must not queue an e-stop. The call
        # is one line over the e-stop socket to its own thread in the rig process, which writes
        # the PLC's e-stop word at once (rig.sweep.channel.EstopServer); non-blocking, 1 s budget.
        return await service.estop_async()

    @app.post("/api/reset", dependencies=[auth])
    def reset() -> dict:
        service.reset()
        return {"reset": True}

    @app.get("/api/sweeps/{sweep_id}/export")
    def export(sweep_id: SweepId) -> Response:
        data = service.export_zip(sweep_id)
        return Response(data, media_type="application/zip",
                        headers={"Content-Disposition": f'attachment; filename="sweep_{sweep_id:04d}.zip"'})

    @app.post("/api/sweeps/import", status_code=201, dependencies=[auth], response_model=Started)
    def import_folder(req: ImportRequest) -> dict:
        return {"id": service.import_folder(req.folder)}

    @app.post("/api/sweeps/{sweep_id}/diagnose", dependencies=[auth])
    async def diagnose(sweep_id: SweepId) -> dict:
        # The fit runs in the service's diagnosis process, one at a time (409 with the reason
        # otherwise): awaiting it holds no API worker thread.
        future = await anyio.to_thread.run_sync(service.begin_diagnosis, sweep_id)
        return await asyncio.wrap_future(future)

    app.include_router(model_router(auth))  # /api/models

    @app.post("/api/token/rotate", dependencies=[auth])
    def rotate(req: RotateRequest, request: Request) -> dict:
        # a compare-and-swap against the token this request presented: one of
        # concurrent rotations wins, the others get 409
        return {"token": guard.rotate(req.token, presented=guard.presented(request)), "expires_in_s": guard.expires_in_s()}

    @app.get("/api/events/kinds")
    def event_kinds() -> dict:
        """The kinds of event the stream sends, with what each carries (rig/protocol/events.py)."""
        return event_catalogue()

    @app.get("/api/protocol")
    def protocol() -> dict:
        """The vocabulary the dashboard reads instead of lists of its own: the sweep and point
        states with their transitions (rig/protocol/states.py), the event kinds with their
        payloads, and what each kind means to a client (rig/protocol/events.py), the kinds of refusal
        with their HTTP status (rig/protocol/errors.py)."""
        return {"states": states_catalogue(), "events": {**event_catalogue(), "roles": event_roles()},
                "errors": errors_catalogue()}

    @app.get("/api/events")
    async def events(request: Request, after: Annotated[int, Query(ge=0, le=2**63 - 1)] = 0) -> StreamingResponse:
        after_id = parse_event_id(request.headers.get("last-event-id"), after)
        if not STREAMS.acquire():  # a reserve of connections stays for /api/estop (rig.api.connections)
            raise HTTPException(503, f"{STREAMS.open} event streams are open, the most this process serves beside "
                                     "its reserve for the e-stop and other calls; retry later",
                                headers={"Retry-After": "5"})
        released = False

        def release():
            nonlocal released
            if not released:
                released = True
                STREAMS.release()

        try:
            listener = service.bus.subscribe(after_id)
        except BaseException:
            release()
            raise

        async def stream():
            try:
                yield f"retry: 2000\n: connected, last id {listener.connected_at_id}\n\n"
                if listener.resync is not None:
                    yield sse_control("resync", listener.resync)
                for old in listener.backlog:
                    yield _sse(old)
                while True:
                    try:
                        ev = await asyncio.wait_for(listener.get(), SSE_PING_S)
                    except asyncio.TimeoutError:
                        if await request.is_disconnected():
                            return
                        yield ": ping\n\n"
                        continue
                    if ev is None:
                        if listener.closed:  # the server is stopping (rig.api.server.RigServer)
                            return
                        # it fell too far behind: told so, and dropped; it reconnects and resyncs
                        yield sse_control("dropped", listener.dropped_info())
                        return
                    yield _sse(ev)
            finally:
                service.bus.unsubscribe(listener)
                release()

        return StreamingResponse(stream(), media_type="text/event-stream", background=BackgroundTask(release),
                                 headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})

    from rig.api.docs import mount_docs
    from rig.dashboard import mount_dashboard

    mount_dashboard(app)
    mount_docs(app)
    return app


def _resimulated(request: Request, service: RigService, sweep_id: int, index: int, model: int) -> Response:
    from rig.api.confirmation import resimulated_point

    body = pydantic_core.to_json(resimulated_point(service, sweep_id, index, model))
    return _conditional(request, body, etag_of(body))


def _sse(ev) -> str:
    return f"id: {ev.id}\nevent: {ev.kind}\ndata: {json.dumps({**ev.data, 'ts': ev.ts}, default=str)}\n\n"


def _conditional(request: Request, body: bytes, etag: str) -> Response:
    """200 with the body and its ETag (gzipped once per ETag when the client takes gzip), or 304
    when the client holds that version already."""
    status, out, headers = conditional_parts(body, etag, request.headers.get("if-none-match"),
                                             request.headers.get("accept-encoding"), request.app.state.gzip_cache)
    if status == 304:
        return Response(status_code=304, headers=dict(headers))
    return Response(out, media_type="application/json", headers=dict(headers))

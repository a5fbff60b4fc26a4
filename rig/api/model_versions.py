"""The model-version calls: ``/api/models`` and what ``POST /api/sweeps`` needs to confirm one.

Same rules as the rest of the API: a token for every call that changes something, 409 while a
sweep runs, 422 with the reason (the parameter named), 404 for an unknown id. The answers are
computed from the store alone (rig.sweep.model_versions over rig.store.model_versions).
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Request
from fastapi import Path as PathParam
from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from rig.model.table import SETTLING_PERIODS
from rig.sweep.model_versions import ModelInvalid, ModelVersions, token_label
from rig.protocol.request import StrictCount, StrictNumber, SweepRequest

ModelId = Annotated[int, PathParam(ge=0, le=2**62, description="model version id (0 = the baseline)")]


class StartRequest(SweepRequest):
    """A sweep request; with ``confirms`` the grid may be left out: it is then the grid of the
    sweep whose diagnosis made that version."""

    frequencies_hz: list[StrictNumber] = Field(default_factory=list, max_length=100,
                                               description="excitation frequencies [Hz] (default with confirms: the diagnosis' sweep's)")
    commands_pct: list[StrictNumber] | None = Field(None, max_length=100,
                                                    description="command amplitudes [% of 10 V] (default with confirms: the diagnosis' sweep's)")
    periods: StrictCount = Field(8, ge=SETTLING_PERIODS + 1, le=200, description="periods per run (4 of them settle)")
    confirms: StrictCount | None = Field(None, ge=0, le=2**62, description="the model version this sweep confirms on fresh data")

    def check_one_grid(self) -> None:
        # with confirms the grid may come from the diagnosis' sweep: resolve_start checks the whole request
        if self.confirms is None:
            super().check_one_grid()


class NewModel(BaseModel):
    model_config = ConfigDict(extra="forbid")
    from_diagnosis: StrictCount | None = Field(None, ge=1, le=2**62, description="the id of a diagnosis (its event id)")
    parameters: dict[str, float | int | bool | str | None] | None = Field(
        None, max_length=50, description="{parameter or symbol: value} on top of the baseline")
    label: str = Field("", max_length=200)

    @model_validator(mode="after")
    def _one_source(self) -> "NewModel":
        if (self.from_diagnosis is None) == (self.parameters is None):
            raise ValueError("give either from_diagnosis or parameters (not both, not neither)")
        return self


def versions_of(service) -> ModelVersions:
    return service.models


def _who(request: Request) -> str:
    _, _, token = request.headers.get("authorization", "").partition(" ")
    return token_label(token.strip())


def resolve_start(service, req: StartRequest) -> tuple[SweepRequest, int | None]:
    """The sweep request to run (the confirmed version's grid filled in) and the version it confirms."""
    values = req.model_dump(exclude={"confirms"}, exclude_unset=True)
    if req.confirms is not None:
        levels_given = "commands_pct" in values or "amplitudes_mm" in values
        grid = versions_of(service).default_grid(req.confirms) if not (
            "frequencies_hz" in values and levels_given) else {}
        if levels_given:  # a target confirmation of a command sweep's version keeps its own amplitudes
            grid.pop("commands_pct", None)
        for k, v in grid.items():
            values.setdefault(k, v)
    try:
        return SweepRequest.model_validate(values), req.confirms
    except ValidationError as err:  # the same 422 as a plain sweep request's
        raise RequestValidationError([{**e, "loc": ("body", *e["loc"])} for e in err.errors(include_url=False)]) from None


def model_router(auth) -> APIRouter:
    router = APIRouter()

    @router.get("/api/models")
    def list_models(request: Request) -> dict:
        """Every version (oldest first) and the active one."""
        return versions_of(request.app.state.service).list()

    @router.get("/api/models/{model_id}")
    def get_model(request: Request, model_id: ModelId) -> dict:
        return versions_of(request.app.state.service).one(model_id)

    @router.post("/api/models", status_code=201, dependencies=[auth])
    def create_model(request: Request, body: NewModel) -> dict:
        """A new version from a diagnosis' fitted parameters, or from values given; it is not active until activated."""
        versions = versions_of(request.app.state.service)
        if body.from_diagnosis is not None:
            return versions.create_from_diagnosis(body.from_diagnosis, _who(request), body.label)
        given = body.parameters or {}
        bad = [k for k, v in given.items() if isinstance(v, (bool, str)) or v is None]
        if bad:
            raise ModelInvalid(f"parameters: {bad[0]} = {given[bad[0]]!r} is not a number")
        return versions.create_manual(body.parameters or {}, body.label, _who(request))

    @router.post("/api/models/{model_id}/activate", dependencies=[auth])
    def activate_model(request: Request, model_id: ModelId) -> dict:
        """The next sweep's live simulation runs this version; unknown or invalid: nothing changes."""
        return versions_of(request.app.state.service).activate(model_id, _who(request))

    return router

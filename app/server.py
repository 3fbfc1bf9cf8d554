"""The FastAPI app: the dashboard page, and a JSON API (OpenAPI at /docs) over the live session.

Requests are validated by pydantic models (unknown fields refused) and answer 4xx with a one-line
reason: 422 malformed input, 400 a bad choice (unknown checkpoint), 404 unknown recording or
result, 409 a request the run's state does not allow (step while running), 504 the sim thread did
not answer in time. Control requests are serialised by the session: each runs in the sim thread between
two ticks. Nothing here computes telemetry; it reports the TickRecords the loop produced.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
from collections.abc import Iterable, Iterator
from enum import StrEnum
from pathlib import Path
from typing import Annotated

from fastapi import FastAPI, HTTPException, Request
from fastapi.responses import FileResponse, JSONResponse, StreamingResponse
from fastapi.staticfiles import StaticFiles
from fastapi_offline import FastAPIOffline
from pydantic import BaseModel, ConfigDict, Field, StrictBool
from starlette.exceptions import HTTPException as StarletteHTTPException

from app.contract import Route, allowed, errors, json_int, reply
from app.limits import BodyLimit
from app.loops import ARCH_FOR_VARIANT, FRICTIONS, VARIANTS, Catalog
from app.paths import inside
from app.rerun_viewer import RerunViewer
from app.session import MAX_RATE, MIN_RATE, InvalidRequest, RunConfig, Session, Speed, State, Status
from tract_core.errors import UsageError
from tract_core.eval.judge import Verdict
from tract_core.world import SCENES

STATIC = Path(__file__).resolve().parent.parent / "web_static"
Variant = StrEnum("Variant", {v: v for v in VARIANTS})  # the runtime's six, as an OpenAPI enum
Friction = StrEnum("Friction", {f: f for f in FRICTIONS})
Scene = StrEnum("Scene", {s: s for s in SCENES})
Name = Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")]


Seed = json_int(0, 2**31 - 1)
Ticks = json_int(1, 900)
_RECORDING = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,200}\.rrd$")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class RunIn(_Strict):
    variant: Variant = Variant.TF
    checkpoint: Name | None = Field(
        None, description="a name from GET /api/checkpoints (default: the variant's)"
    )
    seed: Seed = 0
    friction: Friction = Friction.nominal
    scene: Scene | None = Field(None, description="holder pose (default: the current run's)")


class StartIn(RunIn):
    paused: StrictBool = Field(False, description="reset and wait at the first tick instead of running")


class ResetIn(_Strict):
    """Fields left out keep the current run's value."""

    variant: Variant | None = None
    checkpoint: Name | None = None
    seed: Seed | None = None
    friction: Friction | None = None
    scene: Scene | None = None


class StepIn(_Strict):
    n: Ticks = Field(1, description="ticks to run, then stay paused")


class SpeedIn(_Strict):
    speed: Speed


class RateIn(_Strict):
    model_config = ConfigDict(extra="forbid", strict=True)  # a JSON true is not a rate of 1

    rate: float = Field(
        ge=MIN_RATE, le=MAX_RATE, allow_inf_nan=False, description="sim seconds per wall second in real time"
    )


class VerdictOut(BaseModel):
    """The evaluation's judgement of a run that ended (``tract_core.eval.judge.Verdict``)."""

    success: bool
    summary: str = Field(description="one line: success or failure, reason, wipe %, phase sequence")
    end_reason: str = Field(description="completed, stall, time_limit, diverged, terminated")
    failure: str | None = Field(description="None on success, else end reason or order, tool_held, dirt")
    phases: list[str] = Field(description="oracle phase sequence, run-length encoded (P0..P5)")
    reworks: int
    wipe_completion: float | None = Field(description="[%] from the board images, null when undefined")
    dirt_remaining: float
    tool_seated: bool
    tool_xy_error_mm: float
    duration_s: float

    @classmethod
    def of(cls, v: Verdict) -> VerdictOut:
        return cls(
            success=v.success,
            summary=v.summary(),
            end_reason=v.end_reason,
            failure=v.failure,
            phases=[f"P{p}" for p in v.phases if p >= 0],
            reworks=v.reworks,
            wipe_completion=v.wipe_completion,
            dirt_remaining=v.dirt_remaining,
            tool_seated=v.seated,
            tool_xy_error_mm=v.tool_xy_error_mm,
            duration_s=v.duration_s,
        )


class StatusOut(BaseModel):
    state: State
    variant: str
    checkpoint: str | None
    seed: int
    friction: str
    scene: str
    speed: Speed
    rate: float = Field(description="sim seconds per wall second while the speed is realtime")
    tick: int
    sim_time: float
    tick_rate: float
    reason: str | None
    recording: str | None
    verdict: VerdictOut | None = Field(description="how the run ended (a policy run that ended)")

    @classmethod
    def of(cls, st: Status) -> StatusOut:
        r = st.run
        return cls(
            state=st.state,
            variant=r.variant,
            checkpoint=r.checkpoint,
            seed=r.seed,
            friction=r.friction,
            scene=r.scene,
            speed=st.speed,
            rate=st.rate,
            tick=st.tick,
            sim_time=st.sim_time,
            tick_rate=st.tick_rate,
            reason=st.reason,
            recording=st.recording,
            verdict=None if st.verdict is None else VerdictOut.of(st.verdict),
        )


class TelemetryOut(BaseModel):
    tick: int
    time_s: float
    variant: str
    epoch: int
    transition_seq: int
    transition: bool
    scalars: dict[str, float | None] = Field(description="TickRecord.scalars(), NaN as null")
    gamma: list[float] | None
    events: list[str]


class CheckpointOut(BaseModel):
    name: str
    arch: str | None


class VariantOut(BaseModel):
    name: str
    arch: str


class RecordingOut(BaseModel):
    name: str
    size_bytes: int
    modified: float


class ViewerOut(BaseModel):
    recording: str
    url: str


class ResultOut(BaseModel):
    name: str
    modified: float
    content: dict | list


class ConfigOut(BaseModel):
    viser_port: int
    variants: list[str]


def create_app(
    session: Session,
    catalog: Catalog,
    *,
    viser_port: int,
    recordings: Path = Path("recordings"),
    results: Path = Path("results"),
    viewer: RerunViewer | None = None,
) -> FastAPI:
    # /docs and /redoc from fastapi-offline's package files (Swagger UI 5, ReDoc), not a CDN; no
    # validator badge, which would ask validator.swagger.io
    app = FastAPIOffline(
        title="tract dashboard",
        summary="Live TRACT wiping simulation: session control, recordings and results",
        version="0.1.0",
        favicon_url="/favicon.ico",
        swagger_ui_parameters={"validatorUrl": None},
    )
    app.router.route_class = Route  # before any route is added
    viewer = viewer or RerunViewer()
    app.state.viewer = viewer
    _errors(app)
    app.add_middleware(BodyLimit)  # before any body is read or parsed

    def status() -> StatusOut:
        return StatusOut.of(session.status)

    def _check_checkpoint(run: RunConfig) -> None:
        if run.checkpoint is not None:
            catalog.resolve(run)  # 400 with the available names, before the sim thread is bothered

    @app.get("/api/config", response_model=ConfigOut, tags=["dashboard"])
    def config() -> ConfigOut:
        """What the page needs: the viser port (same host as this server) and the variants."""
        return ConfigOut(viser_port=viser_port, variants=list(VARIANTS))

    @app.get("/api/session", response_model=StatusOut, tags=["session"])
    def get_session() -> StatusOut:
        return status()

    @app.post(
        "/api/session/start",
        response_model=StatusOut,
        tags=["session"],
        responses=errors(400, 504, body=True),
    )
    def start(body: StartIn | None = None) -> StatusOut:
        """Start a fresh episode (a new recording); rebuilds the loop if variant or checkpoint changed."""
        body = body or StartIn()
        scene = str(body.scene or session.status.run.scene)
        run = RunConfig(str(body.variant), body.checkpoint, body.seed, str(body.friction), scene)
        _check_checkpoint(run)
        session.start(run, paused=body.paused)
        return status()

    @app.post("/api/session/pause", response_model=StatusOut, tags=["session"], responses=errors(409, 504))
    def pause() -> StatusOut:
        session.pause()
        return status()

    @app.post("/api/session/resume", response_model=StatusOut, tags=["session"], responses=errors(409, 504))
    def resume() -> StatusOut:
        session.resume()
        return status()

    @app.post(
        "/api/session/step", response_model=StatusOut, tags=["session"], responses=errors(409, 504, body=True)
    )
    def step(body: StepIn | None = None) -> StatusOut:
        """Run n ticks of a paused run and return when they are done."""
        body = body or StepIn()
        session.step(body.n)
        return status()

    @app.post(
        "/api/session/reset",
        response_model=StatusOut,
        tags=["session"],
        responses=errors(400, 504, body=True),
    )
    def reset(body: ResetIn | None = None) -> StatusOut:
        """A fresh episode, paused at its first tick, with the given changes to the current run."""
        body = body or ResetIn()
        cur = session.status.run
        run = RunConfig(
            variant=str(body.variant or cur.variant),
            checkpoint=body.checkpoint if body.checkpoint is not None else cur.checkpoint,
            seed=body.seed if body.seed is not None else cur.seed,
            friction=str(body.friction or cur.friction),
            scene=str(body.scene or cur.scene),
        )
        _check_checkpoint(run)
        session.reset(run)
        return status()

    @app.put(
        "/api/session/speed", response_model=StatusOut, tags=["session"], responses=errors(504, body=True)
    )
    def speed(body: SpeedIn) -> StatusOut:
        """realtime: sim time follows wall time (at the rate); max: as fast as the machine allows."""
        session.set_speed(body.speed)
        return status()

    @app.put(
        "/api/session/rate", response_model=StatusOut, tags=["session"], responses=errors(504, body=True)
    )
    def rate(body: RateIn) -> StatusOut:
        """Real-time pacing at this many sim seconds per wall second (0.25-1)."""
        session.set_rate(body.rate)
        return status()

    @app.get("/api/telemetry/latest", response_model=TelemetryOut | None, tags=["session"])
    def telemetry() -> TelemetryOut | None:
        """The last TickRecord of the current run (null before its first tick)."""
        rec = session.latest
        if rec is None:
            return None
        return TelemetryOut(
            tick=rec.tick,
            time_s=rec.time_s,
            variant=rec.variant,
            epoch=rec.epoch,
            transition_seq=rec.transition_seq,
            transition=rec.transition,
            scalars={k: (v if math.isfinite(v) else None) for k, v in rec.scalars().items()},
            gamma=None if rec.gamma is None else [float(g) for g in rec.gamma],
            events=list(rec.events),
        )

    @app.get("/api/variants", response_model=list[VariantOut], tags=["catalog"])
    def variants() -> list[VariantOut]:
        return [VariantOut(name=v, arch=ARCH_FOR_VARIANT[v]) for v in VARIANTS]

    @app.get("/api/checkpoints", response_model=list[CheckpointOut], tags=["catalog"])
    def checkpoints() -> list[CheckpointOut]:
        return [CheckpointOut(name=n, arch=catalog.arch(p)) for n, p in sorted(catalog.checkpoints().items())]

    @app.get("/api/recordings", response_model=list[RecordingOut], tags=["recordings"])
    def list_recordings() -> list[RecordingOut]:
        """Every .rrd in the recordings directory, newest first."""
        return [
            RecordingOut(name=name, size_bytes=st.st_size, modified=st.st_mtime)
            for name, st in _newest_first(_served(recordings, (p.name for p in recordings.glob("*.rrd"))))
        ]

    def recording(name: str) -> Path:
        path = inside(recordings, name) if _RECORDING.match(name) else None
        if path is None or not path.is_file():
            raise HTTPException(404, f"no recording named {name!r}")
        return path

    @app.get(
        "/api/recordings/{name}",
        tags=["recordings"],
        response_class=StreamingResponse,
        responses={200: {"content": {"application/octet-stream": {}}}, **errors(404)},
    )
    def download(name: str) -> StreamingResponse:
        """The recording as it is now: a live run's file is sent up to its size at the request (rerun
        reads such a prefix as a truncated recording, ignoring an incomplete last message)."""
        return snapshot(recording(name), name)

    @app.post(
        "/api/recordings/{name}/viewer",
        response_model=ViewerOut,
        tags=["recordings"],
        responses=errors(404, 503),
    )
    def open_viewer(name: str) -> ViewerOut:
        """Serve the recording in rerun's web viewer (127.0.0.1 only) and return its URL."""
        path = recording(name)
        try:
            return ViewerOut(recording=name, url=viewer.open(path))
        except (OSError, RuntimeError) as exc:  # TimeoutError is an OSError
            raise HTTPException(503, f"rerun's web viewer did not start: {exc}") from exc

    @app.get("/api/results", response_model=list[str], tags=["results"])
    def list_results() -> list[str]:
        """JSON result files under the results directory, newest first."""
        return [name for name, _ in _result_files(results)]

    @app.get("/api/results/latest", response_model=ResultOut | None, tags=["results"])
    def latest_result() -> ResultOut | None:
        """The newest readable JSON result file (e.g. the evaluation's Table I); a file that is not
        JSON (one being written, say) is skipped. null while there is none (200: no result yet is
        not an error, and a polling page logs nothing)."""
        for name, st in _result_files(results):
            path = inside(results, name)  # again: it may have been replaced since it was listed
            try:
                content = json.loads(path.read_text()) if path is not None else None
            except (OSError, ValueError):
                continue
            if isinstance(content, dict | list):
                return ResultOut(name=name, modified=st.st_mtime, content=content)
        return None

    @app.get("/", include_in_schema=False)
    def index() -> FileResponse:
        return FileResponse(STATIC / "index.html")

    @app.get("/favicon.ico", include_in_schema=False)
    def favicon() -> FileResponse:
        return FileResponse(STATIC / "favicon.svg", media_type="image/svg+xml")

    app.mount("/static", StaticFiles(directory=STATIC), name="static")
    return app


def snapshot(path: Path, filename: str, chunk: int = 1 << 18) -> StreamingResponse:
    """The file's first bytes up to its size now, with that Content-Length: a file that grows while
    it is sent (a live recording) would otherwise send more than it declared."""
    f = path.open("rb")
    size = os.fstat(f.fileno()).st_size

    def chunks() -> Iterator[bytes]:  # a sync generator: starlette reads it in a worker thread
        with f:
            left = size
            while left > 0 and (data := f.read(min(chunk, left))):
                left -= len(data)
                yield data

    headers = {"Content-Length": str(size), "Content-Disposition": f'attachment; filename="{filename}"'}
    return StreamingResponse(chunks(), media_type="application/octet-stream", headers=headers)


def _served(folder: Path, names: Iterable[str]) -> dict[str, os.stat_result]:
    """The names that are files inside ``folder`` once resolved (see :func:`inside`), with their stat."""
    found = {}
    for name in names:
        path = inside(folder, name)
        with contextlib.suppress(OSError):  # removed since it was listed
            if path is not None and path.is_file():
                found[name] = path.stat()
    return found


def _newest_first(files: dict[str, os.stat_result]) -> list[tuple[str, os.stat_result]]:
    return sorted(files.items(), key=lambda f: f[1].st_mtime, reverse=True)


def _result_files(results: Path) -> list[tuple[str, os.stat_result]]:
    """JSON files under ``results`` (relative names), newest first."""
    if not results.is_dir():
        return []
    return _newest_first(_served(results, (str(p.relative_to(results)) for p in results.rglob("*.json"))))


def _errors(app: FastAPI) -> None:
    """Exceptions as :mod:`app.contract` answers; an HTTPException's headers are kept (a 405's
    ``Allow``)."""

    @app.exception_handler(StarletteHTTPException)
    async def http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        detail = exc.detail
        if exc.status_code == 404 and detail == "Not Found":
            detail = f"not found: {request.url.path}"
        headers = exc.headers
        if exc.status_code == 405:
            headers = {**(headers or {}), "Allow": allowed(app, request.scope)}
        return reply(exc.status_code, str(detail), headers)

    @app.exception_handler(UsageError)
    async def usage(_: Request, exc: UsageError) -> JSONResponse:
        return reply(400, str(exc))

    @app.exception_handler(InvalidRequest)
    async def conflict(_: Request, exc: InvalidRequest) -> JSONResponse:
        return reply(409, str(exc))

    @app.exception_handler(TimeoutError)
    async def timeout(_: Request, exc: TimeoutError) -> JSONResponse:
        return reply(504, f"the simulation did not answer in time: {exc}")

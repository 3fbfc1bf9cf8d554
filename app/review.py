"""The external trial review: a blinded review page and its JSON API (an APIRouter to mount).

Trials are every row of every ``trials.parquet`` under the results directory (`tract eval` runs)
whose ``.rrd`` exists, and every dashboard recording ``recordings/*.rrd``. Each has an opaque id
(:meth:`ReviewStore.opaque` of its key), so nothing in a URL names a variant.

Blinding (the default): the API never sends a variant name, a file name, a seed, the automated
reviewer's ambiguity and stall findings or the policy's own telemetry (raw / accepted phase, γ,
s_t, its events) for a trial until the requesting reviewer has submitted an annotation for it.
Trials appear in an order shuffled per reviewer (an HMAC of reviewer and trial under the store's
secret) and are labelled by their place in it; runs are labelled by number. What the reviewer
gets before submitting is what an observer of the robot would: camera and board frames, the
friction condition, the duration and the automated full-sequence success verdict to confirm or
override. Exports and the reviewed Table I are refused while blinded (they name variants).
"""

from __future__ import annotations

import io
import logging
import math
from pathlib import Path
from typing import Annotated, Any, Literal

import polars as pl
from fastapi import APIRouter, Body, HTTPException, Query, Response
from fastapi import Path as PathParam
from fastapi.responses import FileResponse
from pydantic import BaseModel, ConfigDict, Field

from app.contract import Route, errors, json_int
from app.rerun_viewer import RerunViewer
from app.review_catalog import UNREADABLE, Catalog, LiveRecording, Run, Trial, unreadable_reason
from app.review_frames import FrameCache, View
from tract_core.eval.reviews import table_from_reviews, trial_key
from tract_core.rerun_log import read_series
from tract_core.review_store import (
    CATEGORIES,
    ID_LENGTH,
    NOTE_MAX,
    REVIEWER_PATTERN,
    Annotation,
    ReviewerId,
    ReviewStore,
    StaleVersion,
    Verdict,
)

log = logging.getLogger(__name__)
STATIC = Path(__file__).resolve().parent.parent / "web_static"

TrialId = Annotated[str, PathParam(pattern=f"^[0-9a-f]{{{ID_LENGTH}}}$", description="opaque trial id")]
RunId = Annotated[str | None, Query(pattern=f"^[0-9a-f]{{{ID_LENGTH}}}$", description="opaque run id")]
ReviewerQ = Annotated[
    str | None, Query(pattern=REVIEWER_PATTERN, description="who is asking (blinding is per reviewer)")
]
ViewName = Annotated[str, PathParam(pattern=r"^[a-z0-9_]{1,32}$")]

# -- API models ----------------------------------------------------------------------------------


class ConfigOut(BaseModel):
    blinded: bool
    categories: list[str]
    note_max: int
    reviewer_pattern: str


class RunOut(BaseModel):
    id: str
    label: str
    kind: Literal["eval", "recordings"]
    trials: int
    modified: float


class TrialOut(BaseModel):
    id: str
    label: str = Field(description="the trial's place in this reviewer's shuffled order")
    run_id: str
    run_label: str
    friction: str
    reviewed: bool = Field(description="by the requesting reviewer (by anyone if none is given)")
    reviewers: int
    unreadable: str | None = Field(
        None, description="why the trial's recording cannot be read (null when it can)"
    )


class ViewOut(BaseModel):
    name: str
    ticks: list[int]


class AnnotationOut(Verdict):
    model_config = ConfigDict(extra="forbid", frozen=True)

    trial_id: str
    reviewer: str
    version: int
    created_at: float
    blind: bool

    @classmethod
    def of(cls, a: Annotation) -> AnnotationOut:
        meta = {"trial_id": a.trial_id, "reviewer": a.reviewer, "version": a.version}
        return cls(**meta, created_at=a.created_at, blind=a.blind, **a.verdict.model_dump())


class TrialDetailOut(TrialOut):
    ticks: list[int] = Field(description="the player's timeline: ticks of the first view")
    times: list[float] = Field(description="sim time of each of those ticks [s]")
    duration_s: float
    views: list[ViewOut]
    automated_success: bool | None
    annotation: AnnotationOut | None = Field(description="this reviewer's latest annotation")
    unblinded: dict[str, Any] | None = Field(
        description="variant, seed, automated verdicts and rule hits: null until this reviewer has submitted"
    )


class AnnotationIn(Verdict):
    reviewer: ReviewerId
    base_version: json_int(1, 1_000_000) | None = Field(
        None, description="the version this edit replaces; null for a first annotation"
    )


class SeriesOut(BaseModel):
    tick: list[int]
    value: list[float | None]


class GammaOut(BaseModel):
    tick: list[int]
    value: list[list[float | None]] = Field(description="γ_{t,j}, j = 0..H-1, per tick")


class EventOut(BaseModel):
    tick: int
    category: str
    text: str


class TelemetryOut(BaseModel):
    raw_phase: SeriesOut | None
    accepted_phase: SeriesOut | None
    oracle_phase: SeriesOut | None
    s: SeriesOut | None
    k_t: SeriesOut | None
    gamma: GammaOut | None
    events: list[EventOut]


class ViewerOut(BaseModel):
    url: str


class AgreementOut(BaseModel):
    rater_a: str
    rater_b: str
    verdict: str
    n: int
    observed: float
    kappa: float | None


class ReviewedTrialOut(BaseModel):
    id: str
    trial_id: str
    variant: str
    friction: str
    seed: int
    success: bool | None
    ambiguity: bool | None
    stall: bool | None
    wipe_completion: float | None
    source: str
    reviewer_ids: list[str]


class ResultsOut(BaseModel):
    run_id: str
    markdown: str
    trials: list[ReviewedTrialOut]
    agreement: list[AgreementOut]


_SCALARS = {
    "raw_phase": "phase/raw",
    "accepted_phase": "phase/accepted",
    "oracle_phase": "phase/oracle",
    "s": "integrator/s",
    "k_t": "route/k_t",
}
_EVENTS = ("transition", "lineage", "integrator", "clamp", "loop", "run")


def _finite(x: Any) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def _json_safe(x: Any) -> Any:
    """NaN and infinities become null (JSON has neither)."""
    if isinstance(x, float):
        return _finite(x)
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_safe(v) for v in x]
    return x


def _series(path: Path, entity: str, column: str) -> pl.DataFrame | None:
    """The entity's rows that hold ``column``, or None where the variant never logged it (no γ for an
    unrouted policy, no phase for A0: their series styles are logged regardless)."""
    try:
        df = read_series(path, entity)
    except KeyError:
        return None
    if column not in df.columns:
        return None
    df = df.filter(pl.col(column).is_not_null())
    return None if df.is_empty() else df


def _telemetry(path: Path) -> TelemetryOut:
    out: dict[str, Any] = {}
    for name, entity in _SCALARS.items():
        df = _series(path, entity, "scalars")
        out[name] = (
            None
            if df is None
            else SeriesOut(
                tick=df["tick"].to_list(), value=[_finite(v) for v in df["scalars"].list.first().to_list()]
            )
        )
    df = _series(path, "route/gamma", "scalars")
    out["gamma"] = (
        None
        if df is None
        else GammaOut(
            tick=df["tick"].to_list(), value=[[_finite(v) for v in row] for row in df["scalars"].to_list()]
        )
    )
    events = []
    for category in _EVENTS:
        df = _series(path, f"events/{category}", "text")
        if df is not None:
            for tick, texts in zip(df["tick"].to_list(), df["text"].to_list(), strict=True):
                events += [EventOut(tick=tick, category=category, text=t) for t in texts]
    return TelemetryOut(**out, events=sorted(events, key=lambda e: e.tick))


# -- router --------------------------------------------------------------------------------------


def review_router(
    results: Path = Path("results"),
    recordings: Path = Path("recordings"),
    db_path: Path | None = None,
    *,
    blinded: bool = True,
    viewer: RerunViewer | None = None,
    live: LiveRecording | None = None,
) -> APIRouter:
    """The review API under ``/api/review`` and the page at ``/review``.

    ``db_path`` defaults to ``recordings/reviews.sqlite``. ``viewer`` is the rerun web-viewer launcher
    (pass the dashboard's, so one viewer process serves both); one is made on first use otherwise.
    ``live`` names the recorder of the recording being written (the dashboard session's
    :meth:`~app.session.Session.live_recording`): that trial is served from what its recorder sent.
    """
    store = ReviewStore(db_path or Path(recordings) / "reviews.sqlite")
    catalog = Catalog(results, recordings, store, live)
    frames = FrameCache(live=live)
    viewers: list[RerunViewer] = [viewer] if viewer is not None else []
    router = APIRouter(route_class=Route)

    def run_labels(runs: list[Run]) -> dict[str, str]:
        if not blinded:
            return {r.id: r.name for r in runs}
        evals = sorted((r for r in runs if r.kind == "eval"), key=lambda r: r.name)
        labels = {r.id: f"run {i + 1}" for i, r in enumerate(evals)}
        return labels | {r.id: "dashboard recordings" for r in runs if r.kind == "recordings"}

    def shuffled(trials: dict[str, Trial], reviewer: str | None) -> list[str]:
        """This reviewer's order of the trials: by an HMAC of reviewer and trial id."""
        return sorted(trials, key=lambda t: store.opaque(f"order:{reviewer or ''}:{t}"))

    def lookup(trial_id: str) -> tuple[list[Run], dict[str, Trial], Trial]:
        runs, trials = catalog.scan()
        if trial_id not in trials:
            raise HTTPException(404, f"no trial with id {trial_id!r}")
        return runs, trials, trials[trial_id]

    def player(trial: Trial) -> dict[str, View]:
        if trial.unreadable is not None:
            raise HTTPException(503, f"trial {trial.id!r}: {trial.unreadable}")
        try:
            views = frames.views(trial.recording)
        except UNREADABLE as exc:
            log.warning("%s: %s", trial.recording, exc)
            raise HTTPException(
                503, f"trial {trial.id!r}: {unreadable_reason(exc, trial.recording)}"
            ) from exc
        if not views:
            raise HTTPException(404, f"trial {trial.id!r} has no images in its recording")
        return views

    def revealed(trial: Trial, reviewer: str | None) -> bool:
        """Blinded: only after this reviewer has submitted an annotation for this trial."""
        return not blinded or (reviewer is not None and bool(store.latest(trial.id, reviewer)))

    def require_revealed(trial: Trial, reviewer: str | None) -> None:
        if not revealed(trial, reviewer):
            who = "give ?reviewer= and " if reviewer is None else ""
            raise HTTPException(403, f"blinded review: {who}submit an annotation of this trial first")

    def require_unblinded(what: str) -> None:
        if blinded:
            raise HTTPException(403, f"blinded review: {what} names the variants; serve the review unblinded")

    def summaries(
        runs: list[Run], trials: dict[str, Trial], reviewer: str | None, ids: list[str]
    ) -> list[TrialOut]:
        latest = store.latest()
        by_trial: dict[str, set[str]] = {}
        for a in latest:
            by_trial.setdefault(a.trial_id, set()).add(a.reviewer)
        labels = {t: f"#{i + 1}" for i, t in enumerate(shuffled(trials, reviewer))}
        rlabels = run_labels(runs)
        out = []
        for t in ids:
            trial, who = trials[t], by_trial.get(t, set())
            out.append(
                TrialOut(
                    id=t,
                    label=labels[t],
                    run_id=trial.run_id,
                    run_label=rlabels[trial.run_id],
                    friction=trial.friction,
                    reviewed=(reviewer in who) if reviewer is not None else bool(who),
                    reviewers=len(who),
                    unreadable=trial.unreadable,
                )
            )
        return out

    @router.get("/api/review/config", response_model=ConfigOut, tags=["review"], responses=errors())
    def config() -> ConfigOut:
        """The review's mode and the annotation vocabulary."""
        return ConfigOut(
            blinded=blinded, categories=list(CATEGORIES), note_max=NOTE_MAX, reviewer_pattern=REVIEWER_PATTERN
        )

    @router.get("/api/review/runs", response_model=list[RunOut], tags=["review"], responses=errors())
    def list_runs() -> list[RunOut]:
        """`tract eval` runs under the results directory, and the dashboard's recordings."""
        runs, _ = catalog.scan()
        labels = run_labels(runs)
        return [
            RunOut(id=r.id, label=labels[r.id], kind=r.kind, trials=len(r.trials), modified=r.modified)
            for r in runs
        ]

    @router.get("/api/review/trials", response_model=list[TrialOut], tags=["review"], responses=errors())
    def list_trials(
        reviewer: ReviewerQ = None,
        run: RunId = None,
        friction: Annotated[str | None, Query(pattern=r"^[a-z]{1,16}$", description="condition")] = None,
        reviewed: Annotated[
            bool | None, Query(description="by this reviewer (by anyone if none given)")
        ] = None,
        include_all: Annotated[
            bool, Query(alias="all", description="also teleop demonstrations and recordings without a tick")
        ] = False,
    ) -> list[TrialOut]:
        """Trials, in this reviewer's shuffled order when blinded, filtered by run, condition, reviewed."""
        runs, trials = catalog.scan()
        if not include_all:
            trials = {k: t for k, t in trials.items() if t.offered}
        ids = shuffled(trials, reviewer) if blinded else sorted(trials, key=lambda t: trials[t].key)
        ids = [
            t
            for t in ids
            if (run is None or trials[t].run_id == run) and friction in (None, trials[t].friction)
        ]
        out = summaries(runs, trials, reviewer, ids)
        return [t for t in out if reviewed is None or t.reviewed == reviewed]

    @router.get(
        "/api/review/trials/{trial_id}",
        response_model=TrialDetailOut,
        tags=["review"],
        responses=errors(404, 503),
    )
    def trial_detail(trial_id: TrialId, reviewer: ReviewerQ = None) -> TrialDetailOut:
        """One trial for the player: its views, timeline, and (once unblinded) what it was."""
        runs, trials, trial = lookup(trial_id)
        views = player(trial)
        first = next(iter(views.values()))
        mine = store.latest(trial.id, reviewer) if reviewer is not None else []
        unblinded = _json_safe(trial.facts) if revealed(trial, reviewer) else None
        return TrialDetailOut(
            **summaries(runs, trials, reviewer, [trial_id])[0].model_dump(),
            ticks=first.ticks.tolist(),
            times=[round(float(t), 4) for t in first.times],
            duration_s=first.duration_s,
            views=[ViewOut(name=n, ticks=v.ticks.tolist()) for n, v in views.items()],
            automated_success=trial.automated_success,
            annotation=AnnotationOut.of(mine[-1]) if mine else None,
            unblinded=unblinded,
        )

    @router.get(
        "/api/review/trials/{trial_id}/frames/{view}",
        tags=["review"],
        response_class=Response,
        responses={200: {"content": {"image/jpeg": {}}}, **errors(404, 503)},
    )
    def frame(
        trial_id: TrialId, view: ViewName, tick: Annotated[int, Query(ge=0, le=10_000_000)] = 0
    ) -> Response:
        """The view's image at ``tick`` (the latest one logged at or before it), as it was recorded."""
        _, _, trial = lookup(trial_id)
        views = player(trial)
        if view not in views:
            raise HTTPException(404, f"trial {trial_id!r} has no view {view!r}; it has {', '.join(views)}")
        image = views[view].at(tick)
        if image is None:
            raise HTTPException(404, f"view {view!r} has no image at or before tick {tick}")
        headers = {"Cache-Control": "private, max-age=3600"}
        return Response(image, media_type=views[view].media_type, headers=headers)

    @router.get(
        "/api/review/trials/{trial_id}/telemetry",
        response_model=TelemetryOut,
        tags=["review"],
        responses=errors(403, 404, 503),
    )
    def telemetry(trial_id: TrialId, reviewer: ReviewerQ = None) -> TelemetryOut:
        """Raw vs accepted phase, γ, k_t, s_t and the loop's events: withheld while blinded."""
        _, _, trial = lookup(trial_id)
        require_revealed(trial, reviewer)
        try:
            return _telemetry(trial.recording)
        except UNREADABLE as exc:
            raise HTTPException(
                503, f"trial {trial_id!r}: {unreadable_reason(exc, trial.recording)}"
            ) from exc

    @router.post(
        "/api/review/trials/{trial_id}/viewer",
        response_model=ViewerOut,
        tags=["review"],
        responses=errors(403, 404, 503),
    )
    def open_viewer(trial_id: TrialId, reviewer: ReviewerQ = None) -> ViewerOut:
        """Serve the full recording in rerun's web viewer (127.0.0.1 only): withheld while blinded."""
        _, _, trial = lookup(trial_id)
        require_revealed(trial, reviewer)
        if not viewers:
            viewers.append(RerunViewer())
        try:
            return ViewerOut(url=viewers[0].open(trial.recording))
        except (OSError, RuntimeError) as exc:  # TimeoutError is an OSError
            raise HTTPException(503, f"rerun's web viewer did not start: {exc}") from exc

    @router.get(
        "/api/review/trials/{trial_id}/annotations",
        response_model=list[AnnotationOut],
        tags=["review"],
        responses=errors(403, 404),
    )
    def history(trial_id: TrialId, reviewer: ReviewerQ = None) -> list[AnnotationOut]:
        """Every version submitted for the trial, oldest first; blinded: only the reviewer's own."""
        lookup(trial_id)
        if blinded and reviewer is None:
            raise HTTPException(
                403, "blinded review: give ?reviewer= (reviewers see only their own annotations)"
            )
        return [AnnotationOut.of(a) for a in store.history(trial_id, reviewer)]

    @router.post(
        "/api/review/trials/{trial_id}/annotations",
        response_model=AnnotationOut,
        status_code=201,
        tags=["review"],
        responses=errors(404, 409, 503, body=True),
    )
    def submit(trial_id: TrialId, body: Annotated[AnnotationIn, Body()]) -> AnnotationOut:
        """Append a version of this reviewer's annotation; an edit names the version it replaces."""
        _, _, trial = lookup(trial_id)
        duration = next(iter(player(trial).values())).duration_s
        if body.end_s is not None and body.end_s > duration:
            raise HTTPException(422, f"end_s {body.end_s} s is after the end of the trial ({duration:.2f} s)")
        verdict = Verdict(**body.model_dump(exclude={"reviewer", "base_version"}))
        blind = blinded and body.base_version is None  # later versions are made after unblinding
        try:
            ann = store.submit(trial.id, trial.key, body.reviewer, verdict, body.base_version, blind)
        except StaleVersion as exc:
            raise HTTPException(409, str(exc)) from exc
        return AnnotationOut.of(ann)

    @router.get(
        "/api/review/export",
        tags=["review"],
        response_class=Response,
        responses={200: {"content": {"text/csv": {}, "application/octet-stream": {}}}, **errors(403)},
    )
    def export(
        fmt: Annotated[Literal["csv", "parquet"], Query(alias="format")] = "csv",
        history: Annotated[bool, Query(description="every version, or only the latest per reviewer")] = True,
    ) -> Response:
        """The annotations (with the trial keys, which name variants): refused while blinded."""
        require_unblinded("the export")
        df = store.frame(history)
        name = f"reviews.{fmt}"
        headers = {"Content-Disposition": f'attachment; filename="{name}"'}
        if fmt == "csv":
            return Response(df.write_csv(), media_type="text/csv", headers=headers)
        buf = io.BytesIO()
        df.write_parquet(buf)
        return Response(buf.getvalue(), media_type="application/octet-stream", headers=headers)

    @router.get("/api/review/results", response_model=ResultsOut, tags=["review"], responses=errors(403, 404))
    def results_from_reviews(run: Annotated[str, Query(pattern=f"^[0-9a-f]{{{ID_LENGTH}}}$")]) -> ResultsOut:
        """Table I of one `tract eval` run from the reviews, with Cohen's κ: refused while blinded."""
        require_unblinded("Table I")
        runs, _ = catalog.scan()
        match = [r for r in runs if r.id == run and r.kind == "eval"]
        if not match:
            raise HTTPException(404, f"no `tract eval` run with id {run!r}")
        table = table_from_reviews(match[0].path, store)
        rows = [
            ReviewedTrialOut(
                id=store.opaque(trial_key(match[0].path, r["trial_id"])),
                source=r["ambiguity_source"],
                **{k: _json_safe(r[k]) for k in ReviewedTrialOut.model_fields if k not in ("id", "source")},
            )
            for r in table.trials.iter_rows(named=True)
        ]
        agreement = [AgreementOut(**_json_safe(r)) for r in table.agreement.iter_rows(named=True)]
        return ResultsOut(run_id=run, markdown=table.markdown, trials=rows, agreement=agreement)

    @router.get("/review", include_in_schema=False)
    def page() -> FileResponse:
        return FileResponse(STATIC / "review.html")

    @router.get("/review/review.js", include_in_schema=False)
    def script() -> FileResponse:
        return FileResponse(STATIC / "review.js", media_type="text/javascript")

    @router.get("/review/review.css", include_in_schema=False)
    def style() -> FileResponse:
        return FileResponse(STATIC / "review.css", media_type="text/css")

    return router

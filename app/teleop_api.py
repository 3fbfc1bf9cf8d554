"""The teleop JSON API (``/api/teleop``): status and ownership, run / pause and the rate of sim time,
gripper and nudges, record / stop / save / discard / re-record, phase labels and their timeline, a
dataset's episodes (list, delete), and the controls the page offers (keys, rates, steps).

Bodies are validated by pydantic (unknown fields refused, 422). A request that the recorder's state,
the task graph or the ownership does not allow answers 409 with the reason (an illegal label is one);
a bad dataset path 400; an unknown episode or dataset 404; a sim thread that does not answer 504.
Datasets are named by a relative path under the configured root, never by an absolute path.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Annotated, Literal, TypeVar

from fastapi import APIRouter, HTTPException, Query
from fastapi import Path as PathParam
from pydantic import BaseModel, ConfigDict, Field, StrictBool  # strict: 1 or "yes" is no switch

from app.contract import Route, errors
from app.loops import FRICTIONS
from app.server import RateIn, Seed
from app.teleop import DATASET_PATTERN, EpisodeRow, Teleop
from app.teleop_input import MAX_STEP, MOVES, SHORTCUTS, Shortcut, move_delta
from tract_core.errors import UsageError
from tract_core.task_graph import WIPING_GRAPH
from tract_core.teleop import Refused

T = TypeVar("T")
Friction = Literal[FRICTIONS]  # the dashboard's friction conditions
Axis = Literal[tuple(MOVES)]  # "+x" .. "-z"
Dataset = Annotated[str, Field(pattern=DATASET_PATTERN, description="a folder under the datasets root")]
Phase = Annotated[int, Field(ge=0, lt=WIPING_GRAPH.num_phases)]
DatasetQuery = Annotated[
    str | None,
    Query(
        pattern=DATASET_PATTERN, description="a folder under the datasets root (default: the configured one)"
    ),
]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class EpisodeIn(_Strict):
    seed: Seed = 0
    friction: Friction = "nominal"


class SaveIn(_Strict):
    dataset: Dataset | None = None


class EventIn(_Strict):
    event: Literal["next", "rewipe", "oracle"] = Field(
        description='"next": n(c); "rewipe": P4 -> P2; "oracle": the oracle\'s live phase'
    )


class PhaseIn(_Strict):
    phase: Phase = Field(description="an explicit phase (must be a legal edge)")


# exactly one of the two, in the schema itself: a body that names both or neither is a 422 the
# OpenAPI spec predicts, not a check of the handler's
LabelIn = EventIn | PhaseIn


class RunIn(_Strict):
    running: StrictBool | None = Field(None, description="true: run, false: pause, null or left out: flip")


class GripperIn(_Strict):
    closed: StrictBool | None = Field(None, description="true: close, false: open, null or left out: flip")


class NudgeIn(_Strict):
    axis: Axis
    step: float = Field(0.005, gt=0.0, le=MAX_STEP, allow_inf_nan=False, description="[m]")


class RelabelIn(_Strict):
    start: int = Field(ge=0, description="first frame")
    stop: int = Field(gt=0, description="one past the last frame")
    phase: Phase


class TeleopOut(BaseModel):
    active: bool = Field(description="the session is running the teleop loop")
    owner: int | None = Field(description="viser client id that drives teleop, if any")
    sim_state: str = Field(description="the session's state: running, paused, ended, ...")
    rate: float = Field(description="sim seconds per wall second")
    sim_time: float
    recording: str
    tick: int
    frames: int
    label: int | None
    oracle: int | None = Field(description="the privileged phase oracle's live suggestion")
    suggestion_legal: bool
    seed: int | None
    friction: str | None
    phase_sequence: list[int]
    clamps: dict[str, bool]
    gripper: float
    locked: bool
    target: list[float] = Field(description="position + wxyz the attractor heads for")
    attractor: list[float]


class TimelineOut(BaseModel):
    labels: list[int]
    oracle: list[int]


class SavedOut(BaseModel):
    dataset: str
    episode_index: int


class LabelOut(BaseModel):
    label: int


class ControlsOut(BaseModel):
    shortcuts: list[Shortcut] = Field(description="key, action, label, and the endpoint and body it posts")
    rates: list[float]
    steps: list[float] = Field(description="[m] nudge step sizes")
    default_step: float


def teleop_router(teleop: Teleop) -> APIRouter:
    router = APIRouter(prefix="/api/teleop", tags=["teleop"], route_class=Route)

    def status() -> TeleopOut | None:
        loop = teleop.built
        if loop is None:
            return None
        st, sim = loop.status(), teleop.session.status
        return TeleopOut(
            active=teleop.active,
            owner=teleop.owner,
            sim_state=str(sim.state),
            rate=sim.rate,
            sim_time=sim.sim_time,
            recording=str(st.recording),
            tick=st.tick,
            frames=st.frames,
            label=st.label,
            oracle=st.oracle,
            suggestion_legal=st.suggestion_legal,
            seed=st.seed,
            friction=st.condition,
            phase_sequence=st.phase_sequence,
            clamps=st.clamps,
            gripper=st.gripper,
            locked=st.locked,
            target=st.target.tolist(),
            attractor=st.attractor.tolist(),
        )

    @router.get("", response_model=TeleopOut | None)
    def get_status() -> TeleopOut | None:
        """The teleop loop's state (null until teleop was first used)."""
        return status()

    @router.get("/controls", response_model=ControlsOut)
    def controls() -> ControlsOut:
        """The keys (the viser panel's hotkeys, which the page handles too), speeds and step sizes."""
        c = teleop.config
        return ControlsOut(
            shortcuts=list(SHORTCUTS),
            rates=list(c.rates),
            steps=list(c.step_sizes),
            default_step=c.default_step,
        )

    @router.post("/run", response_model=TeleopOut, responses=errors(409, 504, body=True))
    def run(body: RunIn | None = None) -> TeleopOut | None:
        """Run or pause sim time; paused, a recording adds no frame."""
        _call(lambda: teleop.run((body or RunIn()).running, None))
        return status()

    @router.put("/rate", response_model=TeleopOut | None, responses=errors(409, 504, body=True))
    def rate(body: RateIn) -> TeleopOut | None:
        """Sim seconds per wall second of the real-time pacing (0.25-1)."""
        _call(lambda: teleop.set_rate(body.rate, None))
        return status()

    @router.post("/gripper", response_model=TeleopOut, responses=errors(409, body=True))
    def gripper(body: GripperIn | None = None) -> TeleopOut | None:
        _call(lambda: teleop.gripper((body or GripperIn()).closed, None))
        return status()

    @router.post("/nudge", response_model=TeleopOut, responses=errors(409, body=True))
    def nudge(body: NudgeIn) -> TeleopOut | None:
        """Move the target by one step along an axis (the move keys)."""
        _call(lambda: teleop.nudge(move_delta(body.axis, body.step), None))
        return status()

    @router.post("/mode", response_model=TeleopOut, responses=errors(409, 504, body=True))
    def mode(body: EpisodeIn | None = None) -> TeleopOut | None:
        """Teleop mode without recording: a fresh episode, paced in real time at the session's rate."""
        body = body or EpisodeIn()
        _call(lambda: teleop.enter(body.seed, body.friction, None))
        return status()

    @router.post("/record", response_model=TeleopOut, responses=errors(409, 504, body=True))
    def record(body: EpisodeIn | None = None) -> TeleopOut | None:
        """Reset to a fresh episode and record it."""
        body = body or EpisodeIn()
        _call(lambda: teleop.record(body.seed, body.friction, None))
        return status()

    @router.post("/stop", response_model=TeleopOut, responses=errors(409, 504))
    def stop() -> TeleopOut | None:
        """End the recording; the episode then waits for save, discard or re-record."""
        _call(lambda: teleop.stop(None))
        return status()

    @router.post("/save", response_model=SavedOut, responses=errors(400, 409, body=True))
    def save(body: SaveIn | None = None) -> SavedOut:
        """Append the stopped episode (source "teleop") to the dataset through the LeRobot writer."""
        name = (body.dataset if body else None) or teleop.config.dataset
        _, index = _call(lambda: teleop.save(name, None))
        return SavedOut(dataset=name, episode_index=index)

    @router.post("/discard", response_model=TeleopOut, responses=errors(409))
    def discard() -> TeleopOut | None:
        _call(lambda: teleop.discard(None))
        return status()

    @router.post("/rerecord", response_model=TeleopOut, responses=errors(409, 504))
    def rerecord() -> TeleopOut | None:
        """Drop the episode and record it again from the same seed."""
        _call(lambda: teleop.rerecord(None))
        return status()

    @router.post("/label", response_model=LabelOut, responses=errors(409, body=True))
    def label(body: LabelIn) -> LabelOut:
        """Change the label of the frames recorded from now on; an illegal edge answers 409."""
        event = body.event if isinstance(body, EventIn) else body.phase
        return LabelOut(label=_call(lambda: teleop.label(event, None)))

    @router.get("/timeline", response_model=TimelineOut)
    def timeline() -> TimelineOut:
        """Per-frame labels and oracle phases of the recorded frames."""
        loop = teleop.built
        if loop is None:
            return TimelineOut(labels=[], oracle=[])
        labels, oracle = loop.timeline()
        return TimelineOut(labels=labels.tolist(), oracle=oracle.tolist())

    @router.put("/timeline", response_model=TimelineOut, responses=errors(409, body=True))
    def relabel(body: RelabelIn) -> TimelineOut:
        """Set the label of frames [start, stop) of the stopped episode; the sequence must stay legal."""
        _call(lambda: teleop.relabel(body.start, body.stop, body.phase, None))
        return timeline()

    @router.get("/episodes", response_model=list[EpisodeRow], responses=errors(400, 404))
    def episodes(dataset: DatasetQuery = None) -> list[EpisodeRow]:
        """The dataset's episodes: length, phases (run-length collapsed), success, source."""
        name = dataset or teleop.config.dataset
        rows = _call(lambda: teleop.episodes(name))
        if rows is None:
            raise HTTPException(404, f"no dataset {name!r} under {teleop.config.datasets}/")
        return rows

    @router.delete("/episodes/{index}", response_model=list[EpisodeRow], responses=errors(400, 404, 409))
    def delete(index: Annotated[int, PathParam(ge=0)], dataset: DatasetQuery = None) -> list[EpisodeRow]:
        """Delete one episode; the dataset is rewritten with the later episodes renumbered."""
        _call(lambda: teleop.delete(dataset or teleop.config.dataset, index, None))
        return episodes(dataset)

    return router


def _call(fn: Callable[[], T]) -> T:
    """Map the teleop layer's refusals to HTTP answers."""
    try:
        return fn()
    except Refused as exc:
        raise HTTPException(409, str(exc)) from exc
    except UsageError as exc:
        raise HTTPException(400, str(exc)) from exc
    except LookupError as exc:
        raise HTTPException(404, exc.args[0]) from exc
    except TimeoutError as exc:
        raise HTTPException(504, f"the simulation did not answer in time: {exc}") from exc

"""Rerun recording of a run, shared by the dashboard and the evaluation.

:class:`RunRecorder` turns the control loop's :class:`~tract_core.telemetry.TickRecord` stream into
one ``.rrd`` file with a default blueprint. Every tick is stamped on two timelines: ``tick``
(sequence) and ``sim_time`` (duration). Ticks are buffered and sent as columns once per
``RecorderConfig.batch`` ticks (text events at once). What it logs, by entity:

- ``camera/<name>``, ``board``: JPEG images (``cv2.imencode`` + ``rr.EncodedImage``);
- ``world/ee``, ``world/attractor``: TCP and commanded attractor poses; ``world/correction``: the
  integrator's translation correction T^TE -> T^cmd (Eq. 12) as an arrow;
- ``phase/raw`` c̃_t, ``phase/accepted`` c_t, ``phase/oracle``; ``manager/p_adv``, ``manager/e_rw``
  (Eqs. 3-5);
- ``route/gamma`` the per-query gate γ_{t,j}, j = 0..H-1, as one multi-component ``Scalars``
  (Eq. 6; BarChart would cost ~20x and cannot be read back), ``route/k_t``;
- ``integrator/s``, ``integrator/rho``, ``integrator/e_tilde``, ``integrator/R`` (Eqs. 10-11);
- ``command/policy`` (ensemble output), ``command/sent`` (after the integrator), 7-D each;
- ``wipe/completion``, ``contact/force``, ``friction/pad_mu`` (the sliding μ under the pad:
  privileged, where the invisible sticky spots are);
- ``events/<category>``: text for transitions, lineage resets, integrator resets, clamps, the
  loop's own events (stalls, env resets), run-level events (start, divergence, end) and
  ``events/verdict``, the evaluation's judgement of a run that ended (:mod:`tract_core.eval.judge`).

:func:`read_series` reads one entity back into polars with rerun's own ``RrdReader``. Reading a file
back costs a decode of all of it; a recorder made with ``keep_sent`` also remembers the images and
events it has sent (:meth:`RunRecorder.sent_images`, :meth:`RunRecorder.sent_events`), so that the
dashboard serves its live run from memory rather than decoding the growing file on every request.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import polars as pl
import rerun as rr
import rerun.blueprint as rrb

from tract_core.spaces import ACTION_NAMES
from tract_core.task_graph import WIPING_GRAPH, TaskGraph
from tract_core.telemetry import TickRecord

APP_ID = "tract"
JPEG = "image/jpeg"


@dataclass(frozen=True)
class RecorderConfig:
    cameras: tuple[str, ...] = ("external", "wrist")  # views laid out by the default blueprint
    horizon: int = 30  # H, names the γ components
    jpeg_quality: int = 85
    board_every: int = 15  # ticks between board images (2 Hz at 30 Hz)
    # Ticks per send_columns call (1 s). rerun's per-call cost, and the native memory it keeps per
    # logged row (rerun-io/rerun#12623: ~3 MB per 18k single-row logs, never returned), are paid per
    # batch instead of per tick.
    batch: int = 30


def default_path(recordings_dir: str | Path, variant: str, seed: int) -> Path:
    """``<dir>/<YYYYmmdd-HHMMSS>_<variant>_<seed>.rrd``, with a counter if that name is taken."""
    stem = f"{time.strftime('%Y%m%d-%H%M%S')}_{variant}_{seed}"
    path = Path(recordings_dir) / f"{stem}.rrd"
    n = 1
    while path.exists():
        path = Path(recordings_dir) / f"{stem}-{n}.rrd"
        n += 1
    return path


def default_blueprint(config: RecorderConfig) -> rrb.Blueprint:
    """Cameras and board | 3-D poses, phases, γ | integrator, Manager evidence, wipe, events."""
    views = [rrb.Spatial2DView(origin=f"/camera/{c}", name=c) for c in config.cameras]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(*views, rrb.Spatial2DView(origin="/board", name="board")),
            rrb.Vertical(
                rrb.Spatial3DView(origin="/world", name="EE vs attractor"),
                rrb.TimeSeriesView(origin="/phase", name="raw c̃ vs accepted c"),
                rrb.TimeSeriesView(origin="/route", name="route gate γ_j and k_t"),
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/integrator", name="s, ρ, ẽ, R"),
                rrb.TimeSeriesView(origin="/manager", name="p_adv, e_rw"),
                # one axis per quantity: completion is 0-1, the pad force 0-30 N, μ 0.3-1.2
                rrb.TimeSeriesView(origin="/wipe", name="wipe completion (0-1)"),
                rrb.TimeSeriesView(origin="/contact", name="contact force [N]"),
                rrb.TimeSeriesView(origin="/friction", name="sliding μ under the pad"),
                rrb.TextLogView(origin="/events", name="events"),
            ),
            column_shares=[1, 2, 2],
        ),
        collapse_panels=True,
    )


@dataclass(frozen=True)
class SentImages:
    """One image entity's rows as its recording holds them once sent: what reading it back gives."""

    ticks: np.ndarray  # int64[N], increasing
    times_ns: np.ndarray  # int64[N], sim time [ns] (rerun stores durations in ns)
    blobs: tuple[bytes, ...]  # the N encoded images
    media_type: str


class RunRecorder:
    """Streams one run to ``path`` (an .rrd file); use as a context manager or call :meth:`close`.

    ``keep_sent``: remember the images and events sent so far (readable from any thread), at the
    cost of holding the run's JPEGs in memory until the recorder is dropped.
    """

    def __init__(
        self,
        path: str | Path,
        config: RecorderConfig | None = None,
        graph: TaskGraph = WIPING_GRAPH,
        keep_sent: bool = False,
    ) -> None:
        self.config = config or RecorderConfig()
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._graph = graph
        self._rec = rr.RecordingStream(APP_ID, recording_id=self.path.stem)
        self._rec.save(self.path, default_blueprint=default_blueprint(self.config))
        self._prev: TickRecord | None = None
        self._columns: dict[str, _Column] = {}
        self._pending = 0  # ticks buffered since the last flush
        self._keep = keep_sent
        self._sent_lock = threading.Lock()
        self._sent_images: dict[str, tuple[list[int], list[int], list[bytes]]] = {}
        self._sent_events: dict[str, list[str]] = {}
        self._log_styles()

    def _log_styles(self) -> None:
        log = self._rec.log
        H = self.config.horizon
        log("route/gamma", rr.SeriesLines(names=[f"γ_{j}" for j in range(H)], widths=1.0), static=True)
        log("command/policy", rr.SeriesLines(names=[f"policy {n}" for n in ACTION_NAMES]), static=True)
        log("command/sent", rr.SeriesLines(names=[f"sent {n}" for n in ACTION_NAMES]), static=True)
        log("phase/raw", rr.SeriesLines(names="raw c̃", colors=[230, 120, 30]), static=True)
        log(
            "phase/accepted",
            rr.SeriesLines(names="accepted c", colors=[30, 110, 230], widths=2.5),
            static=True,
        )
        log("phase/oracle", rr.SeriesLines(names="oracle", colors=[150, 150, 150]), static=True)
        log("world/ee", rr.TransformAxes3D(0.08), static=True)
        log("world/attractor", rr.TransformAxes3D(0.12), static=True)

    def log(self, rec: TickRecord, board: np.ndarray | None = None) -> None:
        """Buffer one tick; ``board`` is the top-down board image (see :meth:`board_due`)."""
        row = (rec.tick, rec.time_s)
        for name, image in rec.images.items():
            self._column(f"camera/{name}", _images).append(row, self._jpeg(image))
        if board is not None:
            self._column("board", _images).append(row, self._jpeg(board))
        for entity, pose in (("world/ee", rec.ee_pose), ("world/attractor", rec.attractor_pose)):
            if pose is not None:
                self._column(entity, _transforms).append(row, np.asarray(pose, dtype=np.float64))
        if rec.policy_action is not None and rec.command is not None and rec.correction is not None:
            start = np.asarray(rec.policy_action[:3], dtype=np.float64)
            self._column("world/correction", _arrows).append(row, (start, rec.command[:3] - start))
        for entity, v in self._scalar_values(rec).items():
            if v is not None:
                self._column(entity, _scalars).append(row, np.atleast_1d(np.asarray(v, dtype=np.float64)))
        self._events(rec)
        self._prev = rec
        self._pending += 1
        if self._pending >= self.config.batch:
            self.flush()

    def _column(self, entity: str, kind: Callable[[list], rr.ComponentColumnList]) -> _Column:
        col = self._columns.get(entity)
        if col is None:
            col = self._columns[entity] = _Column(kind)
        return col

    def flush(self) -> None:
        """Send the buffered ticks, one ``send_columns`` call per entity."""
        for entity, col in self._columns.items():
            ticks, times_ns, values = col.send(self._rec, entity)
            if self._keep and col.kind is _images and ticks:
                with self._sent_lock:
                    kept = self._sent_images.setdefault(entity, ([], [], []))
                    kept[0].extend(ticks)
                    kept[1].extend(times_ns)
                    kept[2].extend(values)
        self._pending = 0

    def sent_images(self) -> dict[str, SentImages]:
        """Every image entity sent so far (``camera/<name>``, ``board``); empty without ``keep_sent``."""
        with self._sent_lock:
            return {
                entity: SentImages(np.array(t, np.int64), np.array(ns, np.int64), tuple(blobs), JPEG)
                for entity, (t, ns, blobs) in self._sent_images.items()
            }

    def sent_events(self, category: str) -> list[str]:
        """The texts logged to ``events/<category>`` so far, in order; empty without ``keep_sent``."""
        with self._sent_lock:
            return list(self._sent_events.get(category, ()))

    @staticmethod
    def _scalar_values(rec: TickRecord) -> dict[str, float | int | np.ndarray | None]:
        return {
            "phase/raw": rec.raw_phase,
            "phase/accepted": rec.accepted_phase,
            "phase/oracle": rec.oracle_phase,
            "manager/p_adv": rec.p_adv,
            "manager/e_rw": rec.e_rw,
            "route/gamma": rec.gamma,
            "route/k_t": rec.k_t,
            "integrator/s": rec.s,
            "integrator/rho": rec.rho,
            "integrator/e_tilde": rec.e_tilde,
            "integrator/R": rec.R,
            "command/policy": rec.policy_action,
            "command/sent": rec.command,
            "contact/force": rec.contact_force,
            "friction/pad_mu": rec.pad_mu,
            "wipe/completion": None if rec.dirt_remaining is None else 1.0 - rec.dirt_remaining,
        }

    def _events(self, rec: TickRecord) -> None:
        """One text line per category and tick, so that each reads back as one row."""
        prev = self._prev
        names = self._graph.names
        lines: dict[str, tuple[str, str]] = {}
        if rec.transition and prev is not None and prev.accepted_phase is not None:
            kind = "rework" if rec.rework else "transition"
            edge = f"{names[prev.accepted_phase]} -> {names[rec.accepted_phase]}"
            lines["transition"] = ("INFO", f"{kind} {edge} (q={rec.transition_seq})")
        if prev is not None and rec.epoch != prev.epoch:
            lines["lineage"] = ("WARN", f"lineage reset: execution epoch {prev.epoch} -> {rec.epoch}")
        if rec.integrator_event:
            lines["integrator"] = ("DEBUG", f"integrator: {rec.integrator_event}")
        was = {k for k, v in prev.clamps.items() if v} if prev is not None else set()
        rising = sorted(k for k, v in rec.clamps.items() if v and k not in was)
        if rising:
            lines["clamp"] = ("WARN", "clamp active: " + ", ".join(rising))
        if rec.events:
            lines["loop"] = ("WARN", "; ".join(rec.events))
        if lines:
            self._rec.set_time("tick", sequence=rec.tick)
            self._rec.set_time("sim_time", duration=rec.time_s)
        for category, (level, text) in lines.items():
            self._text(category, text, level)

    def _text(self, category: str, text: str, level: str) -> None:
        self._rec.log(f"events/{category}", rr.TextLog(text, level=level))
        if self._keep:
            with self._sent_lock:
                self._sent_events.setdefault(category, []).append(text)

    def event(self, text: str, level: str = "INFO", category: str = "run") -> None:
        """A run-level event (start, divergence, end of run; ``events/verdict``: how it was judged)
        at the last logged tick (0 before any)."""
        prev = self._prev
        self._rec.set_time("tick", sequence=prev.tick if prev is not None else 0)
        self._rec.set_time("sim_time", duration=prev.time_s if prev is not None else 0.0)
        self._text(category, text, level)

    @property
    def empty(self) -> bool:
        """No tick was logged (a run reset before it ran)."""
        return self._prev is None

    def board_due(self, tick: int) -> bool:
        return tick % self.config.board_every == 0

    def _jpeg(self, image: np.ndarray) -> bytes:
        bgr = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2BGR)
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, self.config.jpeg_quality])
        if not ok:
            raise ValueError(f"JPEG encoding failed for an image of shape {image.shape}")
        return buf.tobytes()

    def close(self) -> None:
        """Send what is buffered and finish the file (idempotent)."""
        if self._rec is not None:
            self.flush()
            self._rec.flush()
            self._rec.disconnect()
            self._rec = None

    def __enter__(self) -> RunRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _Column:
    """One entity's buffered rows: (tick, sim_time) and a value, turned into components by ``kind``."""

    def __init__(self, kind: Callable[[list], rr.ComponentColumnList]) -> None:
        self.kind = kind
        self.ticks: list[int] = []
        self.times: list[float] = []
        self.values: list = []

    def append(self, row: tuple[int, float], value: object) -> None:
        self.ticks.append(row[0])
        self.times.append(row[1])
        self.values.append(value)

    def send(self, rec: rr.RecordingStream, entity: str) -> tuple[list[int], list[int], list]:
        """Send the buffered rows and hand them back: ticks, sim times [ns] as stored, values."""
        ticks, values = self.ticks, self.values
        if not ticks:
            return [], [], []
        # in ns here, so that what was sent is known exactly (rerun would round seconds the same way)
        times_ns = np.round(np.asarray(self.times, dtype=np.float64) * 1e9).astype(np.int64)
        indexes = [
            rr.TimeColumn("tick", sequence=np.asarray(ticks)),
            rr.TimeColumn("sim_time", duration=times_ns.astype("timedelta64[ns]")),
        ]
        rec.send_columns(entity, indexes=indexes, columns=self.kind(values))
        self.ticks, self.times, self.values = [], [], []
        return ticks, times_ns.tolist(), values


def _scalars(values: list[np.ndarray]) -> rr.ComponentColumnList:
    """One Scalars row per tick; a vector (γ over the horizon, a 7-D command) is one row of K values."""
    return rr.Scalars.columns(scalars=np.concatenate(values)).partition([len(v) for v in values])


def _transforms(poses: list[np.ndarray]) -> rr.ComponentColumnList:
    """Position + quaternion wxyz (the TickRecord convention) -> rerun's xyzw."""
    p = np.stack(poses)
    return rr.Transform3D.columns(translation=p[:, :3], quaternion=p[:, [4, 5, 6, 3]])


def _arrows(pairs: list[tuple[np.ndarray, np.ndarray]]) -> rr.ComponentColumnList:
    origins, vectors = zip(*pairs, strict=True)
    return rr.Arrows3D.columns(origins=np.stack(origins), vectors=np.stack(vectors)).partition(
        [1] * len(pairs)
    )


def _images(jpegs: list[bytes]) -> rr.ComponentColumnList:
    return rr.EncodedImage.columns(blob=jpegs, media_type=[JPEG] * len(jpegs))


def read_series(path: str | Path, entity: str, index: str = "tick") -> pl.DataFrame:
    """One entity of a recording as polars, via ``rerun.chunk.RrdReader``.

    Columns: the ``tick`` and ``sim_time`` timelines, then one column per component named by its
    last field (``scalars``, ``text``, ``level``, ...). Components are lists, one per row (a
    ``Scalars`` of one value is a one-element list; ``route/gamma`` holds H values).
    """
    found = read_entities(path, [entity], index)
    if entity not in found:
        raise KeyError(f"{path}: no entity {'/' + entity.strip('/')!r}")
    return found[entity]


def read_entities(path: str | Path, entities: list[str], index: str = "tick") -> dict[str, pl.DataFrame]:
    """Several entities of a recording from one decode of the file, as :func:`read_series` gives
    each; an entity the recording does not hold is left out."""
    from rerun.chunk import RrdReader  # needs datafusion (rerun-sdk[catalog])

    store = RrdReader(str(path)).stream().collect()
    out = {}
    for entity in entities:
        entity_path = "/" + entity.strip("/")
        df = store.reader(index=index, contents=entity_path).to_polars()
        prefix = f"{entity_path}:"
        components = [c for c in df.columns if c.startswith(prefix)]
        if components:
            timelines = [c for c in ("tick", "sim_time") if c in df.columns]
            out[entity] = df.select(*timelines, *[pl.col(c).alias(c.rsplit(":", 1)[-1]) for c in components])
    return out

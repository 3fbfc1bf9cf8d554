"""The review's catalog: every trial of every `tract eval` run and every dashboard recording.

A trial of an eval run is a ``trials.parquet`` row whose ``.rrd`` exists; a dashboard recording
``recordings/*.rrd`` is one trial of the run "recordings". Parsed files are cached by mtime; the
live run's recording is described from its recorder (app.review_frames serves its frames).
"""

from __future__ import annotations

import logging
import re
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import polars as pl

from app.paths import inside
from tract_core.eval.outputs import TRIALS
from tract_core.eval.reviews import load_trials, trial_key
from tract_core.rerun_log import RunRecorder, read_entities
from tract_core.review_store import (
    ReviewStore,
)
from tract_core.teleop import TELEOP

log = logging.getLogger(__name__)
RECORDINGS = "recordings"  # the dashboard's run name
_DASHBOARD_FILE = re.compile(r"^\d{8}-\d{6}_(?P<variant>[A-Za-z0-9]+)_(?P<seed>\d+)(?:-\d+)?\.rrd$")
_START_EVENT = re.compile(r"friction=(?P<friction>[a-z]+)")
# what rerun's reader raises on a file it cannot read: truncated, still growing (no tick index before
# the first batch of ticks is written), killed before its footer, or not an .rrd at all
UNREADABLE = (RuntimeError, ValueError, OSError)
# the recorder writing a recording now, if it is this process's live run (see Session.live_recording)
LiveRecording = Callable[[Path], RunRecorder | None]


@dataclass(frozen=True)
class Trial:
    id: str  # opaque, public
    key: str  # the review store's key (names the variant: never sent while blinded)
    run_id: str
    friction: str
    recording: Path
    automated_success: bool | None
    facts: dict[str, Any]  # what unblinding reveals: the trials.parquet row, or the recording's name facts
    unreadable: str | None = None  # why the recording cannot be read, when it cannot
    # listed by default: not a teleop demonstration, not a recording without a tick (a dashboard
    # run reset before it ran); the reviewer asks for the others with ?all=true
    offered: bool = True


@dataclass(frozen=True)
class Run:
    id: str
    name: str  # directory relative to the results root, or "recordings"
    kind: Literal["eval", "recordings"]
    path: Path
    modified: float
    trials: tuple[str, ...] = ()


class Catalog:
    """Scans the results and recordings directories on every call; parsed files are cached by mtime,
    and the live run's recording is described from its recorder (its mtime changes every second)."""

    def __init__(
        self, results: Path, recordings: Path, store: ReviewStore, live: LiveRecording | None = None
    ) -> None:
        self.results, self.recordings, self.store = Path(results), Path(recordings), store
        self.live = live
        self._cache: dict[Path, tuple[int, Any]] = {}
        self._lock = threading.Lock()

    def _cached(self, path: Path, parse: Callable[[Path], Any]) -> Any:
        mtime = path.stat().st_mtime_ns
        with self._lock:
            hit = self._cache.get(path)
        if hit is not None and hit[0] == mtime:
            return hit[1]
        value = parse(path)
        with self._lock:
            self._cache[path] = (mtime, value)
        return value

    def scan(self) -> tuple[list[Run], dict[str, Trial]]:
        """Every run and every reviewable trial (one with a recording), by opaque id."""
        runs: list[Run] = []
        trials: dict[str, Trial] = {}
        seen: set[str] = set()
        for parquet in sorted(self.results.rglob(TRIALS)) if self.results.is_dir() else []:
            if inside(self.results, parquet.relative_to(self.results)) is None:
                continue  # a symlink out of the results directory
            run_dir = parquet.parent
            name = run_dir.resolve().name  # part of every trial key, see trial_key
            if name in seen:
                log.warning("skipping %s: another run directory is also named %r", run_dir, name)
                continue
            seen.add(name)
            run_id = self.store.opaque(f"run:{name}")
            try:
                found = self._cached(parquet, lambda p, r=run_id: self._eval_trials(p, r))
            except (OSError, pl.exceptions.PolarsError) as exc:  # being written, or truncated by a kill
                log.warning("skipping %s: %s", parquet, exc)
                continue
            label = str(run_dir.relative_to(self.results)) if run_dir != self.results else name
            runs.append(
                Run(run_id, label, "eval", run_dir, parquet.stat().st_mtime, tuple(t.id for t in found))
            )
            trials |= {t.id: t for t in found}
        listed = sorted(self.recordings.glob("*.rrd")) if self.recordings.is_dir() else []
        files = [p for p in listed if (q := inside(self.recordings, p.name)) is not None and q.is_file()]
        if files:
            run_id = self.store.opaque(f"run:{RECORDINGS}")
            found = [self._recording(p, run_id) for p in files]
            newest = max(p.stat().st_mtime for p in files)
            runs.append(
                Run(run_id, RECORDINGS, "recordings", self.recordings, newest, tuple(t.id for t in found))
            )
            trials |= {t.id: t for t in found}
        return runs, trials

    def _eval_trials(self, parquet: Path, run_id: str) -> list[Trial]:
        run_dir = parquet.parent
        out = []
        for row in load_trials(run_dir).iter_rows(named=True):
            rec = inside(run_dir, row["recording"]) if row["recording"] else None
            if rec is None or not rec.is_file():
                continue  # run with --no-record (nothing to watch), or a path out of its run directory
            key = trial_key(run_dir, row["trial_id"])
            facts = {"run": run_dir.name, **row}
            out.append(
                Trial(self.store.opaque(key), key, run_id, row["friction"], rec, row["success"], facts)
            )
        return out

    def _recording(self, path: Path, run_id: str) -> Trial:
        recorder = self.live(path) if self.live is not None else None
        if recorder is not None:
            events = recorder.sent_events("run")
            return self._recording_trial(path, run_id, lambda _: (events, not recorder.empty))
        return self._cached(path, lambda p: self._recording_trial(p, run_id, _run_events))

    def _recording_trial(
        self, path: Path, run_id: str, describe: Callable[[Path], tuple[list[str], bool]]
    ) -> Trial:
        """``describe`` gives the run's events and whether it logged a tick."""
        key = f"recording:{path.name}"
        m = _DASHBOARD_FILE.match(path.name)
        facts: dict[str, Any] = {"recording": path.name}
        if m:
            facts |= {"variant": m["variant"], "seed": int(m["seed"])}
        friction, unreadable = "unknown", None
        try:
            events, ticked = describe(path)
        except UNREADABLE as exc:  # listed as unreadable, with the reason; the player answers 503
            log.warning("%s: %s", path, exc)
            events, ticked, unreadable = [], False, unreadable_reason(exc, path)
        for text in events:
            if (f := _START_EVENT.search(text or "")) is not None:
                friction = f["friction"]
                break
        # a teleop demonstration, or a recording without a tick, is listed only with ?all=true
        offered = facts.get("variant") != TELEOP and (ticked or unreadable is not None)
        return Trial(self.store.opaque(key), key, run_id, friction, path, None, facts, unreadable, offered)


def _run_events(path: Path) -> tuple[list[str], bool]:
    """The run's events (none before its start event) and whether it logged a tick (wipe completion
    is logged on every one), from one decode of the file."""
    found = read_entities(path, ["events/run", "wipe/completion"])
    events = found["events/run"]["text"].explode().to_list() if "events/run" in found else []
    return events, "wipe/completion" in found and not found["wipe/completion"].is_empty()


def unreadable_reason(exc: Exception, path: Path) -> str:
    """The reader's message without the file's path or name (they may name the variant)."""
    text = str(exc).replace(str(path), "the file").replace(path.name, "the file")
    return f"its recording cannot be read: {text}"

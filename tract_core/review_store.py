"""The external reviewers' annotations: an append-only SQLite history, latest verdict per reviewer.

Observed phase ambiguity is "a trial-level external review" (paper, Metrics). A review is a
:class:`Verdict` (ambiguity yes / no / not determinable, with its time range and category; stall;
success; a note) by one reviewer on one trial. Storage rules:

- every submission is a new row, numbered ``version`` 1, 2, ... per (trial, reviewer); rows are
  never updated or deleted (SQLite triggers refuse it), so the whole history stays;
- a submission that would replace a reviewer's verdict names the version it is based on; if that is
  not the latest, :class:`StaleVersion` is raised and nothing is written (no lost update);
- what counts for a (trial, reviewer) is the latest version.

Trials are named by an opaque id, an HMAC-SHA256 of the trial's key (``eval:<run>/<trial_id>`` or
``recording:<file>``) under a random secret kept in the database: the id is stable for this
database but cannot be derived from the key, so it reveals no variant.
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import secrets
import sqlite3
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import polars as pl
from pydantic import BaseModel, ConfigDict, Field, model_validator

CATEGORIES: tuple[str, ...] = ("premature_advance", "delayed_transition", "stale_descent", "other")
REVIEWER_PATTERN = r"^[a-z][a-z0-9_.-]{1,31}$"
NOTE_MAX = 2000
ID_LENGTH = 16  # hex characters of the HMAC kept as the public id

Category = Literal["premature_advance", "delayed_transition", "stale_descent", "other"]
ReviewerId = Annotated[str, Field(pattern=REVIEWER_PATTERN, description="lower-case, 2-32 of [a-z0-9_.-]")]
Seconds = Annotated[float, Field(ge=0.0, le=86_400.0, allow_inf_nan=False)]

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value BLOB NOT NULL);
CREATE TABLE IF NOT EXISTS annotations (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    trial_id TEXT NOT NULL,
    trial_key TEXT NOT NULL,
    reviewer TEXT NOT NULL,
    version INTEGER NOT NULL CHECK (version >= 1),
    created_at REAL NOT NULL,
    blind INTEGER NOT NULL,
    ambiguity INTEGER,
    category TEXT,
    start_s REAL,
    end_s REAL,
    stall INTEGER NOT NULL,
    success INTEGER NOT NULL,
    note TEXT NOT NULL,
    UNIQUE (trial_id, reviewer, version)
);
CREATE TRIGGER IF NOT EXISTS annotations_append_only_update BEFORE UPDATE ON annotations
BEGIN SELECT RAISE(ABORT, 'annotations are append-only'); END;
CREATE TRIGGER IF NOT EXISTS annotations_append_only_delete BEFORE DELETE ON annotations
BEGIN SELECT RAISE(ABORT, 'annotations are append-only'); END;
"""
_IS_LATEST = (
    "version = (SELECT MAX(version) FROM annotations AS b"
    " WHERE b.trial_id = a.trial_id AND b.reviewer = a.reviewer)"
)
_LAST_VERSION = "SELECT MAX(version) FROM annotations WHERE trial_id = ? AND reviewer = ?"


class Verdict(BaseModel):
    """One reviewer's judgement of one trial, from what the robot did (never the policy's phase)."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)

    ambiguity: bool | None = Field(
        description="an action pattern incompatible with the physical procedural context was observed; "
        "null: not determinable (the trial ended before a cross-phase pattern could show)"
    )
    category: Category | None = Field(None, description="required when ambiguity is true, else null")
    start_s: Seconds | None = Field(None, description="start of the ambiguous episode [s of sim time]")
    end_s: Seconds | None = Field(None, description="its end [s]; start_s <= end_s")
    stall: bool = Field(description="persistent valid commands without task progress")
    success: bool = Field(description="full-sequence success, confirming or overriding the automated judge")
    note: str = Field(
        "", max_length=NOTE_MAX, pattern=r"^[^\x00-\x08\x0b\x0c\x0e-\x1f\x7f]*$", description="free text"
    )

    @model_validator(mode="after")
    def _episode(self) -> Verdict:
        fields = (self.category, self.start_s, self.end_s)
        if self.ambiguity is True:
            if any(f is None for f in fields):
                raise ValueError("an ambiguity needs its category, start_s and end_s")
            if self.start_s > self.end_s:
                raise ValueError(f"start_s {self.start_s} is after end_s {self.end_s}")
        elif any(f is not None for f in fields):
            raise ValueError("category, start_s and end_s belong to an observed ambiguity only")
        return self


@dataclass(frozen=True)
class Annotation:
    trial_id: str
    trial_key: str
    reviewer: str
    version: int
    created_at: float  # unix time [s]
    blind: bool  # submitted before this reviewer had seen the trial's policy telemetry
    verdict: Verdict

    def row(self) -> dict:
        """One flat record: the columns of the table, of the export and of :data:`EXPORT_SCHEMA`."""
        meta = {
            k: getattr(self, k)
            for k in ("trial_id", "trial_key", "reviewer", "version", "created_at", "blind")
        }
        return meta | self.verdict.model_dump()


class StaleVersion(Exception):
    """The submission was based on a version that is not the reviewer's latest for this trial."""

    def __init__(self, latest: int | None, base: int | None) -> None:
        now = "none" if latest is None else f"version {latest}"
        super().__init__(
            f"stale edit: based on version {base}, but this reviewer's latest annotation of this trial"
            f" is {now}; reload it and submit again"
        )
        self.latest = latest


class ReviewStore:
    """The annotation history in one SQLite file (WAL journal, one connection per operation)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with self._connect() as db:
            db.execute("PRAGMA journal_mode=WAL")
            db.executescript(_SCHEMA)
            db.execute("INSERT OR IGNORE INTO meta VALUES ('secret', ?)", (secrets.token_bytes(32),))
            self._secret = db.execute("SELECT value FROM meta WHERE key = 'secret'").fetchone()[0]

    @contextlib.contextmanager
    def _connect(self) -> Iterator[sqlite3.Connection]:
        db = sqlite3.connect(self.path, timeout=30.0, isolation_level=None)
        db.row_factory = sqlite3.Row
        try:
            yield db
        finally:
            db.close()

    def opaque(self, key: str) -> str:
        """HMAC-SHA256(secret, key), truncated: a stable id that cannot be derived from ``key``."""
        return hmac.new(self._secret, key.encode(), hashlib.sha256).hexdigest()[:ID_LENGTH]

    def submit(
        self,
        trial_id: str,
        trial_key: str,
        reviewer: str,
        verdict: Verdict,
        base_version: int | None,
        blind: bool,
    ) -> Annotation:
        """Append version latest+1, if ``base_version`` is the reviewer's latest (None for the first)."""
        with self._connect() as db:
            db.execute("BEGIN IMMEDIATE")  # the check and the insert hold the write lock together
            try:
                last = db.execute(_LAST_VERSION, (trial_id, reviewer)).fetchone()[0]
                if last != base_version:
                    raise StaleVersion(last, base_version)
                version = 1 if last is None else last + 1
                ann = Annotation(trial_id, trial_key, reviewer, version, time.time(), blind, verdict)
                row = ann.row()
                names, slots = ", ".join(row), ", ".join(f":{c}" for c in row)
                db.execute(f"INSERT INTO annotations ({names}) VALUES ({slots})", row)
                db.execute("COMMIT")
            except BaseException:
                db.execute("ROLLBACK")
                raise
        return ann

    def latest(self, trial_id: str | None = None, reviewer: str | None = None) -> list[Annotation]:
        """The verdict that counts for every (trial, reviewer), optionally for one trial / reviewer."""
        return self._select(trial_id, reviewer, _IS_LATEST)

    def history(self, trial_id: str | None = None, reviewer: str | None = None) -> list[Annotation]:
        """Every version ever submitted, oldest first."""
        return self._select(trial_id, reviewer)

    def _select(self, trial_id: str | None, reviewer: str | None, *conds: str) -> list[Annotation]:
        pairs = [(c, v) for c, v in (("trial_id = ?", trial_id), ("reviewer = ?", reviewer)) if v is not None]
        where = " AND ".join([*conds, *(c for c, _ in pairs)]) or "1"
        with self._connect() as db:
            rows = db.execute(
                f"SELECT * FROM annotations AS a WHERE {where} ORDER BY seq", tuple(v for _, v in pairs)
            ).fetchall()
        return [_annotation(r) for r in rows]

    def frame(self, history: bool = True) -> pl.DataFrame:
        """The history (or only the latest verdicts) as one flat table."""
        anns = self.history() if history else self.latest()
        rows = [a.row() for a in anns]
        return pl.DataFrame(rows, schema=EXPORT_SCHEMA)

    def export(self, path: str | Path, history: bool = True) -> Path:
        """Write :meth:`frame` as ``.csv`` or ``.parquet`` (chosen by the suffix)."""
        path = Path(path)
        df = self.frame(history)
        if path.suffix == ".csv":
            df.write_csv(path)
        elif path.suffix == ".parquet":
            df.write_parquet(path)
        else:
            raise ValueError(f"export to .csv or .parquet, not {path.name!r}")
        return path


EXPORT_SCHEMA: dict[str, pl.DataType] = {
    "trial_id": pl.String,
    "trial_key": pl.String,
    "reviewer": pl.String,
    "version": pl.Int64,
    "created_at": pl.Float64,
    "blind": pl.Boolean,
    "ambiguity": pl.Boolean,
    "category": pl.String,
    "start_s": pl.Float64,
    "end_s": pl.Float64,
    "stall": pl.Boolean,
    "success": pl.Boolean,
    "note": pl.String,
}


def _annotation(row: sqlite3.Row) -> Annotation:
    r = dict(row)
    flags = {k: None if r[k] is None else bool(r[k]) for k in ("ambiguity", "stall", "success")}
    verdict = Verdict(**{k: r[k] for k in Verdict.model_fields} | flags)
    return Annotation(
        r["trial_id"], r["trial_key"], r["reviewer"], r["version"], r["created_at"], bool(r["blind"]), verdict
    )

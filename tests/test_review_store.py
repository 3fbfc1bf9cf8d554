"""The review store keeps every version, refuses lost updates and edits of history, and exports all."""

from __future__ import annotations

import sqlite3
import threading

import polars as pl
import pytest
from pydantic import ValidationError

from tract_core.review_store import NOTE_MAX, ReviewStore, StaleVersion, Verdict

CLEAN = Verdict(ambiguity=False, stall=False, success=True)
AMBIGUOUS = Verdict(
    ambiguity=True,
    category="premature_advance",
    start_s=3.0,
    end_s=4.5,
    stall=False,
    success=False,
    note="lifts early",
)


def test_versions_history_and_latest(tmp_path):
    store = ReviewStore(tmp_path / "r.sqlite")
    a1 = store.submit("t1", "eval:run/TF_nominal_0000", "ana", CLEAN, None, blind=True)
    b1 = store.submit("t1", "eval:run/TF_nominal_0000", "ben", AMBIGUOUS, None, blind=True)
    a2 = store.submit("t1", "eval:run/TF_nominal_0000", "ana", AMBIGUOUS, base_version=1, blind=False)
    assert (a1.version, b1.version, a2.version) == (1, 1, 2)
    assert [(a.reviewer, a.version) for a in store.history("t1")] == [("ana", 1), ("ben", 1), ("ana", 2)]
    latest = {a.reviewer: a for a in store.latest("t1")}
    assert latest["ana"].version == 2 and latest["ana"].verdict == AMBIGUOUS and not latest["ana"].blind
    assert latest["ben"].verdict == AMBIGUOUS
    assert store.latest("t1", "ana")[0].verdict.note == "lifts early"
    assert store.latest("t2") == [] and store.history(reviewer="cat") == []


def test_stale_or_missing_base_version_is_refused(tmp_path):
    store = ReviewStore(tmp_path / "r.sqlite")
    with pytest.raises(StaleVersion):
        store.submit("t1", "k", "ana", CLEAN, base_version=1, blind=True)  # nothing to replace yet
    store.submit("t1", "k", "ana", CLEAN, None, blind=True)
    with pytest.raises(StaleVersion, match="latest annotation of this trial is version 1"):
        store.submit("t1", "k", "ana", AMBIGUOUS, None, blind=True)  # would silently replace version 1
    store.submit("t1", "k", "ana", AMBIGUOUS, 1, blind=False)
    with pytest.raises(StaleVersion):
        store.submit("t1", "k", "ana", CLEAN, 1, blind=False)  # based on an old version
    assert [a.verdict for a in store.history("t1")] == [CLEAN, AMBIGUOUS]


def test_history_cannot_be_edited(tmp_path):
    store = ReviewStore(tmp_path / "r.sqlite")
    store.submit("t1", "k", "ana", CLEAN, None, blind=True)
    db = sqlite3.connect(tmp_path / "r.sqlite")
    for sql in ("UPDATE annotations SET success = 0", "DELETE FROM annotations"):
        with pytest.raises(sqlite3.DatabaseError, match="append-only"):
            db.execute(sql)
    db.close()
    assert store.latest("t1")[0].verdict.success


def test_opaque_ids_are_stable_per_database_and_secret(tmp_path):
    a = ReviewStore(tmp_path / "a.sqlite")
    key = "eval:run/TF_nominal_0000"
    assert ReviewStore(tmp_path / "a.sqlite").opaque(key) == a.opaque(key)  # reopened: same secret
    assert ReviewStore(tmp_path / "b.sqlite").opaque(key) != a.opaque(key)
    assert len(a.opaque(key)) == 16 and set(a.opaque(key)) <= set("0123456789abcdef")


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"ambiguity": True}, "needs its category"),
        ({"ambiguity": True, "category": "other", "start_s": 5.0, "end_s": 4.0}, "is after end_s"),
        ({"ambiguity": False, "category": "other"}, "belong to an observed ambiguity"),
        ({"ambiguity": True, "category": "surprise", "start_s": 1.0, "end_s": 2.0}, "category"),
        ({"ambiguity": False, "note": "x" * (NOTE_MAX + 1)}, "at most 2000 characters"),
        ({"ambiguity": False, "note": "bell\x07"}, "pattern"),
        ({"ambiguity": "yes"}, "valid boolean"),
        ({"ambiguity": False, "start_s": float("nan")}, "finite number"),
        ({"ambiguity": False, "verdict": "extra"}, "Extra inputs"),
    ],
)
def test_verdict_validation(fields, message):
    with pytest.raises(ValidationError, match=message):
        Verdict(**({"stall": False, "success": True} | fields))


def test_not_determinable_ambiguity_round_trips(tmp_path):
    store = ReviewStore(tmp_path / "r.sqlite")
    nd = Verdict(ambiguity=None, stall=True, success=False, note="stalled in P1\nbefore any switch")
    store.submit("t1", "k", "ana", nd, None, blind=True)
    assert ReviewStore(tmp_path / "r.sqlite").latest()[0].verdict == nd


def test_export_csv_and_parquet(tmp_path):
    store = ReviewStore(tmp_path / "r.sqlite")
    store.submit("t1", "eval:run/TP_nominal_0000", "ana", AMBIGUOUS, None, blind=True)
    store.submit("t1", "eval:run/TP_nominal_0000", "ana", CLEAN, 1, blind=False)
    store.submit("t2", "recording:x.rrd", "ben", CLEAN, None, blind=True)
    full = pl.read_parquet(store.export(tmp_path / "all.parquet"))
    assert full.height == 3 and full["version"].to_list() == [1, 2, 1]
    assert full["category"].to_list() == ["premature_advance", None, None]
    latest = pl.read_csv(store.export(tmp_path / "latest.csv", history=False))
    assert sorted(zip(latest["trial_id"], latest["version"], strict=True)) == [("t1", 2), ("t2", 1)]
    assert latest.columns == full.columns
    with pytest.raises(ValueError, match=r"\.csv or \.parquet"):
        store.export(tmp_path / "x.json")


def test_concurrent_reviewers_all_persist(tmp_path):
    """Two reviewers, ten edits each, at the same time, on separate store objects (as two requests)."""
    path = tmp_path / "r.sqlite"
    ReviewStore(path)
    errors: list[BaseException] = []

    def review(name: str) -> None:
        store = ReviewStore(path)
        try:
            for v in range(10):
                store.submit("t1", "k", name, CLEAN, v or None, blind=v == 0)
        except BaseException as exc:  # surfaced below; a thread cannot fail the test itself
            errors.append(exc)

    threads = [threading.Thread(target=review, args=(n,)) for n in ("ana", "ben")]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    history = ReviewStore(path).history("t1")
    for name in ("ana", "ben"):
        assert [a.version for a in history if a.reviewer == name] == list(range(1, 11))

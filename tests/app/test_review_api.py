"""The review API against real recordings: blinding, annotation history, attacks, restarts, concurrency."""

from __future__ import annotations

import json
import re
import threading

import httpx
import numpy as np
import polars as pl
import pytest
import rerun as rr
from fastapi.testclient import TestClient
from test_review_data import (
    DASHBOARD_FILE,
    EVAL_VARIANTS,
    SEEDS,
    VARIANT_NAMES,
    make_eval_run,
    make_review_dirs,
    review_app,
    serve,
    tick_records,
)

from app.rerun_viewer import RerunViewer
from tract_core.eval.reviews import HUMAN, table_from_reviews
from tract_core.rerun_log import RunRecorder
from tract_core.review_store import NOTE_MAX

N_TRIALS = len(EVAL_VARIANTS) * len(SEEDS) + 1
NAMES = "|".join(VARIANT_NAMES)
LEAK = re.compile(rf"\b(?:{NAMES})\b|T_[PURF]|_nominal_|_perturbed_|{DASHBOARD_FILE[:15]}")
CLEAN = {"ambiguity": False, "stall": False, "success": True}


@pytest.fixture(scope="module")
def dirs(tmp_path_factory):
    """Recordings and trials (read only); each test keeps its annotations in its own database."""
    return make_review_dirs(tmp_path_factory.mktemp("review"))


@pytest.fixture
def db(tmp_path):
    return tmp_path / "reviews.sqlite"


@pytest.fixture
def client(dirs, db):
    return TestClient(review_app(*dirs, db))


def trials(client: TestClient, reviewer: str = "ana", **filters) -> list[dict]:
    r = client.get("/api/review/trials", params={"reviewer": reviewer, **filters})
    assert r.status_code == 200, r.text
    return r.json()


def submit(
    client: TestClient, tid: str, reviewer: str = "ana", base: int | None = None, **verdict
) -> httpx.Response:
    body = CLEAN | verdict | {"reviewer": reviewer, "base_version": base}
    return client.post(f"/api/review/trials/{tid}/annotations", json=body)


def by_facts(client: TestClient, variant: str, seed: int) -> str:
    """The opaque id of one trial, found through the unblinded app (which may name variants)."""
    for t in trials(client):
        facts = client.get(f"/api/review/trials/{t['id']}").json()["unblinded"]
        if facts.get("variant") == variant and facts.get("seed") == seed:
            return t["id"]
    raise LookupError((variant, seed))


def test_blinded_mode_leaks_no_variant(client, dirs):
    """Everything the blinded page loads before a submission, and what it loads after one."""
    page = [client.get(p).text for p in ("/review", "/review/review.js", "/review/review.css")]
    seen = [client.get(p).text for p in ("/api/review/config", "/api/review/runs")]
    listed = trials(client)
    assert len(listed) == N_TRIALS
    seen.append(json.dumps(listed))
    for t in listed:
        detail = client.get(f"/api/review/trials/{t['id']}", params={"reviewer": "ana"})
        assert detail.status_code == 200 and detail.json()["unblinded"] is None
        seen += [detail.text, client.get(f"/api/review/trials/{t['id']}/annotations?reviewer=ana").text]
        assert client.get(f"/api/review/trials/{t['id']}/telemetry?reviewer=ana").status_code == 403
        assert client.post(f"/api/review/trials/{t['id']}/viewer?reviewer=ana").status_code == 403
    for text in page + seen:
        assert LEAK.search(text) is None, LEAK.search(text)
    for text in seen:  # the API's answers carry no variant or seed field at all
        assert '"seed"' not in text and '"variant"' not in text and '"trial_key"' not in text
    assert client.get("/api/review/export").status_code == 403
    run = client.get("/api/review/runs").json()[0]["id"]
    assert client.get("/api/review/results", params={"run": run}).status_code == 403

    # after ana submits one trial, that trial (and only that one) is unblinded, for ana only
    first, other = listed[0]["id"], listed[1]["id"]
    assert submit(client, first).status_code == 201
    assert (
        client.get(f"/api/review/trials/{first}?reviewer=ana").json()["unblinded"]["variant"] in VARIANT_NAMES
    )
    assert client.get(f"/api/review/trials/{first}/telemetry?reviewer=ana").status_code == 200
    assert client.get(f"/api/review/trials/{first}/telemetry?reviewer=ben").status_code == 403
    assert client.get(f"/api/review/trials/{first}/telemetry").status_code == 403
    assert client.get(f"/api/review/trials/{other}/telemetry?reviewer=ana").status_code == 403
    history_ben = client.get(f"/api/review/trials/{first}/annotations?reviewer=ben").json()
    assert history_ben == []  # reviewers do not see each other's verdicts while blinded
    assert LEAK.search(json.dumps(trials(client))) is None


def test_unblinded_telemetry_is_the_recording(dirs, db):
    client = TestClient(review_app(*dirs, db, blinded=False))
    tf, a0 = by_facts(client, "TF", 1), by_facts(client, "A0", 0)
    tel = client.get(f"/api/review/trials/{tf}/telemetry").json()
    records = tick_records("TF")
    assert tel["accepted_phase"]["value"] == [r.accepted_phase for r in records]
    assert tel["raw_phase"]["value"] == [r.raw_phase for r in records]
    np.testing.assert_allclose(tel["s"]["value"], [r.s for r in records])
    np.testing.assert_allclose(tel["gamma"]["value"], np.stack([r.gamma for r in records]))
    transitions = [e["tick"] for e in tel["events"] if e["category"] == "transition"]
    assert transitions == [r.tick for r in records if r.transition]
    tel_a0 = client.get(f"/api/review/trials/{a0}/telemetry").json()
    assert tel_a0["raw_phase"] is None and tel_a0["gamma"] is None and tel_a0["s"] is None
    assert tel_a0["oracle_phase"] is not None
    detail = client.get(f"/api/review/trials/{tf}").json()
    assert detail["unblinded"]["trial_id"] == "TF_nominal_0001" and detail["automated_success"] is True
    dash = [t for t in trials(client) if t["friction"] == "perturbed"]
    facts = client.get(f"/api/review/trials/{dash[0]['id']}").json()["unblinded"]
    assert facts == {"recording": DASHBOARD_FILE, "variant": "TR", "seed": 7}


def test_order_is_shuffled_per_reviewer_and_stable(client, dirs, db):
    ana, ben = trials(client, "ana"), trials(client, "ben")
    assert [t["label"] for t in ana] == [f"#{i + 1}" for i in range(N_TRIALS)]
    assert [t["id"] for t in ana] != [t["id"] for t in ben]
    assert sorted(t["id"] for t in ana) == sorted(t["id"] for t in ben)
    restarted = TestClient(review_app(*dirs, db))
    assert trials(restarted, "ana") == ana


def test_filters(client):
    runs = {r["label"]: r for r in client.get("/api/review/runs").json()}
    assert {k: r["trials"] for k, r in runs.items()} == {"run 1": N_TRIALS - 1, "dashboard recordings": 1}
    assert len(trials(client, run=runs["run 1"]["id"])) == N_TRIALS - 1
    assert [t["run_label"] for t in trials(client, friction="perturbed")] == ["dashboard recordings"]
    assert trials(client, friction="nominal", run=runs["dashboard recordings"]["id"]) == []
    tid = trials(client)[2]["id"]
    submit(client, tid)
    assert [t["id"] for t in trials(client, reviewed="true")] == [tid]
    assert len(trials(client, reviewed="false")) == N_TRIALS - 1
    assert trials(client, "ben", reviewed="true") == []
    assert [t["reviewers"] for t in trials(client, "ben") if t["id"] == tid] == [1]


def test_versions_and_conflicts(client):
    tid = trials(client)[0]["id"]
    first = submit(client, tid, ambiguity=True, category="stale_descent", start_s=0.2, end_s=0.9)
    assert first.status_code == 201 and first.json()["version"] == 1 and first.json()["blind"] is True
    again = submit(client, tid)
    assert (
        again.status_code == 409 and "latest annotation of this trial is version 1" in again.json()["detail"]
    )
    second = submit(client, tid, base=1, note="second look")
    assert second.status_code == 201 and second.json()["version"] == 2 and second.json()["blind"] is False
    assert submit(client, tid, base=1).status_code == 409
    history = client.get(f"/api/review/trials/{tid}/annotations", params={"reviewer": "ana"}).json()
    assert [(a["version"], a["category"]) for a in history] == [(1, "stale_descent"), (2, None)]
    detail = client.get(f"/api/review/trials/{tid}", params={"reviewer": "ana"}).json()
    assert detail["annotation"]["version"] == 2 and detail["annotation"]["note"] == "second look"
    assert submit(client, tid, "ben").json()["version"] == 1  # another reviewer starts their own history


@pytest.mark.parametrize(
    "path",
    [
        "/api/review/trials/..%2F..%2F..%2Fetc%2Fpasswd",
        "/api/review/trials/%2e%2e%2f%2e%2e%2fetc%2fpasswd",
        "/api/review/trials/..%252F..%252Fetc",
        "/api/review/trials/....//....//etc/passwd",
        "/api/review/trials/0123456789abcdef",
        "/api/review/trials/0123456789abcdef/frames/external",
        "/api/review/trials/0123456789abcdef/telemetry",
        "/api/review/trials/0123456789ABCDEF",
        "/api/review/trials?reviewer=..%2F..%2Fetc",
        "/api/review/trials?run=..%2Frecordings",
        "/api/review/results?run=../../etc/passwd",
        "/review/..%2F..%2Fpyproject.toml",
        "/review/review.js%2F..%2F..%2Fpyproject.toml",
    ],
)
def test_bad_ids_are_4xx(client, path):
    r = client.get(path)
    assert 400 <= r.status_code < 500, (path, r.status_code)
    assert "[project]" not in r.text and "root:" not in r.text


def test_bad_view_and_tick(client):
    tid = trials(client)[0]["id"]
    for view, code in (("..%2F..%2Fboard", 404), ("%2e%2e", 422), ("secret", 404), ("BOARD", 422)):
        r = client.get(f"/api/review/trials/{tid}/frames/{view}")
        assert r.status_code == code and "detail" in r.json()
    assert client.get(f"/api/review/trials/{tid}/frames/board", params={"tick": -1}).status_code == 422
    assert client.get(f"/api/review/trials/{tid}/frames/board", params={"tick": "x"}).status_code == 422


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ('{"reviewer": "ana", "ambiguity": false', "malformed JSON: Expecting ',' delimiter"),
        ("[]", "valid dictionary"),
        ('{"reviewer": "ana"}', "Field required"),
        (json.dumps(CLEAN | {"reviewer": "Ana Smith"}), "should match pattern"),
        (json.dumps(CLEAN | {"reviewer": "../../etc"}), "should match pattern"),
        (json.dumps(CLEAN | {"reviewer": "ana", "note": "x" * (NOTE_MAX + 1)}), "at most 2000 characters"),
        (json.dumps(CLEAN | {"reviewer": "ana", "ambiguity": True}), "needs its category"),
        (json.dumps(CLEAN | {"reviewer": "ana", "stall": "yes"}), "valid boolean"),
        (json.dumps(CLEAN | {"reviewer": "ana", "admin": True}), "Extra inputs"),
        (json.dumps(CLEAN | {"reviewer": "ana", "base_version": 0}), "greater than or equal to 1"),
        (json.dumps(CLEAN | {"reviewer": "ana", "base_version": True}), "valid integer"),  # not version 1
        (
            '{"reviewer": "ana", "ambiguity": true, "category": "other", "start_s": 1, "end_s": NaN}',
            "end_s: Input should be a finite",
        ),
    ],
)
def test_malformed_annotations_are_422(client, body, message):
    tid = trials(client)[0]["id"]
    r = client.post(
        f"/api/review/trials/{tid}/annotations", content=body, headers={"Content-Type": "application/json"}
    )
    assert r.status_code == 422 and message in r.text, r.text
    assert client.get(f"/api/review/trials/{tid}/annotations?reviewer=ana").json() == []


def test_time_range_must_lie_in_the_trial(client):
    tid = trials(client)[0]["id"]
    r = submit(client, tid, ambiguity=True, category="other", start_s=1.0, end_s=99.0)
    assert r.status_code == 422 and "after the end of the trial" in r.json()["detail"]
    assert submit(client, "0123456789abcdef").status_code == 404


def test_annotation_survives_restart_and_counts_in_table(dirs, db):
    results, recordings = dirs
    first = TestClient(review_app(results, recordings, db, blinded=False))
    tid = by_facts(first, "TF", 0)
    assert submit(first, tid, success=False, note="tool never returned").status_code == 201
    del first
    again = TestClient(review_app(results, recordings, db))
    kept = again.get(f"/api/review/trials/{tid}", params={"reviewer": "ana"}).json()["annotation"]
    assert kept["success"] is False and kept["note"] == "tool never returned"
    table = table_from_reviews(results / "table1", db)
    row = table.trials.filter(pl.col("trial_id") == "TF_nominal_0000").row(0, named=True)
    assert (row["success"], row["automated_success"], row["ambiguity_source"]) == (False, True, HUMAN)


def test_exports_and_results_when_unblinded(dirs, db):
    client = TestClient(review_app(*dirs, db, blinded=False))
    tid = by_facts(client, "TP", 1)
    submit(client, tid, ambiguity=True, category="premature_advance", start_s=0.5, end_s=1.0, success=False)
    submit(client, tid, "ben", success=False)
    csv = client.get("/api/review/export", params={"format": "csv"})
    assert csv.status_code == 200 and csv.headers["content-type"].startswith("text/csv")
    assert csv.text.splitlines()[0].startswith("trial_id,trial_key,reviewer,version")
    parquet = client.get("/api/review/export", params={"format": "parquet", "history": "false"})
    df = pl.read_parquet(parquet.content)
    assert sorted(df["reviewer"]) == ["ana", "ben"] and set(df["trial_key"]) == {
        "eval:table1/TP_nominal_0001"
    }

    run = next(r for r in client.get("/api/review/runs").json() if r["kind"] == "eval")
    res = client.get("/api/review/results", params={"run": run["id"]}).json()
    assert "| T_P: raw phase switching" in res["markdown"]
    row = next(t for t in res["trials"] if t["id"] == tid)
    assert row["source"] == "human+automated" and row["ambiguity"] is False  # 1-1 tie: automated "no"
    assert row["reviewer_ids"] == ["ana", "ben"]
    kappa = {(a["rater_a"], a["rater_b"], a["verdict"]): a for a in res["agreement"]}
    assert kappa["ana", "ben", "ambiguity"]["n"] == 1 and kappa["ana", "ben", "ambiguity"]["kappa"] == 0.0
    dash = next(r for r in client.get("/api/review/runs").json() if r["kind"] == "recordings")
    assert client.get("/api/review/results", params={"run": dash["id"]}).status_code == 404


def test_full_recording_opens_in_rerun_viewer(dirs, db):
    viewer = RerunViewer()
    client = TestClient(review_app(*dirs, db, viewer=viewer))
    tid = trials(client)[0]["id"]
    submit(client, tid)
    try:
        url = client.post(f"/api/review/trials/{tid}/viewer", params={"reviewer": "ana"}).json()["url"]
        assert url.startswith("http://127.0.0.1:") and "proxy" in url
        assert httpx.get(url.split("?")[0], timeout=10).status_code == 200
        assert viewer.recording is not None and viewer.recording.suffix == ".rrd"
    finally:
        viewer.close()


def test_concurrent_reviewers_on_a_real_server(dirs, db):
    app = review_app(*dirs, db)
    with serve(app) as base, httpx.Client(base_url=base, timeout=30) as http:
        tid = http.get("/api/review/trials").json()[0]["id"]
        codes: dict[str, list[int]] = {"ana": [], "ben": []}

        def review(name: str) -> None:
            with httpx.Client(base_url=base, timeout=30) as own:
                for v in range(8):
                    body = CLEAN | {"reviewer": name, "base_version": v or None, "note": f"{name} {v}"}
                    codes[name].append(
                        own.post(f"/api/review/trials/{tid}/annotations", json=body).status_code
                    )

        threads = [threading.Thread(target=review, args=(n,)) for n in codes]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert codes == {"ana": [201] * 8, "ben": [201] * 8}
        for name in codes:
            history = http.get(f"/api/review/trials/{tid}/annotations", params={"reviewer": name}).json()
            assert [a["note"] for a in history] == [f"{name} {v}" for v in range(8)]

        # the same reviewer racing itself from the same version: exactly one edit wins
        race: list[int] = []
        lock = threading.Lock()

        def edit() -> None:
            body = CLEAN | {"reviewer": "ana", "base_version": 8}
            code = httpx.post(
                f"{base}/api/review/trials/{tid}/annotations", json=body, timeout=30
            ).status_code
            with lock:
                race.append(code)

        threads = [threading.Thread(target=edit) for _ in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert sorted(race) == [201, 409, 409, 409]


def test_an_unreadable_recording_is_listed_and_explained(tmp_path):
    results, recordings = make_review_dirs(tmp_path)
    (recordings / "20260101-130000_TF_1.rrd").write_bytes(b"not an rrd: a crashed or half-copied file")
    client = TestClient(review_app(results, recordings, tmp_path / "reviews.sqlite"))
    listed = trials(client)
    assert len(listed) == N_TRIALS + 1
    broken = [t for t in listed if client.get(f"/api/review/trials/{t['id']}").status_code == 503]
    assert len(broken) == 1
    r = client.get(f"/api/review/trials/{broken[0]['id']}")
    assert "cannot be read" in r.json()["detail"] and LEAK.search(r.text) is None


def test_recordings_linked_from_outside_are_not_trials(tmp_path):
    results, recordings = make_review_dirs(tmp_path / "served")
    outside = tmp_path / "outside.rrd"
    outside.write_bytes((recordings / DASHBOARD_FILE).read_bytes())
    (recordings / "20260101-130000_TF_1.rrd").symlink_to(outside)
    escape = make_eval_run(results / "escape", variants=("A1",), seeds=(5, 6))
    rows = pl.read_parquet(escape / "trials.parquet")
    paths = [str(outside), "../../../outside.rrd"]  # absolute, and up out of the run directory
    rows.with_columns(recording=pl.Series(paths)).write_parquet(escape / "trials.parquet")
    client = TestClient(review_app(results, recordings, tmp_path / "reviews.sqlite"))
    assert len(trials(client)) == N_TRIALS
    assert {r["trials"] for r in client.get("/api/review/runs").json()} == {0, 1, N_TRIALS - 1}


def test_a_recording_without_ticks_is_listed_as_unreadable(tmp_path):
    """What a server killed just after a run started leaves: the static styles, no tick index yet."""
    results, recordings = make_review_dirs(tmp_path)
    rec = rr.RecordingStream("tract")
    rec.save(recordings / "20260101-130000_TF_1.rrd")
    rec.log("world/ee", rr.TransformAxes3D(0.08), static=True)
    rec.flush()
    rec.disconnect()
    client = TestClient(review_app(results, recordings, tmp_path / "reviews.sqlite"))
    assert client.get("/api/review/runs").status_code == 200
    listed = trials(client)
    broken = [t for t in listed if t["unreadable"] is not None]
    assert len(listed) == N_TRIALS + 1 and len(broken) == 1
    assert "cannot be read" in broken[0]["unreadable"] and LEAK.search(broken[0]["unreadable"]) is None
    tid = broken[0]["id"]
    r = client.get(f"/api/review/trials/{tid}")
    assert r.status_code == 503 and r.json()["detail"].endswith(broken[0]["unreadable"])
    assert client.get(f"/api/review/trials/{tid}/annotations", params={"reviewer": "ana"}).json() == []
    assert submit(client, tid).status_code == 503


def test_teleop_and_empty_recordings_are_offered_only_when_asked(tmp_path):
    results, recordings = make_review_dirs(tmp_path)
    (recordings / "20260101-130000_teleop_0.rrd").write_bytes((recordings / DASHBOARD_FILE).read_bytes())
    with RunRecorder(recordings / "20260101-130100_TF_2.rrd") as empty:  # reset before its first tick
        empty.event("start TF seed=2 friction=nominal scene=fixed")
    client = TestClient(review_app(results, recordings, tmp_path / "reviews.sqlite"))
    assert len(trials(client)) == N_TRIALS
    everything = trials(client, all="true")
    assert len(everything) == N_TRIALS + 2
    assert all(t["unreadable"] is None for t in everything)

"""The review serves the dashboard's live recording from its recorder: a growing .rrd is never
decoded while it is written, and what is served equals a full decode of the finished file."""

from __future__ import annotations

import time

import httpx
import numpy as np
import pytest
import rerun.chunk
from fastapi import FastAPI
from fastapi.testclient import TestClient
from test_review_data import H, brightness, mean_grey, tick_records

from app.review import review_router
from app.review_frames import read_views, sent_views
from tract_core.rerun_log import RecorderConfig, RunRecorder

LIVE = "20260101-120000_TF_0.rrd"


@pytest.fixture
def decodes(monkeypatch):
    """How many times a recording file was opened for reading (every read decodes all of it)."""
    opened = []
    reader = rerun.chunk.RrdReader

    def counted(path):
        opened.append(path)
        return reader(path)

    monkeypatch.setattr(rerun.chunk, "RrdReader", counted)
    return opened


def log(recorder: RunRecorder, records) -> None:
    for r in records:
        board = np.full((32, 32, 3), brightness(r.tick), np.uint8) if recorder.board_due(r.tick) else None
        recorder.log(r, board=board)


def test_a_growing_recording_is_served_without_decoding_it(tmp_path, decodes):
    recordings = tmp_path / "recordings"
    recorder = RunRecorder(recordings / LIVE, RecorderConfig(horizon=H), keep_sent=True)
    recorder.event("start TF seed=0 friction=perturbed scene=fixed")
    writing = [recorder]  # what Session.live_recording answers: the recorder until the run ends

    def live(path):
        return writing[0] if writing and path.resolve() == recorder.path.resolve() else None

    app = FastAPI()
    app.include_router(review_router(tmp_path / "results", recordings, blinded=False, live=live))
    client = TestClient(app)
    records = tick_records("TF", 120)

    log(recorder, records[:60])
    (trial,) = client.get("/api/review/trials").json()
    assert trial["friction"] == "perturbed" and trial["unreadable"] is None
    first = client.get(f"/api/review/trials/{trial['id']}").json()
    assert first["ticks"] == list(range(60))

    log(recorder, records[60:])  # the file grew: its mtime changed
    second = client.get(f"/api/review/trials/{trial['id']}").json()
    assert second["ticks"] == list(range(120))
    frame = client.get(f"/api/review/trials/{trial['id']}/frames/external", params={"tick": 100})
    assert abs(mean_grey(frame.content) - brightness(100)) < 2
    assert decodes == []  # neither the listing, the detail nor the frame read the file

    sent = sent_views(recorder.sent_images())
    recorder.close()
    writing.clear()
    decoded = read_views(recorder.path)
    assert list(sent) == list(decoded) == ["external", "wrist", "board"]
    for name, view in decoded.items():
        np.testing.assert_array_equal(sent[name].ticks, view.ticks)
        np.testing.assert_array_equal(sent[name].times, view.times)
        np.testing.assert_array_equal(sent[name].offsets, view.offsets)
        assert sent[name].data == view.data and sent[name].media_type == view.media_type

    decodes.clear()
    finished = client.get(f"/api/review/trials/{trial['id']}").json()
    assert finished == second  # the finished file, decoded, gives what the live run served
    assert 0 < len(decodes) <= 2  # once for the listing's events, once for the views
    client.get(f"/api/review/trials/{trial['id']}")
    assert len(decodes) <= 2  # and never again while the file stays as it is


def test_the_dashboard_review_serves_its_live_run(stack, decodes):
    """Through ``tract serve``'s own stack: the session's running recording, twice, no decode."""
    stack.session.start(stack.config.run)
    with httpx.Client(base_url=stack.url, timeout=60) as client:
        deadline = time.monotonic() + 120
        while stack.session.status.tick < 70 and time.monotonic() < deadline:
            time.sleep(0.2)
        (trial,) = client.get("/api/review/trials").json()
        first = client.get(f"/api/review/trials/{trial['id']}").json()
        while stack.session.status.tick < first["ticks"][-1] + 40 and time.monotonic() < deadline:
            time.sleep(0.2)
        second = client.get(f"/api/review/trials/{trial['id']}").json()
    assert len(second["ticks"]) > len(first["ticks"]) >= 30
    assert second["ticks"][: len(first["ticks"])] == first["ticks"]
    assert decodes == []

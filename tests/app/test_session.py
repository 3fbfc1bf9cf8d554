"""The session drives the real ControlLoop from its sim thread; requests apply between ticks."""

from __future__ import annotations

import threading
import time
from dataclasses import replace

import pytest
from polling import wait_for
from standin_loop import stand_in_factory

from app.session import (
    InvalidRequest,
    RunConfig,
    Session,
    SessionConfig,
    Speed,
    State,
    check_rate,
    pace_deadline,
)
from tract_core.rerun_log import read_series


def test_step_pause_resume_reset(session):
    st = session.start(RunConfig(variant="TF", seed=3), paused=True)
    assert st.state is State.PAUSED and st.tick == -1
    st = session.step(5)
    assert st.tick == 4 and session.latest.tick == 4  # exactly five ticks, then still paused
    assert st.state is State.PAUSED
    with pytest.raises(InvalidRequest):
        session.pause()
    session.set_speed(Speed.MAX)
    session.resume()
    wait_for(lambda: session.status.tick >= 30)
    st = session.pause()
    assert st.state is State.PAUSED
    frozen = session.status.tick
    time.sleep(0.2)
    assert session.status.tick == frozen
    session.resume()
    with pytest.raises(InvalidRequest):
        session.step(1)  # stepping needs a paused run
    st = session.reset(RunConfig(variant="A0", seed=4))
    assert st.state is State.PAUSED and st.tick == -1 and st.run.variant == "A0"


def test_the_run_scene_reaches_the_env_and_the_recording(tmp_path):
    loops = []
    make = stand_in_factory()

    def factory(run: RunConfig):
        loops.append(make(run))
        return loops[-1]

    s = Session(factory, SessionConfig(recordings=tmp_path), run=RunConfig(scene="randomized"))
    try:
        assert s.status.run.scene == "randomized"  # tract serve --scene, before any run started
        first = s.reset()  # the session's settings
        assert first.run.scene == "randomized" and loops[-1].info["scene"] == "randomized"
        s.step(1)  # a recording without a tick is deleted at the next reset
        st = s.reset(replace(first.run, scene="fixed"))
        assert st.run.scene == "fixed" and loops[-1].info["scene"] == "fixed" and len(loops) == 1
    finally:
        s.close()
    events = read_series(tmp_path / first.recording, "events/run")["text"].explode().to_list()
    assert events[0] == "start TF seed=0 friction=nominal scene=randomized"


def test_recording_holds_what_the_loop_produced(session):
    session.set_speed(Speed.MAX)
    st = session.start(RunConfig(variant="TF", seed=1), paused=True)
    session.step(60)
    latest = session.latest
    session.reset()  # closes the recording
    path = session.config.recordings / st.recording
    s = read_series(path, "integrator/s")
    assert s["tick"].to_list() == list(range(60))
    assert s["scalars"].list.first()[-1] == pytest.approx(latest.s)
    phases = read_series(path, "phase/accepted")["scalars"].list.first().to_list()
    assert phases == sorted(phases) and phases[-1] == latest.accepted_phase == 1  # one switch at tick 45
    gamma = read_series(path, "route/gamma")["scalars"].to_list()
    assert len(gamma[-1]) == 30 and gamma[-1] == pytest.approx(list(latest.gamma))


def test_nan_policy_fails_the_run_and_the_session_recovers(tmp_path):
    s = Session(stand_in_factory(nan_after=10), SessionConfig(recordings=tmp_path))
    try:
        s.set_speed(Speed.MAX)
        s.start(RunConfig(variant="TR"))
        wait_for(lambda: s.status.state is not State.RUNNING)
        st = s.status
        assert st.state is State.FAILED
        assert "finite" in st.reason and st.tick == 9
        text = read_series(tmp_path / st.recording, "events/run")["text"].explode().to_list()
        assert text[-1].startswith("run failed: ValueError")
        st = s.start(RunConfig(variant="TR"), paused=True)  # the session keeps working
        assert s.step(3).tick == 2
    finally:
        s.close()


def test_factory_error_is_reported(tmp_path):
    def broken(run):
        raise ValueError("no such policy")

    s = Session(broken, SessionConfig(recordings=tmp_path))
    try:
        with pytest.raises(ValueError):
            s.start(RunConfig())
        assert s.status.state is State.FAILED and "no such policy" in s.status.reason
    finally:
        s.close()


def test_realtime_paces_sim_time_to_the_wall_clock(session):
    session.set_speed(Speed.REALTIME)
    session.start(RunConfig(variant="A0"))
    wait_for(lambda: session.status.tick >= 0)
    t0, s0 = time.monotonic(), session.status.sim_time
    time.sleep(1.0)
    st = session.status
    elapsed_sim, elapsed_wall = st.sim_time - s0, time.monotonic() - t0
    assert elapsed_sim <= elapsed_wall + 0.1  # never ahead of the wall clock


def test_the_pacing_deadline_is_sim_time_over_the_rate_from_the_anchor():
    anchor = (100.0, 2.0)  # wall 100 s showed sim time 2 s
    assert pace_deadline(anchor, 2.0, 1.0) == 100.0
    assert pace_deadline(anchor, 3.0, 1.0) == pytest.approx(101.0)  # real time: 1 s per sim second
    assert pace_deadline(anchor, 3.0, 0.25) == pytest.approx(104.0)  # quarter speed: 4 s per sim second
    assert pace_deadline(anchor, 2.5, 0.5) == pytest.approx(101.0)
    assert check_rate(0.25) == 0.25 and check_rate(1) == 1.0
    for bad in (0.0, 0.2, 1.5, -1.0, float("nan"), float("inf")):
        with pytest.raises(InvalidRequest, match=r"rate must be 0\.25\.\.1\.0"):
            check_rate(bad)


def test_a_rate_change_rebases_the_pacing_and_slows_sim_time(session):
    session.set_speed(Speed.REALTIME)
    session.start(RunConfig(variant="A0"))
    wait_for(lambda: session.status.tick >= 3)
    st = session.set_rate(0.25)
    assert st.rate == 0.25
    anchor = session._anchor
    assert anchor[1] == pytest.approx(st.sim_time)  # counted from the change, not from the run's start
    assert session.start(RunConfig(variant="A0")).rate == 0.25  # a new run keeps the rate
    wait_for(lambda: session.status.tick >= 0)
    t0, s0 = time.monotonic(), session.status.sim_time
    time.sleep(1.0)
    elapsed_sim, elapsed_wall = session.status.sim_time - s0, time.monotonic() - t0
    assert elapsed_sim <= 0.25 * elapsed_wall + 0.1  # a quarter of a sim second per wall second at most
    with pytest.raises(InvalidRequest):
        session.set_rate(2.0)
    assert session.status.rate == 0.25  # a refused rate changes nothing


def test_one_step_request_at_a_time_and_close_ends_it(tmp_path):
    """A second step while one runs is refused (a queue of them once held a shutdown for minutes)."""
    s = Session(stand_in_factory(), SessionConfig(recordings=tmp_path))
    s.start(RunConfig(variant="TF"), paused=True)
    returned = []
    stepping = threading.Thread(target=lambda: returned.append(s.step(900)))
    stepping.start()
    wait_for(lambda: s.status.tick >= 0)
    with pytest.raises(InvalidRequest, match="a step is in progress"):
        s.step(1)
    t0 = time.monotonic()
    s.close()
    stepping.join(timeout=10)
    assert not stepping.is_alive() and returned[0].tick < 899
    assert time.monotonic() - t0 < 10
    events = read_series(next(tmp_path.glob("*.rrd")), "events/run")["text"].explode().to_list()
    assert events[-1] == "server shut down"


def test_a_run_ends_with_the_evaluations_verdict(tmp_path):
    s = Session(stand_in_factory(time_limit=20), SessionConfig(recordings=tmp_path))
    try:
        s.set_speed(Speed.MAX)
        st = s.start(RunConfig(variant="TF", seed=2))
        assert st.verdict is None
        wait_for(lambda: s.status.state is State.ENDED, timeout=300.0)  # a bound for a loaded machine
        st = s.status
        v = st.verdict
        assert v is not None and st.reason == "time_limit"
        assert (v.success, v.end_reason, v.failure, v.ticks) == (False, "time_limit", "time_limit", 20)
        assert v.phases == (0,) and v.seated  # the circling stand-in never takes the tool
        assert v.wipe_completion == 0.0  # from the start and end board images
        events = read_series(tmp_path / st.recording, "events/verdict")["text"].explode().to_list()
        assert events == [v.summary()] == ["failure · time limit · wiped 0.0 % · P0 · 0.7 s"]
        assert s.reset().verdict is None  # a new run has none yet
    finally:
        s.close()


def test_reset_discards_an_empty_recording(session):
    session.start(RunConfig(variant="TF", seed=1), paused=True)
    second = session.reset().recording
    folder = session.config.recordings
    assert sorted(p.name for p in folder.glob("*.rrd")) == [second]  # the first held no tick
    session.step(2)
    session.reset()
    assert (folder / second).exists()  # it holds two ticks

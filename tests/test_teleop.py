"""The teleop loop (the attractor follows the operator's target under clamps) and the episode recorder."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mink.lie import SO3

from tract_core.data.lerobot import LeRobotDataset, phase_runs
from tract_core.eval.judge import TrialJudge
from tract_core.sim.env import EnvConfig, WipeEnv
from tract_core.spaces import R_REF
from tract_core.task_graph import WIPING_GRAPH, Phase
from tract_core.teleop import RecState, Refused, TeleopConfig, TeleopLoop, first_illegal, pad_down
from tract_core.world import BENCHMARK


@pytest.fixture(scope="module")
def env():
    e = WipeEnv(EnvConfig(render=False))  # no policy cameras: these tests look at poses and labels
    yield e
    e.close()


@pytest.fixture
def loop(env):
    return TeleopLoop(env)


def rz(psi: float) -> np.ndarray:
    return SO3.from_z_radians(psi).as_matrix()


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3))
def test_pad_down_points_the_pad_down_and_keeps_the_heading(w):
    R = SO3.exp(np.array(w)).as_matrix()
    P = pad_down(R)
    np.testing.assert_allclose(P[:, 2], [0.0, 0.0, -1.0], atol=1e-12)  # tool axis along world -z
    heading = R[:2, 0] / np.linalg.norm(R[:2, 0])
    np.testing.assert_allclose(P[:2, 0], heading, atol=1e-9)
    np.testing.assert_allclose(pad_down(P), P, atol=1e-12)
    np.testing.assert_allclose(pad_down(rz(0.7) @ R_REF), rz(0.7) @ R_REF, atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(0, 5), max_size=12))
def test_first_illegal_agrees_with_the_task_graph(labels):
    assert (first_illegal(labels) is None) == WIPING_GRAPH.is_legal_sequence(labels)


def test_attractor_follows_the_target_at_bounded_speed(loop):
    loop.reset(seed=0)
    start = loop.status().attractor[:3]
    target = start + np.array([0.2, 0.0, -0.1])
    loop.set_target(target)
    v = loop.config.max_speed / loop.env.config.tick_hz
    prev, flags = start, []
    for _ in range(45):
        rec = loop.tick()
        step = np.linalg.norm(rec.attractor_pose[:3] - prev)
        assert step <= v + 1e-9
        prev = rec.attractor_pose[:3]
        flags.append(rec.clamps["speed"])
    n_moving = int(np.ceil(np.linalg.norm(target - start) / v))
    assert all(flags[: n_moving - 1]) and not any(flags[n_moving + 1 :])  # clamped exactly while catching up
    np.testing.assert_allclose(prev, target, atol=1e-9)
    ee = loop.env.data.site_xpos[loop.env.ids.tcp_site]
    assert np.linalg.norm(ee - target) < 0.015  # the 1 kHz impedance controller took the TCP there


def test_info_is_the_last_steps_env_info_a_trial_judge_reads(loop):
    loop.reset(seed=0)
    rec = loop.tick()
    info = loop.info  # what the session's TrialJudge reads of a judged loop (ControlLoop.info)
    assert (info["oracle_phase"], info["dirt_remaining"]) == (rec.oracle_phase, rec.dirt_remaining)
    assert info["tool_returned"] is False and info["grasped"] is False
    assert TrialJudge().update(rec, loop.done, loop.done_reason, loop.info) is None  # not ended


def test_workspace_clamp_holds_the_attractor_at_the_box(loop):
    loop.reset(seed=0)
    lo_z = loop.env.config.workspace_lo[2]
    here = loop.status().attractor[:3]
    loop.set_target([here[0], here[1], -0.3])  # below the board
    for _ in range(60):
        rec = loop.tick()
    assert rec.clamps["workspace"] and rec.attractor_pose[2] == pytest.approx(lo_z)
    np.testing.assert_allclose(loop.status().target[:3], [here[0], here[1], lo_z])
    loop.nudge([0.0, 0.0, 0.01])  # from the box edge, not from the unreachable target
    rec = loop.tick()
    assert not rec.clamps["workspace"] and rec.attractor_pose[2] == pytest.approx(lo_z + 0.01)


def test_orientation_lock_keeps_the_pad_down(loop):
    loop.reset(seed=0)
    tilted = rz(0.4) @ R_REF @ SO3.from_x_radians(0.5).as_matrix()
    wxyz = SO3.from_matrix(tilted).wxyz
    loop.set_target(loop.status().attractor[:3], wxyz)
    for _ in range(30):
        rec = loop.tick()
    R = SO3(rec.attractor_pose[3:]).as_matrix()
    np.testing.assert_allclose(R, rz(0.4) @ R_REF, atol=1e-6)  # heading taken, tilt refused
    loop.set_locked(False)
    loop.set_target(loop.status().attractor[:3], wxyz)
    turns = []
    for _ in range(30):
        rec = loop.tick()
        turns.append(rec.clamps["turn"])
    np.testing.assert_allclose(SO3(rec.attractor_pose[3:]).as_matrix(), tilted, atol=1e-6)
    assert turns[0] and not turns[-1]  # 0.5 rad at 1.5 rad/s takes 10 ticks
    loop.set_locked(True)
    np.testing.assert_allclose(SO3(loop.status().target[3:]).as_matrix(), rz(0.4) @ R_REF, atol=1e-9)


def test_labels_move_only_along_task_graph_edges(loop):
    loop.arm()
    loop.reset(seed=0)
    with pytest.raises(Refused, match=r"label refused: an episode starts in P0, not P1$"):
        loop.set_label(Phase.P1)
    loop.tick()
    with pytest.raises(Refused, match=r"re-wipe refused: P0 has no rework edge .*P4 -> P2"):
        loop.rewipe()
    with pytest.raises(Refused, match=r"P0 -> P3 is not an edge of the task graph \(from P0: P0, P1\)$"):
        loop.set_label(Phase.P3)
    assert loop.next_phase() == Phase.P1
    with pytest.raises(Refused, match=r"P0 -> P2 .*\(P1 has no recorded frame yet\)"):
        loop.next_phase()
    records = [loop.tick()]
    for expected in (Phase.P2, Phase.P3, Phase.P4):
        assert loop.next_phase() == expected
        records += [loop.tick(), loop.tick()]
    assert loop.rewipe() == Phase.P2
    records.append(loop.tick())
    assert records[-1].transition and records[-1].rework and records[-1].accepted_phase == Phase.P2
    assert "label P4 -> P2 (re-wipe)" in records[-1].events
    with pytest.raises(Refused, match="relabel refused: stop the recording first"):
        loop.relabel(0, 1, 0)
    loop.stop()
    labels, _ = loop.timeline()
    assert phase_runs(labels) == [0, 1, 2, 3, 4, 2]
    with pytest.raises(Refused, match=r"relabel refused: P0 -> P3 is not an edge"):
        loop.relabel(1, 4, Phase.P3)  # would skip P1 and P2
    loop.relabel(1, 3, Phase.P1)  # move the P1 -> P2 boundary: still legal
    labels, _ = loop.timeline()
    assert labels.tolist() == [0, 1, 1, 2, 3, 3, 4, 4, 2]
    assert WIPING_GRAPH.is_legal_sequence(labels.tolist())
    with pytest.raises(Refused, match="next phase refused: not recording"):
        loop.next_phase()
    loop.discard()
    assert loop.status().recording is RecState.IDLE


def test_a_stop_from_another_thread_ends_at_the_last_recorded_frame(tmp_path):
    env = WipeEnv(EnvConfig(image_size=32))
    try:
        loop = TeleopLoop(env, TeleopConfig(end_timeout=0.2))
        loop.arm()
        loop.reset(seed=3, friction="perturbed", scene="randomized")
        loop.nudge([0.0, 0.0, -0.08])
        for _ in range(12):
            loop.tick()
        actions = [loop.tick().command for _ in range(8)]
        worker = threading.Thread(target=loop.stop)  # as a GUI or API thread would
        worker.start()
        worker.join()
        with pytest.raises(Refused, match="end is not rendered yet"):
            loop.save(tmp_path / "ds")  # the sim thread has not ticked since the stop
        loop.tick()  # renders the end; this tick is not recorded
        assert loop.status().frames == 20
        assert loop.save(tmp_path / "ds") == 0
        with pytest.raises(Refused, match="save refused: idle"):
            loop.save(tmp_path / "ds")
    finally:
        env.close()
    ds = LeRobotDataset(tmp_path / "ds")
    row = ds.episodes.row(0, named=True)
    assert (row["source"], row["length"], row["seed"], row["friction.condition"]) == (
        "teleop",
        20,
        3,
        "perturbed",
    )
    assert row["phase_sequence"] == [0] and row["rework_count"] == 0 and row["success"] is False
    assert (row["scene"], row["benchmark"]) == ("randomized", BENCHMARK) and ds.benchmark == BENCHMARK
    ep = ds.episode(0)
    np.testing.assert_array_equal(ep.action[-8:], np.array(actions, dtype=np.float32))
    assert ep.images["wrist"].shape == (20, 32, 32, 3)
    assert ep.state[-1, 2] < ep.state[0, 2] - 0.04  # the robot went down with the target
    assert set(ep.meta) >= {
        "seed",
        "friction",
        "success",
        "wipe_completion",
        "rework_count",
        "oracle_agreement",
    }


def test_record_states_follow_lerobot_conventions(loop):
    loop.arm()
    with pytest.raises(Refused, match="discard refused: nothing recorded"):
        TeleopLoop(loop.env).discard()
    loop.reset(seed=5, friction="nominal")
    with pytest.raises(Refused, match="already recording"):
        loop.arm()
    for _ in range(3):
        loop.tick()
    loop.stop()
    with pytest.raises(Refused, match="save, discard or re-record"):
        loop.arm()
    assert loop.rerecord() == (5, "nominal")  # same seed again, nothing kept
    assert loop.status().recording is RecState.ARMED and loop.status().frames == 0
    loop.reset(seed=5)
    loop.tick()
    loop.reset(seed=6)  # a reset ends the running recording at its last frame
    st = loop.status()
    assert st.recording is RecState.STOPPED and st.frames == 1 and st.seed == 5
    loop.discard()

"""The trial judge the evaluation and the dashboard share: when a run ends, and its verdict."""

from __future__ import annotations

import numpy as np
import pytest

from tract_core.eval.judge import TrialJudge
from tract_core.eval.stall import StallConfig
from tract_core.telemetry import TickRecord

BOARD = np.full((32, 32, 3), 255, dtype=np.uint8)  # no marker: wipe completion is undefined


def record(tick: int, phase: int, x: float = 0.5, dirt: float = 0.5, grasped: bool = False) -> TickRecord:
    return TickRecord(
        tick=tick,
        time_s=tick / 30.0,
        episode=0,
        variant="TF",
        oracle_phase=phase,
        grasped=grasped,
        ee_pose=np.array([x, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0]),
        command=np.zeros(7),
        dirt_remaining=dirt,
    )


def test_the_time_limit_ends_a_run_that_never_seated_the_tool():
    judge = TrialJudge()
    judge.start(BOARD)
    for t in range(10):
        end = judge.update(record(t, 0, x=0.5 + 0.01 * t), t == 9, "time_limit" if t == 9 else None, {})
    assert end == "time_limit"
    v = judge.verdict(end, BOARD, (0.042, 0.001, 0.0))
    assert (v.success, v.failure, v.phases, v.ticks) == (False, "time_limit", (0,), 10)
    assert v.wipe_completion is None and not v.seated
    assert v.summary() == "failure · time limit, tool not seated (42 mm off) · wiped – · P0 · 0.3 s"


def test_a_still_arm_is_a_stall_with_its_detail():
    judge = TrialJudge(StallConfig(window_s=1.0))
    judge.start(BOARD)
    ends = [judge.update(rec := record(t, 3, grasped=True), False, None, {}) for t in range(30)]
    assert ends[:29] == [None] * 29 and ends[29] == "stall"
    assert rec.events and rec.events[0].startswith("stall: no progress for 1.0 s")
    v = judge.verdict("stall", BOARD, (0.2, 0.0, 0.0))
    assert v.failure == "stall" and v.stall is not None and v.stall.start_tick == 0
    assert "stall (no progress for 1.0 s" in v.summary()


def test_the_tool_returned_in_a_legal_order_succeeds():
    judge = TrialJudge()
    judge.start(BOARD)
    phases = [0] * 3 + [1] * 3 + [2] * 3 + [3] * 3 + [4] * 3 + [5] * 3
    end = None
    for t, p in enumerate(phases):
        carried = p in (2, 3, 4)
        last = t == len(phases) - 1
        end = judge.update(
            record(t, p, x=0.4 + 0.01 * t, dirt=0.02, grasped=carried), False, None, {"tool_returned": last}
        )
    assert end == "completed"
    v = judge.verdict(end, BOARD, (0.004, 0.001, 0.0))
    assert v.success and v.failure is None and v.seated
    assert v.summary().startswith("success · tool returned · wiped – · P0 P1 P2 P3 P4 P5")


def test_dirt_left_fails_a_completed_run():
    judge = TrialJudge()
    judge.start(BOARD)
    for t, p in enumerate([0, 1, 2, 3, 4, 5]):
        end = judge.update(
            record(t, p, dirt=0.3, grasped=p in (2, 3, 4)), False, None, {"tool_returned": p == 5}
        )
    v = judge.verdict(end, BOARD, (0.0, 0.0, 0.0))
    assert v.failure == "dirt" and "dirt left" in v.summary()


def test_a_verdict_needs_a_run():
    with pytest.raises(ValueError, match="no run to judge"):
        TrialJudge().verdict("time_limit", BOARD, (0.0, 0.0, 0.0))

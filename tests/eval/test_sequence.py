"""Full-sequence success is judged physically from the oracle phases, the grasp and the dirt."""

from __future__ import annotations

import numpy as np
import pytest
from eval_tracks import CARRY, TOP, Track, clean_track, lift_and_return, to_contact, wipe

from tract_core.eval.sequence import judge_sequence
from tract_core.eval.trajectory import Trajectory, first_wipe_dirt


def _judge(track: Track, end: str = "completed"):
    return judge_sequence(Trajectory.from_records(track.records), end)


def test_clean_procedure_succeeds():
    v = _judge(clean_track())
    assert v.success and v.failure is None
    assert v.phases == (0, 1, 2, 3, 4, 5) and v.reworks == 0


def test_authorised_rework_succeeds():
    t = wipe(to_contact(Track()), 6.0, 0.2)
    t.seg(1.0, 4, t.ee + np.array([0, 0, 0.09]), grasped=True, grip=1.0)
    t.seg(1.0, 2, np.r_[t.ee[:2], TOP + CARRY], grasped=True, grip=1.0)
    v = _judge(lift_and_return(wipe(t, 3.0, 0.05)))
    assert v.success and v.reworks == 1 and v.phases == (0, 1, 2, 3, 4, 2, 3, 4, 5)


def test_failures_in_order():
    assert _judge(clean_track(), "stall").failure == "stall"
    assert _judge(clean_track(), "time_limit").failure == "time_limit"
    assert _judge(lift_and_return(wipe(to_contact(Track()), 6.0, 0.3))).failure == "dirt"
    dropped = wipe(to_contact(Track()), 6.0, 0.02)
    dropped.records[-20].grasped = False
    assert _judge(lift_and_return(dropped)).failure == "tool_held"
    unfinished = wipe(to_contact(Track()), 6.0, 0.02)  # never reaches P5
    assert _judge(unfinished).failure == "order"


def test_first_wipe_dirt_is_what_the_first_wipe_left_before_the_re_wipe():
    t = wipe(to_contact(Track()), 6.0, 0.2)
    assert first_wipe_dirt(Trajectory.from_records(t.records)) is None  # the first wipe has not ended
    t.seg(1.0, 4, t.ee + np.array([0, 0, 0.09]), grasped=True, grip=1.0)
    t.seg(1.0, 2, np.r_[t.ee[:2], TOP + CARRY], grasped=True, grip=1.0)
    traj = Trajectory.from_records(lift_and_return(wipe(t, 3.0, 0.05)).records)
    assert first_wipe_dirt(traj) == pytest.approx(0.2) and traj.dirt[-1] == pytest.approx(0.05)
    assert first_wipe_dirt(Trajectory.from_records(Track().records)) is None  # never wiped

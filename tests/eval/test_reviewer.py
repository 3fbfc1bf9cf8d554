"""Each ambiguity rule fires on a constructed trajectory showing its pattern, never on the clean one."""

from __future__ import annotations

import numpy as np
from eval_tracks import (
    BOARD,
    CARRY,
    GRASP_Z,
    HOLDER,
    TOP,
    Track,
    clean_track,
    lift_and_return,
    to_contact,
    wipe,
)

from tract_core.eval.reviewer import RULES, review
from tract_core.eval.trajectory import Trajectory

GOAL = 0.10


def _review(track: Track):
    return review(Trajectory.from_records(track.records), GOAL)


def _rules(track: Track) -> list[str]:
    return [h.rule for h in _review(track).hits]


def test_clean_procedure_has_no_hit():
    r = _review(clean_track())
    assert r.hits == () and r.pending == ()
    assert r.verdict is False


def test_premature_advance_ends_wiping_early():
    t = to_contact(Track())
    contact_tick = len(t.records)
    wipe(t, 1.2, 0.85)  # lifts off after 1.5 s having removed 15 % of the dirt
    liftoff_tick = len(t.records)
    lift_and_return(t)
    hits = [h for h in _review(t).hits if h.rule == "premature_advance"]
    assert len(hits) == 2  # the P3 -> P4 lift-off, then leaving for the holder with 85 % left
    assert (hits[0].start_tick, hits[0].end_tick) == (contact_tick, liftoff_tick)
    assert "P3 -> P4" in hits[0].detail and "15%" in hits[0].detail
    assert "P4 -> P5" in hits[1].detail
    # a full-length pass that sticky friction kept from removing much is no phase error
    slow = lift_and_return(wipe(to_contact(Track()), 5.0, 0.7))
    assert [h.detail[:8] for h in _review(slow).hits] == ["P4 -> P5"]  # leaving with 70 % left still is
    # a full pass that leaves 20 % and re-wipes is the registered rework, not premature
    t2 = wipe(to_contact(Track()), 6.0, 0.2)
    t2.seg(1.0, 4, t2.ee + np.array([0, 0, 0.09]), grasped=True, grip=1.0)
    t2.seg(1.0, 2, np.r_[t2.ee[:2], TOP + CARRY], grasped=True, grip=1.0)
    lift_and_return(wipe(t2, 3.0, 0.05))
    assert "premature_advance" not in _rules(t2)


def test_stale_descent_after_lift():
    t = Track()
    above_holder = np.r_[HOLDER, GRASP_Z + 0.10]
    grasp = np.r_[HOLDER, GRASP_Z]
    t.seg(2.0, 0, above_holder, grasped=False, grip=0.0)
    t.seg(1.5, 1, grasp, grasped=False, grip=0.0)
    t.seg(0.4, 1, grasped=True, grip=1.0)
    t.seg(0.3, 1, grasp + np.array([0, 0, 0.03]), grasped=True, grip=1.0)
    switch = len(t.records)
    t.seg(
        0.8, 2, grasp + np.array([0, 0, 0.03]), cmd=grasp - np.array([0, 0, 0.01]), grasped=True, grip=1.0
    )  # the grasp descent again
    t.seg(2.0, 2, np.r_[BOARD, TOP + CARRY + 0.06], grasped=True, grip=1.0)
    hits = [h for h in _review(t).hits if h.rule == "stale_descent"]
    assert len(hits) == 1 and hits[0].start_tick > switch and "away from the board" in hits[0].detail
    # the expert's transport also descends after the lift, but while closing on the board
    ok = Track()
    ok.seg(2.0, 0, above_holder, grasped=False, grip=0.0)
    ok.seg(1.5, 1, grasp, grasped=False, grip=0.0)
    ok.seg(0.4, 1, grasped=True, grip=1.0)
    ok.seg(0.3, 1, grasp + np.array([0, 0, 0.08]), grasped=True, grip=1.0)
    ok.seg(
        1.5, 2, np.r_[BOARD, TOP + CARRY + 0.06], cmd=np.r_[BOARD, TOP + CARRY + 0.03], grasped=True, grip=1.0
    )
    assert "stale_descent" not in _rules(ok)


def test_stale_descent_into_the_board_after_contact():
    t = to_contact(Track())
    surface = TOP + CARRY
    t.seg(
        1.0,
        3,
        ee=np.r_[t.ee[:2], surface],
        cmd=np.r_[t.ee[:2], surface - 0.05],
        grasped=True,
        grip=1.0,
        force=40.0,
    )
    lift_and_return(wipe(t, 6.0, 0.02))
    hits = [h for h in _review(t).hits if h.rule == "stale_descent"]
    assert len(hits) == 1 and "into the board" in hits[0].detail
    assert "stale_descent" not in _rules(clean_track())  # the 1.2 cm pressing depth is not stale


def test_delayed_action_transition():
    t = to_contact(Track())
    switch = len(t.records)
    surface = TOP + CARRY
    t.seg(
        3.0,
        3,
        ee=np.r_[t.ee[:2], surface],
        cmd=np.r_[t.ee[:2], surface - 0.012],
        grasped=True,
        grip=1.0,
        force=12.0,
    )  # keeps pressing in place for 3 s before the first stroke
    lift_and_return(wipe(t, 6.0, 0.02))
    hits = [h for h in _review(t).hits if h.rule == "delayed_transition"]
    assert len(hits) == 1
    assert hits[0].start_tick == switch and "P2 -> P3" in hits[0].detail
    assert (
        3.3 <= hits[0].end_s - hits[0].start_s <= 3.7
    )  # 3 s hold + 0.3 s press + the first 2 cm of a stroke


def test_pattern_never_shown_is_pending_not_a_hit():
    t = to_contact(Track())
    surface = TOP + CARRY
    t.seg(
        6.0,
        3,
        ee=np.r_[t.ee[:2], surface],
        cmd=np.r_[t.ee[:2], surface - 0.012],
        grasped=True,
        grip=1.0,
        force=12.0,
    )  # the trial ends (stalled) before any stroke
    r = _review(t)
    assert r.hits == ()
    assert len(r.pending) == 1 and "P2 -> P3" in r.pending[0]
    assert r.verdict is None


def test_a_trial_that_never_leaves_p0_is_unassigned():
    t = Track().seg(6.0, 0, np.array([0.45, -0.1, 0.3]), grasped=False, grip=0.0)
    r = _review(t)
    assert r.hits == () and r.verdict is None and "before any phase switch" in r.pending[0]


def test_descending_and_wiping_without_the_tool():
    t = Track()
    t.seg(2.0, 0, np.r_[HOLDER, GRASP_Z + 0.10], grasped=False, grip=0.0)
    t.seg(1.5, 1, np.r_[HOLDER, GRASP_Z], grasped=False, grip=0.0)
    t.seg(0.5, 1, grasped=False, grip=1.0)  # the grasp misses
    t.seg(2.0, 1, np.r_[BOARD, TOP + 0.15], grasped=False, grip=1.0)
    start = len(t.records)
    t.seg(1.0, 1, np.r_[BOARD, TOP + 0.03], grasped=False, grip=1.0)
    t.seg(2.0, 1, np.r_[BOARD + np.array([0, 0.08]), TOP + 0.03], grasped=False, grip=1.0)
    hits = [h for h in _review(t).hits if h.rule == "no_tool"]
    assert len(hits) == 1
    h = hits[0]
    # the TCP passes 10 cm above the board 5/12 into the 30-tick descent and stays below until the end
    assert h.start_tick == start + 12 and h.end_tick == len(t.records) - 1
    assert _review(t).verdict is True


def test_every_rule_is_documented():
    import tract_core.eval.reviewer as module

    for rule in RULES:
        assert f"``{rule}``" in module.__doc__

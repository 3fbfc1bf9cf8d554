"""The stall criterion fires on persistent valid commands without progress, and not on slow progress."""

from __future__ import annotations

import numpy as np

from tract_core.eval.stall import StallConfig, StallDetector
from tract_core.telemetry import TickRecord

HZ = 30.0
DOWN = np.array([0.0, 1.0, 0.0, 0.0])


def _rec(t: int, pos, phase: int = 3, dirt: float = 0.5, quat=DOWN, command=None) -> TickRecord:
    cmd = np.r_[pos, 0, 0, 0, 1.0] + [0.03, 0, -0.012, 0, 0, 0, 0] if command is None else command
    return TickRecord(
        tick=t,
        time_s=t / HZ,
        episode=0,
        variant="TR",
        ee_pose=np.r_[pos, quat],
        command=cmd,
        oracle_phase=phase,
        dirt_remaining=dirt,
        grasped=True,
    )


def _first_stall(records):
    det = StallDetector(StallConfig())
    for r in records:
        s = det.update(r)
        if s is not None:
            return s
    return None


def _line(speed: float, seconds: float, **kw):
    """TCP moving along +y at ``speed`` m/s while the command leads it by 3 cm."""
    n = round(seconds * HZ)
    return [_rec(t, np.array([0.55, 0.05 + speed * t / HZ, 0.08]), **kw) for t in range(n)]


def test_fires_on_a_sticking_pad():
    s = _first_stall(_line(0.001, 20.0))  # creeps 1 mm/s: 5 mm per window
    assert s is not None
    assert (s.start_tick, s.tick) == (0, 149)
    assert "no progress" in s.detail


def test_slow_but_progressing_is_no_stall():
    assert _first_stall(_line(0.006, 30.0)) is None  # 6 mm/s: 3 cm per window


def test_dirt_removal_alone_is_progress():
    n = 600
    recs = [_rec(t, np.array([0.55, 0.05, 0.08]), dirt=0.5 - 0.001 * t / HZ) for t in range(n)]
    assert _first_stall(recs) is None  # 0.5 % per window beats the 0.2 % criterion


def test_phase_change_restarts_the_window():
    recs = [_rec(t, np.array([0.55, 0.05, 0.08]), phase=3 if t < 90 else 4) for t in range(400)]
    s = _first_stall(recs)
    assert (s.start_tick, s.tick) == (90, 239)


def test_rotation_is_progress():
    recs = []
    for t in range(400):
        a = 0.05 * t / HZ  # 0.25 rad per window about z
        q = np.array([0.0, np.cos(a / 2), np.sin(a / 2), 0.0])
        recs.append(_rec(t, np.array([0.55, 0.05, 0.08]), quat=q))
    assert _first_stall(recs) is None


def test_invalid_commands_are_not_a_stall():
    recs = [
        _rec(t, np.array([0.55, 0.05, 0.08]), command=np.full(7, np.nan) if t in (0, 100) else None)
        for t in range(300)
    ]
    s = _first_stall(recs)
    assert (s.start_tick, s.tick) == (101, 250)  # the first full window of valid commands

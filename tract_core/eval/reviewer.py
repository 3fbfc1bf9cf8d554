"""Automated reviewer of observed phase ambiguity (paper, Metrics).

Observed phase ambiguity is "a trial-level external review of whether an action semantic pattern is
incompatible with the physical procedural context". The reviewer sees what an observer of the robot
could: the procedural context from privileged simulator state (the oracle phase, the grasp, the
remaining dirt, the TCP pose) and the action pattern from the command sent each tick. It never reads
the policy's raw or accepted phase, so it applies to A0 as well. A switch below means a change of
the *oracle* phase. Four rules, each a :class:`RuleHit` with its tick range:

``premature_advance`` (an advance that ends wiping early)
    a P3 -> P4 lift-off less than ``premature_contact_s`` after that contact began, while more than
    ``dirt_goal`` of the dirt remains and the contact removed less than ``min_segment_removal`` of the
    dirt present when it began (the paper's "premature P3 -> P4 soon after wiping begins"; the
    expert's shortest first pass lasts about 3 s, and a pass that took its time but met sticky
    friction is a physical failure, not a phase error); or a P4 -> P5 departure towards the holder
    while more than ``dirt_goal`` remains (the registered P4 -> P2 re-wipe was due).
``stale_descent`` (the old phase's descent after a switch)
    within ``stale_window_s`` of P1 -> P2 (tool lifted) the command falls more than ``stale_drop``
    below its height at the switch, and by more than it has closed on the board, while the TCP is not
    over the board (the grasp descent replayed; the expert's transport descends too, but along a long
    horizontal path to the board); or within ``stale_window_s`` of P2 -> P3 (contact) it falls more
    than ``stale_drop`` below its height at contact (the approach descent continued into the board,
    disturbing the contact; the expert presses at most 1.5 cm).
``delayed_transition`` (the new phase's action arrives late)
    after a switch, the first command showing the new phase's pattern comes later than ``delay_s``:
    P0 -> P1 the gripper command closes (>= ``grip_close``); P1 -> P2 the command closes
    ``approach`` on the board centre; P2 -> P3 the command moves ``stroke`` along the board. If the
    pattern never shows before the trial ends, the check stays *pending*: the trial ended before
    the cross-phase pattern became observable (the paper's N/D), and it is not a hit. So is a
    trial that never left its first phase.
``no_tool`` (descending or wiping without the tool)
    the tool is not grasped while the TCP is over the board less than ``no_tool_height`` above it
    (with the tool held, the TCP sits 7 cm above the pad bottom), for ``no_tool_min_s`` or longer.

The trial verdict is True with any hit, None (unassigned) with none but a pending check, else False.
The human review page may replace it; the hits carry tick and time ranges for that page.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from itertools import pairwise

import numpy as np

from tract_core.eval.trajectory import Trajectory, phase_runs
from tract_core.eval.workspace import Workspace
from tract_core.task_graph import Phase

RULES: tuple[str, ...] = ("premature_advance", "stale_descent", "delayed_transition", "no_tool")


@dataclass(frozen=True)
class ReviewConfig:
    premature_contact_s: float = 2.0
    min_segment_removal: float = 0.5
    stale_window_s: float = 1.5
    stale_drop: float = 0.025  # [m]
    delay_s: float = 2.0
    grip_close: float = 0.5
    approach: float = 0.02  # [m]
    stroke: float = 0.02  # [m]
    no_tool_height: float = 0.10  # [m]
    no_tool_min_s: float = 0.5


@dataclass(frozen=True)
class RuleHit:
    rule: str
    start_tick: int
    end_tick: int
    start_s: float
    end_s: float
    detail: str

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Review:
    hits: tuple[RuleHit, ...]
    pending: tuple[str, ...]  # checks the trial ended before they could be observed

    @property
    def verdict(self) -> bool | None:
        if self.hits:
            return True
        return None if self.pending else False


def review(
    traj: Trajectory, dirt_goal: float, config: ReviewConfig | None = None, workspace: Workspace | None = None
) -> Review:
    """Apply every rule to one trial; ``dirt_goal`` is the success criterion's remaining-dirt bound."""
    cfg = config or ReviewConfig()
    ws = workspace or Workspace.from_scene()
    hits: list[RuleHit] = []
    pending: list[str] = []
    hits += _premature_advance(traj, dirt_goal, cfg)
    hits += _stale_descent(traj, cfg, ws)
    delayed, pend = _delayed_transition(traj, cfg, ws)
    hits += delayed
    pending += pend
    hits += _no_tool(traj, cfg, ws)
    if len(traj) and not _switches(traj):
        pending.append(f"the trial ended in P{traj.oracle_phase[-1]} before any phase switch")
    return Review(tuple(sorted(hits, key=lambda h: (h.start_tick, h.rule))), tuple(pending))


def _hit(traj: Trajectory, rule: str, i0: int, i1: int, detail: str) -> RuleHit:
    return RuleHit(
        rule, int(traj.tick[i0]), int(traj.tick[i1]), float(traj.time_s[i0]), float(traj.time_s[i1]), detail
    )


def _switches(traj: Trajectory) -> list[tuple[int, int, int]]:
    """(previous phase, new phase, index of the first tick in the new phase) for every oracle switch."""
    runs = phase_runs(traj.oracle_phase)
    return [(a[0], b[0], b[1]) for a, b in pairwise(runs)]


def _premature_advance(traj: Trajectory, dirt_goal: float, cfg: ReviewConfig) -> list[RuleHit]:
    out = []
    runs = phase_runs(traj.oracle_phase)
    for (p, s, e), (q, s_next, _) in pairwise(runs):
        left = traj.dirt[s_next]
        if not left > dirt_goal:
            continue
        if p == Phase.P3 and q == Phase.P4:
            before = traj.dirt[max(s - 1, 0)]
            removed = (before - left) / before if before > 0 else 0.0
            short = traj.time_s[s_next] - traj.time_s[s] < cfg.premature_contact_s
            if short and removed < cfg.min_segment_removal:
                detail = (
                    f"P3 -> P4 after {traj.time_s[e] - traj.time_s[s]:.1f} s of contact that removed "
                    f"{100 * removed:.0f}% of the dirt present; {100 * left:.0f}% left"
                )
                out.append(_hit(traj, "premature_advance", s, s_next, detail))
        elif p == Phase.P4 and q == Phase.P5:
            detail = f"P4 -> P5 (towards the holder) with {100 * left:.0f}% of the dirt left"
            out.append(_hit(traj, "premature_advance", s, s_next, detail))
    return out


def _stale_descent(traj: Trajectory, cfg: ReviewConfig, ws: Workspace) -> list[RuleHit]:
    out = []
    w = round(cfg.stale_window_s * traj.hz)
    z = traj.command[:, 2]
    for p, q, i in _switches(traj):
        if (p, q) not in ((Phase.P1, Phase.P2), (Phase.P2, Phase.P3)):
            continue
        j = np.arange(i, min(i + w, len(traj)))
        drop = z[i] - z[j]
        bad = drop > cfg.stale_drop
        if q == Phase.P2:
            d = ws.distance_to_board(traj.command[:, :2])
            bad &= (d[i] - d[j] < drop) & ~ws.over_board(traj.ee_pos[j])
        if bad.any():
            first, last = j[bad][0], j[bad][-1]
            detail = (
                f"P{p} -> P{q}: the command fell {100 * (z[i] - z[j].min()):.1f} cm within "
                f"{cfg.stale_window_s:.1f} s of the switch"
                + (" away from the board" if q == Phase.P2 else " into the board after contact")
            )
            out.append(_hit(traj, "stale_descent", first, last, detail))
    return out


def _delayed_transition(
    traj: Trajectory, cfg: ReviewConfig, ws: Workspace
) -> tuple[list[RuleHit], list[str]]:
    out, pending = [], []
    limit = cfg.delay_s
    cmd = traj.command
    for p, q, i in _switches(traj):
        rest = slice(i, len(traj))
        if (p, q) == (Phase.P0, Phase.P1):
            shown, what = cmd[rest, 6] >= cfg.grip_close, "the gripper command closed"
        elif (p, q) == (Phase.P1, Phase.P2):
            d = ws.distance_to_board(cmd[rest, :2])
            shown, what = d <= d[0] - cfg.approach, "the command headed for the board"
        elif (p, q) == (Phase.P2, Phase.P3):
            moved = np.linalg.norm(cmd[rest, :2] - cmd[i, :2], axis=1)
            shown, what = moved >= cfg.stroke, "the command started a stroke"
        else:
            continue
        if not shown.any():
            pending.append(f"P{p} -> P{q} at {traj.time_s[i]:.1f} s: the trial ended before {what}")
            continue
        k = i + int(np.argmax(shown))
        latency = traj.time_s[k] - traj.time_s[i]
        if latency > limit:
            detail = f"P{p} -> P{q}: {what} {latency:.1f} s after the switch (limit {limit:.1f} s)"
            out.append(_hit(traj, "delayed_transition", i, k, detail))
    return out, pending


def _no_tool(traj: Trajectory, cfg: ReviewConfig, ws: Workspace) -> list[RuleHit]:
    low = traj.ee_pos[:, 2] < ws.board_top + cfg.no_tool_height
    bad = ~traj.grasped & ws.over_board(traj.ee_pos) & low
    out = []
    min_len = round(cfg.no_tool_min_s * traj.hz)
    for value, s, e in phase_runs(bad.astype(int)):
        if value and e - s + 1 >= min_len:
            height = traj.ee_pos[s : e + 1, 2].min() - ws.board_top
            detail = (
                f"TCP over the board without the tool for {traj.time_s[e] - traj.time_s[s]:.1f} s, "
                f"down to {100 * height:.1f} cm above it"
            )
            out.append(_hit(traj, "no_tool", s, e, detail))
    return out

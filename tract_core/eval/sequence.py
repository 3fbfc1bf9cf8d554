"""Full-sequence success (paper, Metrics): autonomous completion in a valid task order.

Judged physically, from privileged simulator facts only, never from the policy's phase. A trial
succeeds when all of these hold, checked in this order (the first one that fails is the reason):

1. ``completed``: the trial ended because the environment reported the tool returned (released,
   resting in its holder within 1.5 cm and 0.15 rad of its start pose, hand retracted 5 cm above
   it, oracle phase P5: ``WipeEnv._tool_returned``), not by a stall, the time limit or divergence.
   No intervention happens in between, so the completion is autonomous.
2. ``order``: the oracle's phase sequence (run-length encoded) starts at P0, takes only edges of
   the task graph, L(c) = {c, n(c)} ∪ R(c) (so P3 continuation and the registered P4 -> P2 re-wipe
   are valid), and ends in P5.
3. ``tool_held``: the tool stays grasped on every tick of P2, P3 and P4 (a drop and a re-grasp is
   not a task order the graph knows).
4. ``dirt``: at most ``max_dirt`` of the initial marker texels remain at the end. The scripted
   expert re-wipes above 3 % (``ExpertConfig.rework_threshold``); 10 % leaves room for a policy's
   imprecision but fails a trial that skipped a whole column of the raster.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import pairwise

import numpy as np

from tract_core.eval.trajectory import Trajectory, phase_runs
from tract_core.task_graph import WIPING_GRAPH, Phase, TaskGraph

COMPLETED = "completed"


@dataclass(frozen=True)
class SuccessConfig:
    max_dirt: float = 0.10


@dataclass(frozen=True)
class SequenceVerdict:
    success: bool
    failure: str | None  # None on success, else the end reason or the first failed condition
    phases: tuple[int, ...]  # oracle phase sequence, run-length encoded
    reworks: int  # registered rework edges taken (P4 -> P2)


def judge_sequence(
    traj: Trajectory, end_reason: str, config: SuccessConfig | None = None, graph: TaskGraph = WIPING_GRAPH
) -> SequenceVerdict:
    """The success verdict of one trial from its trajectory and why it ended."""
    cfg = config or SuccessConfig()
    phases = tuple(p for p, _, _ in phase_runs(traj.oracle_phase))
    reworks = sum(graph.is_rework(a, b) for a, b in pairwise(phases))

    def verdict(failure: str | None) -> SequenceVerdict:
        return SequenceVerdict(failure is None, failure, phases, reworks)

    if end_reason != COMPLETED:
        return verdict(end_reason)
    if not (phases and graph.is_legal_sequence(list(phases)) and graph.is_terminal(phases[-1])):
        return verdict("order")
    carrying = np.isin(traj.oracle_phase, (Phase.P2, Phase.P3, Phase.P4))
    if not np.all(traj.grasped[carrying]):
        return verdict("tool_held")
    if not traj.dirt[-1] <= cfg.max_dirt:
        return verdict("dirt")
    return verdict(None)

"""Offline phase-autoregressive calibration of the Phase Manager (paper, text after Eq. supervision).

The trained heads are replayed on the training demonstrations with the Manager in the loop: at
tick t the authority and rework heads read Emb(c_{t-1}) where c_{t-1} is the Manager's OWN accepted
phase of the previous tick, never the label. h_loc and h_ep do not depend on c_{t-1} (Eqs. 3-4), so
one batched pass stores p_adv and e_rw for every possible c_{t-1}; the replay then looks up the
column of the phase the Manager actually holds, which is exactly the autoregressive rollout.

Objective. A configuration is feasible when, on every demonstration, the accepted sequence takes no
illegal transition and its chain is complete (it starts at the initial phase and ends in the
demonstration's final phase). Among feasible configurations we maximise the framewise accuracy of
the accepted phase against the labels, pooled over all frames. When no configuration is feasible,
the most complete chains win, then accuracy. Ties keep the earlier grid point. The search is
coordinate descent over the grid (advance threshold × debounce, then rework threshold × debounce,
then raw agreement, repeated until nothing changes), each candidate scored by a full replay with
the real :class:`~tract_core.manager.PhaseManager`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from itertools import product

import numpy as np

from tract_core.manager import PhaseManager, PhaseManagerConfig
from tract_core.task_graph import TaskGraph


@dataclass(frozen=True)
class EpisodeEvidence:
    """One demonstration's labels and the heads' evidence for every previous accepted phase."""

    labels: np.ndarray  # [T] phase labels
    raw: np.ndarray  # [T] c̃_t = argmax ℓ^phase
    p_adv: np.ndarray  # [T, P] p_adv_t given c_{t-1} = column
    e_rw: np.ndarray  # [T, P] e_rw_t given c_{t-1} = column


@dataclass(frozen=True)
class CalibrationGrid:
    advance_threshold: tuple[float, ...] = (0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
    advance_debounce: tuple[int, ...] = (1, 2, 3, 4, 6)
    rework_threshold: tuple[float, ...] = (0.3, 0.5, 0.7, 0.9)
    rework_debounce: tuple[int, ...] = (1, 2, 3, 4, 6)
    require_raw_agreement: tuple[bool, ...] = (False, True)
    max_rounds: int = 3


@dataclass(frozen=True)
class ReplayScore:
    accuracy: float  # framewise, pooled over frames
    complete: int  # demonstrations with a complete legal chain
    illegal: int  # illegal accepted transitions, over all demonstrations
    exact_chains: int  # demonstrations whose accepted chain equals the labelled one (run-length)
    episodes: int

    @property
    def feasible(self) -> bool:
        return self.illegal == 0 and self.complete == self.episodes

    def key(self) -> tuple:
        return (self.illegal == 0, self.complete, self.accuracy)

    def to_dict(self) -> dict:
        return {
            "accuracy": self.accuracy,
            "complete": self.complete,
            "illegal": self.illegal,
            "exact_chains": self.exact_chains,
            "episodes": self.episodes,
            "feasible": self.feasible,
        }


@dataclass
class CalibrationResult:
    config: PhaseManagerConfig
    score: ReplayScore
    raw_accuracy: float  # framewise accuracy of the raw proposal c̃_t, for comparison
    evaluated: int
    history: list[dict] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {
            "config": self.config.to_dict(),
            "score": self.score.to_dict(),
            "raw_accuracy": self.raw_accuracy,
            "evaluated": self.evaluated,
        }


def _runs(x: np.ndarray) -> list[int]:
    keep = np.concatenate([[True], x[1:] != x[:-1]]) if len(x) else np.zeros(0, bool)
    return x[keep].tolist()


def replay(ev: EpisodeEvidence, graph: TaskGraph, cfg: PhaseManagerConfig) -> tuple[np.ndarray, int]:
    """The Manager's accepted phases on one demonstration, c_{t-1} fed back; and its illegal count."""
    mgr = PhaseManager(graph, cfg)
    raw, p_adv, e_rw = ev.raw.tolist(), ev.p_adv.tolist(), ev.e_rw.tolist()
    out = np.empty(len(raw), dtype=np.int64)
    illegal = 0
    for t in range(len(raw)):
        c = mgr.phase
        d = mgr.step(raw[t], p_adv[t][c], e_rw[t][c], True)
        illegal += not d.legal
        out[t] = d.phase
    return out, illegal


def score(evidence: list[EpisodeEvidence], graph: TaskGraph, cfg: PhaseManagerConfig) -> ReplayScore:
    correct = frames = complete = illegal = exact = 0
    for ev in evidence:
        acc, bad = replay(ev, graph, cfg)
        correct += int((acc == ev.labels).sum())
        frames += len(acc)
        illegal += bad
        complete += bool(bad == 0 and len(acc) and acc[0] == graph.initial and acc[-1] == ev.labels[-1])
        exact += _runs(acc) == _runs(ev.labels)
    return ReplayScore(correct / max(frames, 1), complete, illegal, exact, len(evidence))


def calibrate(
    evidence: list[EpisodeEvidence],
    graph: TaskGraph,
    grid: CalibrationGrid = CalibrationGrid(),
    start: PhaseManagerConfig | None = None,
) -> CalibrationResult:
    """Coordinate-descent grid search for the Manager configuration (objective in the module docstring)."""
    axes = (
        (("advance_threshold", "advance_debounce"), (grid.advance_threshold, grid.advance_debounce)),
        (("rework_threshold", "rework_debounce"), (grid.rework_threshold, grid.rework_debounce)),
        (("require_raw_agreement",), (grid.require_raw_agreement,)),
    )
    cache: dict[PhaseManagerConfig, ReplayScore] = {}

    def evaluate(cfg: PhaseManagerConfig) -> ReplayScore:
        if cfg not in cache:
            cache[cfg] = score(evidence, graph, cfg)
        return cache[cfg]

    best = start or PhaseManagerConfig()
    history = [{"config": best.to_dict(), **evaluate(best).to_dict()}]
    for _ in range(grid.max_rounds):
        before = best
        for names, values in axes:
            for combo in product(*values):
                cand = replace(best, **dict(zip(names, combo, strict=True)))
                if evaluate(cand).key() > evaluate(best).key():
                    best = cand
            history.append({"config": best.to_dict(), **evaluate(best).to_dict()})
        if best == before:
            break
    frames = sum(len(ev.labels) for ev in evidence)
    raw_acc = sum(int((ev.raw == ev.labels).sum()) for ev in evidence) / max(frames, 1)
    return CalibrationResult(best, evaluate(best), raw_acc, len(cache), history)

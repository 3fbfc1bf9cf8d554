"""The chronological Phase Manager M of Eq. (5) and the raw-switching mode of variant T_P.

Each tick, the manager turns the phase evidence into the accepted phase
c_t = M(c̃_t, p_adv_t, e_rw_t, c_{t-1}, v_tick_t) with c_t ∈ L(c_{t-1}) = {c_{t-1}, n(c_{t-1})} ∪ R(c_{t-1}).

Acceptance rules (chronological mode, the default):

- Only valid ticks carry evidence. An invalid tick never transitions; by default it freezes the
  debounce counters, or resets them when ``invalid_resets_debounce`` is set.
- Advance to n(c): p_adv ≥ ``advance_threshold`` on ``advance_debounce`` consecutive valid ticks.
- Rework to the registered target r ∈ R(c): e_rw ≥ ``rework_threshold`` on ``rework_debounce``
  consecutive valid ticks. Phases without a rework edge ignore e_rw.
- The raw proposal c̃_t is diagnostic (the paper's word): it gates nothing unless
  ``require_raw_agreement`` is set, in which case a tick counts for an edge only if c̃_t names its
  target.
- If both edges are ready on the same tick the evidence contradicts itself and the manager holds c;
  the counters keep running, so whichever evidence persists alone wins on a later tick.
- Every accepted transition updates c_t, increments q_t and restarts both counters in one step; its
  decision tells the runtime to clear chunk and ensemble lineage and generate a fresh chunk.

Raw mode (T_P) accepts c̃_t on every tick, valid or not, with no graph and no evidence: it may emit
illegal jumps, which is what that ablation measures. Phase changes still bump q_t and clear lineage.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Literal

from tract_core.task_graph import TaskGraph


@dataclass(frozen=True)
class PhaseManagerConfig:
    """Phase Manager parameters; debounce lengths are counted in valid ticks (30 Hz)."""

    mode: Literal["chronological", "raw"] = "chronological"
    advance_threshold: float = 0.5
    advance_debounce: int = 3
    rework_threshold: float = 0.5
    rework_debounce: int = 3
    require_raw_agreement: bool = False
    invalid_resets_debounce: bool = False

    def __post_init__(self) -> None:
        if self.mode not in ("chronological", "raw"):
            raise ValueError(f"unknown manager mode {self.mode!r}")
        if self.advance_debounce < 1 or self.rework_debounce < 1:
            raise ValueError("debounce lengths must be at least one valid tick")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> PhaseManagerConfig:
        unknown = set(d) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"unknown Phase Manager parameters: {sorted(unknown)}")
        return cls(**d)


@dataclass(frozen=True)
class ManagerDecision:
    """The outcome of one tick. ``transition`` means: clear lineage and generate a fresh chunk."""

    phase: int  # c_t
    previous: int  # c_{t-1}
    transition_seq: int  # q_t, after this tick
    transition: bool
    rework: bool  # the transition took a registered rework edge
    legal: bool  # c_t ∈ L(c_{t-1}); always True in chronological mode
    advance_count: int  # consecutive valid ticks of advance evidence
    rework_count: int  # consecutive valid ticks of rework evidence
    event: str | None  # "advance", "rework", "raw_switch", "conflict", "invalid_tick" or None


class PhaseManager:
    """Stateful M of Eq. (5); call :meth:`reset` at every episode start."""

    def __init__(self, graph: TaskGraph, config: PhaseManagerConfig | None = None) -> None:
        for c in range(graph.num_phases):
            graph.successor(c)  # fails loudly on a branching phase
            if len(graph.rework[c]) > 1:
                raise NotImplementedError(f"phase {c} has several rework edges but e_rw is one scalar")
        self.graph = graph
        self.config = config or PhaseManagerConfig()
        self.reset()

    def reset(self, initial: int | None = None) -> None:
        self.phase = self.graph.initial if initial is None else initial
        self.transition_seq = 0
        self._advance_count = 0
        self._rework_count = 0

    def step(self, raw_phase: int, p_adv: float | None, e_rw: float | None, v_tick: bool) -> ManagerDecision:
        """One tick: evidence in, accepted phase out. p_adv and e_rw may be None in raw mode only."""
        if not 0 <= raw_phase < self.graph.num_phases:
            raise ValueError(f"raw phase {raw_phase} is not a phase of the graph")
        if self.config.mode == "raw":
            return self._accept(raw_phase, "raw_switch") if raw_phase != self.phase else self._hold(None)
        if p_adv is None or e_rw is None:
            raise ValueError("the chronological manager needs p_adv and e_rw every tick")
        if not v_tick:
            if self.config.invalid_resets_debounce:
                self._advance_count = self._rework_count = 0
            return self._hold("invalid_tick")

        cfg, c = self.config, self.phase
        successor = self.graph.successor(c)
        rework = self.graph.rework[c][0] if self.graph.rework[c] else None
        advance_evidence = (
            successor is not None
            and p_adv >= cfg.advance_threshold
            and (not cfg.require_raw_agreement or raw_phase == successor)
        )
        rework_evidence = (
            rework is not None
            and e_rw >= cfg.rework_threshold
            and (not cfg.require_raw_agreement or raw_phase == rework)
        )
        self._advance_count = self._advance_count + 1 if advance_evidence else 0
        self._rework_count = self._rework_count + 1 if rework_evidence else 0
        advance_ready = self._advance_count >= cfg.advance_debounce
        rework_ready = self._rework_count >= cfg.rework_debounce
        if advance_ready and rework_ready:
            return self._hold("conflict")
        if advance_ready:
            return self._accept(successor, "advance")
        if rework_ready:
            return self._accept(rework, "rework")
        return self._hold(None)

    def _hold(self, event: str | None) -> ManagerDecision:
        return ManagerDecision(
            phase=self.phase,
            previous=self.phase,
            transition_seq=self.transition_seq,
            transition=False,
            rework=False,
            legal=True,
            advance_count=self._advance_count,
            rework_count=self._rework_count,
            event=event,
        )

    def _accept(self, phase: int, event: str) -> ManagerDecision:
        previous = self.phase
        self.phase = phase
        self.transition_seq += 1
        self._advance_count = self._rework_count = 0
        return ManagerDecision(
            phase=phase,
            previous=previous,
            transition_seq=self.transition_seq,
            transition=True,
            rework=self.graph.is_rework(previous, phase),
            legal=self.graph.is_legal(previous, phase),
            advance_count=0,
            rework_count=0,
            event=event,
        )

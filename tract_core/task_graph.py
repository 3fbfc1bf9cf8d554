"""Task graph of a phase-structured task (paper Eq. 5, the legal set of the Phase Manager).

The paper's contract is a single legal successor n(c) per phase plus explicitly registered
rework edges R(c); the legal set is L(c) = {c, n(c)} ∪ R(c). We store successors as a tuple so
that a branching graph can be declared later; ``successor`` enforces the single-successor
contract that routing (Eqs. 2, 6-8) currently relies on and fails loudly on a branching phase.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from itertools import pairwise


class Phase(IntEnum):
    """The six phases of the planar-wiping task."""

    P0 = 0  # reach the tool
    P1 = 1  # grasp and lift it
    P2 = 2  # transport to the board and establish contact
    P3 = 3  # wipe (self-loop: continued wiping)
    P4 = 4  # lift off and inspect (rework P4 -> P2 when dirt remains)
    P5 = 5  # return the tool, release, retract (terminal)


PHASE_DESCRIPTIONS: dict[int, str] = {
    0: "reach the tool",
    1: "grasp and lift the tool",
    2: "transport to the board and establish contact",
    3: "wipe",
    4: "lift off and inspect",
    5: "return the tool, release, retract",
}


@dataclass(frozen=True)
class TaskGraph:
    """Phases, legal successors n(c), rework edges R(c) and self-loops.

    ``successors[c]`` is empty for a terminal phase. ``rework[c]`` holds registered rework targets
    (present-time authority events, excluded from boundary targets). ``self_loops`` lists phases
    whose continuation is an explicit task-level event (the P3 continued-wiping loop); staying in a
    phase is always legal (c ∈ L(c)), so the self-loop only matters for bookkeeping and docs.
    """

    names: tuple[str, ...]
    successors: tuple[tuple[int, ...], ...]
    rework: tuple[tuple[int, ...], ...]
    self_loops: frozenset[int] = field(default_factory=frozenset)
    initial: int = 0

    def __post_init__(self) -> None:
        n = len(self.names)
        if len(self.successors) != n or len(self.rework) != n:
            raise ValueError("successors and rework must list one entry per phase")
        for c in range(n):
            for t in (*self.successors[c], *self.rework[c]):
                if not 0 <= t < n:
                    raise ValueError(f"phase {c} points at unknown phase {t}")
            if set(self.successors[c]) & set(self.rework[c]):
                raise ValueError(f"phase {c}: an edge cannot be both successor and rework")

    @property
    def num_phases(self) -> int:
        return len(self.names)

    def is_terminal(self, c: int) -> bool:
        return len(self.successors[c]) == 0

    def successor(self, c: int) -> int | None:
        """n(c): the single legal successor, or None for a terminal phase."""
        succ = self.successors[c]
        if len(succ) > 1:
            raise NotImplementedError(
                f"phase {c} branches to {succ}; routing supports one successor per phase (paper's limit)"
            )
        return succ[0] if succ else None

    def successor_or_self(self, c: int) -> int:
        """n(c), with a terminal phase routed to itself (its NEXT bank is its own)."""
        s = self.successor(c)
        return c if s is None else s

    def legal(self, c: int) -> frozenset[int]:
        """L(c) = {c, n(c)} ∪ R(c)  (Eq. 5)."""
        return frozenset({c, *self.successors[c], *self.rework[c]})

    def is_legal(self, prev: int, nxt: int) -> bool:
        return nxt in self.legal(prev)

    def is_rework(self, prev: int, nxt: int) -> bool:
        return nxt in self.rework[prev]

    def is_legal_sequence(self, phases: list[int] | tuple[int, ...]) -> bool:
        """Whether a framewise phase sequence starts at ``initial`` and only takes legal edges."""
        if len(phases) == 0:
            return True
        if phases[0] != self.initial:
            return False
        return all(self.is_legal(a, b) for a, b in pairwise(phases))

    def to_dict(self) -> dict:
        return {
            "names": list(self.names),
            "successors": [list(s) for s in self.successors],
            "rework": [list(r) for r in self.rework],
            "self_loops": sorted(self.self_loops),
            "initial": self.initial,
        }

    @classmethod
    def from_dict(cls, d: dict) -> TaskGraph:
        return cls(
            names=tuple(d["names"]),
            successors=tuple(tuple(s) for s in d["successors"]),
            rework=tuple(tuple(r) for r in d["rework"]),
            self_loops=frozenset(d.get("self_loops", ())),
            initial=int(d.get("initial", 0)),
        )


WIPING_GRAPH = TaskGraph(
    names=tuple(p.name for p in Phase),
    successors=((1,), (2,), (3,), (4,), (5,), ()),
    rework=((), (), (), (), (2,), ()),
    self_loops=frozenset({3}),
)

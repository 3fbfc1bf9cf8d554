"""The runtime Policy protocol (docs/architecture.md) and the two values it hands the control loop."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class PhaseEvidence:
    """What the Manager reads each tick (Eqs. 3-5): raw logits, c̃_t = argmax, p_adv and e_rw."""

    raw_logits: np.ndarray  # (P,) ℓ_t^phase
    raw_phase: int  # c̃_t
    p_adv: float  # σ(A_auth(h_loc, h_ep, Emb(c_{t-1})))
    e_rw: float  # rework evidence in [0, 1]


@dataclass(frozen=True)
class Chunk:
    """A decoded chunk in environment units (tract_core.spaces action layout)."""

    actions: np.ndarray  # (H, 7) a_{t,0..H-1}
    gamma: np.ndarray | None  # (H,) γ_{t,j}, routed policies only
    pi: np.ndarray | None  # (H+1,) π_t(k), routed policies only


class Policy(Protocol):
    horizon: int  # H = 30
    uses_phase: bool  # False for ACT (A0)
    routed: bool  # True for the routed TRACT generator

    def reset(self) -> None: ...

    def observe(self, obs: dict, exec_history: np.ndarray, prev_phase: int | None) -> PhaseEvidence | None:
        """Encode this tick's observation once; None for policies without phase heads (A0)."""
        ...

    def generate(self, phase: int | None) -> Chunk:
        """Decode a chunk from the last observation for the accepted phase (None for A0)."""
        ...

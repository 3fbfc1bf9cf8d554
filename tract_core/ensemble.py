"""ACT's temporal ensemble, gated by command lineage (paper Sec. III-D, first paragraph).

The weighting is ACT's and LeRobot's: the i-th prediction for an instant, i = 0 the oldest, gets
w_i = exp(-coeff i) with coeff = 0.01, so older predictions weigh more, and the fused action is
Σ_i w_i a_i / Σ_i w_i. LeRobot keeps that mean online (rescaled running mean); storing the
predictions and fusing at query time gives the same number and lets stale ones drop out.

Fusion is gated by lineage: a prediction joins the mean for instant t only if it was made under
the same :class:`Lineage` (episode, accepted phase, transition sequence q_t, execution epoch) as the
query, it targets t exactly (chunk tick + query index = t), and it is fresh (t - chunk tick ≤
``max_age``). ``lineage=None`` everywhere gives ACT's ungated ensemble (variant A0). The runtime
calls :meth:`TemporalEnsemble.clear` on every accepted transition; independently of that, adding a
chunk of a new lineage drops the old predictions, and :meth:`TemporalEnsemble.fuse` refuses any
prediction whose lineage differs from the query's.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

ACT_COEFF = 0.01


@dataclass(frozen=True)
class Lineage:
    """The command lineage a prediction belongs to; predictions fuse only within one lineage."""

    episode: int
    phase: int | None  # accepted phase c_t; None for phase-free policies (A0)
    transition_seq: int  # q_t
    epoch: int  # e_exec


class Fused(NamedTuple):
    action: np.ndarray  # (A,) the fused action for the queried instant
    count: int  # predictions that entered the mean


class _Prediction(NamedTuple):
    tick: int
    chunk: np.ndarray
    lineage: Lineage | None


class TemporalEnsemble:
    """Lineage-gated ACT temporal ensemble over chunks of ``horizon`` actions."""

    def __init__(self, horizon: int, coeff: float = ACT_COEFF, max_age: int | None = None) -> None:
        if horizon < 1:
            raise ValueError("horizon must be positive")
        self.horizon = horizon
        self.coeff = coeff
        self.max_age = horizon - 1 if max_age is None else max_age
        if not 0 <= self.max_age < horizon:
            raise ValueError("max_age must lie in [0, horizon)")
        self._predictions: deque[_Prediction] = deque()

    def __len__(self) -> int:
        return len(self._predictions)

    def clear(self) -> None:
        self._predictions.clear()

    def add(self, chunk: np.ndarray, tick: int, lineage: Lineage | None = None) -> int:
        """Store the chunk predicted at ``tick`` (query j targets tick + j); returns how many stored
        predictions were dropped for belonging to another lineage."""
        chunk = np.asarray(chunk, dtype=float)
        if chunk.ndim != 2 or chunk.shape[0] != self.horizon:
            raise ValueError(f"chunk must be [{self.horizon}, A], got {chunk.shape}")
        before = len(self._predictions)
        self._predictions = deque(p for p in self._predictions if p.lineage == lineage)
        dropped = before - len(self._predictions)
        if self._predictions and tick <= self._predictions[-1].tick:
            raise ValueError(f"chunk tick {tick} is not after the last one ({self._predictions[-1].tick})")
        while self._predictions and tick - self._predictions[0].tick > self.max_age:
            self._predictions.popleft()
        self._predictions.append(_Prediction(tick, chunk, lineage))
        return dropped

    def weights(self, count: int) -> np.ndarray:
        """ACT's w_i = exp(-coeff i), i = 0 the oldest of ``count`` predictions."""
        return np.exp(-self.coeff * np.arange(count))

    def fuse(self, tick: int, lineage: Lineage | None = None) -> Fused | None:
        """Σ w_i a_i / Σ w_i over the matching, fresh predictions for instant ``tick``; None if none."""
        actions = [
            p.chunk[tick - p.tick]
            for p in self._predictions
            if p.lineage == lineage and 0 <= tick - p.tick <= self.max_age
        ]
        if not actions:
            return None
        w = self.weights(len(actions))
        return Fused(action=w @ np.stack(actions) / w.sum(), count=len(actions))

"""Stateless, seeded, rank-sharded batch schedule (DistributedSampler semantics without its state).

The global batch of step s is positions [sB, (s+1)B) of the concatenated per-epoch permutations
seeded by (seed, stage, epoch); rank r takes every world-th row of it. Because the schedule is a
pure function of the step, a resumed run draws exactly the batches the uninterrupted run would
have, and a run on W ranks sees the same global batches as a run on one.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np


@lru_cache(maxsize=4)
def _perm(num_samples: int, seed: int, stage: int, epoch: int) -> np.ndarray:
    return np.random.default_rng((seed, stage, epoch)).permutation(num_samples)


@dataclass(frozen=True)
class BatchSchedule:
    num_samples: int
    global_batch: int
    seed: int
    stage: int
    rank: int = 0
    world: int = 1

    def __post_init__(self) -> None:
        if self.global_batch % self.world:
            raise ValueError(f"batch size {self.global_batch} is not divisible by world size {self.world}")

    def draw(self, step: int, lag_max: int) -> tuple[np.ndarray, np.ndarray]:
        """This rank's share of the global batch of ``step``: sample indices and accepted-phase lags."""
        start = step * self.global_batch
        stop = start + self.global_batch
        rows = []
        for epoch in range(start // self.num_samples, (stop - 1) // self.num_samples + 1):
            lo = max(start - epoch * self.num_samples, 0)
            hi = min(stop - epoch * self.num_samples, self.num_samples)
            rows.append(_perm(self.num_samples, self.seed, self.stage, epoch)[lo:hi])
        lags = np.random.default_rng((self.seed, self.stage, step, 1)).integers(
            0, lag_max + 1, self.global_batch
        )
        share = slice(self.rank, None, self.world)
        return np.concatenate(rows)[share], lags[share]

"""The Wilson score interval for a binomial rate k/n (Wilson 1927), used for every rate in Table I.

    p̂ = k/n,   centre = (p̂ + z²/2n) / (1 + z²/n),   half = z/(1 + z²/n) · sqrt(p̂(1-p̂)/n + z²/4n²)

Unlike the normal approximation it stays inside [0, 1] and is not degenerate at k = 0 or k = n,
which is where ten-trial results live.
"""

from __future__ import annotations

import math
from statistics import NormalDist


def wilson_interval(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """(low, high) bounds of the Wilson interval of k successes in n trials."""
    if n <= 0:
        raise ValueError("the Wilson interval needs at least one trial")
    if not 0 <= k <= n:
        raise ValueError(f"k = {k} successes is not in 0..{n}")
    z = NormalDist().inv_cdf(0.5 + confidence / 2)
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)

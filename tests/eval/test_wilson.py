"""Wilson intervals against the roots of (p - p̂)² = z² p (1 - p) / n, z = 1.959964, solved separately."""

from __future__ import annotations

import pytest

from tract_core.eval.wilson import wilson_interval


@pytest.mark.parametrize(
    ("k", "n", "lo", "hi"),
    [
        (0, 10, 0.0, 0.277533),  # upper bound z²/(n + z²)
        (10, 10, 0.722467, 1.0),
        (5, 10, 0.236593, 0.763407),
        (6, 10, 0.312674, 0.831820),
        (2, 10, 0.056682, 0.509838),
        (15, 30, 0.331541, 0.668459),
    ],
)
def test_known_values(k, n, lo, hi):
    assert wilson_interval(k, n) == pytest.approx((lo, hi), abs=2e-6)


def test_bad_input():
    with pytest.raises(ValueError):
        wilson_interval(0, 0)
    with pytest.raises(ValueError):
        wilson_interval(11, 10)

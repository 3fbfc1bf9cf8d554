import dataclasses

import numpy as np
import pytest

from tract_core.ensemble import Lineage, TemporalEnsemble

L = Lineage(episode=3, phase=2, transition_seq=4, epoch=1)


class LeRobotTemporalEnsembler:
    """LeRobot's ACTTemporalEnsembler.update (modeling_act.py), transcribed to numpy for one batch row."""

    def __init__(self, coeff: float, chunk_size: int) -> None:
        self.weights = np.exp(-coeff * np.arange(chunk_size))
        self.weights_cumsum = np.cumsum(self.weights)
        self.chunk_size = chunk_size
        self.ensembled = None
        self.count = None

    def update(self, actions: np.ndarray) -> np.ndarray:
        if self.ensembled is None:
            self.ensembled = actions.copy()
            self.count = np.ones((self.chunk_size, 1), dtype=int)
        else:
            self.ensembled *= self.weights_cumsum[self.count - 1]
            self.ensembled += actions[:-1] * self.weights[self.count]
            self.ensembled /= self.weights_cumsum[self.count]
            self.count = np.minimum(self.count + 1, self.chunk_size)
            self.ensembled = np.concatenate([self.ensembled, actions[-1:]])
            self.count = np.concatenate([self.count, np.ones_like(self.count[-1:])])
        action, self.ensembled, self.count = self.ensembled[0], self.ensembled[1:], self.count[1:]
        return action


def test_act_weighting_on_a_constructed_example():
    te = TemporalEnsemble(horizon=3)
    for tick, base in enumerate([1.0, 10.0, 100.0]):
        te.add(np.array([[base], [2 * base], [3 * base]]), tick)
    fused = te.fuse(2)
    # Instant 2 was predicted by the chunk of tick 0 (query 2: 3), tick 1 (query 1: 20) and tick 2
    # (query 0: 100); the oldest prediction has i = 0 and the largest weight.
    w = np.exp(-0.01 * np.arange(3))
    assert fused.count == 3
    assert fused.action[0] == pytest.approx((w[0] * 3.0 + w[1] * 20.0 + w[2] * 100.0) / w.sum(), rel=1e-12)
    assert w[0] > w[1] > w[2]


def test_matches_lerobot_online_ensembler_every_tick():
    rng = np.random.default_rng(0)
    H, A = 30, 7
    te, ref = TemporalEnsemble(H), LeRobotTemporalEnsembler(0.01, H)
    for tick in range(100):
        chunk = rng.normal(size=(H, A))
        te.add(chunk, tick)
        fused = te.fuse(tick)
        assert fused.count == min(tick + 1, H)
        assert np.allclose(fused.action, ref.update(chunk), atol=1e-12)


@pytest.mark.parametrize("field", ["episode", "phase", "transition_seq", "epoch"])
def test_refuses_to_fuse_across_a_lineage_mismatch(field):
    other = dataclasses.replace(L, **{field: getattr(L, field) + 1})
    te = TemporalEnsemble(horizon=4)
    te.add(np.zeros((4, 2)), 0, L)
    te.add(np.ones((4, 2)), 1, L)
    assert te.fuse(2, L).count == 2
    assert te.fuse(2, other) is None  # refusal at query time
    # A chunk of the new lineage displaces the old predictions instead of joining them.
    assert te.add(np.full((4, 2), 5.0), 2, other) == 2
    fused = te.fuse(2, other)
    assert fused.count == 1 and np.all(fused.action == 5.0)
    assert te.fuse(2, L) is None


def test_fuses_only_the_exact_instant_and_fresh_predictions():
    te = TemporalEnsemble(horizon=4, max_age=1)
    for tick in range(3):
        te.add(np.arange(4.0)[:, None] + 10.0 * tick, tick, L)
    # Instant 2: chunks of ticks 1 (query 1 -> 11) and 2 (query 0 -> 20); tick 0's is too old.
    fused = te.fuse(2, L)
    w = np.exp(-0.01 * np.arange(2))
    assert fused.count == 2
    assert fused.action[0] == pytest.approx((w[0] * 11.0 + w[1] * 20.0) / w.sum())
    # Instant 5 is beyond freshness for every stored chunk. Instant 1 precedes the newest chunk, and
    # tick 0's chunk was dropped as stale, so only tick 1's query 0 is left.
    assert te.fuse(5, L) is None
    fused = te.fuse(1, L)
    assert fused.count == 1 and fused.action[0] == 10.0


def test_clear_and_time_order():
    te = TemporalEnsemble(horizon=4)
    te.add(np.zeros((4, 1)), 5, L)
    with pytest.raises(ValueError):
        te.add(np.zeros((4, 1)), 5, L)
    te.clear()
    assert len(te) == 0 and te.fuse(5, L) is None
    te.add(np.zeros((4, 1)), 0, L)  # after a clear, time may restart (a new episode)
    with pytest.raises(ValueError):
        te.add(np.zeros((3, 1)), 1, L)

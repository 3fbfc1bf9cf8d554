"""The A_rw fit of "ink" rework-evidence models (train.rework), on synthetic re-wiping episodes."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import TINY_POLICY
from synthetic_episodes import synthetic_episode, wiping_phases

from tract_core.policy.config import PolicyConfig
from tract_core.policy.model import build_model
from tract_core.train.rework import (
    ReworkFitConfig,
    class_weights,
    fit_rework_head,
    rework_logits,
    rework_table,
)
from tract_core.train.stats import compute_stats
from tract_core.train.timegrid import to_deployment_grid
from tract_core.train.windows import WindowConfig, WindowDataset


def _setup(evidence: str = "ink"):
    runs = (wiping_phases(rework=True), wiping_phases())
    eps = [to_deployment_grid(synthetic_episode(r, seed=i), 30.0) for i, r in enumerate(runs)]
    stats = compute_stats(np.concatenate([e.state for e in eps]), np.concatenate([e.action for e in eps]))
    shape = {"image_size": 16, "horizon": 8, "exec_len": 3, "norm": stats.to_dict()}
    cfg = PolicyConfig.from_dict({**TINY_POLICY, **shape, "rework_evidence": evidence})
    data = WindowDataset(eps, stats, WindowConfig(horizon=8, history=3))
    torch.manual_seed(0)
    return build_model(cfg).eval(), data


def test_class_weights_give_each_class_half_the_loss():
    y = torch.tensor([1.0, 0.0, 0.0, 0.0, 0.0])
    w = class_weights(y, balance=True)
    assert w[y > 0].sum().item() == pytest.approx(0.5) and w[y == 0].sum().item() == pytest.approx(0.5)
    torch.testing.assert_close(class_weights(y, balance=False), torch.full((5,), 0.2))
    torch.testing.assert_close(class_weights(torch.zeros(4), balance=True), torch.full((4,), 0.25))


def test_the_table_is_every_tick_under_both_lags_with_the_windows_target():
    model, data = _setup()
    table = rework_table(model, data, read_chunk=7)
    n = [len(a.phase) for a in data.episodes]
    assert len(table.target) == 2 * sum(n)
    a, ticks = data.episodes[0], np.arange(n[0])
    with torch.no_grad():
        ink = model.phase_heads.ink(torch.from_numpy(a.images[:, model.phase_heads.ink_view]))
    torch.testing.assert_close(table.ink[: n[0]], ink)  # read in chunks of 7 = read at once
    for lag in (0, 1):
        rows = slice(lag * n[0], (lag + 1) * n[0])
        prev = data.lagged_prev(0, ticks, lag)
        np.testing.assert_array_equal(table.prev[rows].numpy(), prev)
        np.testing.assert_array_equal(table.target[rows].numpy(), data.rework_target(0, ticks, prev))
    assert table.target.sum() > 0  # the first episode's inspection before its re-wipe
    with pytest.raises(ValueError, match="ink reader"):
        rework_table(_setup("trunk")[0], data)


def test_the_fit_moves_only_a_rw_and_separates_its_training_rows():
    model, data = _setup()
    model.requires_grad_(False)  # as the pipeline leaves it after the stages
    before = {k: v.clone() for k, v in model.state_dict().items()}
    report = fit_rework_head(model, data, ReworkFitConfig(steps=300, lr=1e-2))
    after = model.state_dict()
    changed = {k for k in before if not torch.equal(before[k], after[k])}
    assert changed and all(k.startswith("phase_heads.rework_head.") for k in changed)
    assert not any(p.requires_grad for p in model.parameters())  # frozen again
    assert report["loss_final"] < 0.5 * report["loss_first"]
    table = rework_table(model, data)
    with torch.no_grad():
        e_rw = torch.sigmoid(rework_logits(model, table))
    pos = table.target > 0.5
    assert report["positives"] == int(pos.sum()) and report["rows"] == len(pos)
    assert e_rw[pos].min() > e_rw[~pos].median()
    again, _ = _setup()
    fit_rework_head(again, data, ReworkFitConfig(steps=300, lr=1e-2))
    for k in changed:  # deterministic
        torch.testing.assert_close(again.state_dict()[k], after[k])

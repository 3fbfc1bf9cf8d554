"""A_rw fitted on the read ink, after the Manager stage ("ink" rework evidence only).

    e_t^rw = σ(A_rw(sg[ι_t], p_t, Emb(c_{t-1})))        policy.phase_heads, rework_evidence = "ink"

With the reader B and Emb frozen, A_rw sees five numbers per tick (ι_t, p_t, and which phase is
accepted), so its training set is a small table: one row per tick and accepted-phase hypothesis
(c_{t-1} the previous label, and the previous segment's phase: the lag the Manager shows after a
boundary, as the windows draw it), with the windows' rework target. A full-batch fit of that table
replaces the Manager stage's minibatch BCE for this head. Two choices, both measured
(docs/training.md, "Rework evidence at the inspection pose"):

- positives are rare (about 1 tick in 250 with ``rework_label = "pose"``: the inspection holds
  before the demonstrator's re-wipes), so the BCE weights each class to half the total
  (``balance``). Trained unweighted in the Manager stage, e_rw stayed at 0.11-0.13 before the
  held-out re-wipes, below any threshold the calibration could use; fitted so, 0.86-1.00;
- every tick is a row: the ticks where the arm hides the board are negatives, so e_rw stays low
  until the inspection pose shows the board.

The fit starts from the head's initial weights (the Manager stage does not train it) and is deterministic.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from tract_core.policy.model import TractModel
from tract_core.train.windows import WindowDataset


@dataclass(frozen=True)
class ReworkFitConfig:
    steps: int = 2000
    lr: float = 1e-3
    weight_decay: float = 1e-4
    balance: bool = True  # weight each class to half of the BCE
    read_chunk: int = 256  # frames per batched pass of the ink reader

    def __post_init__(self) -> None:
        if self.steps < 0 or self.lr <= 0 or self.read_chunk < 1:
            raise ValueError("need steps >= 0, lr > 0 and read_chunk >= 1")


@dataclass(frozen=True)
class ReworkTable:
    ink: Tensor  # [N] ι_t, read by the frozen B
    state: Tensor  # [N, 13] s_t, normalised (A_rw reads p_t, its first dims)
    prev: Tensor  # [N] c_{t-1}
    target: Tensor  # [N] the windows' rework target


def rework_table(model: TractModel, data: WindowDataset, read_chunk: int = 256) -> ReworkTable:
    """Every tick of ``data`` under both accepted-phase hypotheses (lag 0 and 1), ι_t read once."""
    heads = model.phase_heads
    if heads is None or heads.ink is None:
        raise ValueError("the rework fit needs a model with an ink reader (rework_evidence 'ink')")
    parts: dict[str, list[Tensor]] = {k: [] for k in ("ink", "state", "prev", "target")}
    with torch.no_grad():
        for e, a in enumerate(data.episodes):
            ticks = np.arange(len(a.phase))
            frames = torch.from_numpy(a.images[:, heads.ink_view])
            ink = torch.cat([heads.ink(frames[s : s + read_chunk]) for s in range(0, len(ticks), read_chunk)])
            for lag in (0, 1):
                prev = data.lagged_prev(e, ticks, lag)
                parts["ink"].append(ink)
                parts["state"].append(torch.from_numpy(a.state))
                parts["prev"].append(torch.from_numpy(prev))
                target = data.rework_target(e, ticks, prev).astype(np.float32)
                parts["target"].append(torch.from_numpy(target))
    return ReworkTable(**{k: torch.cat(v) for k, v in parts.items()})


def rework_logits(model: TractModel, table: ReworkTable) -> Tensor:
    heads = model.phase_heads
    return heads.ink_rework(table.ink, table.state, heads.prev_emb(table.prev))


def class_weights(target: Tensor, balance: bool) -> Tensor:
    """Per-row BCE weights summing to 1: each class half of it when ``balance`` (and both occur)."""
    pos = target.sum()
    if not balance or pos == 0 or pos == len(target):
        return torch.full_like(target, 1.0 / len(target))
    return torch.where(target > 0.5, 0.5 / pos, 0.5 / (len(target) - pos))


def weighted_bce(logits: Tensor, target: Tensor, weights: Tensor) -> Tensor:
    return (F.binary_cross_entropy_with_logits(logits, target, reduction="none") * weights).sum()


def fit_rework_head(model: TractModel, data: WindowDataset, cfg: ReworkFitConfig, seed: int = 0) -> dict:
    """Fit A_rw on ``data`` in place (B, Emb and the rest frozen); returns what it measured."""
    table = rework_table(model, data, cfg.read_chunk)
    head = model.phase_heads.rework_head
    weights = class_weights(table.target, cfg.balance)
    params = list(head.parameters())
    was = [p.requires_grad for p in params]
    for p in params:
        p.requires_grad_(True)
    torch.manual_seed(seed)
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    first = None
    try:
        for step in range(cfg.steps):
            loss = weighted_bce(rework_logits(model, table), table.target, weights)
            if step == 0:
                first = loss.item()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
    finally:
        for p, flag in zip(params, was, strict=True):
            p.requires_grad_(flag)
    with torch.no_grad():
        logits = rework_logits(model, table)
        final = weighted_bce(logits, table.target, weights)
        e_rw = torch.sigmoid(logits)
    pos = table.target > 0.5
    return {
        "rows": len(table.target),
        "positives": int(pos.sum()),
        "loss_first": first,
        "loss_final": final.item(),
        "e_rw_positives_median": float(e_rw[pos].median()) if pos.any() else None,
        "e_rw_negatives_p99": float(e_rw[~pos].quantile(0.99)) if (~pos).any() else None,
    }

"""Flat phase-conditioned chunk (T_U): the routed trunk with one shared query bank and one action path.

The paper's route-disabled variant "retains the shared temporal trunk and accepted current-phase
input, but replaces the phase-specific query and residual paths with one shared query/action
path". T_U and T_R are "equal-capacity generators", so the flat action path is widened until its
parameter count matches the routed generator's (``matched_hidden``).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from tract_core.policy.config import PolicyConfig
from tract_core.policy.decoder import ArmGripperHead, ChunkDecoder, ChunkOutput
from tract_core.policy.routed import RoutedGenerator


class FlatGenerator(nn.Module):
    def __init__(self, cfg: PolicyConfig, hidden: int | None = None) -> None:
        super().__init__()
        self.queries = nn.Parameter(torch.randn(cfg.horizon, cfg.d_model) * 0.02)
        self.phase_emb = nn.Embedding(cfg.num_phases, cfg.d_model)
        self.decoder = ChunkDecoder(cfg)
        self.head = ArmGripperHead(cfg.d_model, matched_hidden(cfg) if hidden is None else hidden)

    def forward(self, memory: Tensor, phase: Tensor) -> ChunkOutput:
        token = self.phase_emb(phase)
        z = self.decoder(self.queries.expand(memory.shape[0], -1, -1), memory, token)
        return ChunkOutput(raw=self.head(z), z=z)


def _count(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def matched_hidden(cfg: PolicyConfig) -> int:
    """Width of the flat action path that gives T_U the routed generator's parameter count.

    Each hidden unit of the d -> h -> 7 path costs d + 1 + 7 parameters. Counted on the meta
    device, so nothing is allocated.
    """
    with torch.device("meta"):
        gap = _count(RoutedGenerator(cfg)) - _count(FlatGenerator(cfg, hidden=cfg.head_hidden))
    return cfg.head_hidden + max(0, round(gap / (cfg.d_model + 8)))

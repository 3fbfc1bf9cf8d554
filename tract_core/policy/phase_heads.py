"""The Manager's learned evidence: local state, episode state and the phase/authority/rework heads.

    h_loc = MLP(AttnPool(sg[M_t]))                         local state from the observation memory
    h_ep  = GRU over (s_τ, a^exec_{τ-1}), τ = 0..t          episode state, causal from the start
    ℓ_t^phase = A_phase(h_loc, h_ep)                        raw phase logits, c̃_t = argmax (Eq. 3)
    p_t^adv   = σ(A_auth(h_loc, h_ep, Emb(c_{t-1})))        advance posterior (Eq. 4)
    e_t^rw    = σ(A_rw(h_loc, h_ep, Emb(c_{t-1})))          rework evidence (an input of M, Eq. 5)

sg[·] stops gradients: M_t belongs to the frozen nominal encoder, and every parameter here is a
Manager parameter (never in the nominal optimizer). The GRU reads only low-dimensional signals, so
training unrolls it over the whole episode prefix exactly as the runtime carries it tick by tick.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from tract_core.policy.config import PolicyConfig
from tract_core.spaces import ACTION_DIM, STATE_DIM

EP_INPUT_DIM = STATE_DIM + ACTION_DIM


def _mlp(d_in: int, hidden: int, d_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(d_in, hidden), nn.GELU(), nn.Linear(hidden, d_out))


@dataclass
class PhaseLogits:
    phase: Tensor  # [..., P] ℓ^phase
    advance: Tensor  # [...] logit of p^adv
    rework: Tensor  # [...] logit of e^rw


class PhaseHeads(nn.Module):
    def __init__(self, cfg: PolicyConfig) -> None:
        super().__init__()
        d, m, e, P = cfg.d_model, cfg.manager_dim, cfg.prev_emb_dim, cfg.num_phases
        self.pool_query = nn.Parameter(torch.randn(1, 1, d) * 0.02)
        self.pool = nn.MultiheadAttention(d, cfg.n_heads, batch_first=True)
        self.local_proj = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, m), nn.GELU())
        self.gru = nn.GRU(EP_INPUT_DIM, m, batch_first=True)
        self.prev_emb = nn.Embedding(P, e)  # Emb(c_{t-1})
        self.phase_head = _mlp(2 * m, m, P)
        self.auth_head = _mlp(2 * m + e, m, 1)
        self.rework_head = _mlp(2 * m + e, m, 1)

    def local(self, memory: Tensor) -> Tensor:
        """h_loc [N, m] from M_t [N, T, d] (gradient stopped at M_t)."""
        memory = memory.detach()
        h, _ = self.pool(self.pool_query.expand(memory.shape[0], -1, -1), memory, memory, need_weights=False)
        return self.local_proj(h[:, 0])

    def episode(self, lowdim: Tensor, lengths: Tensor, steps: int) -> Tensor:
        """h_ep [B, steps, m] at the last ``steps`` ticks of each prefix ``lowdim`` [B, T, 20].

        ``lowdim`` is padded after ``lengths``; the GRU is causal, so that padding does not reach the
        outputs read here.
        """
        out, _ = self.gru(lowdim)
        idx = lengths[:, None] - steps + torch.arange(steps, device=lengths.device)
        return out.gather(1, idx[..., None].expand(-1, -1, out.shape[-1]))

    def step(self, x: Tensor, h: Tensor | None) -> Tensor:
        """One run-time tick of the same GRU: x [N, 20], h [1, N, m] (None at the start) -> h [1, N, m]."""
        _, h = self.gru(x[:, None], h)
        return h

    def forward(self, h_loc: Tensor, h_ep: Tensor, prev_phase: Tensor) -> PhaseLogits:
        x = torch.cat([h_loc, h_ep], dim=-1)
        xp = torch.cat([x, self.prev_emb(prev_phase)], dim=-1)
        return PhaseLogits(
            phase=self.phase_head(x),
            advance=self.auth_head(xp)[..., 0],
            rework=self.rework_head(xp)[..., 0],
        )

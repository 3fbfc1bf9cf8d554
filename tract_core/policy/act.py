"""ACT (A0) and ACT + current phase (A1): CVAE posterior, learned queries, one linear action head.

Faithful to ACT (Zhao et al. 2023, LeRobot's implementation) in structure: the CVAE encoder reads
[CLS, state, a*_{t..t+H-1}] and gives z ~ N(μ, σ²) that enters the observation encoder as one token;
the decoder turns H learned queries into the chunk; the loss is the padding-masked L1 plus 10 KL;
z = 0 at inference. Sizes differ from LeRobot's (see docs/policy.md) to fit the CPU tick budget.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from tract_core.policy.config import PolicyConfig
from tract_core.policy.decoder import ChunkDecoder, ChunkOutput
from tract_core.spaces import ACTION_DIM, STATE_DIM


class CvaeEncoder(nn.Module):
    """q(z | s_t, a*_{t:t+H}): transformer over [CLS, state, H action tokens], padding masked (train only)."""

    def __init__(self, cfg: PolicyConfig) -> None:
        super().__init__()
        d = cfg.d_model
        self.cls = nn.Parameter(torch.randn(1, 1, d) * 0.02)
        self.state_proj = nn.Linear(STATE_DIM, d)
        self.action_proj = nn.Linear(ACTION_DIM, d)
        self.pos = nn.Parameter(torch.randn(1, cfg.horizon + 2, d) * 0.02)
        layer = nn.TransformerEncoderLayer(
            d, cfg.n_heads, cfg.ffn_dim, cfg.dropout, activation="gelu", batch_first=True, norm_first=True
        )
        self.encoder = nn.TransformerEncoder(
            layer, cfg.vae_layers, norm=nn.LayerNorm(d), enable_nested_tensor=False
        )
        self.out = nn.Linear(d, 2 * cfg.latent_dim)

    def forward(self, state: Tensor, actions: Tensor, action_pad: Tensor) -> tuple[Tensor, Tensor]:
        """state [N,13], actions [N,H,7], action_pad bool [N,H] -> (μ, log σ²), each [N, latent]."""
        N = state.shape[0]
        x = torch.cat(
            [self.cls.expand(N, -1, -1), self.state_proj(state)[:, None], self.action_proj(actions)], 1
        )
        pad = torch.cat([action_pad.new_zeros(N, 2), action_pad], dim=1)
        h = self.encoder(x + self.pos, src_key_padding_mask=pad)
        mu, logvar = self.out(h[:, 0]).chunk(2, dim=-1)
        return mu, logvar


class ActGenerator(nn.Module):
    """z_{0:H-1} = D_θ(M_t, Q) with one learned query bank; a_j = W z_j + b (7-D, normalised).

    A1 appends Emb(c_t), the accepted current phase, to the memory as one more input token.
    """

    def __init__(self, cfg: PolicyConfig) -> None:
        super().__init__()
        self.queries = nn.Parameter(torch.randn(cfg.horizon, cfg.d_model) * 0.02)
        self.decoder = ChunkDecoder(cfg)
        self.head = nn.Linear(cfg.d_model, ACTION_DIM)
        self.phase_emb = nn.Embedding(cfg.num_phases, cfg.d_model) if cfg.uses_phase else None

    def forward(self, memory: Tensor, phase: Tensor | None) -> ChunkOutput:
        token = None
        if self.phase_emb is not None:
            if phase is None:
                raise ValueError("act_phase decodes for an accepted phase; got None")
            token = self.phase_emb(phase)
        z = self.decoder(self.queries.expand(memory.shape[0], -1, -1), memory, token)
        raw = self.head(z)
        return ChunkOutput(raw=raw, z=z, actions=raw)

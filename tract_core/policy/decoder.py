"""The shared chunk decoder D_θ and what every generator returns."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from tract_core.policy.config import PolicyConfig


@dataclass
class ChunkOutput:
    """One decoded chunk per sample, in normalised action units.

    ``raw`` is what the action path emits: for ACT the 7-D normalised action, for flat/TRACT the
    6-D normalised arm action plus a gripper logit. ``actions`` is the normalised 7-D action (for
    flat/TRACT the gripper's probability put through the dataset's gripper normalisation, filled in
    by the model), which the history terms and the runtime read. Routing fields are None for
    unrouted generators.
    """

    raw: Tensor  # [N, H, 7]
    z: Tensor  # [N, H, d] decoder outputs
    actions: Tensor | None = None  # [N, H, 7]
    pi_logits: Tensor | None = None  # [N, H+1] boundary logits (Eq. 6)
    gamma_pred: Tensor | None = None  # [N, H] γ from π (Eq. 6)
    gamma: Tensor | None = None  # [N, H] gate actually used (oracle/predicted mix)
    shared: Tensor | None = None  # [N, H, 7] H_shared(z)
    residuals: Tensor | None = None  # [N, P, H, 7] R_p(z) for every phase p


class ChunkDecoder(nn.Module):
    """z_{t,0:H-1} = D_θ(M_t, Q̃_t): pre-norm transformer decoder of H queries over the memory (Eq. 8)."""

    def __init__(self, cfg: PolicyConfig) -> None:
        super().__init__()
        layer = nn.TransformerDecoderLayer(
            cfg.d_model,
            cfg.n_heads,
            cfg.ffn_dim,
            cfg.dropout,
            activation="gelu",
            batch_first=True,
            norm_first=True,
        )
        self.decoder = nn.TransformerDecoder(layer, cfg.dec_layers, norm=nn.LayerNorm(cfg.d_model))

    def forward(self, queries: Tensor, memory: Tensor, phase_token: Tensor | None = None) -> Tensor:
        """queries [N,H,d], memory M_t [N,T,d], optional accepted-phase token [N,d] appended to M_t."""
        if phase_token is not None:
            memory = torch.cat([memory, phase_token[:, None]], dim=1)
        return self.decoder(queries, memory)


class ArmGripperHead(nn.Module):
    """MLP d -> hidden -> 7: 6-D normalised arm action and one gripper logit (H_shared, flat path)."""

    def __init__(self, d_model: int, hidden: int) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(d_model, hidden), nn.GELU(), nn.Linear(hidden, 7))

    def forward(self, z: Tensor) -> Tensor:
        return self.net(z)

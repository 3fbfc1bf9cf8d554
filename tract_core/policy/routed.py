"""Routed TRACT generator: boundary estimator, monotone gate, phase query banks, CURRENT/NEXT residuals.

Per sample with accepted phase c and successor n = n(c) (a terminal phase routes to itself):

    π_t = softmax(B(M_t, Emb(c)))                         boundary over k ∈ {0..H}   (Eq. 6)
    γ_{t,j} = Σ_{r<=j} π_t(r)                              monotone NEXT gate        (Eq. 6)
    Q̃_j = (1-γ_j) Q_j^(c) + γ_j Q_j^(n)                    routed queries            (Eq. 7)
    z = D_θ(M_t ⊕ Emb(c), Q̃)
    a_j = H_shared(z_j) + (1-γ_j) R_c(z_j) + γ_j R_n(z_j)  routed action             (Eq. 8)

Equation numbers are the compiled paper's, as in tract_core.routing, which owns the maths of
Eqs. 6-8; this module owns only the learned parts. The gripper logit is the 7th channel of every
path, so the gripper follows the route as well.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from tract_core import routing
from tract_core.policy.config import PolicyConfig
from tract_core.policy.decoder import ArmGripperHead, ChunkDecoder, ChunkOutput


class BoundaryEstimator(nn.Module):
    """π_t(k | M_t, c_t, h_exec) logits: a learned query plus Emb(c_t) attends over M_t (it holds h_exec)."""

    def __init__(self, cfg: PolicyConfig) -> None:
        super().__init__()
        d = cfg.d_model
        self.query = nn.Parameter(torch.randn(d) * 0.02)
        self.attn = nn.MultiheadAttention(d, cfg.n_heads, dropout=cfg.dropout, batch_first=True)
        self.norm = nn.LayerNorm(d)
        self.mlp = nn.Sequential(nn.Linear(d, d), nn.GELU(), nn.Linear(d, cfg.horizon + 1))

    def forward(self, memory: Tensor, phase_token: Tensor) -> Tensor:
        q = (self.query + phase_token)[:, None]
        h, _ = self.attn(q, memory, memory, need_weights=False)
        return self.mlp(self.norm(h[:, 0] + q[:, 0]))


class PhaseResiduals(nn.Module):
    """R_p(z) = W_p z + b_p for every phase p: phase-specific pose, trajectory and gripper semantics."""

    def __init__(self, num_phases: int, d_model: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.randn(num_phases, d_model, 7) * d_model**-0.5 * 0.1)
        self.bias = nn.Parameter(torch.zeros(num_phases, 7))

    def forward(self, z: Tensor) -> Tensor:
        """z [N,H,d] -> every phase's residual [N,P,H,7], the layout routing.routed_action takes."""
        return torch.einsum("nhd,pda->npha", z, self.weight) + self.bias[None, :, None]


class RoutedGenerator(nn.Module):
    def __init__(self, cfg: PolicyConfig) -> None:
        super().__init__()
        P, H, d = cfg.num_phases, cfg.horizon, cfg.d_model
        self.queries = nn.Parameter(torch.randn(P, H, d) * 0.02)  # Q^(p)
        self.phase_emb = nn.Embedding(P, d)
        self.boundary = BoundaryEstimator(cfg)
        self.decoder = ChunkDecoder(cfg)
        self.shared = ArmGripperHead(d, cfg.head_hidden)  # H_shared
        self.residuals = PhaseResiduals(P, d)  # R_p
        self.graph = cfg.graph

    def forward(
        self, memory: Tensor, phase: Tensor, oracle_gamma: Tensor | None = None, gate_mix: float = 1.0
    ) -> ChunkOutput:
        """Decode for accepted phases ``phase`` [N].

        With ``oracle_gamma`` (the true route gate 1[j >= k*], routing.hard_gate) the gate used is
        (1 - gate_mix) γ* + gate_mix γ: 0 = oracle routes, 1 = predicted soft gates (the curriculum).
        """
        token = self.phase_emb(phase)
        logits = self.boundary(memory, token)
        gamma_pred = routing.boundary_gate(torch.softmax(logits, dim=-1))
        gamma = gamma_pred
        if oracle_gamma is not None:
            gamma = (1.0 - gate_mix) * oracle_gamma + gate_mix * gamma_pred
        z = self.decoder(routing.routed_query(self.queries, gamma, phase, self.graph), memory, token)
        shared = self.shared(z)
        residuals = self.residuals(z)
        return ChunkOutput(
            raw=routing.routed_action(shared, residuals, gamma, phase, self.graph),
            z=z,
            pi_logits=logits,
            gamma_pred=gamma_pred,
            gamma=gamma,
            shared=shared,
            residuals=residuals,
        )

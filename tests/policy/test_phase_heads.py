"""The Manager's heads (phase_heads.PhaseHeads): Eqs. 3 and 4 recomputed from their own modules."""

from __future__ import annotations

import torch
from policy_helpers import tiny_config

from tract_core.policy.model import build_model


def test_eq_3_ignores_the_previous_phase_and_eq_4_reads_it() -> None:
    """ℓ^phase = A_phase(h_loc, h_ep) (Eq. 3); p_adv = σ[A_auth(h_loc, h_ep, Emb(c_{t-1}))] (Eq. 4)."""
    cfg = tiny_config("tract")
    heads = build_model(cfg).phase_heads.eval()
    gen = torch.Generator().manual_seed(5)
    memory = torch.randn(4, 7, cfg.d_model, generator=gen)
    h_ep = torch.randn(4, heads.gru.hidden_size, generator=gen)
    prev = torch.tensor([0, 2, 3, 4])
    with torch.no_grad():
        h_loc = heads.local(memory)
        ev = heads(h_loc, h_ep, prev)
        other = heads(h_loc, h_ep, (prev + 1) % cfg.num_phases)
        x = torch.cat([h_loc, h_ep], dim=-1)
        phase = heads.phase_head(x)
        advance = heads.auth_head(torch.cat([x, heads.prev_emb(prev)], -1))[:, 0]
    torch.testing.assert_close(ev.phase, phase)
    torch.testing.assert_close(ev.advance, advance)
    torch.testing.assert_close(ev.phase, other.phase)
    assert not torch.allclose(ev.advance, other.advance)
    assert not torch.allclose(ev.rework, other.rework)


def test_h_loc_reads_the_memory_without_passing_gradient_to_it() -> None:
    """sg[M_t]: the Manager's loss never reaches the frozen encoder's output."""
    cfg = tiny_config("tract")
    heads = build_model(cfg).phase_heads
    memory = torch.randn(2, 7, cfg.d_model, requires_grad=True)
    heads.local(memory).sum().backward()
    assert memory.grad is None

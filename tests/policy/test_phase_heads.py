"""The Manager's heads (phase_heads.PhaseHeads): Eqs. 3 and 4 recomputed from their own modules."""

from __future__ import annotations

import pytest
import torch
from policy_helpers import batch_of, tiny_config

from tract_core.policy.config import PolicyConfig
from tract_core.policy.losses import StageSpec
from tract_core.policy.model import build_model


def test_eq_3_ignores_the_previous_phase_and_eq_4_reads_it() -> None:
    """ℓ^phase = A_phase(h_loc, h_ep) (Eq. 3); p_adv = σ[A_auth(h_loc, h_ep, Emb(c_{t-1}))] (Eq. 4)."""
    cfg = tiny_config("tract")
    heads = build_model(cfg).phase_heads.eval()
    gen = torch.Generator().manual_seed(5)
    memory = torch.randn(4, 7, cfg.d_model, generator=gen)
    h_ep = torch.randn(4, heads.gru.hidden_size, generator=gen)
    prev = torch.tensor([0, 2, 3, 4])
    images = torch.randint(0, 256, (4, len(cfg.cameras), 3, cfg.image_size, cfg.image_size), generator=gen)
    with torch.no_grad():
        h_loc = heads.local(memory)
        state = torch.randn(4, 13, generator=gen)
        ev = heads(h_loc, h_ep, prev, images.to(torch.uint8), state)
        other = heads(h_loc, h_ep, (prev + 1) % cfg.num_phases, images.to(torch.uint8), state)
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


def _inputs(cfg, n: int = 4, seed: int = 5):
    gen = torch.Generator().manual_seed(seed)
    memory = torch.randn(n, 7, cfg.d_model, generator=gen)
    h_ep = torch.randn(n, cfg.manager_dim, generator=gen)
    shape = (n, len(cfg.cameras), 3, cfg.image_size, cfg.image_size)
    images = torch.randint(0, 256, shape, generator=gen).to(torch.uint8)
    state = torch.randn(n, 13, generator=gen)
    return memory, h_ep, torch.tensor([4] * n), images, state


def test_ink_rework_evidence_reads_the_overhead_ink_the_hand_position_and_the_previous_phase() -> None:
    """e_rw = σ(A_rw(sg[ι_t], p_t, Emb(c_{t-1}))), ι_t = B(I^overhead), p_t = s_t[0:3] ("ink")."""
    cfg = tiny_config("tract", rework_evidence="ink")
    heads = build_model(cfg).phase_heads.eval()
    memory, h_ep, prev, images, state = _inputs(cfg)
    view = cfg.cameras.index("overhead")
    with torch.no_grad():
        ev = heads(heads.local(memory), h_ep, prev, images, state)
        ink = heads.ink(images[:, view])
        x = torch.cat([ink[:, None], state[:, :3], heads.prev_emb(prev)], -1)
        rework = heads.rework_head(x)[:, 0]
        other_views, other_state = images.clone(), state.clone()
        other_views[:, [i for i in range(len(cfg.cameras)) if i != view]] = 0
        other_state[:, 3:] = 0.0
        moved = heads(heads.local(memory + 1.0), -h_ep, prev, other_views, other_state)
        shifted = state.clone()
        shifted[:, 2] += 1.0
        lifted = heads(heads.local(memory), h_ep, prev, images, shifted)
    torch.testing.assert_close(ev.ink, ink)
    torch.testing.assert_close(ev.rework, rework)
    torch.testing.assert_close(moved.rework, ev.rework)  # not M_t, h_ep, the other views or dims 3-12
    assert not torch.allclose(moved.advance, ev.advance)
    assert not torch.allclose(lifted.rework, ev.rework)


def test_the_rework_label_does_not_train_the_ink_reader() -> None:
    """sg[ι_t]: the rework BCE reaches A_rw only; the reader learns from the dense ink target."""
    cfg = tiny_config("tract", rework_evidence="ink")
    heads = build_model(cfg).phase_heads
    memory, h_ep, prev, images, state = _inputs(cfg)
    out = heads(heads.local(memory), h_ep, prev, images, state)
    out.rework.sum().backward()
    assert all(p.grad is None for p in heads.ink.parameters())
    assert all(p.grad is not None for p in heads.rework_head.parameters())


def test_trunk_rework_evidence_reads_h_loc_and_h_ep() -> None:
    """rework_evidence = "trunk" (the default): e_rw = σ(A_rw(h_loc, h_ep, Emb(c_{t-1}))), no ink reader."""
    cfg = tiny_config("tract")
    heads = build_model(cfg).phase_heads.eval()
    memory, h_ep, prev, images, state = _inputs(cfg)
    with torch.no_grad():
        h_loc = heads.local(memory)
        ev = heads(h_loc, h_ep, prev, images, state)
        rework = heads.rework_head(torch.cat([h_loc, h_ep, heads.prev_emb(prev)], -1))[:, 0]
    assert heads.ink is None and ev.ink is None
    torch.testing.assert_close(ev.rework, rework)


def test_only_a_trunk_model_trains_its_rework_head_in_the_manager_stage(toy_data) -> None:
    """ "trunk": the Manager stage's rework BCE reads the label. "ink": the stage trains the reader
    (``ink`` term) and has no rework term: A_rw is fitted after it (train.rework)."""
    data, cfg = toy_data
    batch = batch_of(data, 6, 4, seed=3)
    flipped = {**batch, "rework": 1.0 - batch["rework"]}
    for evidence in ("ink", "trunk"):
        torch.manual_seed(0)
        model = build_model(PolicyConfig.from_dict({**cfg.to_dict(), "rework_evidence": evidence})).eval()
        spec = StageSpec.preset("manager", "tract", rework_evidence=evidence)
        terms = model.compute_losses(batch, spec)
        assert ("rework" in terms) == (evidence == "trunk") and ("ink" in terms) == (evidence == "ink")
        moved = not torch.allclose(terms["total"], model.compute_losses(flipped, spec)["total"])
        assert moved == (evidence == "trunk")
    with pytest.raises(ValueError, match=r"rework evidence 'ink'\) has no loss terms \['rework'\]"):
        ink = build_model(PolicyConfig.from_dict({**cfg.to_dict(), "rework_evidence": "ink"}))
        ink.compute_losses(batch, StageSpec.preset("manager", "tract"))
    with pytest.raises(ValueError, match=r"rework evidence 'trunk'\) has no loss terms \['ink'\]"):
        model.compute_losses(batch, StageSpec.preset("manager", "tract", rework_evidence="ink"))
